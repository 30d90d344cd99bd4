/* Timer-started oversampled ADC bursts (Atmel AVR121): the sample instant's compare interrupt starts the
 * first conversion, the ADC interrupt restarts the next until the burst is complete, then the sum is
 * handed to the board. AVcc reference, single channel, prescaler 128. */
#ifndef AIRDAMPER_ADC_H
#define AIRDAMPER_ADC_H

#include <stdint.h>

#include "config.h"

void adc_init(uint8_t channel);
/* Conversions per sample for a rate [micro-Hz]: 16 up to 500 Hz, else 4. */
uint8_t adc_oversampling_for(uint32_t rate_uhz);
/* From the compare interrupt: start a burst of ``count`` conversions for sample ``seq`` (returns 0 and
 * starts nothing while the previous burst still runs: an overrun). */
uint8_t adc_start_burst(uint16_t seq, uint32_t t_us, uint8_t count);
/* The effective instant of a burst's average relative to the compare instant [ticks]: ISR entry, the
 * datasheet's sample-and-hold point 1.5 ADC clocks into a conversion, and half the burst at 14 ADC clocks
 * per software-restarted conversion (13 + the wait for the next ADC clock edge). */
#define ADC_ENTRY_TICKS 8U
#define ADC_CENTROID_TICKS(count) \
    (ADC_ENTRY_TICKS + (3U * ADC_CLOCK_TICKS) / 2U + ((count) - 1U) * 14U * ADC_CLOCK_TICKS / 2U)
/* 12-bit counts of a burst sum: round(4096 V / 5 V) with the datasheet's ideal 10-bit transfer
 * (code = round(1024 V / Vref)), i.e. sum x 4 / count, rounded. */
static inline uint16_t adc_counts12(uint16_t sum, uint8_t count) {
    return count == 16U ? (uint16_t)((sum + 2U) >> 2) : sum; /* 4 conversions: the sum is the 12-bit scale */
}

/* Main loop: hands a completed burst to board_burst_done() (the interrupt itself calls nothing, so it saves
 * few registers: it runs 16 times per sample). */
void adc_poll(void);
void board_burst_done(uint16_t seq, uint32_t t_us, uint16_t sum, uint8_t count);
extern volatile uint16_t adc_overruns;

#endif
