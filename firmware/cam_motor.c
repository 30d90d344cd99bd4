/* Cam motor board: PWM + direction to an H-bridge (PWM/DIR type, e.g. Cytron MD10C), a quadrature encoder on
 * the external interrupts, and the speed loop (PI with feed-forward, 500 Hz) in the firmware.
 *   D6 (PD6, OC0A)  motor PWM, 7.8 kHz      D7 (PD7)  direction (low = forward)
 *   D2 (PD2, INT0)  encoder A               D3 (PD3, INT1)  encoder B (both with pull-ups)
 * SPEED 0..20 rev/s (= the excitation frequency), STOP / watchdog: PWM off at once (a sign-magnitude bridge
 * then shorts the motor: it brakes on its back-EMF). CAM lines: angle from the encoder count (0 at boot),
 * speed from edge timing (M/T method over a window of at least 10 ms that slides at the control rate). */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/pgmspace.h>
#include <math.h>
#include <util/atomic.h>

#include "board.h"
#include "clock.h"

#ifndef ENCODER_LINES
#define ENCODER_LINES 100 /* lines per cam revolution; x4 quadrature counts */
#endif
/* The lab's drive (docs/firmware.md, model/motor.py): a 24 V 6000 rpm motor, 12:1 gearhead, flywheel */
#ifndef MOTOR_FULL_SPEED_HZ
#define MOTOR_FULL_SPEED_HZ 8.0 /* cam rev/s at 100 % duty, friction only: the feed-forward */
#endif
#ifndef SPEED_KP
#define SPEED_KP 0.6 /* duty per (rad/s) */
#endif
#ifndef SPEED_KI
#define SPEED_KI 10.0 /* duty per rad */
#endif
#define COUNTS_PER_REV (4L * ENCODER_LINES)
#define CONTROL_HZ 500U
#define CONTROL_TICKS (TICKS_PER_S / CONTROL_HZ)
#define MIN_WINDOW_TICKS (TICKS_PER_S / 100U) /* speed from edges at least 10 ms apart */
#define STOPPED_TICKS (TICKS_PER_S / 4U)      /* no edge for 0.25 s: stopped */
#define HISTORY 16U /* control ticks of (last edge, count) kept for the sliding window: 32 ms */

const char board_kind[] PROGMEM = "cam_motor";
const uint32_t board_boot_rate_uhz = 100000000UL;
const uint8_t board_line_bytes = 42; /* $CAM,65535,4294967295,6283185,-200000*HH\r\n */

static volatile int32_t encoder_count;
static volatile uint32_t last_edge_ticks;
static volatile uint16_t encoder_errors; /* both channels changed at once: a missed edge */
static uint8_t encoder_state;
static volatile int32_t speed_mrad_s; /* latest estimate, latched into samples */
static float target_rad_s, integral, speed_rad_s;
static struct {
    uint32_t edge_ticks;
    int32_t count;
} history[HISTORY]; /* at each control tick: the latest edge's time and the count then */
static uint8_t history_head;

static void motor_duty(float duty) {
    uint8_t value = duty <= 0.0f ? 0 : duty >= 1.0f ? 255 : (uint8_t)(duty * 255.0f + 0.5f);
    if (value == 0) {
        TCCR0A &= (uint8_t)~_BV(COM0A1); /* disconnected: fast PWM would still pulse at OCR0A = 0 */
        PORTD &= (uint8_t)~_BV(PD6);
    } else {
        OCR0A = value;
        TCCR0A |= _BV(COM0A1);
    }
}

void board_safe(void) {
    PORTD &= (uint8_t)~(_BV(PD6) | _BV(PD7));
    DDRD |= _BV(PD6) | _BV(PD7);
    TCCR0A = _BV(WGM01) | _BV(WGM00); /* fast PWM, output disconnected */
    target_rad_s = 0.0f;
    integral = 0.0f;
}

static uint32_t ticks32(void) { return (uint32_t)clock_ticks(); }

void board_init(void) {
    TCCR0B = _BV(CS01); /* clk/8: 7.8 kHz PWM */
    PORTD |= _BV(PD2) | _BV(PD3); /* encoder pull-ups */
    encoder_state = (uint8_t)((PIND >> PD2) & 3U);
    EICRA = _BV(ISC00) | _BV(ISC10); /* any change on INT0 and INT1 */
    EIFR = _BV(INTF0) | _BV(INTF1);
    EIMSK = _BV(INT0) | _BV(INT1);
    last_edge_ticks = ticks32();
    for (uint8_t i = 0; i < HISTORY; i++) history[i].edge_ticks = last_edge_ticks;
    clock_start_control_tick((uint16_t)CONTROL_TICKS);
}

uint8_t board_supports(command_t command) { return command == CMD_SPEED; }

const char *board_command(const command_frame_t *frame) {
    float hz = (float)frame->micro * 1e-6f;
    if (hz == 0.0f) {
        board_safe();
    } else {
        target_rad_s = 2.0f * (float)M_PI * hz;
    }
    return 0;
}

/* Quadrature: state = A << 1 | B; forward is 00 -> 10 -> 11 -> 01. */
static void encoder_edge(void) {
    static const int8_t step[16] PROGMEM = {0, -1, 1, 0, 1, 0, 0, -1, -1, 0, 0, 1, 0, 1, -1, 0};
    uint8_t state = (uint8_t)(((PIND >> PD2) & 1U) << 1 | ((PIND >> PD3) & 1U));
    uint8_t index = (uint8_t)(encoder_state << 2 | state);
    int8_t delta = (int8_t)pgm_read_byte(&step[index]);
    if (delta == 0 && state != encoder_state) encoder_errors++;
    encoder_state = state;
    if (delta) {
        encoder_count += delta;
        last_edge_ticks = ticks32();
    }
}

ISR(INT0_vect) { encoder_edge(); }
ISR(INT1_vect) { encoder_edge(); }

/* The sample instant only latches the count and the speed: the work (a 32-bit modulo, the queue) runs in the
 * main loop. Done here, it held off an encoder edge's interrupt for up to 75 us, which stamped that edge late
 * by as much (0.75 % of a 10 ms speed window: the loop then kicked the duty). */
static sample_t latch;
static volatile uint8_t latched;

void board_sample_instant(uint16_t seq, uint64_t ticks, uint32_t rate_uhz) {
    (void)rate_uhz;
    if (latched) { /* the main loop has not taken the previous one: this one is lost (a gap) */
        samples_dropped++;
        return;
    }
    latch.seq = seq;
    latch.t_us = ticks_to_us(ticks);
    latch.a = encoder_count;
    latch.b = speed_mrad_s;
    latched = 1;
    wake_events |= EVENT_SAMPLE;
}

static void push_latched_sample(void) {
    sample_t sample;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        if (!latched) return;
        sample = latch;
        latched = 0;
    }
    sample.a %= COUNTS_PER_REV;
    if (sample.a < 0) sample.a += COUNTS_PER_REV;
    sample_push(&sample);
}

/* M/T speed: the counts between the latest edge and the newest earlier edge at least MIN_WINDOW_TICKS before
 * it, over their time apart. The window slides at every control tick (the estimate is at most 2 ms old, its
 * centre half a window). Without an edge for longer than a window |speed| is at most one count per that
 * time. The edge and the time since it are read together: an edge between the two reads would otherwise
 * look late and clip the estimate (the speed loop then kicked to full duty a few times a second). */
static void estimate_speed(void) {
    int32_t count;
    uint32_t edge, since_edge;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        count = encoder_count;
        edge = last_edge_ticks;
        since_edge = ticks32() - edge;
    }
    history[history_head].edge_ticks = edge;
    history[history_head].count = count;
    const float rad_per_count = 2.0f * (float)M_PI / (float)COUNTS_PER_REV;
    for (uint8_t i = 1; i < HISTORY; i++) {
        uint8_t k = (uint8_t)((history_head + HISTORY - i) % HISTORY);
        if (history[k].count != count && edge - history[k].edge_ticks >= MIN_WINDOW_TICKS) {
            speed_rad_s = (float)(count - history[k].count) * rad_per_count * (float)TICKS_PER_S /
                          (float)(edge - history[k].edge_ticks);
            break;
        }
    }
    history_head = (uint8_t)((history_head + 1U) % HISTORY);
    if (since_edge > STOPPED_TICKS) {
        speed_rad_s = 0.0f;
    } else if (since_edge > MIN_WINDOW_TICKS) {
        float bound = rad_per_count * (float)TICKS_PER_S / (float)since_edge;
        if (speed_rad_s > bound) speed_rad_s = bound;
        if (speed_rad_s < -bound) speed_rad_s = -bound;
    }
    float mrad = speed_rad_s * 1000.0f;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { speed_mrad_s = (int32_t)lroundf(mrad); }
}

static void control(void) {
    if (target_rad_s <= 0.0f) {
        motor_duty(0.0f);
        return;
    }
    const float dt = 1.0f / (float)CONTROL_HZ;
    float error = target_rad_s - speed_rad_s;
    float feed_forward = target_rad_s / (2.0f * (float)M_PI * (float)MOTOR_FULL_SPEED_HZ);
    float duty = feed_forward + (float)SPEED_KP * error + (float)SPEED_KI * (integral + error * dt);
    if ((duty < 1.0f || error < 0.0f) && (duty > 0.0f || error > 0.0f)) integral += error * dt; /* anti-windup */
    motor_duty(duty);
}

void board_poll(void) {
    push_latched_sample();
    if (!control_tick_due) return;
    control_tick_due = 0;
    estimate_speed();
    control();
}

void board_format(const sample_t *sample, line_t *line) {
    line_str_P(line, PSTR("CAM"));
    line_u32(line, sample->seq);
    line_u32(line, sample->t_us);
    line_u32(line, (uint32_t)(((uint64_t)sample->a * 6283185307ULL / COUNTS_PER_REV + 500ULL) / 1000ULL));
    line_i32(line, sample->b);
}
