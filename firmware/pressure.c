/* Pressure / valve board: a 0.5-4.5 V ratiometric transducer (0-10 bar abs) on ADC0 (A0), fill and vent
 * solenoid valves by PWM (244 Hz) through low-side MOSFETs with gate pull-downs:
 *   D11 (PB3, OC2A)  fill valve            D3 (PD3, OC2B)  vent valve
 * VALVE -1..1 (-1 full vent, +1 full fill). Fail safe: both valves closed on STOP, host silence (1 s),
 * reset and brown-out (the pins are inputs under reset; the pull-downs keep the MOSFETs off).
 * PRS carries the raw 12-bit counts (0..4095 over 0..5 V), as LVD does: the transducer's calibration lives on
 * the host (pressure_controller's pa_per_count and zero_pa; `airdamper calibrate pressure`), so calibrating
 * never means re-flashing. */
#include <avr/io.h>
#include <avr/pgmspace.h>

#include "adc.h"
#include "board.h"
#include "clock.h"

const char board_kind[] PROGMEM = "pressure";
const uint32_t board_boot_rate_uhz = 100000000UL;
const uint8_t board_line_bytes = 37; /* $PRS,65535,4294967295,4095,-1000*HH\r\n */

static volatile int16_t valve_permille; /* the command being applied */

static void valve_outputs(uint8_t fill, uint8_t vent) {
    uint8_t tccr2a = _BV(WGM21) | _BV(WGM20);
    if (fill) {
        OCR2A = fill;
        tccr2a |= _BV(COM2A1);
    }
    if (vent) {
        OCR2B = vent;
        tccr2a |= _BV(COM2B1);
    }
    TCCR2A = tccr2a; /* a 0 duty output is disconnected (fast PWM would still pulse), the pin low */
}

void board_safe(void) {
    PORTB &= (uint8_t)~_BV(PB3);
    PORTD &= (uint8_t)~_BV(PD3);
    DDRB |= _BV(PB3);
    DDRD |= _BV(PD3);
    valve_outputs(0, 0);
    valve_permille = 0;
}

void board_init(void) {
    TCCR2B = _BV(CS22) | _BV(CS21); /* clk/256: 244 Hz */
    adc_init(0);
}

uint8_t board_supports(command_t command) { return command == CMD_VALVE; }

const char *board_command(const command_frame_t *frame) {
    int32_t micro = (int32_t)frame->micro;
    uint32_t magnitude = (uint32_t)(micro < 0 ? -micro : micro);
    uint8_t duty = (uint8_t)((magnitude * 255ULL + 500000ULL) / 1000000ULL);
    valve_outputs(micro > 0 ? duty : 0, micro < 0 ? duty : 0);
    valve_permille = (int16_t)((micro + (micro < 0 ? -500 : 500)) / 1000);
    return 0;
}

void board_sample_instant(uint16_t seq, uint64_t ticks, uint32_t rate_uhz) {
    uint8_t count = adc_oversampling_for(rate_uhz);
    uint32_t t_us = ticks_to_us(ticks + ADC_CENTROID_TICKS(count));
    if (!adc_start_burst(seq, t_us, count)) samples_dropped++;
}

void board_burst_done(uint16_t seq, uint32_t t_us, uint16_t sum, uint8_t count) {
    sample_t sample = {seq, t_us, (int32_t)adc_counts12(sum, count), valve_permille};
    sample_push(&sample);
}

void board_format(const sample_t *sample, line_t *line) {
    line_str_P(line, PSTR("PRS"));
    line_u32(line, sample->seq);
    line_u32(line, sample->t_us);
    line_u32(line, (uint32_t)sample->a);
    line_i32(line, sample->b);
}

void board_poll(void) { adc_poll(); }
