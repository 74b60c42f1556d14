/* Native unit tests of the portable core: CRC, COBS, the stream decoder, and the device
 * state machine (config, arming, watchdog, limits, sequence counting). */
#include <stdio.h>
#include <string.h>

#include "../core/cobs.h"
#include "../core/core.h"
#include "../core/crc16.h"
#include "../core/protocol.h"

static int failures = 0;
static int checks = 0;

#define CHECK(cond)                                                                \
    do {                                                                           \
        checks++;                                                                  \
        if (!(cond)) {                                                             \
            failures++;                                                            \
            printf("FAIL %s:%d: %s\n", __FILE__, __LINE__, #cond);                 \
        }                                                                          \
    } while (0)

static uint16_t host_seq = 0;

static void send_frame(core_t *c, uint8_t version, uint8_t type, uint16_t seq, const uint8_t *body,
                       uint8_t len, uint32_t now)
{
    proto_frame_t f;
    uint8_t wire[PROTO_MAX_FRAME];
    size_t n;
    f.version = version;
    f.type = type;
    f.seq = seq;
    f.body_len = len;
    if (len) {
        memcpy(f.body, body, len);
    }
    n = proto_encode(&f, wire, sizeof wire);
    core_rx(c, wire, n, now);
}

static void send_msg(core_t *c, uint8_t type, const uint8_t *body, uint8_t len, uint32_t now)
{
    send_frame(c, PROTO_VERSION, type, host_seq++, body, len, now);
}

/* Drain the core's output, return the last frame of the given type (0 if none). */
static int last_of(core_t *c, uint8_t type, proto_frame_t *out)
{
    uint8_t buf[1024];
    size_t n = core_tx_take(c, buf, sizeof buf);
    proto_rx_t rx;
    size_t i;
    int found = 0;
    proto_rx_init(&rx);
    for (i = 0; i < n; i++) {
        int r = proto_rx_byte(&rx, buf[i]);
        if (r > 0) {
            uint8_t payload[PROTO_MAX_PAYLOAD];
            proto_frame_t f;
            long m = cobs_decode(rx.buf, (size_t)r, payload, sizeof payload);
            if (m > 0 && proto_parse_payload(payload, (size_t)m, &f) == 0 && f.type == type) {
                *out = f;
                found = 1;
            }
        }
    }
    return found;
}

static proto_config_t default_config(void)
{
    proto_config_t k;
    k.sample_rate_hz = 200;
    k.channel_mask = 0x0F;
    k.telemetry_divider = 1;
    k.angle_min_counts = 300;
    k.angle_max_counts = 700;
    k.rod_min_counts = 20;
    k.rod_max_counts = 1000;
    k.max_command = 30000;
    k.watchdog_ms = 50;
    return k;
}

static const uint16_t mid_adc[N_CHANNELS] = {512, 512, 200, 200};

static void setup_armed(core_t *c, uint32_t *now)
{
    uint8_t b[LEN_CONFIG];
    uint8_t arm = 1;
    proto_config_t k = default_config();
    proto_frame_t f;
    core_init(c, BOARD_NATIVE, 0);
    host_seq = 0;
    *now = 0;
    send_msg(c, MSG_HELLO, NULL, 0, *now);
    proto_pack_config(&k, b);
    send_msg(c, MSG_CONFIG, b, LEN_CONFIG, *now);
    core_tick(c, *now, mid_adc, 0);
    send_msg(c, MSG_ARM, &arm, 1, *now);
    CHECK(last_of(c, MSG_ACK, &f));
    CHECK(c->armed == 1);
}

static void send_command(core_t *c, int16_t v, uint32_t now)
{
    uint8_t b[2];
    put_i16(b, v);
    send_msg(c, MSG_COMMAND, b, 2, now);
}

static void test_crc(void)
{
    const uint8_t check[] = "123456789";
    CHECK(crc16(check, 9) == 0x29B1u);
    CHECK(crc16(check, 0) == 0xFFFFu);
}

static void test_cobs(void)
{
    uint8_t src[300];
    uint8_t enc[COBS_MAX_ENCODED(300)];
    uint8_t dec[300];
    size_t len;
    size_t n;
    for (len = 0; len < sizeof src; len += 7) {
        size_t i;
        long m;
        for (i = 0; i < len; i++) {
            src[i] = (uint8_t)((i * 37u) % 5u == 0u ? 0u : i);
        }
        n = cobs_encode(src, len, enc, sizeof enc);
        CHECK(n > 0 && n <= COBS_MAX_ENCODED(len));
        for (i = 0; i < n; i++) {
            CHECK(enc[i] != 0u);
        }
        m = cobs_decode(enc, n, dec, sizeof dec);
        CHECK(m == (long)len);
        CHECK(memcmp(src, dec, len) == 0);
    }
    /* Known vector (Wikipedia): 11 22 00 33 -> 03 11 22 02 33 */
    {
        const uint8_t s[] = {0x11, 0x22, 0x00, 0x33};
        const uint8_t e[] = {0x03, 0x11, 0x22, 0x02, 0x33};
        n = cobs_encode(s, 4, enc, sizeof enc);
        CHECK(n == 5 && memcmp(enc, e, 5) == 0);
    }
    /* Malformed: a code running past the end, an embedded zero, too-small output. */
    {
        const uint8_t bad1[] = {0x05, 0x11};
        const uint8_t bad2[] = {0x03, 0x00, 0x11};
        CHECK(cobs_decode(bad1, 2, dec, sizeof dec) == -1);
        CHECK(cobs_decode(bad2, 3, dec, sizeof dec) == -1);
        CHECK(cobs_encode(src, 10, enc, 5) == 0);
    }
}

static void test_garbage_does_not_crash(void)
{
    core_t c;
    uint8_t junk[4096];
    uint32_t x = 12345u;
    size_t i;
    core_init(&c, BOARD_NATIVE, 0);
    for (i = 0; i < sizeof junk; i++) {
        x = x * 1103515245u + 12345u;
        junk[i] = (uint8_t)(x >> 16);
    }
    core_rx(&c, junk, sizeof junk, 0);
    CHECK(c.armed == 0);
    CHECK(c.configured == 0 || c.configured == 1);
    CHECK(c.framing_errors + c.crc_errors > 0);
    /* A long run without delimiter overflows, is counted once, and the next frame parses. */
    memset(junk, 0x55, sizeof junk);
    {
        uint16_t before = c.framing_errors;
        proto_frame_t f;
        core_rx(&c, junk, 500, 0);
        junk[0] = 0;
        core_rx(&c, junk, 1, 0);
        CHECK(c.framing_errors == before + 1);
        core_tx_take(&c, junk, sizeof junk);
        host_seq = 0;
        send_msg(&c, MSG_HELLO, NULL, 0, 0);
        CHECK(last_of(&c, MSG_HELLO_REPLY, &f));
    }
}

static void test_crc_error_counted(void)
{
    core_t c;
    proto_frame_t f;
    uint8_t wire[PROTO_MAX_FRAME];
    size_t n;
    core_init(&c, BOARD_NATIVE, 0);
    f.version = PROTO_VERSION;
    f.type = MSG_HELLO;
    f.seq = 0;
    f.body_len = 0;
    n = proto_encode(&f, wire, sizeof wire);
    wire[2] ^= 0x40u; /* flip a bit inside the frame (never to 0x00) */
    core_rx(&c, wire, n, 0);
    CHECK(c.crc_errors == 1);
    CHECK(!last_of(&c, MSG_HELLO_REPLY, &f));
}

static void test_version_mismatch(void)
{
    core_t c;
    proto_frame_t f;
    proto_ack_t a;
    core_init(&c, BOARD_NATIVE, 0);
    send_frame(&c, PROTO_VERSION + 1u, MSG_HELLO, 0, NULL, 0, 0);
    CHECK(last_of(&c, MSG_NACK, &f));
    proto_unpack_ack(f.body, MSG_NACK, &a);
    CHECK(a.reason == NACK_VERSION && a.detail == PROTO_VERSION && a.type == MSG_HELLO);
    CHECK(f.version == PROTO_VERSION);
    CHECK(c.version_errors == 1);
}

static void test_config_validation(void)
{
    core_t c;
    proto_frame_t f;
    proto_ack_t a;
    uint8_t b[LEN_CONFIG];
    proto_config_t k = default_config();
    core_init(&c, BOARD_NATIVE, 0);
    k.sample_rate_hz = 300; /* does not divide 1 kHz */
    proto_pack_config(&k, b);
    send_msg(&c, MSG_CONFIG, b, LEN_CONFIG, 0);
    CHECK(last_of(&c, MSG_NACK, &f));
    proto_unpack_ack(f.body, MSG_NACK, &a);
    CHECK(a.reason == NACK_BAD_VALUE && a.detail == 0);
    k = default_config();
    k.angle_max_counts = k.angle_min_counts;
    proto_pack_config(&k, b);
    send_msg(&c, MSG_CONFIG, b, LEN_CONFIG, 0);
    CHECK(last_of(&c, MSG_NACK, &f));
    proto_unpack_ack(f.body, MSG_NACK, &a);
    CHECK(a.reason == NACK_BAD_VALUE && a.detail == 4);
    CHECK(!c.configured);
    /* wrong body length */
    send_msg(&c, MSG_CONFIG, b, 3, 0);
    CHECK(last_of(&c, MSG_NACK, &f));
    proto_unpack_ack(f.body, MSG_NACK, &a);
    CHECK(a.reason == NACK_BAD_LENGTH && a.detail == 3);
}

static void test_arm_requires_config_and_sample(void)
{
    core_t c;
    proto_frame_t f;
    proto_ack_t a;
    uint8_t arm = 1;
    uint8_t b[LEN_CONFIG];
    proto_config_t k = default_config();
    uint16_t out_adc[N_CHANNELS] = {100, 512, 0, 0};
    core_init(&c, BOARD_NATIVE, 0);
    send_msg(&c, MSG_ARM, &arm, 1, 0);
    CHECK(last_of(&c, MSG_NACK, &f));
    proto_unpack_ack(f.body, MSG_NACK, &a);
    CHECK(a.reason == NACK_NOT_CONFIGURED);
    proto_pack_config(&k, b);
    send_msg(&c, MSG_CONFIG, b, LEN_CONFIG, 0);
    send_msg(&c, MSG_ARM, &arm, 1, 0);
    CHECK(last_of(&c, MSG_NACK, &f));
    proto_unpack_ack(f.body, MSG_NACK, &a);
    CHECK(a.reason == NACK_NO_SAMPLE);
    core_tick(&c, 0, out_adc, IN_ESTOP);
    send_msg(&c, MSG_ARM, &arm, 1, 0);
    CHECK(last_of(&c, MSG_NACK, &f));
    proto_unpack_ack(f.body, MSG_NACK, &a);
    CHECK(a.reason == NACK_NOT_READY && a.detail == (FLT_ESTOP | FLT_ANGLE_LOW));
    CHECK(!c.armed);
}

static void test_command_and_clamp(void)
{
    core_t c;
    uint32_t now;
    setup_armed(&c, &now);
    send_command(&c, 1000, now);
    CHECK(core_tick(&c, now += 5000, mid_adc, 0) == 1000);
    send_command(&c, 32767, now);
    CHECK(core_tick(&c, now += 5000, mid_adc, 0) == 30000);
    CHECK(core_status(&c) & ST_COMMAND_CLAMPED);
    send_command(&c, -32768, now);
    CHECK(core_tick(&c, now += 5000, mid_adc, 0) == -30000);
}

static void test_watchdog(void)
{
    core_t c;
    uint32_t now;
    uint32_t last_cmd;
    proto_frame_t f;
    proto_fault_t flt;
    int ticks = 0;
    setup_armed(&c, &now);
    send_command(&c, 5000, now);
    last_cmd = now;
    while (core_tick(&c, now += 5000, mid_adc, 0) != 0) {
        ticks++;
        CHECK(ticks < 100);
        if (ticks >= 100) {
            break;
        }
    }
    /* 50 ms after the last command, at most one 5 ms period late. */
    CHECK(now - last_cmd > 50000u && now - last_cmd <= 55000u);
    CHECK(c.faults == FLT_WATCHDOG);
    CHECK(last_of(&c, MSG_FAULT, &f));
    proto_unpack_fault(f.body, &flt);
    CHECK(flt.new_faults == FLT_WATCHDOG);
    /* Latched: later commands change nothing until re-armed. */
    send_command(&c, 5000, now);
    CHECK(core_tick(&c, now += 5000, mid_adc, 0) == 0);
    CHECK(core_status(&c) & ST_FAULT_LATCHED);
    {
        uint8_t arm = 1;
        send_msg(&c, MSG_ARM, &arm, 1, now);
        CHECK(c.faults == 0 && c.armed);
        send_command(&c, 5000, now);
        CHECK(core_tick(&c, now += 5000, mid_adc, 0) == 5000);
    }
}

static void test_limits_and_inputs(void)
{
    core_t c;
    uint32_t now;
    uint16_t adc[N_CHANNELS] = {512, 512, 0, 0};
    setup_armed(&c, &now);
    send_command(&c, 5000, now);
    CHECK(core_tick(&c, now += 5000, adc, 0) == 5000);
    adc[CH_ELBOW] = 701;
    send_command(&c, 5000, now);
    CHECK(core_tick(&c, now += 5000, adc, 0) == 0);
    CHECK(c.faults == FLT_ANGLE_HIGH);

    setup_armed(&c, &now);
    adc[CH_ELBOW] = 512;
    adc[CH_ROD] = 10;
    send_command(&c, 5000, now);
    CHECK(core_tick(&c, now += 5000, adc, 0) == 0);
    CHECK(c.faults == FLT_ROD_LOW);

    setup_armed(&c, &now);
    send_command(&c, 5000, now);
    CHECK(core_tick(&c, now += 5000, mid_adc, IN_LIMIT_SWITCH) == 0);
    CHECK(c.faults == FLT_LIMIT_SWITCH);

    setup_armed(&c, &now);
    send_command(&c, 5000, now);
    CHECK(core_tick(&c, now += 5000, mid_adc, IN_ESTOP) == 0);
    CHECK(c.faults == FLT_ESTOP);
    /* Re-arm refused while the e-stop is still open. */
    {
        uint8_t arm = 1;
        proto_frame_t f;
        core_tx_take(&c, (uint8_t[256]){0}, 256);
        send_msg(&c, MSG_ARM, &arm, 1, now);
        CHECK(last_of(&c, MSG_NACK, &f));
        CHECK(!c.armed);
    }
}

static void test_sequence_counting(void)
{
    core_t c;
    uint32_t now;
    uint8_t b[2];
    setup_armed(&c, &now);
    put_i16(b, 100);
    send_frame(&c, PROTO_VERSION, MSG_COMMAND, host_seq + 3u, b, 2, now); /* 3 lost */
    CHECK(c.frames_lost == 3);
    CHECK(c.command == 100);
    put_i16(b, 200);
    send_frame(&c, PROTO_VERSION, MSG_COMMAND, host_seq + 1u, b, 2, now); /* older: reordered */
    CHECK(c.frames_reordered == 1);
    CHECK(c.command == 100); /* a stale command is not applied */
    CHECK(c.last_command_seq == (uint16_t)(host_seq + 3u));
}

static void test_telemetry_layout(void)
{
    core_t c;
    uint32_t now;
    proto_frame_t f;
    proto_telemetry_t t;
    setup_armed(&c, &now);
    send_command(&c, -1234, now);
    core_tick(&c, now += 5000, mid_adc, 0);
    CHECK(last_of(&c, MSG_TELEMETRY, &f));
    CHECK(f.body_len == LEN_TELEMETRY);
    proto_unpack_telemetry(f.body, &t);
    CHECK(t.time_us == now);
    CHECK(t.adc[CH_ELBOW] == 512 && t.adc[CH_PRESSURE_T] == 200);
    CHECK(t.output == -1234);
    CHECK(t.status & ST_ARMED);
    CHECK(t.last_command_seq == (uint16_t)(host_seq - 1u));
}

/* 1 kHz with one telemetry frame per sample fits the 1 Mbaud line; the frame is the
 * 40 bytes the budget assumes; every sample sends one. */
static void test_one_khz_telemetry(void)
{
    core_t c;
    proto_frame_t f;
    uint8_t b[LEN_CONFIG];
    uint8_t buf[256];
    proto_config_t k = default_config();
    uint32_t now = 0;
    int i;
    size_t n;
    CHECK(CORE_MAX_TELEMETRY_HZ == 1000u);
    core_init(&c, BOARD_NATIVE, 0);
    k.sample_rate_hz = 1000;
    proto_pack_config(&k, b);
    send_msg(&c, MSG_CONFIG, b, LEN_CONFIG, now);
    CHECK(last_of(&c, MSG_ACK, &f));
    CHECK(core_period_us(&c) == 1000u);
    for (i = 0; i < 10; i++) {
        core_tick(&c, now += 1000u, mid_adc, 0);
        n = core_tx_take(&c, buf, sizeof buf);
        CHECK(n == CORE_TELEMETRY_WIRE_BYTES);
    }
    CHECK(c.overruns == 0u && c.tx_dropped == 0u);
}

int main(void)
{
    test_crc();
    test_cobs();
    test_garbage_does_not_crash();
    test_crc_error_counted();
    test_version_mismatch();
    test_config_validation();
    test_arm_requires_config_and_sample();
    test_command_and_clamp();
    test_watchdog();
    test_limits_and_inputs();
    test_sequence_counting();
    test_telemetry_layout();
    test_one_khz_telemetry();
    printf("%d checks, %d failures\n", checks, failures);
    return failures == 0 ? 0 : 1;
}
