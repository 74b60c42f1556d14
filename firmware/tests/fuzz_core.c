/* A seeded fuzzer of the core's receive path, built with AddressSanitizer and
 * UndefinedBehaviorSanitizer (make fuzz). It feeds the core, in random-sized chunks
 * between samples, a mix of valid frames and bad ones: random bytes, truncated frames,
 * bad CRCs, wrong versions, wrong body lengths, unknown types and frames too long for
 * the receive buffer. It checks that
 *
 *   - every bad frame of a deterministic kind moves exactly its counter by one (bad CRC:
 *     crc_errors; wrong version: the version count; wrong body length and over-long
 *     frames: framing_errors), and a valid frame moves none;
 *   - a truncated frame or random bytes moves at most one counter, and all but a
 *     CRC-collision few (at most 1 in 1000) move one;
 *   - the output is zero whenever the core is disarmed and never above max_command;
 *   - everything the core transmits decodes as well-formed frames of version 1;
 *
 * and the sanitizers check that nothing reads or writes out of bounds, overflows a
 * signed integer or shifts out of range. The decoders are also fed random buffers
 * directly, with output capacities too small. Usage: fuzz_core [seed] [frames]. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../core/cobs.h"
#include "../core/core.h"
#include "../core/crc16.h"
#include "../core/protocol.h"

static uint32_t rng_state = 1u;

static uint32_t rnd(void)
{
    /* xorshift32: deterministic for a seed on every platform */
    uint32_t x = rng_state;
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    rng_state = x;
    return x;
}

static uint32_t rnd_below(uint32_t n)
{
    return rnd() % n;
}

static int failures = 0;

#define CHECK(cond, what)                                                                 \
    do {                                                                                  \
        if (!(cond)) {                                                                    \
            failures++;                                                                   \
            if (failures <= 20) {                                                         \
                printf("FAIL frame %lu (%s): %s\n", (unsigned long)frame_no, what, #cond); \
            }                                                                             \
        }                                                                                 \
    } while (0)

static core_t core;
static uint32_t now_us = 0;
static uint16_t host_seq = 0;
static unsigned long frame_no = 0;
static unsigned long tx_frames = 0;
static proto_rx_t host_rx;

/* Everything the core sent must be well-formed: COBS, length, CRC, version 1. */
static void drain_and_check_tx(void)
{
    uint8_t buf[CORE_TX_CAP];
    size_t n = core_tx_take(&core, buf, sizeof buf);
    size_t i;
    for (i = 0; i < n; i++) {
        int r = proto_rx_byte(&host_rx, buf[i]);
        CHECK(r >= 0, "device frame overflows the host buffer");
        if (r > 0) {
            uint8_t payload[PROTO_MAX_PAYLOAD];
            proto_frame_t f;
            long m = cobs_decode(host_rx.buf, (size_t)r, payload, sizeof payload);
            CHECK(m > 0, "device frame COBS");
            if (m > 0) {
                CHECK(proto_parse_payload(payload, (size_t)m, &f) == 0, "device frame CRC/length");
                CHECK(f.version == PROTO_VERSION, "device frame version");
                CHECK(proto_body_len(f.type) == (int)f.body_len, "device frame body length");
            }
            tx_frames++;
        }
    }
}

static void check_output(void)
{
    int16_t out = core_output(&core);
    CHECK(core.armed || out == 0, "output nonzero while disarmed");
    if (core.configured) {
        CHECK(out <= (int16_t)core.cfg.max_command && out >= -(int16_t)core.cfg.max_command,
              "output beyond max_command");
    }
    CHECK(core.tx_len <= CORE_TX_CAP, "transmit queue length");
}

/* Feed bytes in random-sized chunks, with a sample now and then between chunks. */
static void feed(const uint8_t *bytes, size_t n)
{
    size_t off = 0;
    while (off < n) {
        size_t k = 1u + rnd_below(16);
        if (k > n - off) {
            k = n - off;
        }
        core_rx(&core, bytes + off, k, now_us);
        off += k;
        if (rnd_below(8) == 0u) {
            uint16_t adc[N_CHANNELS];
            uint8_t ch;
            for (ch = 0; ch < N_CHANNELS; ch++) {
                /* mostly mid-range, sometimes anything (limit trips, out-of-range counts) */
                adc[ch] = rnd_below(16) == 0u ? (uint16_t)rnd() : (uint16_t)(450u + rnd_below(100));
            }
            now_us += core.period_us - 200u + rnd_below(400);
            core_tick(&core, now_us, adc, rnd_below(64) == 0u ? (uint8_t)rnd_below(4) : 0u);
            check_output();
        }
        drain_and_check_tx();
    }
}

static size_t make_frame(uint8_t version, uint8_t type, const uint8_t *body, uint8_t len, uint8_t *wire)
{
    proto_frame_t f;
    f.version = version;
    f.type = type;
    f.seq = host_seq++;
    f.body_len = len;
    if (len) {
        memcpy(f.body, body, len);
    }
    return proto_encode(&f, wire, PROTO_MAX_FRAME);
}

static const uint8_t host_types[4] = {MSG_HELLO, MSG_CONFIG, MSG_ARM, MSG_COMMAND};

/* A valid host frame: a known type with a body of its length (random contents, but a
 * CONFIG that mostly passes and an ARM that is mostly 1, to reach the armed state). */
static size_t valid_frame(uint8_t *wire)
{
    uint8_t type = host_types[rnd_below(64) == 0u ? 0u : 1u + rnd_below(3)];
    uint8_t body[PROTO_MAX_BODY];
    uint8_t len = (uint8_t)proto_body_len(type);
    uint8_t i;
    for (i = 0; i < len; i++) {
        body[i] = (uint8_t)rnd();
    }
    if (type == MSG_CONFIG && rnd_below(4) != 0u) {
        proto_config_t k;
        static const uint16_t rates[4] = {100, 200, 500, 1000};
        k.sample_rate_hz = rates[rnd_below(4)];
        k.channel_mask = 0x0F;
        k.telemetry_divider = (uint8_t)(1u + rnd_below(4));
        k.angle_min_counts = 100;
        k.angle_max_counts = 900;
        k.rod_min_counts = 0;
        k.rod_max_counts = 1023;
        k.max_command = (uint16_t)rnd_below(32768);
        k.watchdog_ms = (uint16_t)(5u + rnd_below(100));
        proto_pack_config(&k, body);
    } else if (type == MSG_ARM) {
        body[0] = rnd_below(8) == 0u ? (uint8_t)rnd() : 1u;
    }
    return make_frame(PROTO_VERSION, type, body, len, wire);
}

typedef struct {
    const char *name;
    unsigned long sent;
    unsigned long flagged;
} kind_t;

enum { K_VALID, K_RANDOM, K_TRUNCATED, K_BAD_CRC, K_VERSION, K_BAD_LENGTH, K_UNKNOWN, K_HUGE, K_COUNT };

static kind_t kinds[K_COUNT] = {
    {"valid", 0, 0},        {"random bytes", 0, 0}, {"truncated", 0, 0},    {"bad CRC", 0, 0},
    {"wrong version", 0, 0}, {"wrong length", 0, 0}, {"unknown type", 0, 0}, {"too long", 0, 0},
};

static void fuzz_decoders(void)
{
    uint8_t src[600];
    uint8_t dst[600];
    proto_frame_t f;
    size_t len = rnd_below(sizeof src);
    size_t cap = rnd_below(sizeof dst);
    size_t i;
    long m;
    for (i = 0; i < len; i++) {
        src[i] = (uint8_t)rnd();
    }
    m = cobs_decode(src, len, dst, cap);
    CHECK(m <= (long)cap, "cobs_decode length within capacity");
    (void)proto_parse_payload(src, len, &f);
    m = (long)cobs_encode(src, len, dst, cap);
    CHECK(m == 0 || (m > 0 && (size_t)m <= cap && (size_t)m <= COBS_MAX_ENCODED(len)), "cobs_encode size");
    (void)crc16(src, len);
}

int main(int argc, char **argv)
{
    unsigned long n_frames = 200000ul;
    unsigned long k;
    uint8_t wire[1024];
    int i;
    if (argc > 1) {
        rng_state = (uint32_t)strtoul(argv[1], NULL, 10);
        if (rng_state == 0u) {
            rng_state = 1u;
        }
    }
    if (argc > 2) {
        n_frames = strtoul(argv[2], NULL, 10);
    }
    core_init(&core, BOARD_NATIVE, 0);
    proto_rx_init(&host_rx);

    for (frame_no = 0; frame_no < n_frames; frame_no++) {
        uint16_t crc0 = core.crc_errors;
        uint16_t fr0 = core.framing_errors;
        uint16_t ver0 = core.version_errors;
        unsigned d_crc;
        unsigned d_fr;
        unsigned d_ver;
        unsigned total;
        size_t n;
        int kind = (int)rnd_below(K_COUNT);
        if (rnd_below(4) == 0u) {
            kind = K_VALID; /* enough valid traffic to keep the core configured and armed */
        }
        switch (kind) {
        case K_VALID:
            n = valid_frame(wire);
            break;
        case K_RANDOM:
            n = 1u + rnd_below(80);
            for (k = 0; k < n; k++) {
                wire[k] = (uint8_t)(1u + rnd_below(255));
            }
            wire[n++] = 0u;
            break;
        case K_TRUNCATED:
            n = valid_frame(wire);
            n = 1u + rnd_below((uint32_t)(n - 2u)); /* keep 1..n-2 bytes of the encoded frame */
            wire[n++] = 0u;
            break;
        case K_BAD_CRC: {
            uint8_t payload[PROTO_MAX_PAYLOAD];
            long m;
            n = valid_frame(wire);
            m = cobs_decode(wire, n - 1u, payload, sizeof payload);
            payload[m - 1 - (long)rnd_below(2)] ^= (uint8_t)(1u + rnd_below(255));
            n = cobs_encode(payload, (size_t)m, wire, sizeof wire);
            wire[n++] = 0u;
            break;
        }
        case K_VERSION: {
            uint8_t body[PROTO_MAX_BODY];
            uint8_t type = host_types[rnd_below(4)];
            uint8_t v = (uint8_t)rnd();
            memset(body, 0x5A, sizeof body);
            n = make_frame(v == PROTO_VERSION ? (uint8_t)(v + 1u) : v, type, body,
                           (uint8_t)proto_body_len(type), wire);
            break;
        }
        case K_BAD_LENGTH: {
            uint8_t body[PROTO_MAX_BODY];
            uint8_t type = host_types[rnd_below(4)];
            uint8_t len;
            do {
                len = (uint8_t)rnd_below(PROTO_MAX_BODY + 1u);
            } while ((int)len == proto_body_len(type));
            memset(body, 0xA5, sizeof body);
            n = make_frame(PROTO_VERSION, type, body, len, wire);
            break;
        }
        case K_UNKNOWN: {
            uint8_t body[4] = {1, 2, 3, 4};
            uint8_t type;
            do {
                type = (uint8_t)rnd();
            } while (proto_body_len(type) >= 0 && type < 0x80u);
            n = make_frame(PROTO_VERSION, type, body, (uint8_t)rnd_below(5), wire);
            break;
        }
        default: /* K_HUGE: longer than the receive buffer, up to 1000 bytes */
            n = COBS_MAX_ENCODED(PROTO_MAX_PAYLOAD) + 1u + rnd_below(950);
            for (k = 0; k < n; k++) {
                wire[k] = (uint8_t)(1u + rnd_below(255));
            }
            wire[n++] = 0u;
            break;
        }
        feed(wire, n);
        d_crc = (uint16_t)(core.crc_errors - crc0);
        d_fr = (uint16_t)(core.framing_errors - fr0);
        d_ver = (uint16_t)(core.version_errors - ver0);
        total = d_crc + d_fr + d_ver;
        kinds[kind].sent++;
        kinds[kind].flagged += total > 0u;
        switch (kind) {
        case K_VALID:
        case K_UNKNOWN: /* valid CRC: answered with a NACK, not a link error */
            CHECK(total == 0u, kinds[kind].name);
            break;
        case K_BAD_CRC:
            CHECK(d_crc == 1u && total == 1u, kinds[kind].name);
            break;
        case K_VERSION:
            CHECK(d_ver == 1u && total == 1u, kinds[kind].name);
            break;
        case K_BAD_LENGTH:
        case K_HUGE:
            CHECK(d_fr == 1u && total == 1u, kinds[kind].name);
            break;
        default: /* random, truncated: one frame, at most one count */
            CHECK(total <= 1u, kinds[kind].name);
            break;
        }
        if (rnd_below(4) == 0u) {
            fuzz_decoders();
        }
        if (rnd_below(16) == 0u) {
            uint8_t z = 0u; /* a stray delimiter: an empty frame, ignored */
            feed(&z, 1);
        }
    }

    for (i = K_RANDOM; i <= K_TRUNCATED; i++) {
        /* CRC-16 lets about 1 in 65536 random frames through: allow 1 in 1000 */
        CHECK(kinds[i].sent - kinds[i].flagged <= kinds[i].sent / 1000u + 1u, kinds[i].name);
    }
    for (i = 0; i < K_COUNT; i++) {
        printf("%-14s %7lu sent, %7lu counted as bad\n", kinds[i].name, kinds[i].sent, kinds[i].flagged);
    }
    printf("device: %u CRC, %u framing, %u version errors; %lu frames sent; armed %u, tx_dropped %u\n",
           (unsigned)core.crc_errors, (unsigned)core.framing_errors, (unsigned)core.version_errors, tx_frames,
           (unsigned)core.armed, (unsigned)core.tx_dropped);
    printf("fuzz: %lu frames, seed %lu, %d failures\n", n_frames, (unsigned long)(argc > 1 ? strtoul(argv[1], NULL, 10) : 1ul),
           failures);
    return failures == 0 ? 0 : 1;
}
