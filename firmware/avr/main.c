/* Hardware layer for an ATmega328P (Arduino Uno, 16 MHz).
 *
 *   A0 elbow potentiometer   A1 rod potentiometer   A2/A3 biceps/triceps pressure
 *   D9  (PB1, OC1A) actuator PWM, 20 kHz      D8 (PB0) actuator direction (1 = negative)
 *   D2  (PD2) e-stop, D3/D4 (PD3/PD4) end-of-travel limit switches: normally-closed
 *       contacts to GND with the internal pull-ups, so a pressed switch or a broken wire
 *       reads high = tripped.
 *   USART0 1,000,000 baud 8N1 (CORE_LINK_BAUD), through the Uno's USB bridge (the
 *       ATmega16U2 at 16 MHz does 1 Mbaud exactly too)
 *
 * Timer2 gives a 1 kHz tick; every period_ms ticks the main loop takes one sample and
 * runs core_tick(). The AVR hardware watchdog (~60 ms) resets a hung firmware; at reset
 * every pin is an input, so the driver's PWM input must have a pull-down (most do). A
 * watchdog reset is reported to the host as FLT_HW_RESET until the next ARM. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <stdint.h>
#include <util/atomic.h>

#include "../core/core.h"

#ifndef F_CPU
#error "F_CPU must be defined (the Makefile passes 16000000UL)"
#endif

/* Double-speed USART: baud = F_CPU / (8 (UBRR + 1)). At 16 MHz, 1 Mbaud is UBRR 1 with no
 * error; a baud that does not divide exactly is refused at compile time (the 2 % error
 * of 115200 at UBRR 16 was tolerable, a silent larger one would not be). */
#define UBRR_VALUE ((F_CPU / (8UL * CORE_LINK_BAUD)) - 1UL)
#if (F_CPU % (8UL * CORE_LINK_BAUD)) != 0UL && CORE_LINK_BAUD != 115200UL
#error "CORE_LINK_BAUD does not divide F_CPU / 8: the USART would run off-baud"
#endif
#if UBRR_VALUE > 4095UL
#error "CORE_LINK_BAUD too low for the USART's 12-bit UBRR"
#endif

#define PWM_TOP 799u /* 16 MHz / (1 * (799 + 1)) = 20 kHz, above hearing */
#define RX_CAP 64u

static core_t core;
static volatile uint32_t ms_ticks;
static volatile uint8_t sample_due;
static volatile uint8_t period_ms = 1000u / CORE_DEFAULT_RATE_HZ;
static volatile uint8_t rx_buf[RX_CAP];
static volatile uint8_t rx_head;
static volatile uint8_t rx_tail;
static volatile uint8_t rx_overflow;

/* MCUSR survives only if read before anything clears it (avr-libc FAQ, "wdt"). */
uint8_t mcusr_mirror __attribute__((section(".noinit")));
void read_mcusr(void) __attribute__((naked, used, section(".init3")));
void read_mcusr(void)
{
    mcusr_mirror = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

ISR(TIMER2_COMPA_vect)
{
    static uint8_t div;
    ms_ticks++;
    if (++div >= period_ms) {
        div = 0;
        sample_due = 1;
    }
}

ISR(USART_RX_vect)
{
    uint8_t b = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1u) % RX_CAP);
    if (next == rx_tail) {
        rx_overflow = 1; /* dropped byte: the frame fails its CRC and is counted */
        return;
    }
    rx_buf[rx_head] = b;
    rx_head = next;
}

static uint32_t now_us(void)
{
    uint32_t ms;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        ms = ms_ticks;
    }
    return ms * 1000UL;
}

static void output_zero(void)
{
    OCR1A = 0;
    PORTB &= (uint8_t)~_BV(PB0);
}

static void output_apply(int16_t q15)
{
    uint16_t mag = (uint16_t)(q15 < 0 ? -q15 : q15);
    uint16_t duty = (uint16_t)(((uint32_t)mag * PWM_TOP) / (uint32_t)Q15_FULL);
    if (q15 < 0) {
        PORTB |= _BV(PB0);
    } else {
        PORTB &= (uint8_t)~_BV(PB0);
    }
    OCR1A = duty;
}

static uint8_t read_inputs(void)
{
    uint8_t pins = PIND;
    uint8_t in = 0;
    if (pins & _BV(PD2)) {
        in |= IN_ESTOP;
    }
    if (pins & (_BV(PD3) | _BV(PD4))) {
        in |= IN_LIMIT_SWITCH;
    }
    return in;
}

/* One byte of the transmit queue into the USART if it has room. At 1 Mbaud a byte
 * leaves every 10 us, so the queue is also drained while the ADC converts (4 x 104 us a
 * sample): a 1 kHz telemetry frame (40 bytes, 400 us) fits beside the conversions. */
static void tx_pump(void)
{
    if ((UCSR0A & _BV(UDRE0)) && core_tx_pending(&core) > 0u) {
        uint8_t b;
        core_tx_take(&core, &b, 1);
        UDR0 = b;
    }
}

static uint16_t adc_read(uint8_t ch)
{
    ADMUX = (uint8_t)(_BV(REFS0) | (ch & 0x07u)); /* AVcc reference */
    ADCSRA |= _BV(ADSC);
    while (ADCSRA & _BV(ADSC)) {
        tx_pump();
    }
    return ADC;
}

static void hw_init(void)
{
    /* Actuator pins first, driven low: the safe state before anything else runs. */
    PORTB &= (uint8_t)~(_BV(PB0) | _BV(PB1));
    DDRB |= _BV(PB0) | _BV(PB1);
    /* Switch inputs with pull-ups. */
    DDRD &= (uint8_t)~(_BV(PD2) | _BV(PD3) | _BV(PD4));
    PORTD |= _BV(PD2) | _BV(PD3) | _BV(PD4);
    /* Timer1: fast PWM, TOP = ICR1 (mode 14), non-inverting OC1A, no prescaler. */
    TCCR1A = _BV(COM1A1) | _BV(WGM11);
    TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS10);
    ICR1 = PWM_TOP;
    OCR1A = 0;
    /* Timer2: CTC, /64, 250 counts -> 1 kHz. */
    TCCR2A = _BV(WGM21);
    TCCR2B = _BV(CS22);
    OCR2A = 249;
    TIMSK2 = _BV(OCIE2A);
    /* ADC: enabled, /128 -> 125 kHz (full 10-bit accuracy), ~104 us per channel. */
    ADCSRA = _BV(ADEN) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0);
    DIDR0 = 0x0F; /* digital input buffers off on A0..A3 */
    /* USART0: CORE_LINK_BAUD 8N1, double speed (1 Mbaud: UBRR 1, exact). */
    UCSR0A = _BV(U2X0);
    UBRR0 = (uint16_t)UBRR_VALUE;
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
}

int main(void)
{
    uint16_t boot_faults = (mcusr_mirror & _BV(WDRF)) ? FLT_HW_RESET : 0u;
    uint16_t adc[N_CHANNELS] = {0, 0, 0, 0};
    hw_init();
    core_init(&core, BOARD_ATMEGA328P, boot_faults);
    wdt_enable(WDTO_60MS);
    sei();

    for (;;) {
        uint8_t in;
        wdt_reset();
        in = read_inputs();
        if (in != 0u) {
            output_zero(); /* fast path: do not wait for the next sample to cut the drive */
        }
        while (rx_tail != rx_head) {
            uint8_t b = rx_buf[rx_tail];
            rx_tail = (uint8_t)((rx_tail + 1u) % RX_CAP);
            core_rx(&core, &b, 1, now_us());
        }
        if (sample_due) {
            uint8_t mask;
            uint8_t ch;
            uint32_t period;
            int16_t out;
            sample_due = 0;
            mask = core_channel_mask(&core);
            for (ch = 0; ch < N_CHANNELS; ch++) {
                adc[ch] = (mask & (1u << ch)) ? adc_read(ch) : 0u;
            }
            out = core_tick(&core, now_us(), adc, read_inputs());
            output_apply(out);
            period = core_period_us(&core) / 1000UL;
            period_ms = (uint8_t)(period == 0u ? 1u : period);
        }
        tx_pump();
    }
}
