/* Cam motor board harness: a PWM-driven DC motor on the cam shaft and its quadrature encoder.
 * Motor: d(omega)/dt = (u omega_max - omega) / tau - ripple sin(2 theta), u = +/-duty from D6 (OC0A PWM)
 * and D7 (direction); the cam's spring load puts a twice-per-revolution torque ripple on it. Encoder:
 * 100 lines (400 quadrature counts per revolution) on D2 (A) / D3 (B), edges from the integrated angle.
 * Control: LOAD ripple_rad_s2 | STALL 0|1. OUT: pwm dir omega_rad_s theta_rad count. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "harness.h"

#define COUNTS_PER_REV 400
#define OMEGA_MAX (2.0 * M_PI * 25.0) /* rad/s at full duty (no load) */
#define TAU_S 0.15

static struct {
    double omega, theta, ripple;
    long count;
    int stalled;
} m = {.ripple = 3.0};

static void drive_encoder(harness_t *h, long count) {
    static const int a[4] = {0, 1, 1, 0}, b[4] = {0, 0, 1, 1};
    int phase = (int)(((count % 4) + 4) % 4);
    harness_set_pin(h, 'D', 2, a[phase]);
    harness_set_pin(h, 'D', 3, b[phase]);
}

static void init(harness_t *h) {
    /* pins after a reset read 0: step through 1 to pass simavr's unchanged-value filter */
    harness_set_pin(h, 'D', 2, 1);
    harness_set_pin(h, 'D', 3, 1);
    drive_encoder(h, m.count);
}

static double duty(harness_t *h) { return harness_pwm_duty(h, 0x44, 6, 0x47, 'D', 6); }

static void step(harness_t *h, double t_s, double dt_s) {
    (void)t_s;
    double u = duty(h) * (harness_pin(h, 'D', 7) ? -1.0 : 1.0);
    double accel = (u * OMEGA_MAX - m.omega) / TAU_S - m.ripple * sin(2.0 * m.theta);
    m.omega = m.stalled ? 0.0 : m.omega + accel * dt_s;
    m.theta += m.omega * dt_s;
    long count = (long)floor(m.theta / (2.0 * M_PI / COUNTS_PER_REV));
    while (m.count != count) { /* one quadrature step at a time */
        m.count += count > m.count ? 1 : -1;
        drive_encoder(h, m.count);
    }
}

static int command(harness_t *h, const char *verb, const char *args) {
    if (!strcmp(verb, "LOAD")) m.ripple = atof(args);
    else if (!strcmp(verb, "STALL")) m.stalled = atoi(args) != 0;
    else return 0;
    fprintf(h->reply, "OK\n");
    fflush(h->reply);
    return 1;
}

static void report(harness_t *h, char *out, size_t size) {
    snprintf(out, size, "pwm=%.4f dir=%d omega_rad_s=%.6f theta_rad=%.6f count=%ld", duty(h),
             harness_pin(h, 'D', 7), m.omega, m.theta, m.count);
}

static const board_model_t model = {
    .name = "cam_motor", .init = init, .step = step, .step_s = 10e-6, .command = command, .report = report};

int main(int argc, char **argv) { return harness_main(argc, argv, &model); }
