#include "protocol.h"

#include "crc16.h"

void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
}

void put_u32(uint8_t *p, uint32_t v)
{
    put_u16(p, (uint16_t)(v & 0xFFFFu));
    put_u16(p + 2, (uint16_t)(v >> 16));
}

uint16_t get_u16(const uint8_t *p)
{
    return (uint16_t)((uint16_t)p[0] | (uint16_t)((uint16_t)p[1] << 8));
}

uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)get_u16(p) | ((uint32_t)get_u16(p + 2) << 16);
}

int16_t get_i16(const uint8_t *p)
{
    uint16_t u = get_u16(p);
    /* Two's complement without implementation-defined conversion. */
    return (u & 0x8000u) ? (int16_t)(-(int16_t)(0xFFFFu - u) - 1) : (int16_t)u;
}

void put_i16(uint8_t *p, int16_t v)
{
    put_u16(p, (uint16_t)v);
}

int proto_body_len(uint8_t type)
{
    switch (type) {
    case MSG_HELLO: return (int)LEN_HELLO;
    case MSG_CONFIG: return (int)LEN_CONFIG;
    case MSG_ARM: return (int)LEN_ARM;
    case MSG_COMMAND: return (int)LEN_COMMAND;
    case MSG_HELLO_REPLY: return (int)LEN_HELLO_REPLY;
    case MSG_TELEMETRY: return (int)LEN_TELEMETRY;
    case MSG_FAULT: return (int)LEN_FAULT;
    case MSG_ACK: return (int)LEN_ACK;
    case MSG_NACK: return (int)LEN_NACK;
    default: return -1;
    }
}

size_t proto_encode(const proto_frame_t *f, uint8_t *out, size_t out_cap)
{
    uint8_t payload[PROTO_MAX_PAYLOAD];
    size_t n = PROTO_HEADER_LEN;
    size_t enc;
    uint8_t i;
    uint16_t crc;

    if (f->body_len > PROTO_MAX_BODY || out_cap < 1u) {
        return 0;
    }
    payload[0] = f->version;
    payload[1] = f->type;
    put_u16(&payload[2], f->seq);
    for (i = 0; i < f->body_len; i++) {
        payload[n++] = f->body[i];
    }
    crc = crc16(payload, n);
    put_u16(&payload[n], crc);
    n += PROTO_CRC_LEN;
    enc = cobs_encode(payload, n, out, out_cap - 1u);
    if (enc == 0u) {
        return 0;
    }
    out[enc] = 0u;
    return enc + 1u;
}

int proto_parse_payload(const uint8_t *payload, size_t len, proto_frame_t *f)
{
    size_t body_len;
    size_t i;
    if (len < PROTO_HEADER_LEN + PROTO_CRC_LEN || len > PROTO_MAX_PAYLOAD) {
        return -1;
    }
    body_len = len - PROTO_HEADER_LEN - PROTO_CRC_LEN;
    if (crc16(payload, len - PROTO_CRC_LEN) != get_u16(&payload[len - PROTO_CRC_LEN])) {
        return -2;
    }
    f->version = payload[0];
    f->type = payload[1];
    f->seq = get_u16(&payload[2]);
    f->body_len = (uint8_t)body_len;
    for (i = 0; i < body_len; i++) {
        f->body[i] = payload[PROTO_HEADER_LEN + i];
    }
    return 0;
}

void proto_pack_config(const proto_config_t *c, uint8_t *b)
{
    put_u16(&b[0], c->sample_rate_hz);
    b[2] = c->channel_mask;
    b[3] = c->telemetry_divider;
    put_u16(&b[4], c->angle_min_counts);
    put_u16(&b[6], c->angle_max_counts);
    put_u16(&b[8], c->rod_min_counts);
    put_u16(&b[10], c->rod_max_counts);
    put_u16(&b[12], c->max_command);
    put_u16(&b[14], c->watchdog_ms);
}

void proto_unpack_config(const uint8_t *b, proto_config_t *c)
{
    c->sample_rate_hz = get_u16(&b[0]);
    c->channel_mask = b[2];
    c->telemetry_divider = b[3];
    c->angle_min_counts = get_u16(&b[4]);
    c->angle_max_counts = get_u16(&b[6]);
    c->rod_min_counts = get_u16(&b[8]);
    c->rod_max_counts = get_u16(&b[10]);
    c->max_command = get_u16(&b[12]);
    c->watchdog_ms = get_u16(&b[14]);
}

void proto_pack_hello_reply(const proto_hello_reply_t *h, uint8_t *b)
{
    b[0] = h->protocol_version;
    b[1] = h->fw_major;
    b[2] = h->fw_minor;
    b[3] = h->fw_patch;
    b[4] = h->board;
    b[5] = h->n_channels;
    put_u16(&b[6], h->max_sample_rate_hz);
}

void proto_unpack_hello_reply(const uint8_t *b, proto_hello_reply_t *h)
{
    h->protocol_version = b[0];
    h->fw_major = b[1];
    h->fw_minor = b[2];
    h->fw_patch = b[3];
    h->board = b[4];
    h->n_channels = b[5];
    h->max_sample_rate_hz = get_u16(&b[6]);
}

void proto_pack_telemetry(const proto_telemetry_t *t, uint8_t *b)
{
    uint8_t i;
    put_u32(&b[0], t->time_us);
    for (i = 0; i < N_CHANNELS; i++) {
        put_u16(&b[4u + 2u * i], t->adc[i]);
    }
    put_u16(&b[12], t->status);
    put_u16(&b[14], t->faults);
    put_u16(&b[16], t->last_command_seq);
    put_i16(&b[18], t->output);
    put_u16(&b[20], t->crc_errors);
    put_u16(&b[22], t->framing_errors);
    put_u16(&b[24], t->frames_lost);
    put_u16(&b[26], t->frames_reordered);
    put_u16(&b[28], t->overruns);
    put_u16(&b[30], t->tx_dropped);
}

void proto_unpack_telemetry(const uint8_t *b, proto_telemetry_t *t)
{
    uint8_t i;
    t->time_us = get_u32(&b[0]);
    for (i = 0; i < N_CHANNELS; i++) {
        t->adc[i] = get_u16(&b[4u + 2u * i]);
    }
    t->status = get_u16(&b[12]);
    t->faults = get_u16(&b[14]);
    t->last_command_seq = get_u16(&b[16]);
    t->output = get_i16(&b[18]);
    t->crc_errors = get_u16(&b[20]);
    t->framing_errors = get_u16(&b[22]);
    t->frames_lost = get_u16(&b[24]);
    t->frames_reordered = get_u16(&b[26]);
    t->overruns = get_u16(&b[28]);
    t->tx_dropped = get_u16(&b[30]);
}

void proto_pack_fault(const proto_fault_t *t, uint8_t *b)
{
    put_u32(&b[0], t->time_us);
    put_u16(&b[4], t->new_faults);
    put_u16(&b[6], t->faults);
    put_u16(&b[8], t->adc_elbow);
    put_u16(&b[10], t->adc_rod);
    put_u16(&b[12], t->last_command_seq);
}

void proto_unpack_fault(const uint8_t *b, proto_fault_t *t)
{
    t->time_us = get_u32(&b[0]);
    t->new_faults = get_u16(&b[4]);
    t->faults = get_u16(&b[6]);
    t->adc_elbow = get_u16(&b[8]);
    t->adc_rod = get_u16(&b[10]);
    t->last_command_seq = get_u16(&b[12]);
}

void proto_pack_ack(const proto_ack_t *a, uint8_t type, uint8_t *b)
{
    b[0] = a->type;
    put_u16(&b[1], a->seq);
    if (type == MSG_NACK) {
        b[3] = a->reason;
        put_u16(&b[4], a->detail);
    }
}

void proto_unpack_ack(const uint8_t *b, uint8_t type, proto_ack_t *a)
{
    a->type = b[0];
    a->seq = get_u16(&b[1]);
    a->reason = 0;
    a->detail = 0;
    if (type == MSG_NACK) {
        a->reason = b[3];
        a->detail = get_u16(&b[4]);
    }
}

void proto_rx_init(proto_rx_t *rx)
{
    rx->len = 0;
    rx->overflow = 0;
}

int proto_rx_byte(proto_rx_t *rx, uint8_t byte)
{
    if (byte == 0u) {
        int r = rx->overflow ? -1 : (int)rx->len;
        rx->overflow = 0;
        rx->len = 0; /* the caller reads buf[0..r) before the next byte */
        return r;    /* 0: back-to-back delimiters, an empty frame, ignored */
    }
    if (rx->len >= sizeof rx->buf) {
        rx->overflow = 1;
        rx->len = 0;
        return 0;
    }
    if (!rx->overflow) {
        rx->buf[rx->len++] = byte;
    }
    return 0;
}
