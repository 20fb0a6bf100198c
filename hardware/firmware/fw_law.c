/* The MCU's balance law; see fw_law.h and controller/mcu_law.py. */
#include "fw_law.h"

static int16_t clamp16(int32_t n, int16_t limit)
{
    return (int16_t)(n < -limit ? -limit : n > limit ? limit : n);
}

/* n / 2^shift rounded half up (gcc shifts a signed int arithmetically). */
static int32_t rshift(int32_t n, uint8_t shift)
{
    return (n + (((int32_t)1 << shift) >> 1)) >> shift;
}

/* now - then of two 16-bit count words, as an int16, clamped. */
static int16_t diff(uint16_t now, uint16_t then)
{
    return clamp16((int16_t)(uint16_t)(now - then), FW_LAW_DIFF_LIMIT);
}

/* c mod turn, as a floor (C's % takes the dividend's sign): a 32-bit division. */
static int16_t floor_mod(int32_t c, int16_t turn)
{
    int32_t r = c % turn;
    return (int16_t)(r < 0 ? r + turn : r);
}

void fw_law_reset(fw_law_state *s, const fw_law_config *k, int32_t x, int32_t c)
{
    for (uint8_t i = 0; i < k->window; i++) {
        s->x[i] = (uint16_t)x;
        s->c[i] = (uint16_t)c;
    }
    s->c_last = c;
    s->r = floor_mod(c, k->turn);
    s->head = 0;
    s->started = 1;
}

/* c mod turn for this tick's count, from the last tick's: the rod moves a few counts a tick,
 * so the remainder moves by the step and wraps once at most. The division (about 600 cycles
 * on the ATmega16, a third of the law) is left for a step of a turn or more. */
static int16_t rod_remainder(fw_law_state *s, const fw_law_config *k, int32_t c)
{
    int32_t step = c - s->c_last;
    s->c_last = c;
    if (step <= -k->turn || step >= k->turn)
        return s->r = floor_mod(c, k->turn);
    int16_t r = (int16_t)(s->r + step);
    if (r >= k->turn)
        r -= k->turn;
    else if (r < 0)
        r += k->turn;
    return s->r = r;
}

/* The differences over the window to this tick's counts; the ring moves on by one. */
static void advance(fw_law_state *s, const fw_law_config *k, int32_t x, int32_t c,
                    int16_t *dx, int16_t *dc)
{
    if (!s->started)
        fw_law_reset(s, k, x, c);
    *dx = diff((uint16_t)x, s->x[s->head]);
    *dc = diff((uint16_t)c, s->c[s->head]);
    s->x[s->head] = (uint16_t)x;
    s->c[s->head] = (uint16_t)c;
    s->head = (uint8_t)(s->head + 1 == k->window ? 0 : s->head + 1);
}

int16_t fw_law_rest(fw_law_state *s, const fw_law_config *k, int32_t x, int32_t c,
                    int16_t *dx)
{
    int16_t dc;
    advance(s, k, x, c, dx, &dc);
    rod_remainder(s, k, c);      /* kept current: the law may not run again, but stays exact */
    return clamp16(-rshift(k->kb * (int32_t)*dx, k->brake_shift), k->cap);
}

int16_t fw_law_step(fw_law_state *s, const fw_law_config *k, int32_t x, int32_t c,
                    uint8_t *mode)
{
    int16_t dx, dc;
    advance(s, k, x, c, &dx, &dc);

    int16_t xc = clamp16(x, FW_LAW_X_CLAMP);
    int16_t th = (int16_t)(rod_remainder(s, k, c) - k->turn / 2);
    int32_t u = 0;
    *mode = FW_MODE_OFF;
    if (th < k->switch_counts && th > -k->switch_counts) {
        int32_t acc = k->kx * (int32_t)xc + k->kv * (int32_t)dx + k->kt * (int32_t)th +
                      k->kw * (int32_t)dc;
        u = -rshift(acc, k->shift);
        int16_t by = k->feedforward ? (u > 0) - (u < 0) : (dx > 0) - (dx < 0);
        int16_t speed = dx < 0 ? -dx : dx;
        uint8_t at = (uint8_t)(speed < k->dither_len ? speed : k->dither_len - 1);
        u += by * (int16_t)k->dither[at];
        *mode = FW_MODE_LQR;
    }
    int16_t out = xc > 0 ? dx : -dx;
    int32_t zone = k->brake_zone;
    if (out > 0) {
        int32_t stopping = rshift((int32_t)out * out * k->stop_a, k->stop_shift) +
                           rshift((int32_t)out * k->stop_b, k->stop_shift);
        if (stopping > zone)
            zone = stopping;
    }
    int16_t away = xc < 0 ? -xc : xc;
    uint8_t outward = (xc > 0 && dx > 0) || (xc < 0 && dx < 0) || (xc > 0 && u > 0) ||
                      (xc < 0 && u < 0);
    if (away > k->x_limit - zone && outward) {
        u = -rshift(k->kb * (int32_t)dx, k->brake_shift);
        *mode = FW_MODE_BRAKE;
    }
    return clamp16(u, k->cap);
}

void fw_law_configure(fw_law_config *k, const int32_t *flat, const uint8_t *dither)
{
    k->window = (uint8_t)flat[0];
    k->turn = (int16_t)flat[1];
    k->kx = flat[2];
    k->kv = flat[3];
    k->kt = flat[4];
    k->kw = flat[5];
    k->shift = (uint8_t)flat[6];
    k->switch_counts = (int16_t)flat[7];
    k->feedforward = (uint8_t)flat[8];
    k->cap = (int16_t)flat[9];
    k->x_limit = (int16_t)flat[10];
    k->brake_zone = (int16_t)flat[11];
    k->stop_a = flat[12];
    k->stop_b = flat[13];
    k->stop_shift = (uint8_t)flat[14];
    k->kb = flat[15];
    k->brake_shift = (uint8_t)flat[16];
    k->dither_len = (uint8_t)flat[17];
    k->dither = dither;
}

#ifndef __AVR__
/* The host tests' entry: the law from its flat config, stepped over n ticks of counts. */
void fw_law_run(const int32_t *flat, const uint8_t *dither, const int32_t *xs,
                const int32_t *cs, int32_t n, int16_t *duty, uint8_t *modes)
{
    fw_law_config k;
    uint16_t ring_x[FW_LAW_MAX_WINDOW], ring_c[FW_LAW_MAX_WINDOW];
    fw_law_state s = {ring_x, ring_c, 0, 0, 0, 0};
    fw_law_configure(&k, flat, dither);
    for (int32_t i = 0; i < n; i++)
        duty[i] = fw_law_step(&s, &k, xs[i], cs[i], &modes[i]);
}
#endif
