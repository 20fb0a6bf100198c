# The rig's firmware: `make` builds build/rig.elf and build/rig.hex for the ATmega16 and
# prints avr-size; `make host` builds the same protocol core for this PC (build/libfwcore.so,
# used by the tests); `make sim` builds the simavr harness (build/libfwsim.so).
MCU     ?= atmega16
F_CPU   ?= 14745600UL
BUILD   ?= build
AVRCC   ?= avr-gcc
CC      ?= gcc
AVRFLAGS = -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Os -std=gnu99 -Wall -Wextra -Werror \
           -ffunction-sections -fdata-sections -Wl,--gc-sections
HOSTFLAGS = -O2 -std=gnu99 -Wall -Wextra -Werror -fPIC -shared

.PHONY: all host sim size clean
all: $(BUILD)/rig.elf $(BUILD)/rig.hex size

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/rig.elf: main.c fw_core.c fw_core.h | $(BUILD)
	$(AVRCC) $(AVRFLAGS) -o $@ main.c fw_core.c

$(BUILD)/rig.hex: $(BUILD)/rig.elf
	avr-objcopy -O ihex -R .eeprom $< $@

size: $(BUILD)/rig.elf
	avr-size --mcu=$(MCU) -C $(BUILD)/rig.elf 2>/dev/null || avr-size $(BUILD)/rig.elf

host: $(BUILD)/libfwcore.so

$(BUILD)/libfwcore.so: fw_core.c fw_core.h | $(BUILD)
	$(CC) $(HOSTFLAGS) -o $@ fw_core.c

sim: $(BUILD)/libfwsim.so

$(BUILD)/libfwsim.so: sim/fwsim.c | $(BUILD)
	$(CC) $(HOSTFLAGS) $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr) \
	    -o $@ sim/fwsim.c -lsimavr -lelf

clean:
	rm -rf $(BUILD)
