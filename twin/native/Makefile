# The twin's native MuJoCo plugin: the rack's friction law (twin/native/rack_friction.c).
# Built against the headers and library of the installed mujoco wheel, for the Python that
# runs make (override with PYTHON=...). twin/model.py runs this on first use if needed.
PYTHON ?= python
MUJOCO_DIR := $(shell $(PYTHON) -c "import mujoco, os; print(os.path.dirname(mujoco.__file__))")
MUJOCO_LIB := $(notdir $(firstword $(wildcard $(MUJOCO_DIR)/libmujoco.so.*)))
BUILD := build
CFLAGS ?= -O2
CFLAGS += -fPIC -std=c11 -Wall -Wextra -Werror -Wno-unused-parameter

all: $(BUILD)/librack_friction.so

$(BUILD)/librack_friction.so: rack_friction.c Makefile $(MUJOCO_DIR)/$(MUJOCO_LIB)
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -shared -I$(MUJOCO_DIR)/include $< -o $@ \
		-L$(MUJOCO_DIR) -l:$(MUJOCO_LIB) -Wl,-rpath,$(MUJOCO_DIR) -lm

clean:
	rm -rf $(BUILD)

.PHONY: all clean
