/* Build-time constants shared by the three board images (ATmega328P, 16 MHz crystal: Uno / Nano).
 * Override with make variables, e.g. `make firmware BAUD=115200` for a USB bridge that cannot do 1 Mbaud. */
#ifndef AIRDAMPER_CONFIG_H
#define AIRDAMPER_CONFIG_H

#ifndef F_CPU
#define F_CPU 16000000UL
#endif
#ifndef BAUD
#define BAUD 1000000UL /* exact at 16 MHz with U2X (UBRR0 = 1) */
#endif

#define FIRMWARE_VERSION "avr-1.0"

/* Timer1 runs free at F_CPU / 8: 2 ticks per microsecond, extended to 48 bits by its overflow count. */
#define TICKS_PER_US 2UL
#define TICKS_PER_S (F_CPU / 8UL)

/* Protocol (README "Serial line protocol"; airdamper_rig/devices/protocol.py is the host-side truth). */
#define MAX_LINE_BYTES 96
#define WATCHDOG_US 1000000UL /* no valid command for 1 s: actuator safe */

/* Sample rates every board accepts [micro-Hz]; the emulators (devices/emulators.py) NAK the same range. */
#define RATE_MIN_UHZ 1000000ULL
#define RATE_MAX_UHZ 2000000000ULL

/* Link budget: the longest sample line of the board at BAUD (10 bits per byte, 8N1). A RATE above what the
 * link carries is NAKed; at 1 Mbaud every board's link carries more than RATE_MAX (LVD 32 B: 3125 lines/s,
 * CAM 42 B: 2380/s, PRS 37 B: 2702/s), at 115200 baud it does not (LVD: 360/s). */
#define LINK_MAX_RATE_UHZ(line_bytes) ((unsigned long long)(BAUD / 10UL / (line_bytes)) * 1000000ULL)

/* ADC: AVcc = 5 V reference, prescaler 128 (125 kHz ADC clock: the datasheet's full-resolution range). */
#define ADC_PRESCALER_BITS 7
#define ADC_CLOCK_TICKS 16U /* one ADC clock = 128 CPU cycles = 16 Timer1 ticks */
/* Oversampling and decimation (Atmel AVR121): 16 conversions give 12 bits up to 500 Hz; above that 4
 * conversions (11 effective bits, same 12-bit count scale) fit the sample period. */
#define OVERSAMPLE_FULL 16U
#define OVERSAMPLE_FAST 4U
#define OVERSAMPLE_FULL_MAX_UHZ 500000000ULL

#endif
