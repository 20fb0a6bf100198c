/* The MCU's balance law in integer arithmetic: counts in, PWM duty out, once a safety tick.
 * controller/mcu_law.py is its reference (the module's docstring states the law); this C gives
 * the same duty, bit for bit, for the same counts (tests/test_mcu_law.py, on the host build and
 * under simavr). Every product is cast to int32: the ATmega16's int is 16 bits. */
#ifndef FW_LAW_H
#define FW_LAW_H

#include <stdint.h>

/* Generated from controller/mcu_law.py and controller/modes.py (hardware/fw_header.py):
 * FW_LAW_DIFF_LIMIT (a difference over the window is clamped to this), FW_LAW_X_CLAMP (|x| is
 * clamped to this before the products), FW_LAW_MAX_WINDOW (the longest ring), FW_LAW_MAX_TABLE
 * (the longest dither table), FW_LAW_FLAT_LEN (fw_law_configure's flat entries) and the mode
 * codes FW_MODE_LQR, FW_MODE_BRAKE, FW_MODE_OFF. */
#include "fw_params.h"

typedef struct {
    int32_t kx, kv, kt, kw;      /* duty * 2^shift per count of x, dx, th, dc */
    int32_t kb;                  /* duty * 2^brake_shift per count of dx */
    int32_t stop_a, stop_b;      /* stopping distance, 2^stop_shift counts per dx^2 and dx */
    int16_t turn, switch_counts, cap, x_limit, brake_zone;
    uint8_t window, shift, stop_shift, brake_shift, feedforward, dither_len;
    const uint8_t *dither;       /* duty by |dx|, dither_len entries */
} fw_law_config;

typedef struct {
    uint16_t *x, *c;             /* rings of the last window's counts (their low 16 bits): the
                                    caller's arrays of at least the config's window entries */
    int32_t c_last;              /* the rod's count at the last tick, */
    int16_t r;                   /* ... and its remainder mod turn (kept without a division) */
    uint8_t head, started;
} fw_law_state;

/* Start from the counts x, c (the ring holds them: the first velocities are 0). */
void fw_law_reset(fw_law_state *s, const fw_law_config *k, int32_t x, int32_t c);
/* The duty for this tick's counts (cart x; rod c, 0 hanging); *mode gets the mode's code. */
int16_t fw_law_step(fw_law_state *s, const fw_law_config *k, int32_t x, int32_t c,
                    uint8_t *mode);
/* After the hold: the duty that brakes the cart, -kb dx (clipped to the cap), and in *dx the
 * cart's count difference over the window; the ring moves on as fw_law_step's. */
int16_t fw_law_rest(fw_law_state *s, const fw_law_config *k, int32_t x, int32_t c,
                    int16_t *dx);
/* The config from a flat list, in the order of controller.mcu_law.McuLaw.flat() (the host tests
 * and the simavr test pass their tables so). */
void fw_law_configure(fw_law_config *k, const int32_t *flat, const uint8_t *dither);

#endif
