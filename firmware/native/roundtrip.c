/* Native-only helpers for the Python tests: decode a wire frame into the C message
 * structs and encode it back, so Python's codec is checked against the C one. */
#include <stddef.h>
#include <stdint.h>

#include "../core/protocol.h"

long proto_roundtrip(const uint8_t *wire, size_t n, uint8_t *out, size_t out_cap);
uint16_t proto_crc16(const uint8_t *data, size_t n);

#include "../core/crc16.h"

uint16_t proto_crc16(const uint8_t *data, size_t n)
{
    return crc16(data, n);
}

/* wire: one frame without its delimiter. Returns the re-encoded length (with
 * delimiter), -1 malformed COBS, -2 bad length, -3 CRC, -4 unknown type, -5 body length. */
long proto_roundtrip(const uint8_t *wire, size_t n, uint8_t *out, size_t out_cap)
{
    uint8_t payload[PROTO_MAX_PAYLOAD];
    proto_frame_t f;
    proto_frame_t g;
    long m = cobs_decode(wire, n, payload, sizeof payload);
    int p;
    int expect;
    if (m < 0) {
        return -1;
    }
    p = proto_parse_payload(payload, (size_t)m, &f);
    if (p == -1) {
        return -2;
    }
    if (p == -2) {
        return -3;
    }
    expect = proto_body_len(f.type);
    if (expect < 0) {
        return -4;
    }
    if ((int)f.body_len != expect) {
        return -5;
    }
    g = f;
    switch (f.type) {
    case MSG_CONFIG: {
        proto_config_t c;
        proto_unpack_config(f.body, &c);
        proto_pack_config(&c, g.body);
        break;
    }
    case MSG_HELLO_REPLY: {
        proto_hello_reply_t h;
        proto_unpack_hello_reply(f.body, &h);
        proto_pack_hello_reply(&h, g.body);
        break;
    }
    case MSG_TELEMETRY: {
        proto_telemetry_t t;
        proto_unpack_telemetry(f.body, &t);
        proto_pack_telemetry(&t, g.body);
        break;
    }
    case MSG_FAULT: {
        proto_fault_t t;
        proto_unpack_fault(f.body, &t);
        proto_pack_fault(&t, g.body);
        break;
    }
    case MSG_ACK:
    case MSG_NACK: {
        proto_ack_t a;
        proto_unpack_ack(f.body, f.type, &a);
        proto_pack_ack(&a, f.type, g.body);
        break;
    }
    case MSG_COMMAND:
        put_i16(g.body, get_i16(f.body));
        break;
    default: /* HELLO (empty), ARM (one byte) */
        break;
    }
    return (long)proto_encode(&g, out, out_cap);
}
