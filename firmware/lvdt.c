/* LVDT board: the signal conditioner's 0..5 V output on ADC0 (Arduino A0), AVcc = 5 V reference.
 * counts = round(4096 V / 5 V) - 2048 (+/-25 mm at 12.2 um/count), oversampled from the 10-bit ADC.
 * LVD lines at 250 Hz from boot; RATE 1..2000 Hz. The same image runs on both LVDT boards. */
#include <avr/pgmspace.h>

#include "adc.h"
#include "board.h"
#include "clock.h"

const char board_kind[] PROGMEM = "lvdt";
const uint32_t board_boot_rate_uhz = 250000000UL;
const uint8_t board_line_bytes = 32; /* $LVD,65535,4294967295,-2048*HH\r\n */


void board_safe(void) {}

void board_init(void) { adc_init(0); }

uint8_t board_supports(command_t command) {
    (void)command;
    return 0;
}

const char *board_command(const command_frame_t *frame) {
    (void)frame;
    return 0;
}

void board_sample_instant(uint16_t seq, uint64_t ticks, uint32_t rate_uhz) {
    uint8_t count = adc_oversampling_for(rate_uhz);
    uint32_t t_us = ticks_to_us(ticks + ADC_CENTROID_TICKS(count));
    if (!adc_start_burst(seq, t_us, count)) samples_dropped++; /* the previous burst still runs */
}

void board_burst_done(uint16_t seq, uint32_t t_us, uint16_t sum, uint8_t count) {
    sample_t sample = {seq, t_us, (int32_t)adc_counts12(sum, count) - 2048, 0};
    if (sample.a > 2047) sample.a = 2047;
    sample_push(&sample);
}

void board_format(const sample_t *sample, line_t *line) {
    line_str_P(line, PSTR("LVD"));
    line_u32(line, sample->seq);
    line_u32(line, sample->t_us);
    line_i32(line, sample->a);
}

void board_poll(void) { adc_poll(); }
