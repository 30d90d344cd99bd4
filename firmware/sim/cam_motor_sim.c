/* Cam motor board harness: the cam shaft's quadrature encoder on D2 (A) / D3 (B), 100 lines (400 counts per
 * revolution), and the motor the firmware drives through D6 (OC0A PWM) and D7 (direction).
 * - Lockstep with the sim plant: the plant's DC-motor model turns the shaft. Each SHAFT t theta omega (plant
 *   time [s], unwrapped angle [rad], speed [rad/s]) extends the shaft's path (cubic Hermite between points);
 *   the harness puts every encoder edge on that path at its exact AVR cycle, and the plant reads the PWM duty
 *   and direction back from DONE.
 * - Paced (tests without a plant): a first-order stand-in for the plant's motor,
 *   d(omega)/dt = (u omega_max - omega) / tau - ripple sin(theta), u = +/-duty, with the no-load speed and
 *   time constant of the lab's drive (model/motor.py) and its once-per-revolution load of the base's weight.
 * Control: SHAFT t theta omega | LOAD ripple_rad_s2 | STALL 0|1. OUT / DONE: pwm dir omega_rad_s theta_rad
 * count edge_late_max_us edges_lost. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "harness.h"

#define COUNTS_PER_REV 400
#define OMEGA_MAX (2.0 * M_PI * 8.0) /* rad/s at full duty, friction only (model/motor.py's drive) */
#define TAU_S 0.24                   /* its mechanical time constant */
#define EDGE_QUEUE 4096
#define PATH_STEP_S 20e-6 /* edges between Hermite samples this far apart: linear (error < 1e-8 rad) */

typedef struct {
    uint64_t cycle;
    long count;
} edge_t;

static struct {
    double omega, theta, ripple;
    long count;
    int stalled;
    /* lockstep: the plant's shaft path */
    int external, have_point;
    double t0, theta0, omega0;
    long offset; /* encoder count - floor(plant angle / count): the encoder's pins do not jump at the start */
    edge_t edges[EDGE_QUEUE];
    unsigned head, n;
    uint64_t late_cycles;   /* the most an edge came after its cycle (a run ends within an instruction of its
                               target; a reset drops the edge timer until the next SHAFT) */
    unsigned long overflow; /* edges lost (queue full) */
} m = {.ripple = 3.5};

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

/* One quadrature step at a time towards ``count`` (an encoder never skips a state). */
static void move_encoder(harness_t *h, long count) {
    while (m.count != count) {
        m.count += count > m.count ? 1 : -1;
        drive_encoder(h, m.count);
    }
}

static void step(harness_t *h, double t_s, double dt_s) {
    (void)t_s;
    if (m.external) {
        h->model_step_off = 1; /* the plant moves the shaft now */
        return;
    }
    double u = duty(h) * (harness_pin(h, 'D', 7) ? -1.0 : 1.0);
    double accel = (u * OMEGA_MAX - m.omega) / TAU_S - m.ripple * sin(m.theta);
    m.omega = m.stalled ? 0.0 : m.omega + accel * dt_s;
    m.theta += m.omega * dt_s;
    move_encoder(h, (long)floor(m.theta / (2.0 * M_PI / COUNTS_PER_REV)));
}

/* ---- lockstep: encoder edges on the plant's shaft path ---------------------------------------------- */
static avr_cycle_count_t edge_tick(struct avr_t *avr, avr_cycle_count_t when, void *param) {
    (void)avr;
    harness_t *h = param;
    while (m.n && m.edges[m.head].cycle <= when) {
        move_encoder(h, m.edges[m.head].count);
        m.head = (m.head + 1) % EDGE_QUEUE;
        m.n--;
    }
    return m.n ? m.edges[m.head].cycle : 0;
}

static void push_edge(harness_t *h, double t_s, long count) {
    if (m.n == EDGE_QUEUE) {
        m.overflow++;
        return;
    }
    m.edges[(m.head + m.n) % EDGE_QUEUE] = (edge_t){harness_cycle_at(h, t_s), count};
    m.n++;
}

/* Cubic Hermite between (t0, theta0, omega0) and (t1, theta1, omega1) at t. */
static double hermite(double t0, double p0, double v0, double t1, double p1, double v1, double t) {
    double dt = t1 - t0, x = (t - t0) / dt, x2 = x * x, x3 = x2 * x;
    return (2 * x3 - 3 * x2 + 1) * p0 + (x3 - 2 * x2 + x) * dt * v0 + (-2 * x3 + 3 * x2) * p1 + (x3 - x2) * dt * v1;
}

/* The edges between the last shaft point and (t1, theta1, omega1): every count boundary the path crosses. */
static void extend_path(harness_t *h, double t1, double theta1, double omega1) {
    const double per_count = 2.0 * M_PI / COUNTS_PER_REV;
    int steps = (int)ceil((t1 - m.t0) / PATH_STEP_S);
    double ta = m.t0, pa = m.theta0;
    long count = (long)floor(pa / per_count);
    for (int i = 1; i <= steps; i++) {
        double tb = i == steps ? t1 : m.t0 + i * (t1 - m.t0) / steps;
        double pb = i == steps ? theta1 : hermite(m.t0, m.theta0, m.omega0, t1, theta1, omega1, tb);
        long target = (long)floor(pb / per_count);
        while (count != target) { /* crossing boundary (count + 1) or count, linear within the step */
            double boundary = (count < target ? count + 1 : count) * per_count;
            double t_cross = pb != pa ? ta + (boundary - pa) / (pb - pa) * (tb - ta) : tb;
            count += count < target ? 1 : -1;
            push_edge(h, t_cross, count + m.offset);
        }
        ta = tb, pa = pb;
    }
}

static void command_shaft(harness_t *h, const char *args) {
    double t1, theta1, omega1;
    if (sscanf(args, "%lf %lf %lf", &t1, &theta1, &omega1) != 3) {
        fprintf(h->reply, "ERR usage: SHAFT t theta omega\n");
        fflush(h->reply);
        return;
    }
    if (!m.external) { /* the first point: the encoder keeps its state, counting on from the plant's angle */
        m.external = 1;
        m.offset = m.count - (long)floor(theta1 / (2.0 * M_PI / COUNTS_PER_REV));
    } else if (m.have_point && t1 > m.t0) {
        extend_path(h, t1, theta1, omega1);
    }
    m.have_point = 1;
    m.t0 = t1, m.theta0 = theta1, m.omega0 = omega1;
    m.theta = theta1, m.omega = omega1;
    if (m.n) { /* (re)arm at the next edge; a reset since cleared the timer, so edges due now go at once */
        uint64_t next = m.edges[m.head].cycle, now = h->avr->cycle;
        if (next <= now) {
            if (now - next > m.late_cycles) m.late_cycles = now - next;
            edge_tick(h->avr, now, h);
        }
        if (m.n) avr_cycle_timer_register(h->avr, m.edges[m.head].cycle - now, edge_tick, h);
    }
}

static int command(harness_t *h, const char *verb, const char *args) {
    if (!strcmp(verb, "SHAFT")) {
        command_shaft(h, args); /* no reply: sent ahead of RUN */
        return 1;
    }
    if (!strcmp(verb, "LOAD")) m.ripple = atof(args);
    else if (!strcmp(verb, "STALL")) m.stalled = atoi(args) != 0;
    else return 0;
    fprintf(h->reply, "OK\n");
    fflush(h->reply);
    return 1;
}

static void report(harness_t *h, char *out, size_t size) {
    snprintf(out, size, "pwm=%.6f dir=%d omega_rad_s=%.6f theta_rad=%.6f count=%ld edge_late_max_us=%.3f edges_lost=%lu",
             duty(h), harness_pin(h, 'D', 7), m.omega, m.theta, m.count, harness_time_s(h, m.late_cycles) * 1e6,
             m.overflow);
}

static const board_model_t model = {
    .name = "cam_motor", .init = init, .step = step, .step_s = 10e-6, .command = command, .report = report};

int main(int argc, char **argv) { return harness_main(argc, argv, &model); }
