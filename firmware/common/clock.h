/* Timer1 time base (2 MHz, 48-bit) and the timer-driven sample schedule (compare A). */
#ifndef AIRDAMPER_CLOCK_H
#define AIRDAMPER_CLOCK_H

#include <stdint.h>

#include "config.h"

void clock_init(uint32_t rate_uhz);
/* Ticks (0.5 us) since boot; safe with interrupts on or off. */
uint64_t clock_ticks(void);
/* Device time [us] as the protocol's 32-bit counter (wraps after 71.6 min). */
static inline uint32_t ticks_to_us(uint64_t ticks) { return (uint32_t)(ticks / TICKS_PER_US); }
static inline uint32_t clock_us(void) { return ticks_to_us(clock_ticks()); }
/* New sample rate [micro-Hz]: the instant already armed comes at the old period, the ones after it at the new. */
void clock_set_rate(uint32_t rate_uhz);
uint32_t clock_rate_uhz(void);

/* Called from the compare-A interrupt at every sample instant: ``ticks`` is the instant the timer set,
 * ``seq`` the sample's 16-bit sequence number, ``rate_uhz`` the rate until the next instant (a new rate
 * takes effect at an instant: a burst sized for it fits before the next). Provided by the board. */
void board_sample_instant(uint16_t seq, uint64_t ticks, uint32_t rate_uhz);

/* Compare B: a fixed control tick (cam speed loop); ``period_ticks`` < 65536, 0 = off. */
void clock_start_control_tick(uint16_t period_ticks);
extern volatile uint8_t control_tick_due;
/* Set at every Timer1 wrap (32.8 ms): the main loop's slow housekeeping (the host-silence watchdog). */
extern volatile uint8_t clock_wrapped;

/* Interrupts post work for the main loop here; it sleeps while this is 0 (any interrupt wakes the CPU, but
 * only these make it run a pass: at 1 Mbaud the transmit interrupt alone comes every 10 us). */
extern volatile uint8_t wake_events;
#define EVENT_RX 0x01U      /* a byte arrived */
#define EVENT_SAMPLE 0x02U  /* a sample was queued */
#define EVENT_WRAP 0x04U    /* Timer1 wrapped */
#define EVENT_CONTROL 0x08U /* control tick */
#define EVENT_TX 0x10U      /* transmit space freed for a waiting line */
#define EVENT_BURST 0x20U   /* an ADC burst completed */

#endif
