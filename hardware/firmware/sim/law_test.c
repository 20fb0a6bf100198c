/* The balance law alone on the ATmega16, for tests/test_mcu_law.py under simavr: the harness
 * writes a law's flat config and table, or a batch of counts, into these variables, sets
 * law_go, runs the AVR until law_go is 0, and reads the duties back. It checks that avr-gcc's
 * arithmetic (16-bit int, 32-bit products) gives the Python model's duty, and counts the
 * cycles a step takes. */
#include <stdint.h>

#include "fw_law.h"

#define LAW_BATCH 16

volatile int32_t law_flat[FW_LAW_FLAT_LEN];
volatile uint8_t law_dither[FW_LAW_MAX_TABLE];
volatile int32_t law_x[LAW_BATCH], law_c[LAW_BATCH];
volatile int16_t law_duty[LAW_BATCH];
volatile uint8_t law_mode[LAW_BATCH];
volatile uint8_t law_n;
volatile uint8_t law_go;          /* 1: configure and restart; 2: step law_n ticks */

static fw_law_config config;
static uint16_t ring_x[FW_LAW_MAX_WINDOW], ring_c[FW_LAW_MAX_WINDOW];
static fw_law_state state = {ring_x, ring_c, 0, 0, 0, 0};

int main(void)
{
    for (;;) {
        while (!law_go)
            ;
        if (law_go == 1) {
            fw_law_configure(&config, (const int32_t *)law_flat, (const uint8_t *)law_dither);
            state.started = 0;
        } else {
            for (uint8_t i = 0; i < law_n; i++) {
                uint8_t mode;
                law_duty[i] = fw_law_step(&state, &config, law_x[i], law_c[i], &mode);
                law_mode[i] = mode;
            }
        }
        law_go = 0;
    }
}
