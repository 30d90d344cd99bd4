#include "adc.h"

#include <avr/interrupt.h>
#include <avr/io.h>

#include "clock.h"

#define ADCSRA_IDLE (_BV(ADEN) | _BV(ADIE) | ADC_PRESCALER_BITS)

static volatile uint8_t remaining; /* conversions still to do in the running burst (0 = idle) */
static uint8_t burst_count;
static uint16_t burst_sum;
static uint16_t burst_seq;
static uint32_t burst_t_us;
volatile uint16_t adc_overruns;
/* Completed bursts until adc_poll() takes them: a few, so a main loop busy with a command (parsing,
 * answering: up to about a millisecond) loses nothing at 2000 Hz. */
#define RESULTS 4U /* power of two */
typedef struct {
    uint16_t sum, seq;
    uint32_t t_us;
    uint8_t count;
} result_t;
static result_t results[RESULTS];
static volatile uint8_t results_head, results_tail;

void adc_init(uint8_t channel) {
    DIDR0 = (uint8_t)_BV(channel);           /* digital input buffer off on the analog pin */
    ADMUX = _BV(REFS0) | (channel & 0x0FU); /* AVcc reference, right adjusted */
    ADCSRA = _BV(ADEN) | ADC_PRESCALER_BITS;
    ADCSRA |= _BV(ADSC); /* the first conversion after enabling takes 25 ADC clocks: do it now */
    while (ADCSRA & _BV(ADSC)) {
    }
    (void)ADC;
    ADCSRA = ADCSRA_IDLE | _BV(ADIF);
}

uint8_t adc_oversampling_for(uint32_t rate_uhz) {
    return rate_uhz <= OVERSAMPLE_FULL_MAX_UHZ ? OVERSAMPLE_FULL : OVERSAMPLE_FAST;
}

uint8_t adc_start_burst(uint16_t seq, uint32_t t_us, uint8_t count) {
    if (remaining) {
        adc_overruns++;
        return 0;
    }
    ADCSRA = ADCSRA_IDLE | _BV(ADSC);
    remaining = count;
    burst_count = count;
    burst_sum = 0;
    burst_seq = seq;
    burst_t_us = t_us;
    return 1;
}

ISR(ADC_vect) {
    uint16_t value = ADC; /* read before restarting: the result register holds this conversion */
    if (!remaining) return; /* the init conversion or a stray flag */
    if (--remaining) ADCSRA = ADCSRA_IDLE | _BV(ADSC);
    burst_sum += value;
    if (remaining) return;
    uint8_t head = results_head, next = (uint8_t)((head + 1U) & (RESULTS - 1U));
    if (next == results_tail) { /* the main loop is four samples behind: this one is lost (a gap) */
        adc_overruns++;
        return;
    }
    results[head].sum = burst_sum;
    results[head].seq = burst_seq;
    results[head].t_us = burst_t_us;
    results[head].count = burst_count;
    results_head = next;
    wake_events |= EVENT_BURST;
}

void adc_poll(void) {
    while (results_tail != results_head) {
        result_t r = results[results_tail]; /* the interrupt only writes at results_head */
        results_tail = (uint8_t)((results_tail + 1U) & (RESULTS - 1U));
        board_burst_done(r.seq, r.t_us, r.sum, r.count);
    }
}
