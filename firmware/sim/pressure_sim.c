/* Pressure board harness: the fill and vent solenoids' PWM (D11 = OC2A, D3 = OC2B) and the transducer on ADC0.
 * - Lockstep with the sim plant (SIG 0 TABLE): the plant's transducer model drives ADC0 through PTS points and
 *   reads the valve duties back from DONE; its tank is the plant's.
 * - Paced (tests without a plant): the damper tanks as one first-order volume, filled from a 7 bar supply and
 *   vented to the atmosphere: flow proportional to duty, 8 s time constant at full duty. The transducer
 *   (0.5-4.5 V for 0-10 bar abs) reads the pressure plus a 300 Pa ripple at 2.5 Hz (the excitation).
 * Control: TANK pa (set the pressure) | PIN pa|off (a stuck regulator holds it). OUT / DONE: fill vent p_pa. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "harness.h"

#define SUPPLY_PA 7.0e5
#define ATMOSPHERE_PA 101325.0
#define TAU_S 8.0

static struct {
    double p, pinned;
} tank = {.p = 1.5e5, .pinned = -1.0};

static double fill(harness_t *h) { return harness_pwm_duty(h, 0xB0, 6, 0xB3, 'B', 3); }
static double vent(harness_t *h) { return harness_pwm_duty(h, 0xB0, 4, 0xB4, 'D', 3); }

static void step(harness_t *h, double t_s, double dt_s) {
    (void)t_s;
    tank.p += (fill(h) * (SUPPLY_PA - tank.p) - vent(h) * (tank.p - ATMOSPHERE_PA)) * dt_s / TAU_S;
    if (tank.pinned >= 0) tank.p = tank.pinned;
}

static double adc_volts(harness_t *h, int channel, double t_s) {
    if (channel != 0 || h->signals[0].kind == SIGNAL_TABLE) return harness_signal(h, channel, t_s);
    double p = tank.p + 300.0 * sin(2.0 * M_PI * 2.5 * t_s);
    return 0.5 + 4.0 * p / 1.0e6;
}

static int command(harness_t *h, const char *verb, const char *args) {
    if (!strcmp(verb, "TANK")) tank.p = atof(args);
    else if (!strcmp(verb, "PIN")) tank.pinned = strcmp(args, "off") ? atof(args) : -1.0;
    else return 0;
    fprintf(h->reply, "OK\n");
    fflush(h->reply);
    return 1;
}

static void report(harness_t *h, char *out, size_t size) {
    snprintf(out, size, "fill=%.6f vent=%.6f p_pa=%.3f", fill(h), vent(h), tank.p);
}

static const board_model_t model = {.name = "pressure",
                                    .step = step,
                                    .step_s = 1e-3,
                                    .adc_volts = adc_volts,
                                    .command = command,
                                    .report = report};

int main(int argc, char **argv) { return harness_main(argc, argv, &model); }
