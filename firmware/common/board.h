/* What each board image provides to the shared main loop (common/main.c). */
#ifndef AIRDAMPER_BOARD_H
#define AIRDAMPER_BOARD_H

#include <stdint.h>

#include "proto.h"

typedef struct {
    uint16_t seq;
    uint32_t t_us;
    int32_t a, b; /* board-specific payload (raw sum, angle, speed, pressure ...) */
} sample_t;

/* Identity and limits (PROGMEM strings). */
extern const char board_kind[];
extern const uint32_t board_boot_rate_uhz;
/* Longest sample line [bytes], for the link budget. */
extern const uint8_t board_line_bytes;

/* Outputs to their safe state; called first thing at boot, on STOP and when the watchdog trips. */
void board_safe(void);
void board_init(void);
/* Apply SPEED / VALVE (RATE, STOP, PING, IDN are handled in main.c). Returns a PROGMEM NAK reason, or 0. */
const char *board_command(const command_frame_t *frame);
/* Which commands the board supports besides IDN, RATE, STOP, PING. */
uint8_t board_supports(command_t command);
/* Work outside interrupts (control loop ...); called every main-loop pass. */
void board_poll(void);
/* Append the sample's body ("LVD,seq,t,counts") to ``line``. */
void board_format(const sample_t *sample, line_t *line);

/* Sample queue: interrupt or main-loop producers, main-loop consumer. Returns 0 (dropped) when full. */
uint8_t sample_push(const sample_t *sample);
extern volatile uint16_t samples_dropped;

#endif
