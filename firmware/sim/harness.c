/* simavr harness core (see harness.h). Single-threaded: the AVR, the pty bridge and the control channel
 * share one loop, so lockstep runs are deterministic. simavr's own uart_pty part is not used: it links a
 * fixed /tmp/simavr-uart0 for every process (parallel boards and parallel test runs would fight over it),
 * runs its own thread and drops bytes beyond a 512-byte FIFO. */
#include "harness.h"

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <avr_adc.h>
#include <avr_eeprom.h>
#include <avr_extint.h>
#include <avr_ioport.h>
#include <avr_uart.h>
#include <sim_elf.h>

#define TCCR1B_ADDR 0x81
#define ADCSRA_ADDR 0x7A
#define MAX_OUT_BYTES (4u << 20)
#define HOST_SILENT_S 1.5 /* no byte from the host for this long [wall s]: nobody listening */
#define MAX_LAG_S 0.2     /* paced mode: further behind wall time than this rebases (counted) */

typedef struct {
    harness_t h;
    /* options */
    const char *elf_path, *link_path, *name;
    double rtf;
    int lockstep;
    uint64_t service_cycles;
    /* pty */
    int master, slave;
    char slave_path[128];
    /* UART bridge */
    avr_irq_t *uart_in;
    int uart_xoff;
    uint8_t host_in[4096];
    size_t host_in_len;
    uint8_t *out;
    size_t out_len, out_cap, out_lines;
    unsigned long line_bytes, lines; /* every line the firmware sent, and their bytes (for the mean) */
    double last_host_byte_wall;
    double garbage_probability;
    unsigned long tx_bytes, rx_bytes, tx_dropped, garbage_lines, resets;
    uint64_t sleep_cycles;
    unsigned long armed;
    int midline; /* the pty got part of a line: its rest must follow before anything is dropped */
    int muted;   /* MUTE 1: the board's TX line is cut (what the firmware sends is lost) */
    uint64_t reset_until_cycle; /* SUPPLY low: the MCU is held in reset until this cycle (0: running) */
    uint8_t tccr1b; /* last value the firmware wrote (the hook may run after simavr stored the new one) */
    /* pacing */
    double wall0;
    unsigned long rebases;
    uint64_t target_cycle;
    int running;
    /* control channel */
    char ctl[65536];
    size_t ctl_len;
    int quit;
} sim_t;

static sim_t *current;

/* ---- small helpers -------------------------------------------------------------------------------- */
static double wall_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static long long realtime_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (long long)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static void die(const char *message) {
    fprintf(stderr, "harness: %s\n", message);
    exit(1);
}

/* simavr logs to stdout by default; stdout is the control channel: warnings and errors go to stderr. */
static void log_to_stderr(avr_t *avr, const int level, const char *format, va_list ap) {
    if (level > (avr ? avr->log : LOG_WARNING)) return;
    vfprintf(stderr, format, ap);
}

static void reply(sim_t *s, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void reply(sim_t *s, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vfprintf(s->h.reply, fmt, ap);
    va_end(ap);
    fputc('\n', s->h.reply);
    fflush(s->h.reply);
}

double harness_time_s(const harness_t *h, uint64_t cycle) { return (double)cycle / h->cycles_per_s; }

uint64_t harness_cycle_at(const harness_t *h, double t_s) {
    return t_s <= 0 ? 0 : (uint64_t)llround(t_s * h->cycles_per_s);
}

double harness_uniform(harness_t *h) {
    /* xorshift64* */
    h->rng ^= h->rng >> 12;
    h->rng ^= h->rng << 25;
    h->rng ^= h->rng >> 27;
    return (double)((h->rng * 2685821657736338717ULL) >> 11) * (1.0 / 9007199254740992.0);
}

double harness_gauss(harness_t *h) {
    double u1 = harness_uniform(h), u2 = harness_uniform(h);
    if (u1 < 1e-300) u1 = 1e-300;
    return sqrt(-2.0 * log(u1)) * cos(2.0 * M_PI * u2);
}

/* Driven pins are also declared "external" to simavr's port: simavr 1.6 otherwise re-raises an input pin
 * whose PORT bit (the internal pull-up) is 1 as high at every write to PORTx or DDRx, overriding the level a
 * push-pull source drives (the encoder lost a count whenever the cam firmware wrote PORTD). */
void harness_set_pin(harness_t *h, char port, int bit, int level) {
    static uint8_t external_mask[3], external_value[3];
    int i = port - 'B';
    if (i < 0 || i > 2 || bit < 0 || bit > 7) return;
    external_mask[i] |= (uint8_t)(1u << bit);
    external_value[i] = (uint8_t)((external_value[i] & ~(1u << bit)) | ((level ? 1u : 0u) << bit));
    avr_ioport_external_t external = {.name = (unsigned)port, .mask = external_mask[i], .value = external_value[i]};
    avr_ioctl(h->avr, AVR_IOCTL_IOPORT_SET_EXTERNAL(port), &external);
    avr_irq_t *irq = avr_io_getirq(h->avr, AVR_IOCTL_IOPORT_GETIRQ(port), bit);
    if (irq) avr_raise_irq(irq, level ? 1 : 0);
}

uint8_t harness_io(const harness_t *h, uint16_t addr) { return h->avr->data[addr]; }

int harness_pin(const harness_t *h, char port, int bit) {
    static const uint16_t port_addr[] = {['B' - 'B'] = 0x25, ['C' - 'B'] = 0x28, ['D' - 'B'] = 0x2B};
    return (h->avr->data[port_addr[port - 'B']] >> bit) & 1;
}

double harness_pwm_duty(const harness_t *h, uint16_t tccra, uint8_t com_shift, uint16_t ocr, char port,
                        int bit) {
    uint8_t com = (uint8_t)((h->avr->data[tccra] >> com_shift) & 3u);
    if (com == 2) return (h->avr->data[ocr] + 1) / 256.0; /* non-inverting fast PWM (the duty the pin shows) */
    return harness_pin(h, port, bit);
}

double harness_signal(harness_t *h, int channel, double t_s) {
    signal_t *sig = &h->signals[channel];
    switch (sig->kind) {
    case SIGNAL_DC:
        return sig->offset_v;
    case SIGNAL_SINE:
        return sig->offset_v + sig->amplitude_v * sin(2.0 * M_PI * sig->frequency_hz * t_s + sig->phase_rad);
    case SIGNAL_TABLE:
        break;
    }
    if (sig->count == 0) {
        sig->extrapolated++;
        return 0.0;
    }
    /* drop points no longer needed (time only moves forward) */
    while (sig->count > 2) {
        unsigned next = (sig->head + 1) % HARNESS_TABLE_POINTS;
        if (sig->t[next] > t_s) break;
        sig->head = next;
        sig->count--;
    }
    unsigned i0 = sig->head, i1 = (sig->head + 1) % HARNESS_TABLE_POINTS;
    if (sig->count < 2 || t_s < sig->t[i0] || t_s > sig->t[i1]) {
        sig->extrapolated++;
        unsigned last = (sig->head + sig->count - 1) % HARNESS_TABLE_POINTS;
        return t_s < sig->t[i0] ? sig->v[i0] : sig->v[last];
    }
    double dt = sig->t[i1] - sig->t[i0];
    double w = dt > 0 ? (t_s - sig->t[i0]) / dt : 0.0;
    return sig->v[i0] + w * (sig->v[i1] - sig->v[i0]);
}

/* ---- AVR hooks ------------------------------------------------------------------------------------ */
static void out_append(sim_t *s, const uint8_t *data, size_t n) {
    if (s->out_len + n > MAX_OUT_BYTES) {
        s->tx_dropped += n;
        return;
    }
    if (s->out_len + n > s->out_cap) {
        s->out_cap = (s->out_len + n) * 2;
        s->out = realloc(s->out, s->out_cap);
        if (!s->out) die("out of memory");
    }
    memcpy(s->out + s->out_len, data, n);
    s->out_len += n;
}

static void uart_output_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    sim_t *s = param;
    uint8_t byte = (uint8_t)value;
    s->tx_bytes++;
    if (s->muted) {
        s->tx_dropped++;
        return;
    }
    out_append(s, &byte, 1);
    s->line_bytes++;
    if (byte != '\n') return;
    s->out_lines++;
    s->lines++;
    if (s->garbage_probability > 0 && harness_uniform(&s->h) < s->garbage_probability) {
        uint8_t junk[24];
        size_t n = 1 + (size_t)(harness_uniform(&s->h) * sizeof junk);
        for (size_t i = 0; i < n; i++) junk[i] = (uint8_t)(harness_uniform(&s->h) * 256.0);
        out_append(s, junk, n);
        s->garbage_lines++;
    }
}

static void uart_xoff_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    if (value) ((sim_t *)param)->uart_xoff = 1;
}

static void uart_xon_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    if (value) ((sim_t *)param)->uart_xoff = 0;
}

/* Ideal 10-bit converter of the datasheet (code = round(1024 Vin / Vref), Vref = AVcc = 5 V) with Gaussian
 * transition noise, evaluated at the sample-and-hold instant (1.5 ADC clocks after the conversion starts).
 * simavr 1.6 scales millivolts by 1023/Vref (truncating), so the code is handed over as the millivolt
 * value that makes simavr produce exactly that code. */
static void adc_trigger_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    sim_t *s = param;
    harness_t *h = &s->h;
    union {
        avr_adc_mux_t mux;
        uint32_t v;
    } e = {.v = value};
    if (e.mux.kind != ADC_MUX_SINGLE || e.mux.src >= HARNESS_ADC_CHANNELS) return;
    int channel = e.mux.src;
    unsigned prescale = 1u << (h->avr->data[ADCSRA_ADDR] & 7u);
    if (prescale == 1) prescale = 2;
    double t = harness_time_s(h, h->avr->cycle + (uint64_t)(1.5 * prescale));
    double volts = h->model->adc_volts ? h->model->adc_volts(h, channel, t) : harness_signal(h, channel, t);
    double code = floor(volts * 1024.0 / 5.0 + h->adc_noise_lsb * harness_gauss(h) + 0.5);
    if (code < 0) code = 0;
    if (code > 1023) code = 1023;
    uint32_t millivolts = (uint32_t)ceil(code * 5000.0 / 1023.0);
    avr_raise_irq(avr_io_getirq(h->avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + channel), millivolts);
}

static void tccr1b_write_hook(struct avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param) {
    (void)addr;
    sim_t *s = param;
    if ((v & 7u) && !(s->tccr1b & 7u)) s->h.timer1_start_cycle = avr->cycle;
    s->tccr1b = v;
}

static avr_cycle_count_t service_tick(struct avr_t *avr, avr_cycle_count_t when, void *param) {
    (void)avr;
    return when + ((sim_t *)param)->service_cycles; /* caps how far a sleeping AVR jumps ahead */
}

/* Lockstep: wakes a sleeping AVR at the RUN target, so the run ends there (a sleeping core jumps to the next
 * cycle timer, which may be up to a service period later). */
static avr_cycle_count_t run_end_tick(struct avr_t *avr, avr_cycle_count_t when, void *param) {
    (void)avr;
    (void)when;
    (void)param;
    return 0;
}

static avr_cycle_count_t model_tick(struct avr_t *avr, avr_cycle_count_t when, void *param) {
    (void)avr;
    sim_t *s = param;
    double dt = s->h.model->step_s;
    s->h.model->step(&s->h, harness_time_s(&s->h, when), dt);
    if (s->h.model_step_off) return 0;
    return when + (avr_cycle_count_t)llround(dt * s->h.cycles_per_s);
}

/* avr_reset() (RESET command, hardware watchdog) drops every cycle timer: re-arm ours. */
/* Never fires (2^50 cycles = 2.2 years): while it is registered no reset has cleared the timers. */
static avr_cycle_count_t sentinel_tick(struct avr_t *avr, avr_cycle_count_t when, void *param) {
    (void)avr;
    (void)param;
    return when + (1ULL << 50);
}

static void arm_timers(sim_t *s) {
    avr_t *avr = s->h.avr;
    if (!avr_cycle_timer_status(avr, sentinel_tick, s)) {
        if (s->armed++) s->resets++; /* a reset (RESET or the hardware watchdog) cleared the timers */
        s->tccr1b = 0;               /* ... and the IO registers */
        avr_cycle_timer_register(avr, 1ULL << 50, sentinel_tick, s);
        avr_cycle_timer_register(avr, s->service_cycles, service_tick, s);
        if (s->h.model->step && !s->h.model_step_off)
            avr_cycle_timer_register(avr, (avr_cycle_count_t)llround(s->h.model->step_s * s->h.cycles_per_s),
                                     model_tick, s);
    }
}

/* simavr 1.6 emulates INT0/INT1 in their reset mode (low level, ISC = 00) by polling the pin on every AVR
 * cycle while it is low, enabled in EIMSK or not: a cycle timer and an avr_ioctl per cycle, 16 million a
 * second. The pressure board's vent output (PD3 = INT1) is low whenever the vent is closed, which cost its
 * harness 0.7 core at rate 1. No image uses a level-triggered interrupt, so the harness turns that polling off
 * (simavr then triggers the level mode like a falling edge) after every reset, before the firmware runs. */
static avr_cycle_count_t no_level_polling(struct avr_t *avr, avr_cycle_count_t when, void *param) {
    (void)when;
    (void)param;
    avr_extint_set_strict_lvl_trig(avr, 0, 0);
    avr_extint_set_strict_lvl_trig(avr, 1, 0);
    return 0;
}

/* Runs first at every reset (avr_register_io prepends; the reset clears the cycle timers before the IO
 * modules' resets, so a timer registered here survives): one cycle later every module has reset. */
static void reset_hook(avr_io_t *io) { avr_cycle_timer_register(io->avr, 1, no_level_polling, NULL); }

static avr_io_t reset_hook_io = {.kind = "harness", .reset = reset_hook};

static void set_name_eeprom(sim_t *s) {
    uint8_t name[16] = {0};
    if (!s->name) return;
    strncpy((char *)name, s->name, sizeof name - 1);
    avr_eeprom_desc_t desc = {.ee = name, .offset = 0, .size = sizeof name};
    avr_ioctl(s->h.avr, AVR_IOCTL_EEPROM_SET, &desc);
}

/* simavr's default sleep callback usleeps to wall time by itself; pacing is done here instead. The sleeping
 * cycles are counted: 1 - sleep/total is the firmware's CPU load. */
static void no_sleep(avr_t *avr, avr_cycle_count_t how_long) {
    (void)avr;
    current->sleep_cycles += how_long + 1;
}

static void setup_avr(sim_t *s) {
    elf_firmware_t firmware;
    memset(&firmware, 0, sizeof firmware);
    if (elf_read_firmware(s->elf_path, &firmware) != 0) die("cannot read the firmware ELF");
    if (firmware.mmcu[0]) die("the ELF carries an AVR_MCU section (simavr 1.6 then loads .data wrongly)");
    avr_t *avr = avr_make_mcu_by_name("atmega328p");
    if (!avr) die("simavr has no atmega328p core");
    avr_init(avr);
    avr->log = LOG_WARNING;
    avr_load_firmware(avr, &firmware);
    avr->frequency = (uint32_t)s->h.frequency_hz;
    avr->vcc = avr->avcc = avr->aref = 5000;
    avr->sleep = no_sleep;
    avr_register_io(avr, &reset_hook_io);
    no_level_polling(avr, 0, NULL);
    s->h.avr = avr;
    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    s->uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_output_hook, s);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), uart_xoff_hook, s);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), uart_xon_hook, s);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_OUT_TRIGGER), adc_trigger_hook, s);
    avr_register_io_write(avr, TCCR1B_ADDR, tccr1b_write_hook, s);
    set_name_eeprom(s);
    if (s->h.model->init) s->h.model->init(&s->h);
    arm_timers(s);
}

/* ---- pty bridge ----------------------------------------------------------------------------------- */
static void setup_pty(sim_t *s) {
    if (openpty(&s->master, &s->slave, s->slave_path, NULL, NULL) != 0) die("openpty failed");
    struct termios t;
    tcgetattr(s->slave, &t);
    cfmakeraw(&t);
    t.c_lflag &= ~(tcflag_t)ECHO;
    tcsetattr(s->slave, TCSANOW, &t);
    fcntl(s->master, F_SETFL, fcntl(s->master, F_GETFL) | O_NONBLOCK);
    if (s->link_path) {
        char tmp[4096];
        snprintf(tmp, sizeof tmp, "%s.%d.tmp", s->link_path, (int)getpid());
        unlink(tmp);
        if (symlink(s->slave_path, tmp) != 0 || rename(tmp, s->link_path) != 0) die("cannot create the link");
    }
}

static int host_listening(const sim_t *s) { return wall_s() - s->last_host_byte_wall < HOST_SILENT_S; }

/* Lines the host has left unread: those still queued here (the pty refused them) and those in the tty's
   input queue (FIONREAD on the slave, at the mean line length). Counting only the first let a starved host
   lag its plant by the tty's 4 KiB, seconds of plant time, before the plant held. */
static size_t backlog_lines(const sim_t *s) {
    int unread = 0;
    if (s->lines == 0 || ioctl(s->slave, FIONREAD, &unread) != 0 || unread <= 0) return s->out_lines;
    return s->out_lines + (size_t)((double)unread * (double)s->lines / (double)s->line_bytes);
}

static void pump_pty(sim_t *s) {
    /* host -> board */
    while (s->host_in_len < sizeof s->host_in) {
        ssize_t n = read(s->master, s->host_in + s->host_in_len, sizeof s->host_in - s->host_in_len);
        if (n <= 0) break;
        s->host_in_len += (size_t)n;
        s->rx_bytes += (unsigned long)n;
        s->last_host_byte_wall = wall_s();
    }
    size_t fed = 0;
    if (s->reset_until_cycle) fed = s->host_in_len; /* the UART is held in reset: the bytes are lost */
    while (fed < s->host_in_len && !s->uart_xoff) avr_raise_irq(s->uart_in, s->host_in[fed++]);
    memmove(s->host_in, s->host_in + fed, s->host_in_len - fed);
    s->host_in_len -= fed;
    /* board -> host */
    size_t written = 0;
    while (written < s->out_len) {
        ssize_t n = write(s->master, s->out + written, s->out_len - written);
        if (n <= 0) break;
        written += (size_t)n;
    }
    if (written > 0) s->midline = s->out[written - 1] != '\n'; /* the pty holds part of a line */
    if (written < s->out_len && !host_listening(s)) {
        /* nobody reads and the pty is full: the line in progress completes, whole lines after it are lost */
        size_t end = written;
        if (s->midline) {
            uint8_t *nl = memchr(s->out + written, '\n', s->out_len - written);
            end = nl ? (size_t)(nl - s->out) + 1 : s->out_len;
        }
        for (size_t i = end; i < s->out_len; i++) s->out_lines -= s->out[i] == '\n' && s->out_lines > 0;
        s->tx_dropped += s->out_len - end;
        s->out_len = end;
    }
    for (size_t i = 0; i < written; i++) s->out_lines -= s->out[i] == '\n' && s->out_lines > 0;
    memmove(s->out, s->out + written, s->out_len - written);
    s->out_len -= written;
}

/* ---- control channel ------------------------------------------------------------------------------ */
static int parse_channel(const char **args) {
    char *end;
    long channel = strtol(*args, &end, 10);
    if (end == *args || channel < 0 || channel >= HARNESS_ADC_CHANNELS) return -1;
    *args = end;
    return (int)channel;
}

static void command_sig(sim_t *s, const char *args) {
    int channel = parse_channel(&args);
    char kind[16];
    double a = 0, b = 0, c = 0, d = 0;
    int n = sscanf(args, "%15s %lf %lf %lf %lf", kind, &a, &b, &c, &d);
    if (channel < 0 || n < 1) return reply(s, "ERR usage: SIG <ch> DC v | SINE off amp hz phase | TABLE");
    signal_t *sig = &s->h.signals[channel];
    if (!strcmp(kind, "DC") && n == 2) {
        sig->kind = SIGNAL_DC;
        sig->offset_v = a;
    } else if (!strcmp(kind, "SINE") && n == 5) {
        sig->kind = SIGNAL_SINE;
        sig->offset_v = a, sig->amplitude_v = b, sig->frequency_hz = c, sig->phase_rad = d;
    } else if (!strcmp(kind, "TABLE") && n == 1) {
        sig->kind = SIGNAL_TABLE;
        sig->head = sig->count = 0;
    } else {
        return reply(s, "ERR usage: SIG <ch> DC v | SINE off amp hz phase | TABLE");
    }
    reply(s, "OK");
}

/* PTS <ch> t v [t v ...]: append table points (plant time [s], V); no reply (sent ahead of RUN). */
static void command_pts(sim_t *s, const char *args) {
    int channel = parse_channel(&args);
    if (channel < 0) return reply(s, "ERR usage: PTS <ch> t v ...");
    signal_t *sig = &s->h.signals[channel];
    char *end;
    for (;;) {
        double t = strtod(args, &end);
        if (end == args) break;
        args = end;
        double v = strtod(args, &end);
        if (end == args) break;
        args = end;
        if (sig->count == HARNESS_TABLE_POINTS) { /* full: forget the oldest */
            sig->head = (sig->head + 1) % HARNESS_TABLE_POINTS;
            sig->count--;
        }
        unsigned i = (sig->head + sig->count) % HARNESS_TABLE_POINTS;
        sig->t[i] = t, sig->v[i] = v;
        sig->count++;
    }
}

static void command_status(sim_t *s) {
    unsigned long extrapolated = 0;
    for (int i = 0; i < HARNESS_ADC_CHANNELS; i++) extrapolated += s->h.signals[i].extrapolated;
    reply(s,
          "STATUS t_s=%.9f cycle=%llu tx_bytes=%lu rx_bytes=%lu tx_dropped=%lu backlog_lines=%zu host=%d "
          "rebases=%lu resets=%lu garbage_lines=%lu extrapolated=%lu cpu_load=%.4f held=%d muted=%d",
          harness_time_s(&s->h, s->h.avr->cycle), (unsigned long long)s->h.avr->cycle, s->tx_bytes,
          s->rx_bytes, s->tx_dropped, backlog_lines(s), host_listening(s), s->rebases, s->resets, s->garbage_lines,
          extrapolated, 1.0 - (double)s->sleep_cycles / (double)(s->h.avr->cycle ? s->h.avr->cycle : 1),
          s->reset_until_cycle != 0, s->muted);
}

static void do_reset(sim_t *s) {
    avr_reset(s->h.avr);
    s->host_in_len = 0;
    s->uart_xoff = 0;
    arm_timers(s);
    if (s->h.model->init) s->h.model->init(&s->h); /* re-drive the input pins (reset cleared PINx) */
}

/* SUPPLY low: the board's 5 V falls below the brown-out level: the MCU is held in reset (every pin an input:
 * the gate pull-downs keep the valves and the motor off) while time runs on. SUPPLY ok: it is back; the MCU
 * boots after the start-up time of the Uno's fuses (16K CK + 65 ms). */
#define BOOT_DELAY_S 0.065
#define HELD_FOREVER UINT64_MAX
static void command_supply(sim_t *s, const char *args) {
    if (!strcmp(args, "low")) {
        if (!s->reset_until_cycle) avr_reset(s->h.avr);
        s->reset_until_cycle = HELD_FOREVER;
        s->host_in_len = 0;
        s->uart_xoff = 0;
    } else if (!strcmp(args, "ok")) {
        if (s->reset_until_cycle == HELD_FOREVER)
            s->reset_until_cycle = s->h.avr->cycle + harness_cycle_at(&s->h, BOOT_DELAY_S);
    } else {
        return reply(s, "ERR usage: SUPPLY low|ok");
    }
    reply(s, "OK");
}

/* Advance a held MCU to ``stop`` without running code; release it (it boots) when the hold ends. */
static void run_held(sim_t *s, uint64_t stop) {
    avr_t *avr = s->h.avr;
    if (stop > s->reset_until_cycle) stop = s->reset_until_cycle;
    while (avr->cycle < stop) {
        avr_cycle_count_t next = avr_cycle_timer_process(avr);
        uint64_t left = stop - avr->cycle;
        uint64_t step = next == 0 ? 1 : next < left ? next : left;
        avr->cycle += step;
        s->sleep_cycles += step;
    }
    if (avr->cycle >= s->reset_until_cycle) {
        s->reset_until_cycle = 0;
        do_reset(s);
    }
}

static void control_line(sim_t *s, char *line) {
    char *args = strchr(line, ' ');
    if (args) *args++ = 0;
    else args = line + strlen(line);
    if (!strcmp(line, "PTS")) return command_pts(s, args);
    if (!strcmp(line, "RUN")) {
        if (!s->lockstep) return reply(s, "ERR RUN needs --lockstep");
        s->target_cycle = harness_cycle_at(&s->h, strtod(args, NULL));
        s->running = 1;
        if (s->target_cycle > s->h.avr->cycle)
            avr_cycle_timer_register(s->h.avr, s->target_cycle - s->h.avr->cycle, run_end_tick, s);
        return;
    }
    if (!strcmp(line, "PING")) return reply(s, "OK");
    if (!strcmp(line, "STATUS")) return command_status(s);
    if (!strcmp(line, "TIMEBASE"))
        return reply(s, "TIMEBASE timer1_start_cycle=%llu cycles_per_s=%.3f wall0_realtime_ns=%lld rtf=%.9g rebases=%lu",
                     (unsigned long long)s->h.timer1_start_cycle, s->h.cycles_per_s,
                     realtime_ns() - (long long)((wall_s() - s->wall0) * 1e9), s->rtf, s->rebases);
    if (!strcmp(line, "SIG")) return command_sig(s, args);
    if (!strcmp(line, "GARBAGE")) {
        s->garbage_probability = strtod(args, NULL);
        return reply(s, "OK");
    }
    if (!strcmp(line, "RESET")) {
        do_reset(s);
        return reply(s, "OK");
    }
    if (!strcmp(line, "SUPPLY")) return command_supply(s, args);
    if (!strcmp(line, "MUTE")) {
        s->muted = atoi(args) != 0;
        return reply(s, "OK");
    }
    if (!strcmp(line, "OUT")) {
        char out[512] = "";
        if (s->h.model->report) s->h.model->report(&s->h, out, sizeof out);
        return reply(s, "OUT t_s=%.6f %s", harness_time_s(&s->h, s->h.avr->cycle), out);
    }
    if (!strcmp(line, "PEEK")) { /* PEEK addr n: n bytes of data memory (firmware variables, by symbol) */
        unsigned long addr = strtoul(args, &args, 0), n = strtoul(args, NULL, 0);
        if (n == 0 || n > 64 || addr + n > (unsigned long)s->h.avr->ramend + 1) return reply(s, "ERR usage: PEEK addr n");
        char hex[160] = "";
        for (unsigned long i = 0; i < n; i++) sprintf(hex + 2 * i, "%02x", s->h.avr->data[addr + i]);
        return reply(s, "PEEK %s", hex);
    }
    if (!strcmp(line, "QUIT")) {
        s->quit = 1;
        return reply(s, "OK");
    }
    if (s->h.model->command && s->h.model->command(&s->h, line, args)) return;
    reply(s, "ERR unknown command %s", line);
}

/* Reads what stdin has; handles complete lines (stops at a RUN so it runs before the next command). */
static void pump_control(sim_t *s) {
    if (!s->running) {
        ssize_t n = read(STDIN_FILENO, s->ctl + s->ctl_len, sizeof s->ctl - 1 - s->ctl_len);
        if (n == 0) s->quit = 1; /* the controller went away */
        if (n > 0) s->ctl_len += (size_t)n;
    }
    while (!s->running && !s->quit) {
        char *nl = memchr(s->ctl, '\n', s->ctl_len);
        if (!nl) {
            if (s->ctl_len == sizeof s->ctl - 1) s->ctl_len = 0; /* a line longer than the buffer: drop */
            return;
        }
        *nl = 0;
        control_line(s, s->ctl);
        size_t used = (size_t)(nl + 1 - s->ctl);
        memmove(s->ctl, nl + 1, s->ctl_len - used);
        s->ctl_len -= used;
    }
}

static void wait_for_io(sim_t *s, double timeout_s) {
    struct pollfd fds[2] = {{.fd = STDIN_FILENO, .events = POLLIN}, {.fd = s->master, .events = POLLIN}};
    if (s->out_len) fds[1].events |= POLLOUT;
    struct timespec ts = {.tv_sec = (time_t)timeout_s, .tv_nsec = (long)((timeout_s - floor(timeout_s)) * 1e9)};
    ppoll(fds, 2, &ts, NULL);
}

/* ---- main loop ------------------------------------------------------------------------------------ */
static void usage(void) {
    fprintf(stderr,
            "usage: <board>_sim --elf FILE [--link PATH] [--rtf X | --lockstep] [--name NAME] [--seed N]\n"
            "                   [--clock-ppm PPM] [--adc-noise-lsb LSB] [--service-us US]\n");
    exit(2);
}

int harness_main(int argc, char **argv, const board_model_t *model) {
    static sim_t sim;
    sim_t *s = current = &sim;
    s->h.model = model;
    s->h.frequency_hz = 16e6;
    s->h.adc_noise_lsb = 0.5;
    s->h.reply = stdout;
    s->rtf = 1.0;
    double clock_ppm = 0.0, service_us = 500.0;
    unsigned long long seed = 1;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--lockstep")) {
            s->lockstep = 1;
            continue;
        }
        if (!v) usage();
        i++;
        if (!strcmp(a, "--elf")) s->elf_path = v;
        else if (!strcmp(a, "--link")) s->link_path = v;
        else if (!strcmp(a, "--name")) s->name = v;
        else if (!strcmp(a, "--rtf")) s->rtf = strtod(v, NULL);
        else if (!strcmp(a, "--seed")) seed = strtoull(v, NULL, 10);
        else if (!strcmp(a, "--clock-ppm")) clock_ppm = strtod(v, NULL);
        else if (!strcmp(a, "--adc-noise-lsb")) s->h.adc_noise_lsb = strtod(v, NULL);
        else if (!strcmp(a, "--service-us")) service_us = strtod(v, NULL);
        else usage();
    }
    if (!s->elf_path || !(s->rtf > 0) || !(service_us >= 1) || fabs(clock_ppm) > 1e4) usage();
    s->h.rng = 0x9E3779B97F4A7C15ULL ^ (seed * 0xD1B54A32D192ED03ULL) ^ 1;
    s->h.cycles_per_s = s->h.frequency_hz * (1.0 + clock_ppm * 1e-6);
    s->service_cycles = (uint64_t)llround(service_us * 1e-6 * s->h.frequency_hz);
    signal(SIGPIPE, SIG_IGN);
    avr_global_logger_set(log_to_stderr);
    fcntl(STDIN_FILENO, F_SETFL, fcntl(STDIN_FILENO, F_GETFL) | O_NONBLOCK);
    setup_pty(s);
    setup_avr(s);
    s->last_host_byte_wall = -1e9;
    reply(s, "PTY %s", s->slave_path);
    s->wall0 = wall_s();
    while (!s->quit) {
        avr_t *avr = s->h.avr;
        uint64_t stop = avr->cycle + s->service_cycles;
        if (s->lockstep) stop = s->running ? (stop < s->target_cycle ? stop : s->target_cycle) : avr->cycle;
        if (s->reset_until_cycle) run_held(s, stop);
        while (avr->cycle < stop && !s->reset_until_cycle) {
            int state = avr_run(avr);
            if (state == cpu_Done || state == cpu_Crashed) die("the AVR stopped (crashed or slept with interrupts off)");
        }
        arm_timers(s); /* after a hardware-watchdog reset */
        pump_pty(s);
        if (s->lockstep) {
            if (s->running && avr->cycle >= s->target_cycle) {
                s->running = 0;
                char out[512] = "";
                if (s->h.model->report) s->h.model->report(&s->h, out, sizeof out);
                /* t1_cycle: the firmware's device-time origin while Timer1 runs (-1: stopped, in reset) */
                long long t1 = (s->tccr1b & 7u) ? (long long)s->h.timer1_start_cycle : -1;
                reply(s, "DONE %.9f %zu %d %s t1_cycle=%lld", harness_time_s(&s->h, avr->cycle), backlog_lines(s),
                      host_listening(s), out, t1);
            }
            pump_control(s);
            if (!s->running && !s->quit) wait_for_io(s, 0.01);
            continue;
        }
        pump_control(s);
        double now = wall_s();
        double ahead_s = harness_time_s(&s->h, avr->cycle) / s->rtf - (now - s->wall0);
        if (ahead_s > 0) {
            wait_for_io(s, ahead_s);
        } else if (-ahead_s > MAX_LAG_S) {
            s->wall0 = now - harness_time_s(&s->h, avr->cycle) / s->rtf; /* cannot keep up: slow down */
            s->rebases++;
        }
    }
    if (s->link_path) {
        char target[256];
        ssize_t n = readlink(s->link_path, target, sizeof target - 1);
        if (n > 0 && (target[n] = 0, !strcmp(target, s->slave_path))) unlink(s->link_path);
    }
    return 0;
}
