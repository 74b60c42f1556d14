#include "core.h"

#include "crc16.h"

static void tx_push(core_t *c, const uint8_t *data, size_t n)
{
    size_t i;
    if (n > CORE_TX_CAP - c->tx_len) {
        c->tx_dropped++; /* whole frames or nothing: a half frame would be garbage */
        return;
    }
    for (i = 0; i < n; i++) {
        c->tx[(c->tx_head + c->tx_len) % CORE_TX_CAP] = data[i];
        c->tx_len++;
    }
}

static void send(core_t *c, uint8_t type, const uint8_t *body, uint8_t len)
{
    proto_frame_t f;
    uint8_t wire[PROTO_MAX_FRAME];
    uint8_t i;
    size_t n;
    f.version = PROTO_VERSION;
    f.type = type;
    f.seq = c->tx_seq++;
    f.body_len = len;
    for (i = 0; i < len; i++) {
        f.body[i] = body[i];
    }
    n = proto_encode(&f, wire, sizeof wire);
    if (n > 0u) {
        tx_push(c, wire, n);
    }
}

static void send_ack(core_t *c, const proto_frame_t *req)
{
    uint8_t b[LEN_ACK];
    proto_ack_t a;
    a.type = req->type;
    a.seq = req->seq;
    a.reason = 0;
    a.detail = 0;
    proto_pack_ack(&a, MSG_ACK, b);
    send(c, MSG_ACK, b, (uint8_t)LEN_ACK);
}

static void send_nack(core_t *c, uint8_t type, uint16_t seq, uint8_t reason, uint16_t detail)
{
    uint8_t b[LEN_NACK];
    proto_ack_t a;
    a.type = type;
    a.seq = seq;
    a.reason = reason;
    a.detail = detail;
    proto_pack_ack(&a, MSG_NACK, b);
    send(c, MSG_NACK, b, (uint8_t)LEN_NACK);
}

size_t core_sizeof(void)
{
    return sizeof(core_t);
}

void core_init(core_t *c, uint8_t board, uint16_t boot_faults)
{
    uint8_t *p = (uint8_t *)c;
    size_t i;
    for (i = 0; i < sizeof(core_t); i++) {
        p[i] = 0u;
    }
    c->board = board;
    c->faults = boot_faults;
    c->period_us = 1000000UL / CORE_DEFAULT_RATE_HZ;
    proto_rx_init(&c->rx);
}

/* Which faults the current sample would trip (live checks, independent of arming). */
static uint16_t live_trips(const core_t *c)
{
    uint16_t t = 0;
    if (c->inputs & IN_ESTOP) {
        t |= FLT_ESTOP;
    }
    if (c->inputs & IN_LIMIT_SWITCH) {
        t |= FLT_LIMIT_SWITCH;
    }
    if (c->configured && (c->cfg.channel_mask & (1u << CH_ELBOW))) {
        if (c->adc[CH_ELBOW] < c->cfg.angle_min_counts) {
            t |= FLT_ANGLE_LOW;
        } else if (c->adc[CH_ELBOW] > c->cfg.angle_max_counts) {
            t |= FLT_ANGLE_HIGH;
        }
    }
    if (c->configured && (c->cfg.channel_mask & (1u << CH_ROD))) {
        if (c->adc[CH_ROD] < c->cfg.rod_min_counts) {
            t |= FLT_ROD_LOW;
        } else if (c->adc[CH_ROD] > c->cfg.rod_max_counts) {
            t |= FLT_ROD_HIGH;
        }
    }
    return t;
}

static void trip(core_t *c, uint16_t new_faults)
{
    uint8_t b[LEN_FAULT];
    proto_fault_t f;
    c->armed = 0;
    c->command = 0;
    c->output = 0;
    c->faults |= new_faults;
    f.time_us = c->now_us;
    f.new_faults = new_faults;
    f.faults = c->faults;
    f.adc_elbow = c->adc[CH_ELBOW];
    f.adc_rod = c->adc[CH_ROD];
    f.last_command_seq = c->last_command_seq;
    proto_pack_fault(&f, b);
    send(c, MSG_FAULT, b, (uint8_t)LEN_FAULT);
}

/* Index of the first invalid config field (PROTOCOL.md order, 0-based), or -1. */
static int config_invalid(const proto_config_t *k)
{
    uint16_t tel_hz;
    if (k->sample_rate_hz < CORE_MIN_RATE_HZ || k->sample_rate_hz > CORE_MAX_RATE_HZ ||
        (1000u % k->sample_rate_hz) != 0u) {
        return 0; /* the AVR derives the period from a 1 kHz tick */
    }
    if ((k->channel_mask & 0xF0u) != 0u) {
        return 1;
    }
    if (k->telemetry_divider == 0u) {
        return 2;
    }
    tel_hz = (uint16_t)(k->sample_rate_hz / k->telemetry_divider);
    if ((uint32_t)tel_hz > (uint32_t)CORE_MAX_TELEMETRY_HZ) {
        return 2;
    }
    if (k->angle_min_counts > CORE_ADC_MAX) {
        return 3;
    }
    if (k->angle_max_counts > CORE_ADC_MAX || k->angle_max_counts <= k->angle_min_counts) {
        return 4;
    }
    if (k->rod_min_counts > CORE_ADC_MAX) {
        return 5;
    }
    if (k->rod_max_counts > CORE_ADC_MAX || k->rod_max_counts <= k->rod_min_counts) {
        return 6;
    }
    if (k->max_command > (uint16_t)Q15_FULL) {
        return 7;
    }
    if (k->watchdog_ms < CORE_MIN_WATCHDOG_MS || k->watchdog_ms > CORE_MAX_WATCHDOG_MS) {
        return 8;
    }
    return -1;
}

static void handle_frame(core_t *c, const proto_frame_t *f, uint32_t now_us)
{
    int expect = proto_body_len(f->type);
    uint16_t d;
    uint8_t in_order = 1;

    if (f->version != PROTO_VERSION) {
        c->version_errors++;
        send_nack(c, f->type, f->seq, NACK_VERSION, PROTO_VERSION);
        return;
    }
    if (expect < 0 || f->type >= 0x80u) {
        send_nack(c, f->type, f->seq, NACK_UNKNOWN_TYPE, f->type);
        return;
    }
    if ((int)f->body_len != expect) {
        c->framing_errors++;
        send_nack(c, f->type, f->seq, NACK_BAD_LENGTH, f->body_len);
        return;
    }
    /* Sequence tracking of host frames. HELLO starts a session: its seq is the new base. */
    if (f->type == MSG_HELLO || !c->have_rx_seq) {
        c->have_rx_seq = 1;
    } else {
        d = (uint16_t)(f->seq - c->last_rx_seq);
        if (d == 0u || d >= 0x8000u) {
            c->frames_reordered++;
            in_order = 0;
        } else if (d > 1u) {
            c->frames_lost = (uint16_t)(c->frames_lost + (uint16_t)(d - 1u));
        }
    }
    if (in_order) {
        c->last_rx_seq = f->seq;
    }

    switch (f->type) {
    case MSG_HELLO: {
        uint8_t b[LEN_HELLO_REPLY];
        proto_hello_reply_t h;
        /* A new session starts safe: whatever the previous host left armed is disarmed. */
        c->armed = 0;
        c->command = 0;
        c->output = 0;
        c->have_command_seq = 0;
        h.protocol_version = PROTO_VERSION;
        h.fw_major = FW_VERSION_MAJOR;
        h.fw_minor = FW_VERSION_MINOR;
        h.fw_patch = FW_VERSION_PATCH;
        h.board = c->board;
        h.n_channels = N_CHANNELS;
        h.max_sample_rate_hz = CORE_MAX_RATE_HZ;
        proto_pack_hello_reply(&h, b);
        send(c, MSG_HELLO_REPLY, b, (uint8_t)LEN_HELLO_REPLY);
        break;
    }
    case MSG_CONFIG: {
        proto_config_t k;
        int bad;
        if (c->armed) {
            send_nack(c, f->type, f->seq, NACK_BUSY, 0);
            break;
        }
        proto_unpack_config(f->body, &k);
        bad = config_invalid(&k);
        if (bad >= 0) {
            send_nack(c, f->type, f->seq, NACK_BAD_VALUE, (uint16_t)bad);
            break;
        }
        c->cfg = k;
        c->configured = 1;
        c->period_us = 1000000UL / k.sample_rate_hz;
        c->telemetry_count = 0;
        c->have_sample = 0; /* samples so far used the old channels: ARM waits for a new one */
        send_ack(c, f);
        break;
    }
    case MSG_ARM: {
        uint16_t would;
        if (f->body[0] > 1u) {
            send_nack(c, f->type, f->seq, NACK_BAD_VALUE, 0);
            break;
        }
        if (f->body[0] == 0u) {
            c->armed = 0;
            c->command = 0;
            c->output = 0;
            send_ack(c, f);
            break;
        }
        if (!c->configured) {
            send_nack(c, f->type, f->seq, NACK_NOT_CONFIGURED, 0);
            break;
        }
        if (!c->have_sample) {
            send_nack(c, f->type, f->seq, NACK_NO_SAMPLE, 0);
            break;
        }
        would = live_trips(c);
        if (would != 0u) {
            send_nack(c, f->type, f->seq, NACK_NOT_READY, would);
            break;
        }
        c->faults = 0;
        c->status_flags = 0;
        c->armed = 1;
        c->command = 0;
        c->last_command_us = now_us; /* the first command is due within watchdog_ms */
        send_ack(c, f);
        break;
    }
    case MSG_COMMAND: {
        int16_t v;
        uint16_t lim;
        if (!in_order || !c->armed) {
            break; /* stale or unarmed commands never move the actuator, never feed the dog */
        }
        v = get_i16(f->body);
        if (v < -Q15_FULL) {
            v = -Q15_FULL;
        }
        lim = c->cfg.max_command;
        c->status_flags = (uint16_t)(c->status_flags & ~ST_COMMAND_CLAMPED);
        if (v > (int16_t)lim) {
            v = (int16_t)lim;
            c->status_flags |= ST_COMMAND_CLAMPED;
        } else if (v < -(int16_t)lim) {
            v = (int16_t)(-(int16_t)lim);
            c->status_flags |= ST_COMMAND_CLAMPED;
        }
        c->command = v;
        c->last_command_seq = f->seq;
        c->have_command_seq = 1;
        c->last_command_us = now_us;
        break;
    }
    default:
        break;
    }
}

void core_rx(core_t *c, const uint8_t *bytes, size_t n, uint32_t now_us)
{
    size_t i;
    for (i = 0; i < n; i++) {
        int r = proto_rx_byte(&c->rx, bytes[i]);
        if (r < 0) {
            c->framing_errors++;
        } else if (r > 0) {
            uint8_t payload[PROTO_MAX_PAYLOAD];
            proto_frame_t f;
            long m = cobs_decode(c->rx.buf, (size_t)r, payload, sizeof payload);
            int p;
            if (m < 0) {
                c->framing_errors++;
                continue;
            }
            p = proto_parse_payload(payload, (size_t)m, &f);
            if (p == -2) {
                c->crc_errors++;
            } else if (p < 0) {
                c->framing_errors++;
            } else {
                handle_frame(c, &f, now_us);
            }
        }
    }
}

uint16_t core_status(const core_t *c)
{
    uint16_t s = c->status_flags;
    uint16_t live = live_trips(c);
    if (c->configured) {
        s |= ST_CONFIGURED;
    }
    if (c->armed) {
        s |= ST_ARMED;
    }
    if (c->faults) {
        s |= ST_FAULT_LATCHED;
    }
    if (live & FLT_ESTOP) {
        s |= ST_ESTOP_INPUT;
    }
    if (live & FLT_LIMIT_SWITCH) {
        s |= ST_LIMIT_SWITCH_INPUT;
    }
    if (live & (FLT_ANGLE_LOW | FLT_ANGLE_HIGH)) {
        s |= ST_ANGLE_OUTSIDE;
    }
    if (live & (FLT_ROD_LOW | FLT_ROD_HIGH)) {
        s |= ST_ROD_OUTSIDE;
    }
    return s;
}

int16_t core_tick(core_t *c, uint32_t now_us, const uint16_t adc[N_CHANNELS], uint8_t inputs)
{
    uint8_t i;
    if (c->have_sample && (uint32_t)(now_us - c->last_tick_us) > c->period_us + c->period_us / 2u) {
        c->overruns++;
    }
    c->last_tick_us = now_us;
    c->now_us = now_us;
    for (i = 0; i < N_CHANNELS; i++) {
        uint16_t v = adc[i] > CORE_ADC_MAX ? (uint16_t)CORE_ADC_MAX : adc[i];
        c->adc[i] = (c->cfg.channel_mask & (1u << i)) ? v : 0u;
    }
    c->inputs = inputs;
    c->have_sample = 1;

    if (c->armed) {
        uint16_t t = live_trips(c);
        if ((uint32_t)(now_us - c->last_command_us) > (uint32_t)c->cfg.watchdog_ms * 1000UL) {
            t |= FLT_WATCHDOG;
        }
        if (t != 0u) {
            trip(c, t);
        }
    }
    c->output = c->armed ? c->command : (int16_t)0;

    if (c->configured) {
        c->telemetry_count++;
        if (c->telemetry_count >= c->cfg.telemetry_divider) {
            uint8_t b[LEN_TELEMETRY];
            proto_telemetry_t t;
            c->telemetry_count = 0;
            t.time_us = now_us;
            for (i = 0; i < N_CHANNELS; i++) {
                t.adc[i] = c->adc[i];
            }
            t.status = core_status(c);
            t.faults = c->faults;
            t.last_command_seq = c->last_command_seq;
            t.output = c->output;
            t.crc_errors = c->crc_errors;
            t.framing_errors = (uint16_t)(c->framing_errors + c->version_errors);
            t.frames_lost = c->frames_lost;
            t.frames_reordered = c->frames_reordered;
            t.overruns = c->overruns;
            t.tx_dropped = c->tx_dropped;
            proto_pack_telemetry(&t, b);
            send(c, MSG_TELEMETRY, b, (uint8_t)LEN_TELEMETRY);
        }
    }
    return c->output;
}

size_t core_tx_take(core_t *c, uint8_t *out, size_t max)
{
    size_t n = 0;
    while (n < max && c->tx_len > 0u) {
        out[n++] = c->tx[c->tx_head];
        c->tx_head = (uint8_t)((c->tx_head + 1u) % CORE_TX_CAP);
        c->tx_len--;
    }
    return n;
}

size_t core_tx_pending(const core_t *c)
{
    return c->tx_len;
}

uint32_t core_period_us(const core_t *c)
{
    return c->period_us;
}

uint8_t core_channel_mask(const core_t *c)
{
    return c->configured ? c->cfg.channel_mask : 0u;
}

int16_t core_output(const core_t *c)
{
    return c->output;
}

uint16_t core_faults(const core_t *c)
{
    return c->faults;
}
