/* The line protocol on the board side: `$BODY*HH\r\n` framing, command parsing with exactly the rules of
 * the host-side parser (airdamper_rig/devices/protocol.py, LineParser("host")), and line building. */
#ifndef AIRDAMPER_PROTO_H
#define AIRDAMPER_PROTO_H

#include <stdint.h>

#include "config.h"

typedef enum {
    CMD_IDN = 0,
    CMD_RATE,
    CMD_SPEED,
    CMD_VALVE,
    CMD_STOP,
    CMD_PING,
    CMD_COUNT
} command_t;

/* A decoded command: ``micro`` is its numeric field x 1e6 truncated toward zero (0 when it has none);
 * ``inexact``: digits below 1e-6 were dropped (the magnitude is slightly above |micro|). */
typedef struct {
    command_t command;
    int64_t micro;
    uint8_t inexact;
} command_frame_t;

/* sign(value - bound / 1e6) for the exact decimal value of the field (e.g. 2000.0000001 > 2000). */
int8_t proto_compare(const command_frame_t *frame, int64_t bound_micro);

/* Feed one received byte; returns 1 and fills ``out`` when it completes a valid command line. Invalid
 * lines (checksum, framing, unknown type, field count, number syntax, value outside the protocol's range)
 * are dropped, as the host parser drops them. */
uint8_t proto_feed(uint8_t byte, command_frame_t *out);
extern uint16_t proto_rejected_lines;

/* Line under construction: append the body, then line_try_send() frames it (checksum, CRLF) and queues it. */
typedef struct {
    char text[MAX_LINE_BYTES];
    uint8_t len;
} line_t;

void line_start(line_t *line);
void line_char(line_t *line, char c);
void line_str_P(line_t *line, const char *progmem_text);
void line_field_P(line_t *line, const char *progmem_text); /* ',' + text */
void line_u32(line_t *line, uint32_t value);              /* ',' + decimal */
void line_i32(line_t *line, int32_t value);               /* ',' + signed decimal */
void line_micro(line_t *line, uint32_t micro);            /* ',' + value/1e6, up to 6 decimals */
/* Frame and queue only if the transmit ring has room now; returns 1 if queued. */
uint8_t line_try_send(line_t *line);

extern const char command_tags[CMD_COUNT][6];

#endif
