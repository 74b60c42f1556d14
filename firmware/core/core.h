/* The device core: protocol handling, fixed-rate sampling step, limit checks and the
 * command watchdog. Hardware-free: the HAL feeds it received bytes, calls core_tick()
 * once per sample period with the ADC counts and switch inputs, applies the output it
 * returns, and drains the transmit queue. No dynamic allocation; every byte untrusted.
 *
 * Safety contract: the output is nonzero only while armed; any trip (no valid command
 * for watchdog_ms, a configured limit crossed, e-stop or limit-switch input) zeroes it
 * within the same tick and latches the fault until the host re-arms. */
#ifndef HAMLAB_CORE_H
#define HAMLAB_CORE_H

#include <stddef.h>
#include <stdint.h>

#include "protocol.h"

#define CORE_TX_CAP 192u
#define CORE_MIN_RATE_HZ 10u
#define CORE_MAX_RATE_HZ 1000u
/* The serial line's baud rate (8N1: 10 bits a byte). The AVR layer sets its USART from
 * it; the core derives the telemetry budget from it: telemetry frames (the longest, 40
 * bytes on the wire after COBS and the delimiter) may fill at most 80 % of the line,
 * the rest is left for FAULT, ACK and NACK frames. At 1 Mbaud: 2000 frames/s, so every
 * sample rate up to 1 kHz may send one per sample (40 % of the line); at 115200 baud:
 * 230/s. Override with -DCORE_LINK_BAUD=... for a slower link. */
#ifndef CORE_LINK_BAUD
#define CORE_LINK_BAUD 1000000UL
#endif
#define CORE_TELEMETRY_WIRE_BYTES 40UL
#define CORE_LINE_BUDGET_PERCENT 80UL
#define CORE_LINE_TELEMETRY_HZ \
    ((CORE_LINK_BAUD / 10UL) * CORE_LINE_BUDGET_PERCENT / 100UL / CORE_TELEMETRY_WIRE_BYTES)
#define CORE_MAX_TELEMETRY_HZ \
    (CORE_LINE_TELEMETRY_HZ < CORE_MAX_RATE_HZ ? CORE_LINE_TELEMETRY_HZ : CORE_MAX_RATE_HZ)
#define CORE_MIN_WATCHDOG_MS 5u
#define CORE_MAX_WATCHDOG_MS 1000u
#define CORE_ADC_MAX 1023u

typedef struct {
    /* identity */
    uint8_t board;
    /* configuration */
    proto_config_t cfg;
    uint8_t configured;
    uint32_t period_us;
    /* state */
    uint8_t armed;
    uint16_t faults;
    uint16_t status_flags; /* sticky status (command clamped) */
    int16_t command;
    int16_t output;
    uint8_t have_command_seq;
    uint16_t last_command_seq;
    uint32_t last_command_us;
    uint8_t have_rx_seq;
    uint16_t last_rx_seq;
    uint16_t tx_seq;
    uint8_t have_sample;
    uint16_t adc[N_CHANNELS];
    uint8_t inputs;
    uint32_t now_us;
    uint32_t last_tick_us;
    uint8_t telemetry_count;
    /* counters (wrap at 2^16) */
    uint16_t crc_errors;
    uint16_t framing_errors;
    uint16_t version_errors;
    uint16_t frames_lost;
    uint16_t frames_reordered;
    uint16_t overruns;
    uint16_t tx_dropped;
    /* buffers */
    proto_rx_t rx;
    uint8_t tx[CORE_TX_CAP];
    uint8_t tx_head;
    uint8_t tx_len;
} core_t;

/* The default sample period before any CONFIG (the HAL samples at this rate). */
#define CORE_DEFAULT_RATE_HZ 100u

void core_init(core_t *c, uint8_t board, uint16_t boot_faults);
/* Feed received bytes; now_us is the device time at reception. */
void core_rx(core_t *c, const uint8_t *bytes, size_t n, uint32_t now_us);
/* One sample: returns the actuator command to apply, Q15 in [-32767, 32767]. */
int16_t core_tick(core_t *c, uint32_t now_us, const uint16_t adc[N_CHANNELS], uint8_t inputs);
/* Take up to max queued transmit bytes; returns how many were copied. */
size_t core_tx_take(core_t *c, uint8_t *out, size_t max);
size_t core_tx_pending(const core_t *c);
uint32_t core_period_us(const core_t *c);
uint8_t core_channel_mask(const core_t *c);
int16_t core_output(const core_t *c);
uint16_t core_status(const core_t *c);
uint16_t core_faults(const core_t *c);
/* Size of core_t, so a foreign caller (ctypes) can allocate it. */
size_t core_sizeof(void);

#endif
