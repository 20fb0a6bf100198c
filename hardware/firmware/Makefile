# The rig's firmware: `make` builds build/rig.elf and build/rig.hex for the ATmega16 and
# prints avr-size; `make host` builds the same protocol core for this PC (build/libfwcore.so,
# used by the tests); `make sim` builds the simavr harness (build/libfwsim.so) and the balance
# law alone for the ATmega16 (build/law_test.elf, its bit-exact test under simavr).
# The rig's numbers (travel limit, PWM levels, watchdog) and the MCU law's tables, limits and
# mode codes come from controller/ through build/fw_params.h, and the protocol's (version, frame
# sizes, message types, status and fault bits) from hardware/protocol.py through
# build/fw_protocol.h; hardware/fw_header.py writes both (Python with the project's
# dependencies: numpy and python-control design the law; the project need not be installed).
# `make PARAMS=rigs/lab.toml` builds for a rig of other parameters. The crystal is
# hardware/firmware.py's F_CPU (FW_F_CPU): `make F_CPU=...` that differs is refused by main.c.
MCU     ?= atmega16
BUILD   ?= build
AVRCC   ?= avr-gcc
CC      ?= gcc
AVRFLAGS = -mmcu=$(MCU) $(if $(F_CPU),-DF_CPU=$(F_CPU)) -Os -std=gnu99 -Wall -Wextra -Werror \
           -ffunction-sections -fdata-sections -Wl,--gc-sections
HOSTFLAGS = -O2 -std=gnu99 -Wall -Wextra -Werror -fPIC -shared
PYTHON  ?= python3
PARAMS  ?=
ROOT    := $(abspath ../..)
HEADER   = $(BUILD)/fw_params.h
PROTOCOL = $(BUILD)/fw_protocol.h
HEADERS  = $(HEADER) $(PROTOCOL)

.PHONY: all host sim law size clean FORCE
all: $(BUILD)/rig.elf $(BUILD)/rig.hex size

$(BUILD):
	mkdir -p $(BUILD)

# Both headers by one run, always asked for; each is rewritten (and so a rebuild) only when
# its text changes.
$(HEADER): FORCE | $(BUILD)
	cd $(ROOT) && PYTHONPATH=$(ROOT) $(PYTHON) -m hardware.fw_header $(abspath $@) \
	    --protocol $(abspath $(PROTOCOL)) $(if $(PARAMS),--params $(abspath $(PARAMS)))

$(PROTOCOL): $(HEADER) ;

$(BUILD)/rig.elf: main.c fw_core.c fw_core.h fw_law.c fw_law.h $(HEADERS) | $(BUILD)
	$(AVRCC) $(AVRFLAGS) -I$(BUILD) -Wl,-u,fw_state_layout -o $@ main.c fw_core.c fw_law.c

$(BUILD)/rig.hex: $(BUILD)/rig.elf
	avr-objcopy -O ihex -R .eeprom $< $@

size: $(BUILD)/rig.elf
	avr-size --mcu=$(MCU) -C $(BUILD)/rig.elf 2>/dev/null || avr-size $(BUILD)/rig.elf

host: $(BUILD)/libfwcore.so

$(BUILD)/libfwcore.so: fw_core.c fw_core.h fw_law.c fw_law.h $(HEADERS) | $(BUILD)
	$(CC) $(HOSTFLAGS) -I$(BUILD) -o $@ fw_core.c fw_law.c

sim: $(BUILD)/libfwsim.so $(BUILD)/law_test.elf

# The balance law alone on the ATmega16, for its bit-exact test under simavr.
law: $(BUILD)/law_test.elf

$(BUILD)/law_test.elf: sim/law_test.c fw_law.c fw_law.h $(HEADER) | $(BUILD)
	$(AVRCC) $(AVRFLAGS) -I. -I$(BUILD) -o $@ sim/law_test.c fw_law.c

$(BUILD)/libfwsim.so: sim/fwsim.c | $(BUILD)
	$(CC) $(HOSTFLAGS) $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr) \
	    -o $@ sim/fwsim.c -lsimavr -lelf

clean:
	rm -rf $(BUILD)
