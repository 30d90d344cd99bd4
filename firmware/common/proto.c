#include "proto.h"

#include <avr/pgmspace.h>
#include <string.h>

#include "uart.h"

const char command_tags[CMD_COUNT][6] PROGMEM = {"IDN", "RATE", "SPEED", "VALVE", "STOP", "PING"};

/* Field count and the protocol's range of the numeric field [x 1e6] (protocol.py _COMMAND_PARSERS). */
typedef struct {
    uint8_t fields;
    int64_t lo, hi;
} command_spec_t;

static const command_spec_t command_specs[CMD_COUNT] PROGMEM = {
    [CMD_IDN] = {0, 0, 0},
    [CMD_RATE] = {1, 100000LL, 5000000000LL},    /* 0.1 .. 5000 Hz */
    [CMD_SPEED] = {1, 0LL, 20000000LL},          /* 0 .. 20 rev/s */
    [CMD_VALVE] = {1, -1000000LL, 1000000LL},    /* -1 .. 1 */
    [CMD_STOP] = {0, 0, 0},
    [CMD_PING] = {0, 0, 0},
};

uint16_t proto_rejected_lines;

/* ---- receiving ------------------------------------------------------------------------------------ */
/* Bytes from the last '$' of the line; longer than a valid line can be = overlong (dropped at '\n'). */
static char rx_line[MAX_LINE_BYTES + 4];
static uint8_t rx_len;
static uint8_t rx_overlong;

static int8_t hex_value(char c) {
    if (c >= '0' && c <= '9') return (int8_t)(c - '0');
    if (c >= 'A' && c <= 'F') return (int8_t)(c - 'A' + 10);
    if (c >= 'a' && c <= 'f') return (int8_t)(c - 'a' + 10);
    return -1;
}

/* A decimal number by Python float()'s grammar over the characters protocol.py allows ("0123456789+-.eE",
 * at most 24): [+-] (digits [. [digits]] | . digits) [(e|E) [+-] digits]. The value is kept exactly as
 * magnitude x 1e6 truncated (``micro``) plus ``sticky`` = lost nonzero digits, so range checks are exact. */
typedef struct {
    uint8_t negative, sticky, huge;
    uint64_t micro;
} decimal_t;

static uint8_t parse_decimal(const char *s, uint8_t n, decimal_t *out) {
    if (n == 0 || n > 24) return 0;
    uint8_t i = 0, digits = 0, dropped_nonzero = 0;
    uint64_t mantissa = 0;
    int16_t exp10 = 0;
    out->negative = 0;
    if (s[0] == '+' || s[0] == '-') {
        out->negative = s[0] == '-';
        i++;
    }
    for (uint8_t fraction = 0; fraction < 2; fraction++) {
        if (fraction) {
            if (i >= n || s[i] != '.') break;
            i++;
        }
        for (; i < n && s[i] >= '0' && s[i] <= '9'; i++) {
            uint8_t d = (uint8_t)(s[i] - '0');
            digits++;
            if (mantissa < 100000000000000000ULL) {
                mantissa = mantissa * 10U + d;
                if (fraction) exp10--;
            } else {
                dropped_nonzero |= d != 0;
                if (!fraction) exp10++;
            }
        }
    }
    if (digits == 0) return 0;
    if (i < n && (s[i] == 'e' || s[i] == 'E')) {
        i++;
        uint8_t negative_exp = 0, exp_digits = 0;
        int16_t e = 0;
        if (i < n && (s[i] == '+' || s[i] == '-')) negative_exp = s[i++] == '-';
        for (; i < n && s[i] >= '0' && s[i] <= '9'; i++, exp_digits++)
            if (e < 1000) e = (int16_t)(e * 10 + (s[i] - '0'));
        if (exp_digits == 0) return 0;
        exp10 = (int16_t)(exp10 + (negative_exp ? -e : e));
    }
    if (i != n) return 0;
    int16_t shift = (int16_t)(exp10 + 6);
    out->sticky = dropped_nonzero;
    out->huge = 0;
    if (mantissa == 0) {
        out->micro = 0;
    } else if (shift >= 0) {
        for (; shift > 0; shift--) {
            if (mantissa > 100000000000000000ULL) {
                out->huge = 1;
                break;
            }
            mantissa *= 10U;
        }
        out->micro = mantissa;
    } else if (shift < -19) {
        out->micro = 0;
        out->sticky = 1;
    } else {
        uint64_t divisor = 1;
        for (; shift < 0; shift++) divisor *= 10U;
        out->sticky |= (mantissa % divisor) != 0;
        out->micro = mantissa / divisor;
    }
    return 1;
}

/* sign(x - bound) for the exact value x (see decimal_t). */
static int8_t compare_decimal(const decimal_t *x, int64_t bound) {
    if (x->huge) return x->negative ? -1 : 1;
    if (!x->negative || (x->micro == 0 && !x->sticky)) {
        if (bound < 0) return 1;
        if (x->micro != (uint64_t)bound) return x->micro > (uint64_t)bound ? 1 : -1;
        return x->sticky ? 1 : 0;
    }
    if (bound >= 0) return -1;
    uint64_t magnitude = (uint64_t)(-bound);
    if (x->micro != magnitude) return x->micro < magnitude ? 1 : -1;
    return x->sticky ? -1 : 0;
}

int8_t proto_compare(const command_frame_t *frame, int64_t bound_micro) {
    decimal_t x = {.negative = frame->micro < 0, .sticky = frame->inexact, .huge = 0};
    x.micro = frame->micro < 0 ? (uint64_t)(-frame->micro) : (uint64_t)frame->micro;
    return compare_decimal(&x, bound_micro);
}

static uint8_t parse_line(char *line, uint8_t n, command_frame_t *out) {
    /* line = "$BODY*HH": the last '*' must leave exactly two hex digits */
    uint8_t star = n;
    for (uint8_t i = n; i-- > 1;)
        if (line[i] == '*') {
            star = i;
            break;
        }
    if (star == n || n - star != 3) return 0;
    int8_t h = hex_value(line[star + 1]), l = hex_value(line[star + 2]);
    if (h < 0 || l < 0) return 0;
    uint8_t sum = 0;
    for (uint8_t i = 1; i < star; i++) {
        if (line[i] < 32 || line[i] > 126) return 0;
        sum ^= (uint8_t)line[i];
    }
    if (sum != (uint8_t)((h << 4) | l)) return 0;
    /* type and fields */
    char *body = line + 1;
    uint8_t body_len = (uint8_t)(star - 1);
    uint8_t type_len = 0;
    while (type_len < body_len && body[type_len] != ',') type_len++;
    uint8_t commas = 0;
    for (uint8_t i = 0; i < body_len; i++) commas += body[i] == ',';
    for (uint8_t c = 0; c < CMD_COUNT; c++) {
        if (type_len != strlen_P(command_tags[c]) || strncmp_P(body, command_tags[c], type_len) != 0)
            continue;
        command_spec_t spec;
        memcpy_P(&spec, &command_specs[c], sizeof spec);
        if (commas != spec.fields) return 0;
        out->command = (command_t)c;
        out->micro = 0;
        out->inexact = 0;
        if (spec.fields == 0) return 1;
        const char *field = body + type_len + 1;
        uint8_t field_len = (uint8_t)(body_len - type_len - 1);
        for (uint8_t i = 0; i < field_len; i++)
            if (!strchr_P(PSTR("0123456789+-.eE"), field[i])) return 0;
        decimal_t value;
        if (!parse_decimal(field, field_len, &value)) return 0;
        if (compare_decimal(&value, spec.lo) < 0 || compare_decimal(&value, spec.hi) > 0) return 0;
        out->micro = value.negative ? -(int64_t)value.micro : (int64_t)value.micro;
        out->inexact = value.sticky;
        return 1;
    }
    return 0; /* unknown type */
}

uint8_t proto_feed(uint8_t byte, command_frame_t *out) {
    if (byte == '\n') {
        uint8_t n = rx_len, ok = 0;
        while (n > 0 && rx_line[n - 1] == '\r') n--;
        if (rx_len > 0 && !rx_overlong && n + 1U <= MAX_LINE_BYTES) ok = parse_line(rx_line, n, out);
        if (rx_len > 0 && !ok) proto_rejected_lines++;
        rx_len = 0;
        rx_overlong = 0;
        return ok;
    }
    if (byte == '$') { /* the last '$' of a line starts the frame: garbage before it costs only itself */
        rx_line[0] = '$';
        rx_len = 1;
        rx_overlong = 0;
        return 0;
    }
    if (rx_len == 0) return 0; /* no '$' yet on this line */
    if (rx_len < sizeof rx_line)
        rx_line[rx_len++] = (char)byte;
    else
        rx_overlong = 1;
    return 0;
}

/* ---- sending -------------------------------------------------------------------------------------- */
void line_start(line_t *line) {
    line->text[0] = '$';
    line->len = 1;
}

void line_char(line_t *line, char c) {
    if (line->len < MAX_LINE_BYTES - 5) line->text[line->len++] = c; /* room for *HH\r\n */
}

void line_str_P(line_t *line, const char *text) {
    for (char c; (c = (char)pgm_read_byte(text)) != 0; text++) line_char(line, c);
}

void line_field_P(line_t *line, const char *text) {
    line_char(line, ',');
    line_str_P(line, text);
}

/* Decimal digits by subtracting powers of ten, in 16-bit arithmetic once the value fits: ~0.25k cycles for
 * a 7-digit timestamp, where avr-libc's ultoa divides (~6k cycles: a third of the CPU at 2000 lines/s). */
static char *put_decimal(char *p, uint32_t value) {
    static const uint32_t powers[] PROGMEM = {1000000000UL, 100000000UL, 10000000UL, 1000000UL, 100000UL,
                                              10000UL};
    uint8_t i = 0, started = 0;
    while (i < 6 && value < pgm_read_dword(&powers[i])) i++; /* skip the leading zeros */
    for (; i < 6; i++) {
        uint32_t power = pgm_read_dword(&powers[i]);
        char digit = '0';
        while (value >= power) {
            value -= power;
            digit++;
        }
        *p++ = digit;
        started = 1;
    }
    uint16_t low = (uint16_t)value; /* < 10000 */
    static const uint16_t small[] = {1000U, 100U, 10U};
    for (uint8_t j = 0; j < 3; j++) {
        char digit = '0';
        while (low >= small[j]) {
            low = (uint16_t)(low - small[j]);
            digit++;
        }
        if (started || digit != '0') {
            *p++ = digit;
            started = 1;
        }
    }
    *p++ = (char)('0' + low);
    return p;
}

static void line_number(line_t *line, uint8_t negative, uint32_t magnitude) {
    if (line->len > MAX_LINE_BYTES - 5 - 12) return; /* no room for ",-4294967295" before *HH\r\n */
    char *p = line->text + line->len;
    *p++ = ',';
    if (negative) *p++ = '-';
    p = put_decimal(p, magnitude);
    line->len = (uint8_t)(p - line->text);
}

void line_u32(line_t *line, uint32_t value) { line_number(line, 0, value); }

void line_i32(line_t *line, int32_t value) {
    line_number(line, value < 0, value < 0 ? (uint32_t)0 - (uint32_t)value : (uint32_t)value);
}

void line_micro(line_t *line, uint32_t micro) {
    line_u32(line, micro / 1000000UL);
    uint32_t fraction = micro % 1000000UL;
    if (fraction == 0) return;
    char digits[7];
    for (int8_t i = 5; i >= 0; i--) {
        digits[i] = (char)('0' + fraction % 10U);
        fraction /= 10U;
    }
    uint8_t n = 6;
    while (digits[n - 1] == '0') n--;
    line_char(line, '.');
    for (uint8_t i = 0; i < n; i++) line_char(line, digits[i]);
}

static void line_finish(line_t *line) {
    static const char hex[] PROGMEM = "0123456789ABCDEF";
    uint8_t sum = 0;
    for (uint8_t i = 1; i < line->len; i++) sum ^= (uint8_t)line->text[i];
    line->text[line->len++] = '*';
    line->text[line->len++] = (char)pgm_read_byte(&hex[sum >> 4]);
    line->text[line->len++] = (char)pgm_read_byte(&hex[sum & 15U]);
    line->text[line->len++] = '\r';
    line->text[line->len++] = '\n';
}

uint8_t line_try_send(line_t *line) {
    if (uart_tx_free() < line->len + 5U) {
        uart_tx_waiting = 1;
        return 0;
    }
    line_finish(line);
    uart_write((const uint8_t *)line->text, line->len);
    return 1;
}
