/* The main loop every board shares: identity at boot, command dispatch (ACK / NAK), the 1 s host-silence
 * watchdog, the hardware watchdog, sample lines out, idle sleep in between. */
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/pgmspace.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "board.h"
#include "clock.h"
#include "config.h"
#include "proto.h"
#include "uart.h"

#define NAME_EEPROM_ADDR 0
#define NAME_MAX 16
#define QUEUE_SIZE 8U /* power of two */
#define LED_BIT PB5   /* Arduino D13: on while the host keeps the watchdog fed */

static const char firmware_version[] PROGMEM = FIRMWARE_VERSION;
static const char reason_rate[] PROGMEM = "rate outside 1..2000 Hz";
static const char reason_link[] PROGMEM = "rate above what the link carries at this baud";
static const char reason_unsupported[] PROGMEM = "unsupported by ";

static sample_t queue[QUEUE_SIZE];
static uint8_t queue_put(const sample_t *sample);
static volatile uint8_t queue_head, queue_tail;
volatile uint16_t samples_dropped;
static uint32_t last_command_us;
static uint8_t watchdog_tripped;

/* The hardware watchdog may still be running after a watchdog reset: stop it before main (avr-libc FAQ). */
void early_init(void) __attribute__((naked, used, section(".init3")));
void early_init(void) {
    MCUSR = 0;
    wdt_disable();
}

uint8_t sample_push(const sample_t *sample) {
    /* from the compare interrupt (cam) or the main loop (ADC boards): keep it atomic for both */
    uint8_t sreg = SREG;
    cli();
    uint8_t ok = queue_put(sample);
    SREG = sreg;
    return ok;
}

static uint8_t queue_put(const sample_t *sample) {
    uint8_t next = (uint8_t)((queue_head + 1U) & (QUEUE_SIZE - 1U));
    if (next == queue_tail) {
        samples_dropped++;
        return 0;
    }
    queue[queue_head] = *sample;
    queue_head = next;
    wake_events |= EVENT_SAMPLE;
    return 1;
}

/* The board's name: EEPROM bytes 0..15 when programmed with printable text (e.g. "lvdt_base"), else its
 * kind, so both LVDT boards can run the same image. */
static void line_name(line_t *line) {
    char name[NAME_MAX];
    eeprom_read_block(name, (const void *)NAME_EEPROM_ADDR, NAME_MAX);
    uint8_t n = 0;
    while (n < NAME_MAX && name[n] > 32 && name[n] < 127 && name[n] != ',' && name[n] != '*' &&
           name[n] != '$')
        n++;
    line_char(line, ',');
    if (n == 0 || (n < NAME_MAX && name[n] != 0)) {
        line_str_P(line, board_kind);
        return;
    }
    for (uint8_t i = 0; i < n; i++) line_char(line, name[i]);
}

/* An answer (IDN, ACK, NAK) waits for transmit space; meanwhile the board keeps collecting its samples. */
static void line_send(line_t *line) {
    while (!line_try_send(line)) board_poll();
}

static void send_identity(void) {
    line_t line;
    line_start(&line);
    line_str_P(&line, PSTR("IDN"));
    line_field_P(&line, board_kind);
    line_name(&line);
    line_field_P(&line, firmware_version);
    line_micro(&line, clock_rate_uhz());
    line_send(&line);
}

static const char *check_rate(const command_frame_t *frame) {
    if (proto_compare(frame, (int64_t)RATE_MIN_UHZ) < 0 || proto_compare(frame, (int64_t)RATE_MAX_UHZ) > 0)
        return reason_rate;
    if (proto_compare(frame, (int64_t)LINK_MAX_RATE_UHZ(board_line_bytes)) > 0) return reason_link;
    return 0;
}

static void handle(const command_frame_t *frame) {
    const char *reason = 0;
    last_command_us = clock_us();
    watchdog_tripped = 0;
    PORTB |= _BV(LED_BIT);
    switch (frame->command) {
    case CMD_IDN:
        send_identity();
        return;
    case CMD_RATE:
        reason = check_rate(frame);
        if (!reason) clock_set_rate((uint32_t)frame->micro);
        break;
    case CMD_STOP:
        board_safe();
        break;
    case CMD_PING:
        break;
    default:
        reason = board_supports(frame->command) ? board_command(frame) : reason_unsupported;
    }
    line_t line;
    line_start(&line);
    line_str_P(&line, reason ? PSTR("NAK") : PSTR("ACK"));
    line_field_P(&line, command_tags[frame->command]);
    if (reason) {
        line_field_P(&line, reason);
        if (reason == reason_unsupported) line_str_P(&line, board_kind);
    }
    line_send(&line);
}

/* The oldest queued sample as a line: formatted once, then sent as soon as the transmit ring has room. */
static void send_samples(void) {
    static line_t line;
    static uint8_t formatted;
    while (queue_tail != queue_head) {
        if (!formatted) {
            line_start(&line);
            board_format(&queue[queue_tail], &line);
            formatted = 1;
        }
        if (!line_try_send(&line)) return; /* the transmit interrupt posts EVENT_TX when there is room */
        formatted = 0;
        queue_tail = (uint8_t)((queue_tail + 1U) & (QUEUE_SIZE - 1U));
    }
}

/* At every timer wrap (32.8 ms) rather than every loop pass: the loop runs at every transmitted byte. */
static void check_watchdog(void) {
    if (!clock_wrapped) return;
    clock_wrapped = 0;
    if (!watchdog_tripped && (uint32_t)(clock_us() - last_command_us) > WATCHDOG_US) {
        board_safe();
        watchdog_tripped = 1;
        PORTB &= (uint8_t)~_BV(LED_BIT);
    }
}

int main(void) {
    board_safe();
    DDRB |= _BV(LED_BIT);
    uart_init();
    clock_init(board_boot_rate_uhz);
    board_init(); /* after the clock: it may start the control tick; interrupts are still off */
    sei();
    send_identity(); /* unsolicited at boot: the host sees the restart */
    wdt_enable(WDTO_250MS);
    set_sleep_mode(SLEEP_MODE_IDLE);
    for (;;) {
        cli();
        while (!wake_events) { /* any interrupt wakes the CPU; only posted work runs a pass */
            sleep_enable();
            sei();
            sleep_cpu();
            sleep_disable();
            cli();
        }
        wake_events = 0;
        sei();
        wdt_reset(); /* at least at every timer wrap (32.8 ms) */
        int16_t byte;
        command_frame_t frame;
        while ((byte = uart_getc()) >= 0)
            if (proto_feed((uint8_t)byte, &frame)) handle(&frame);
        board_poll();
        send_samples();
        check_watchdog();
    }
}
