/* The hamlab rig protocol, version 1: see firmware/PROTOCOL.md (the one source of the
 * byte layouts; src/hamlab/rig/protocol.py implements the same and the tests check the
 * two against each other).
 *
 * Payload = header (version u8, type u8, seq u16) | body | crc16 (u16 over header+body).
 * All multi-byte fields little-endian. On the wire: COBS(payload) 0x00. */
#ifndef HAMLAB_PROTOCOL_H
#define HAMLAB_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

#include "cobs.h"

#define PROTO_VERSION 1u
#define FW_VERSION_MAJOR 0u
#define FW_VERSION_MINOR 1u
#define FW_VERSION_PATCH 0u

#define PROTO_HEADER_LEN 4u
#define PROTO_CRC_LEN 2u
#define PROTO_MAX_BODY 40u
#define PROTO_MAX_PAYLOAD (PROTO_HEADER_LEN + PROTO_MAX_BODY + PROTO_CRC_LEN)
/* Encoded frame including its 0x00 delimiter. */
#define PROTO_MAX_FRAME (COBS_MAX_ENCODED(PROTO_MAX_PAYLOAD) + 1u)

/* Message types: host -> device below 0x80, device -> host from 0x80. */
enum {
    MSG_HELLO = 0x01,
    MSG_CONFIG = 0x02,
    MSG_ARM = 0x03,
    MSG_COMMAND = 0x04,
    MSG_HELLO_REPLY = 0x81,
    MSG_TELEMETRY = 0x82,
    MSG_FAULT = 0x83,
    MSG_ACK = 0x84,
    MSG_NACK = 0x85
};

/* Body lengths (bytes). */
#define LEN_HELLO 0u
#define LEN_CONFIG 16u
#define LEN_ARM 1u
#define LEN_COMMAND 2u
#define LEN_HELLO_REPLY 8u
#define LEN_TELEMETRY 32u
#define LEN_FAULT 14u
#define LEN_ACK 3u
#define LEN_NACK 6u

/* Boards (hello reply). */
enum { BOARD_NATIVE = 0, BOARD_ATMEGA328P = 1, BOARD_EMULATOR = 2 };

/* Channels (config channel_mask bits, telemetry adc[] index). */
enum { CH_ELBOW = 0, CH_ROD = 1, CH_PRESSURE_B = 2, CH_PRESSURE_T = 3, N_CHANNELS = 4 };

/* Status bits (telemetry): the state now. */
#define ST_CONFIGURED (1u << 0)
#define ST_ARMED (1u << 1)
#define ST_FAULT_LATCHED (1u << 2)
#define ST_ESTOP_INPUT (1u << 3)
#define ST_LIMIT_SWITCH_INPUT (1u << 4)
#define ST_ANGLE_OUTSIDE (1u << 5)
#define ST_ROD_OUTSIDE (1u << 6)
#define ST_COMMAND_CLAMPED (1u << 7)

/* Fault bits: latched when a trip disarms the device, cleared by the next ARM. */
#define FLT_WATCHDOG (1u << 0)
#define FLT_ANGLE_LOW (1u << 1)
#define FLT_ANGLE_HIGH (1u << 2)
#define FLT_ROD_LOW (1u << 3)
#define FLT_ROD_HIGH (1u << 4)
#define FLT_ESTOP (1u << 5)
#define FLT_LIMIT_SWITCH (1u << 6)
#define FLT_HW_RESET (1u << 7)

/* NACK reasons. */
enum {
    NACK_VERSION = 1,      /* detail: the device's protocol version */
    NACK_UNKNOWN_TYPE = 2, /* detail: the type received */
    NACK_BAD_LENGTH = 3,   /* detail: the body length received */
    NACK_BAD_VALUE = 4,    /* detail: index of the offending field (PROTOCOL.md) */
    NACK_NOT_CONFIGURED = 5,
    NACK_BUSY = 6,       /* config while armed */
    NACK_NOT_READY = 7,  /* arm refused: detail = fault bits that would trip now */
    NACK_NO_SAMPLE = 8   /* arm before the first sample */
};

/* Inputs to core_tick (bit set = tripped: switch open or wire broken). */
#define IN_ESTOP (1u << 0)
#define IN_LIMIT_SWITCH (1u << 1)

#define Q15_FULL 32767

typedef struct {
    uint8_t version;
    uint8_t type;
    uint16_t seq;
    uint8_t body_len;
    uint8_t body[PROTO_MAX_BODY];
} proto_frame_t;

typedef struct {
    uint16_t sample_rate_hz;
    uint8_t channel_mask;
    uint8_t telemetry_divider;
    uint16_t angle_min_counts;
    uint16_t angle_max_counts;
    uint16_t rod_min_counts;
    uint16_t rod_max_counts;
    uint16_t max_command; /* Q15 magnitude, 0..32767 */
    uint16_t watchdog_ms;
} proto_config_t;

typedef struct {
    uint8_t protocol_version;
    uint8_t fw_major;
    uint8_t fw_minor;
    uint8_t fw_patch;
    uint8_t board;
    uint8_t n_channels;
    uint16_t max_sample_rate_hz;
} proto_hello_reply_t;

typedef struct {
    uint32_t time_us;
    uint16_t adc[N_CHANNELS];
    uint16_t status;
    uint16_t faults;
    uint16_t last_command_seq;
    int16_t output;
    uint16_t crc_errors;
    uint16_t framing_errors;
    uint16_t frames_lost;
    uint16_t frames_reordered;
    uint16_t overruns;
    uint16_t tx_dropped;
} proto_telemetry_t;

typedef struct {
    uint32_t time_us;
    uint16_t new_faults;
    uint16_t faults;
    uint16_t adc_elbow;
    uint16_t adc_rod;
    uint16_t last_command_seq;
} proto_fault_t;

typedef struct {
    uint8_t type;
    uint16_t seq;
    uint8_t reason; /* NACK only */
    uint16_t detail; /* NACK only */
} proto_ack_t;

/* Little-endian field access (no struct casts: alignment and endianness portable). */
void put_u16(uint8_t *p, uint16_t v);
void put_u32(uint8_t *p, uint32_t v);
uint16_t get_u16(const uint8_t *p);
uint32_t get_u32(const uint8_t *p);
int16_t get_i16(const uint8_t *p);
void put_i16(uint8_t *p, int16_t v);

/* Build a wire frame (COBS + delimiter) from a frame struct. Returns its length or 0. */
size_t proto_encode(const proto_frame_t *f, uint8_t *out, size_t out_cap);

/* Parse a decoded payload. Returns 0, or -1 (too short / too long), -2 (CRC mismatch). */
int proto_parse_payload(const uint8_t *payload, size_t len, proto_frame_t *f);

/* Expected body length of a type, or -1 for an unknown type. */
int proto_body_len(uint8_t type);

void proto_pack_config(const proto_config_t *c, uint8_t *body);
void proto_unpack_config(const uint8_t *body, proto_config_t *c);
void proto_pack_hello_reply(const proto_hello_reply_t *h, uint8_t *body);
void proto_unpack_hello_reply(const uint8_t *body, proto_hello_reply_t *h);
void proto_pack_telemetry(const proto_telemetry_t *t, uint8_t *body);
void proto_unpack_telemetry(const uint8_t *body, proto_telemetry_t *t);
void proto_pack_fault(const proto_fault_t *t, uint8_t *body);
void proto_unpack_fault(const uint8_t *body, proto_fault_t *t);
void proto_pack_ack(const proto_ack_t *a, uint8_t type, uint8_t *body);
void proto_unpack_ack(const uint8_t *body, uint8_t type, proto_ack_t *a);

/* Stream decoder: feed bytes, get complete payloads. */
typedef struct {
    uint8_t buf[COBS_MAX_ENCODED(PROTO_MAX_PAYLOAD)];
    uint8_t len;
    uint8_t overflow;
} proto_rx_t;

void proto_rx_init(proto_rx_t *rx);
/* Feed one byte. Returns n > 0 when a frame ended (buf[0..n) holds its encoded bytes,
 * valid until the next byte), -1 when a frame ended but overflowed the buffer (count a
 * framing error), 0 otherwise. */
int proto_rx_byte(proto_rx_t *rx, uint8_t byte);

#endif
