#include "adc.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "clock.h"

#define ADCSRA_IDLE (_BV(ADEN) | _BV(ADIE) | ADC_PRESCALER_BITS)

static volatile uint8_t remaining; /* conversions still to do in the running burst (0 = idle) */
static uint8_t burst_count;
static uint16_t burst_sum;
static uint16_t burst_seq;
static uint32_t burst_t_us;
volatile uint16_t adc_overruns;
static volatile uint8_t result_ready; /* the last completed burst, until adc_poll() takes it */
static uint8_t result_count;
static uint16_t result_sum, result_seq;
static uint32_t result_t_us;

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
    if (result_ready) adc_overruns++; /* the main loop missed one (never at the rates allowed) */
    result_sum = burst_sum;
    result_seq = burst_seq;
    result_t_us = burst_t_us;
    result_count = burst_count;
    result_ready = 1;
    wake_events |= EVENT_BURST;
}

void adc_poll(void) {
    uint16_t sum, seq;
    uint32_t t_us;
    uint8_t count;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        if (!result_ready) return;
        result_ready = 0;
        sum = result_sum, seq = result_seq, t_us = result_t_us, count = result_count;
    }
    board_burst_done(seq, t_us, sum, count);
}
