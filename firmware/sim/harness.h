/* Hardware-in-the-loop harness around simavr: runs a board's built .elf (ATmega328P, 16 MHz), bridges UART0
 * to a pty, paces AVR time to wall time (or advances it in lockstep with a plant over the control channel),
 * drives the ADC inputs through an ideal 10-bit converter with transition noise, and lets a board model
 * read the outputs (PWM registers, pins) and drive inputs (encoder edges). Control channel: text lines on
 * stdin, one reply line each on stdout (docs/firmware.md, "Harness"). */
#ifndef AIRDAMPER_HARNESS_H
#define AIRDAMPER_HARNESS_H

#include <stdint.h>
#include <stdio.h>

#include <sim_avr.h>

#define HARNESS_ADC_CHANNELS 8
#define HARNESS_TABLE_POINTS 4096

typedef enum { SIGNAL_DC = 0, SIGNAL_SINE, SIGNAL_TABLE } signal_kind_t;

/* What drives one ADC input [V]: a constant, a sine, or a table of (plant time, V) points that the plant
 * sends ahead of each lockstep RUN (linear interpolation between them). */
typedef struct {
    signal_kind_t kind;
    double offset_v, amplitude_v, frequency_hz, phase_rad;
    double t[HARNESS_TABLE_POINTS], v[HARNESS_TABLE_POINTS];
    unsigned head, count; /* ring of table points, oldest at head */
    unsigned long extrapolated; /* reads outside the table (must stay 0 in lockstep) */
} signal_t;

typedef struct harness harness_t;

typedef struct {
    const char *name;
    /* Connect pins/IRQs, reset the model; called once after the firmware is loaded. */
    void (*init)(harness_t *h);
    /* Input of an ADC channel at AVR time t [s]; NULL: the channel's signal_t. */
    double (*adc_volts)(harness_t *h, int channel, double t_s);
    /* Physics step every ``step_s`` of AVR time (NULL: none). */
    void (*step)(harness_t *h, double t_s, double dt_s);
    double step_s;
    /* Board-specific control command (line split at the first space); return 1 if handled (and replied). */
    int (*command)(harness_t *h, const char *verb, const char *args);
    /* One line of the board's outputs and model state (reply to OUT and the tail of DONE, no newline). */
    void (*report)(harness_t *h, char *out, size_t size);
} board_model_t;

struct harness {
    avr_t *avr;
    const board_model_t *model;
    void *model_state;
    double frequency_hz;      /* nominal 16 MHz */
    double cycles_per_s;      /* with the crystal error (clock_ppm): AVR cycles per plant/wall second */
    double adc_noise_lsb;     /* rms transition noise of the ideal 10-bit converter [LSB] */
    signal_t signals[HARNESS_ADC_CHANNELS];
    uint64_t rng;
    uint64_t timer1_start_cycle; /* the firmware's device-time origin (TCCR1B clock select written) */
    int model_step_off;          /* set by a model that no longer needs its step (its input comes from a plant) */
    FILE *reply;
};

/* AVR time [s] of a cycle count, with the crystal error, and the cycle of an AVR time (0 before 0). */
double harness_time_s(const harness_t *h, uint64_t cycle);
uint64_t harness_cycle_at(const harness_t *h, double t_s);
/* Standard normal deviate from the harness's seeded generator. */
double harness_gauss(harness_t *h);
double harness_uniform(harness_t *h);
/* Drive an input pin (port 'B'..'D', bit 0..7) to 0 / 1. */
void harness_set_pin(harness_t *h, char port, int bit, int level);
/* Current output level of a pin (the PORT register bit; DDR ignored) and the raw IO byte at ``addr``. */
int harness_pin(const harness_t *h, char port, int bit);
uint8_t harness_io(const harness_t *h, uint16_t addr);
/* Duty [0, 1] of a timer's 8-bit fast-PWM output: (OCR + 1) / 256 while the COM bits connect it
 * (non-inverting: set at BOTTOM, cleared after the compare match), else the PORT bit. */
double harness_pwm_duty(const harness_t *h, uint16_t tccra, uint8_t com_shift, uint16_t ocr, char port,
                        int bit);
/* Value of a signal_t at time t [s]. */
double harness_signal(harness_t *h, int channel, double t_s);

/* Runs the harness (parses argv, loops until QUIT or stdin closes); returns the exit status. */
int harness_main(int argc, char **argv, const board_model_t *model);

#endif
