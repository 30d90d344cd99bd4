/* Timer1: free-running at F_CPU/8 in normal mode. The overflow count extends TCNT1 to 48 bits of 0.5 us
 * ticks. Compare A fires at every sample instant: the next instant is kept as 48.16 fixed-point ticks, so
 * any rate in RATE_MIN..RATE_MAX holds its exact mean period (no drift) and instants further apart than a
 * timer wrap (32.8 ms) are reached by letting compare A fire once per wrap until the high word matches. */
#include "clock.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

static volatile uint32_t overflows;  /* TCNT1 wraps since boot */
static uint64_t next_q16;            /* next sample instant [ticks << 16] */
static uint64_t period_q16;          /* sample period [ticks << 16] */
static uint32_t rate_uhz;          /* the rate last set (what IDN reports) */
static uint32_t period_rate_uhz;   /* the rate of period_q16 */
static volatile uint32_t pending_rate_uhz;
static volatile uint64_t pending_period_q16;
static volatile uint8_t rate_changed;
static uint16_t sample_seq;
static uint16_t control_period;
volatile uint8_t control_tick_due;
volatile uint8_t clock_wrapped;
volatile uint8_t wake_events;

static uint64_t period_for(uint32_t uhz) {
    /* ticks per sample << 16 = TICKS_PER_S * 2^16 * 1e6 / uhz (fits 64 bits for uhz >= 1 Hz) */
    return ((uint64_t)TICKS_PER_S * 65536ULL * 1000000ULL) / uhz;
}

static void arm_compare_a(void) {
    OCR1A = (uint16_t)(next_q16 >> 16);
}

void clock_init(uint32_t uhz) {
    rate_uhz = period_rate_uhz = uhz;
    period_q16 = period_for(uhz);
    TCCR1A = 0;
    TCNT1 = 0;
    TCCR1B = _BV(CS11); /* start: clk/8, normal mode */
    next_q16 = period_q16; /* first sample one period after the clock starts */
    arm_compare_a();
    TIFR1 = _BV(TOV1) | _BV(OCF1A) | _BV(OCF1B);
    TIMSK1 |= _BV(TOIE1) | _BV(OCIE1A);
}

uint64_t clock_ticks(void) {
    uint16_t count;
    uint32_t high;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        count = TCNT1;
        high = overflows;
        if ((TIFR1 & _BV(TOV1)) && count < 0x8000U) high++; /* wrapped, overflow not yet serviced */
    }
    return ((uint64_t)high << 16) | count;
}

void clock_set_rate(uint32_t uhz) {
    uint64_t period = period_for(uhz); /* a 64-bit division: outside the atomic block */
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        pending_period_q16 = period;
        pending_rate_uhz = uhz;
        rate_changed = 1;
        rate_uhz = uhz;
    }
}

uint32_t clock_rate_uhz(void) {
    uint32_t value;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { value = rate_uhz; }
    return value;
}

void clock_start_control_tick(uint16_t period_ticks) {
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        control_period = period_ticks;
        if (period_ticks) {
            OCR1B = TCNT1 + period_ticks;
            TIFR1 = _BV(OCF1B);
            TIMSK1 |= _BV(OCIE1B);
        } else {
            TIMSK1 &= (uint8_t)~_BV(OCIE1B);
        }
    }
}

ISR(TIMER1_OVF_vect) {
    overflows++;
    clock_wrapped = 1;
    wake_events |= EVENT_WRAP;
}

ISR(TIMER1_COMPA_vect) {
    uint16_t count = TCNT1;
    uint16_t target_low = OCR1A;
    uint32_t high = overflows;
    if ((TIFR1 & _BV(TOV1)) && count < 0x8000U) high++;
    if (count < target_low) high--; /* the match happened before the wrap that is now pending or done */
    uint64_t target = next_q16 >> 16;
    if (high != (uint32_t)(target >> 16)) return; /* an earlier wrap: the instant is further ahead */
    if (rate_changed) {
        period_q16 = pending_period_q16;
        period_rate_uhz = pending_rate_uhz;
        rate_changed = 0;
    }
    board_sample_instant(sample_seq++, target, period_rate_uhz);
    next_q16 += period_q16;
    arm_compare_a();
}

ISR(TIMER1_COMPB_vect) {
    OCR1B += control_period; /* exact period, modulo 2^16 */
    control_tick_due = 1;
    wake_events |= EVENT_CONTROL;
}
