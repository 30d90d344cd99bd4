# Board images for ATmega328P @ 16 MHz (Arduino Uno / Nano) and their simavr harnesses.
#   make                      build/{lvdt,cam_motor,pressure}.{elf,hex} + build/sim/*_sim, print sizes
#   make flash BOARD=lvdt PORT=/dev/ttyACM0 [NAME=lvdt_base] [PROGRAMMER=arduino] [FLASH_BAUD=115200]
# Needs gcc-avr avr-libc (images), avrdude (flash), gcc simavr libsimavr-dev libelf-dev (harnesses).
MCU      ?= atmega328p
F_CPU    ?= 16000000UL
BAUD     ?= 1000000UL
BOARDS   := lvdt cam_motor pressure
BUILD    := build
# Uno / Nano with a 512-byte bootloader: 32 KiB - 0.5 KiB flash; 2 KiB SRAM, at most 1.5 KiB data+bss
FLASH_MAX := 32256
DATA_MAX  := 1536

AVR_CC   := avr-gcc
# EXTRA_CFLAGS: the boards' build constants, e.g. EXTRA_CFLAGS='-DENCODER_LINES=256' (with make -B)
AVR_CFLAGS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DBAUD=$(BAUD) -Os -std=gnu11 -Wall -Wextra -Werror \
	-ffunction-sections -fdata-sections -fshort-enums -Icommon $(EXTRA_CFLAGS)
AVR_LDFLAGS := -mmcu=$(MCU) -Wl,--gc-sections
CORE     := common/clock.c common/main.c common/proto.c common/uart.c
HEADERS  := $(wildcard common/*.h)
# the ADC burst module only where an ADC input is read (its interrupt needs the board's burst hook)
MODULES_lvdt := common/adc.c
MODULES_pressure := common/adc.c
MODULES_cam_motor :=

HOST_CC  ?= gcc
SIM_CFLAGS := -O2 -D_GNU_SOURCE -std=gnu11 -Wall -Wextra -Werror -I/usr/include/simavr -Isim
SIM_LIBS := -lsimavr -lelf -lm -lutil

.PHONY: all images sims sizes flash clean
all: images sims sizes

images: $(foreach b,$(BOARDS),$(BUILD)/$(b).elf $(BUILD)/$(b).hex)
sims: $(foreach b,$(BOARDS),$(BUILD)/sim/$(b)_sim)

$(BUILD)/%.elf: %.c $(CORE) common/adc.c $(HEADERS) Makefile
	@mkdir -p $(BUILD)
	$(AVR_CC) $(AVR_CFLAGS) $(AVR_LDFLAGS) -o $@ $< $(CORE) $(MODULES_$*)

$(BUILD)/%.hex: $(BUILD)/%.elf
	avr-objcopy -O ihex -R .eeprom $< $@

$(BUILD)/sim/%_sim: sim/%_sim.c sim/harness.c sim/harness.h Makefile
	@mkdir -p $(BUILD)/sim
	$(HOST_CC) $(SIM_CFLAGS) -o $@ $< sim/harness.c $(SIM_LIBS)

# Flash and RAM per image against the Uno/Nano limits (fails the build when an image does not fit).
sizes: images
	@for b in $(BOARDS); do \
	  set -- $$(avr-size -A $(BUILD)/$$b.elf | awk '$$1==".text"{t=$$2} $$1==".data"{d=$$2} $$1==".bss"{s=$$2} END{print t+d, d+s}'); \
	  printf '%-10s flash %5d / %d B   RAM data+bss %4d / %d B\n' $$b $$1 $(FLASH_MAX) $$2 $(DATA_MAX); \
	  if [ $$1 -gt $(FLASH_MAX) ] || [ $$2 -gt $(DATA_MAX) ]; then echo "$$b does not fit an Uno/Nano" >&2; exit 1; fi; \
	done

PROGRAMMER ?= arduino
FLASH_BAUD ?= 115200
flash: images
	@test -n "$(BOARD)" -a -n "$(PORT)" || { echo "usage: make flash BOARD=lvdt|cam_motor|pressure PORT=/dev/ttyACM0 [NAME=lvdt_base]" >&2; exit 2; }
	@test -f $(BUILD)/$(BOARD).hex || { echo "unknown BOARD '$(BOARD)'; choose one of: $(BOARDS)" >&2; exit 2; }
	avrdude -p m328p -c $(PROGRAMMER) -P $(PORT) -b $(FLASH_BAUD) -D -U flash:w:$(BUILD)/$(BOARD).hex:i \
	  $(if $(NAME),-U eeprom:w:$(NAME_BYTES)0:m)

# NAME as the EEPROM bytes of the board's IDN name (NUL-terminated), e.g. lvdt_base -> 108,118,...,101,0
NAME_BYTES = $(shell printf '%s' '$(NAME)' | od -An -tu1 -v | tr -s ' \n' ',' | sed 's/^,//')

clean:
	rm -rf $(BUILD)
