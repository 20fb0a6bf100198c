/* Protocol v1.2 and the MCU duties; see fw_core.h and hardware/PROTOCOL.md. */
#include "fw_core.h"

#include <string.h>

#ifdef __AVR__
#include <avr/pgmspace.h>        /* the law's flat tables stay in flash (72 bytes of SRAM) */
#define FLASH PROGMEM
#define copy_flash memcpy_P
#else
#define FLASH
#define copy_flash memcpy
#endif

uint16_t fw_crc16_byte(uint16_t crc, uint8_t byte)
{
    crc ^= (uint16_t)byte << 8;
    for (uint8_t bit = 0; bit < 8; bit++)
        crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    return crc;
}

uint16_t fw_crc16(const uint8_t *data, uint8_t n)
{
    /* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final XOR. */
    uint16_t crc = 0xFFFF;
    for (uint8_t i = 0; i < n; i++)
        crc = fw_crc16_byte(crc, data[i]);
    return crc;
}

static void leave_loop(fw_state *s);

/* The law of this build, generated from controller/params.py (hardware/fw_header.py). */
static const int32_t law_flat[] FLASH = FW_LAW_FLAT;
#define LAW_FLAT_LEN (sizeof law_flat / sizeof law_flat[0])
static const uint8_t law_dither[FW_LAW_DITHER_LEN] = FW_LAW_DITHER;

static uint16_t crc_le(uint16_t crc, uint32_t v, uint8_t bytes)
{
    for (uint8_t i = 0; i < bytes; i++, v >>= 8)
        crc = fw_crc16_byte(crc, (uint8_t)v);
    return crc;
}

/* The identity of the law the MCU holds: the CRC of its tables as little-endian int32, its
 * dither table, then the hold and rest ticks as little-endian uint16 (controller/mcu_law.py,
 * Deployment.image). Computed from the tables themselves, so it names what runs. */
static uint16_t compute_ident(void)
{
    uint16_t crc = 0xFFFF;
    int32_t flat[LAW_FLAT_LEN];
    copy_flash(flat, law_flat, sizeof flat);
    for (uint8_t i = 0; i < LAW_FLAT_LEN; i++)
        crc = crc_le(crc, (uint32_t)flat[i], 4);
    for (uint8_t i = 0; i < FW_LAW_DITHER_LEN; i++)
        crc = fw_crc16_byte(crc, law_dither[i]);
    crc = crc_le(crc, FW_MCU_HOLD_TICKS, 2);
    return crc_le(crc, FW_MCU_REST_TICKS, 2);
}

uint16_t fw_law_ident(const fw_state *s) { return s->ident; }

uint8_t fw_cobs_encode(const uint8_t *in, uint8_t n, uint8_t *out)
{
    uint8_t code_at = 0, len = 1, code = 1;
    for (uint8_t i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = len++;
            code = 1;
        } else {
            out[len++] = in[i];
            code++;
        }
    }
    out[code_at] = code;
    return len;
}

int16_t fw_cobs_decode(const uint8_t *in, uint8_t n, uint8_t *out)
{
    uint8_t i = 0, len = 0;
    while (i < n) {
        uint8_t code = in[i++];
        if (code == 0 || (uint16_t)i + code - 1 > n)
            return -1;
        for (uint8_t k = 1; k < code; k++) {
            if (in[i] == 0)
                return -1;
            out[len++] = in[i++];
        }
        if (code < 0xFF && i < n)
            out[len++] = 0;
    }
    return len;
}

int8_t fw_quad_step_exported(uint8_t a, uint8_t b) { return fw_quad_step(a, b); }

void fw_init(fw_state *s, int32_t x_limit, int16_t pwm_levels, fw_sample_fn sample)
{
    memset(s, 0, sizeof *s);
    s->booted = 1;               /* until the first successful ARM */
    s->x_limit = x_limit;
    s->pwm_levels = pwm_levels;
    s->sample = sample;
    int32_t flat[LAW_FLAT_LEN];
    copy_flash(flat, law_flat, sizeof flat);
    fw_law_configure(&s->law, flat, law_dither);
    s->law_state.x = s->ring_x;
    s->law_state.c = s->ring_c;
    leave_loop(s);
}

void fw_law_identify(fw_state *s)
{
    s->ident = compute_ident();
    s->identified = 1;
}

uint8_t fw_status(const fw_state *s)
{
    uint8_t st = (s->armed ? ST_ARMED : 0) | (s->duty ? ST_MOTOR_ON : 0) |
                 (s->faults ? ST_FAULT : 0) | (s->booted ? ST_BOOTED : 0);
    if (s->loop == LOOP_MCU)
        st |= ST_MCU_LOOP | (s->phase >= PHASE_HOLD ? ST_PC_LOST : 0) |
              (s->phase == PHASE_REST ? ST_RESTING : 0);
    return st;
}

uint16_t fw_state_size(void) { return (uint16_t)sizeof(fw_state); }

int16_t fw_duty(const fw_state *s) { return s->duty; }

/* Back to the PC's loop: every disarm, fault and boot. */
static void leave_loop(fw_state *s)
{
    s->loop = LOOP_PC;
    s->phase = PHASE_LINKED;
    s->phase_ticks = 0;
    s->still = 0;
    s->pc_duty = 0;
    s->law_mode = FW_MODE_OFF;
}

static void disarm(fw_state *s)
{
    s->armed = 0;
    s->duty = 0;
    leave_loop(s);
}

static void latch(fw_state *s, uint8_t fault)
{
    if (s->faults & fault)
        return;                  /* already latched: nothing changes */
    s->faults |= fault;
    disarm(s);
}

static void bad_frame(fw_state *s, uint32_t now_us)
{
    /* Sliding window: the 11th rejected frame within 1 s of the oldest of the last 10. The
     * ring holds bad_count entries ending before bad_head; fw_tick drops those older than the
     * window, so a stale time never aliases 2^32 us later. */
    uint8_t oldest = (uint8_t)((s->bad_head + FW_STORM_FRAMES - s->bad_count) % FW_STORM_FRAMES);
    if (s->bad_count == FW_STORM_FRAMES &&
        (uint32_t)(now_us - s->bad_us[oldest]) < FW_STORM_WINDOW_US)
        latch(s, F_FRAMING_STORM);
    s->bad_us[s->bad_head] = now_us;
    s->bad_head = (uint8_t)((s->bad_head + 1) % FW_STORM_FRAMES);
    if (s->bad_count < FW_STORM_FRAMES)
        s->bad_count++;
}

static void expire_bad_frames(fw_state *s, uint32_t now_us)
{
    while (s->bad_count) {
        uint8_t oldest =
            (uint8_t)((s->bad_head + FW_STORM_FRAMES - s->bad_count) % FW_STORM_FRAMES);
        if ((uint32_t)(now_us - s->bad_us[oldest]) < FW_STORM_WINDOW_US)
            return;
        s->bad_count--;
    }
}

static void put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

static uint8_t frame(uint8_t type, uint8_t seq, const uint8_t *payload, uint8_t n,
                     uint8_t *out)
{
    uint8_t body[FW_MAX_DECODED];
    body[0] = FW_VERSION_BYTE;
    body[1] = type;
    body[2] = seq;
    memcpy(body + 3, payload, n);
    uint16_t crc = fw_crc16(body, (uint8_t)(3 + n));
    body[3 + n] = (uint8_t)crc;
    body[4 + n] = (uint8_t)(crc >> 8);
    uint8_t len = fw_cobs_encode(body, (uint8_t)(5 + n), out);
    out[len++] = 0;
    return len;
}

static uint8_t ack(fw_state *s, uint8_t seq, uint8_t *out)
{
    uint8_t p[MSG_ACK_LEN] = {fw_status(s), s->faults, (uint8_t)s->duty,
                              (uint8_t)(s->duty >> 8)};
    return frame(MSG_ACK, seq, p, MSG_ACK_LEN, out);
}

static void arm(fw_state *s, uint32_t now_us)
{
    int32_t x, theta;
    uint32_t t;
    if (s->armed)
        return;                  /* ARM while armed changes nothing, not even the watchdog */
    s->sample(&x, &theta, &t);
    if (x > s->x_limit || x < -s->x_limit) {
        s->faults |= F_END_OF_TRAVEL;   /* refused: nothing is cleared */
        return;
    }
    s->faults = 0;
    s->booted = 0;
    s->armed = 1;
    s->duty = 0;                 /* nothing runs until the next MOTOR_COMMAND */
    s->last_command_us = now_us;
    s->bad_count = 0;            /* a fresh storm window */
    s->rep_ticks = s->rep_law = 0;   /* and a fresh report */
    s->rep_low = s->rep_high = 0;
    s->rep_sum = 0;
}

/* LOOP_SELECT: the MCU's loop is taken only armed, linked and for the law it holds; the
 * PC's loop back only while the PC is linked. Anything else changes nothing. */
static void select_loop(fw_state *s, uint8_t loop, uint16_t ident, uint32_t now_us)
{
    if (loop == s->loop || !s->armed || s->phase != PHASE_LINKED)
        return;
    if (loop == LOOP_MCU) {
        if (!s->identified || ident != s->ident)
            return;
        s->loop = LOOP_MCU;
        s->pc_duty = s->duty;
        s->law_mode = FW_MODE_OFF;
        s->law_state.started = 0;        /* its ring starts at the next tick */
        s->law_state.head = 0;
    } else {
        s->loop = LOOP_PC;
        s->duty = s->pc_duty;
    }
    s->last_command_us = now_us;
}

/* The payload length (bytes) of each message type, as PROTOCOL.md gives it (fw_protocol.h,
   from hardware/protocol.py's PAYLOAD); -1 for a byte that names no message. */
static int8_t payload_length(uint8_t type)
{
    switch (type) {
    case MSG_STATE_REQUEST:
        return MSG_STATE_REQUEST_LEN;
    case MSG_ARM:
        return MSG_ARM_LEN;
    case MSG_DISARM:
        return MSG_DISARM_LEN;
    case MSG_VERSION_REQUEST:
        return MSG_VERSION_REQUEST_LEN;
    case MSG_LOOP_REPORT_REQUEST:
        return MSG_LOOP_REPORT_REQUEST_LEN;
    case MSG_MOTOR_COMMAND:
        return MSG_MOTOR_COMMAND_LEN;         /* int16 duty */
    case MSG_LOOP_SELECT:
        return MSG_LOOP_SELECT_LEN;           /* uint8 loop, uint16 law identity */
    case MSG_STATE_REPLY:
        return MSG_STATE_REPLY_LEN;
    case MSG_ACK:
        return MSG_ACK_LEN;
    case MSG_VERSION_REPLY:
        return MSG_VERSION_REPLY_LEN;
    case MSG_LOOP_REPORT:
        return MSG_LOOP_REPORT_LEN;
    default:
        return -1;
    }
}

static uint8_t state_reply(fw_state *s, uint8_t seq, uint8_t *out)
{
    int32_t x, theta;
    uint32_t t;
    uint8_t p[MSG_STATE_REPLY_LEN];
    s->sample(&x, &theta, &t);
    put_u32(p, (uint32_t)x);
    put_u32(p + 4, (uint32_t)theta);
    put_u32(p + 8, t);
    p[12] = fw_status(s);
    p[13] = s->faults;
    return frame(MSG_STATE_REPLY, seq, p, MSG_STATE_REPLY_LEN, out);
}

static uint8_t loop_report(fw_state *s, uint8_t seq, uint8_t *out)
{
    uint8_t p[MSG_LOOP_REPORT_LEN];
    p[0] = (uint8_t)s->rep_ticks; p[1] = (uint8_t)(s->rep_ticks >> 8);
    p[2] = (uint8_t)s->rep_low; p[3] = (uint8_t)((uint16_t)s->rep_low >> 8);
    p[4] = (uint8_t)s->rep_high; p[5] = (uint8_t)((uint16_t)s->rep_high >> 8);
    put_u32(p + 6, (uint32_t)s->rep_sum);
    p[10] = (uint8_t)s->rep_law; p[11] = (uint8_t)(s->rep_law >> 8);
    s->rep_ticks = s->rep_law = 0;
    s->rep_low = s->rep_high = 0;
    s->rep_sum = 0;
    return frame(MSG_LOOP_REPORT, seq, p, MSG_LOOP_REPORT_LEN, out);
}

static uint8_t motor_command(fw_state *s, const uint8_t *body, uint8_t seq, uint32_t now_us,
                             uint8_t *out)
{
    int16_t duty = (int16_t)(body[3] | (body[4] << 8));
    if (duty > s->pwm_levels || duty < -s->pwm_levels) {
        bad_frame(s, now_us);         /* out of range: rejected, not clipped */
        return 0;
    }
    if (s->armed && s->loop == LOOP_PC) {
        s->duty = duty;
        s->last_command_us = now_us;
    } else if (s->armed && s->phase == PHASE_LINKED) {
        s->pc_duty = duty;           /* the MCU applies it where its law is off */
        if (s->law_mode == FW_MODE_OFF)
            s->duty = duty;
    }
    return ack(s, seq, out);
}

static uint8_t handle(fw_state *s, const uint8_t *body, uint8_t n, uint32_t now_us,
                      uint8_t *out)
{
    uint8_t type = body[1], seq = body[2], plen = (uint8_t)(n - 3);
    int8_t want = payload_length(type);
    if (want < 0 || want != plen) {
        bad_frame(s, now_us);    /* F4: an unknown type, or a known one of the wrong length */
        return 0;
    }
    switch (type) {
    case MSG_STATE_REPLY:
    case MSG_ACK:
    case MSG_VERSION_REPLY:
    case MSG_LOOP_REPORT:
        return 0;                /* a valid reply type sent to the MCU: ignored (M3) */
    case MSG_MOTOR_COMMAND:
        return motor_command(s, body, seq, now_us, out);
    case MSG_LOOP_SELECT:
        if (body[3] > LOOP_MCU) {
            bad_frame(s, now_us);         /* rejected, as a duty out of range */
            return 0;
        }
        select_loop(s, body[3], (uint16_t)(body[4] | (body[5] << 8)), now_us);
        return ack(s, seq, out);
    case MSG_STATE_REQUEST:
        return state_reply(s, seq, out);
    case MSG_LOOP_REPORT_REQUEST:
        return loop_report(s, seq, out);
    case MSG_VERSION_REQUEST: {
        uint8_t p[MSG_VERSION_REPLY_LEN] = {FW_PROTOCOL_MAJOR, FW_PROTOCOL_MINOR,
                                            (uint8_t)s->pwm_levels,
                                            (uint8_t)(s->pwm_levels >> 8)};
        return frame(MSG_VERSION_REPLY, seq, p, MSG_VERSION_REPLY_LEN, out);
    }
    case MSG_ARM:
        arm(s, now_us);
        return ack(s, seq, out);
    default:                     /* MSG_DISARM: faults stay latched */
        disarm(s);
        return ack(s, seq, out);
    }
}

static uint8_t end_of_frame(fw_state *s, uint32_t now_us, uint8_t *out)
{
    uint8_t body[FW_MAX_ENCODED];
    if (s->rx_overflow) {
        bad_frame(s, now_us);    /* an over-long run is one rejected frame */
        return 0;
    }
    if (s->rx_len == 0)
        return 0;                /* an empty frame is nothing */
    int16_t n = fw_cobs_decode(s->rx, s->rx_len, body);
    if (n < 5 || body[0] != FW_VERSION_BYTE ||
        fw_crc16(body, (uint8_t)(n - 2)) != (uint16_t)(body[n - 2] | (body[n - 1] << 8))) {
        bad_frame(s, now_us);
        return 0;
    }
    uint8_t len = handle(s, body, (uint8_t)(n - 2), now_us, out);
    if (len && s->loop == LOOP_MCU && s->phase == PHASE_LINKED)
        s->last_command_us = now_us;     /* in the MCU's loop every request shows the PC */
    return len;
}

uint8_t fw_rx_byte(fw_state *s, uint8_t byte, uint32_t now_us, uint8_t *out)
{
    if (byte == 0) {
        uint8_t len = end_of_frame(s, now_us, out);
        s->rx_len = 0;
        s->rx_overflow = 0;
        return len;
    }
    if (s->rx_len < FW_MAX_ENCODED)
        s->rx[s->rx_len++] = byte;
    else
        s->rx_overflow = 1;
    return 0;
}

void fw_rx_line_error(fw_state *s) { s->rx_overflow = 1; }

/* One tick of the MCU's loop: its law, the PC's duty where the law is off, and after the PC
 * is lost the hold, the rest and the disarm (hardware/firmware.py's _loop_tick). */
static void loop_tick(fw_state *s, int32_t x, int32_t theta)
{
    if (s->phase != PHASE_REST) {
        int16_t duty = fw_law_step(&s->law_state, &s->law, x, theta, &s->law_mode);
        if (s->phase == PHASE_LINKED) {
            s->duty = s->law_mode == FW_MODE_OFF ? s->pc_duty : duty;
            return;
        }
        s->phase_ticks++;
        if (s->law_mode != FW_MODE_OFF && s->phase_ticks <= FW_MCU_HOLD_TICKS) {
            s->duty = duty;
            return;
        }
        s->phase = PHASE_REST;
        s->phase_ticks = 0;
        s->still = 0;
    }
    int16_t dx;
    s->duty = fw_law_rest(&s->law_state, &s->law, x, theta, &dx);
    s->phase_ticks++;
    s->still = dx == 0 ? (uint16_t)(s->still + 1) : 0;
    if (s->still >= FW_MCU_STILL_TICKS || s->phase_ticks >= FW_MCU_REST_TICKS)
        latch(s, F_WATCHDOG);
}

/* This tick in the report (LOOP_REPORT): the applied duty, and whether the law drove it. */
static void record(fw_state *s)
{
    int16_t d = s->duty;
    if (s->rep_ticks == 0)
        s->rep_low = s->rep_high = d;
    if (s->rep_ticks < 0xFFFF)
        s->rep_ticks++;
    if (d < s->rep_low)
        s->rep_low = d;
    if (d > s->rep_high)
        s->rep_high = d;
    s->rep_sum = (int32_t)((uint32_t)s->rep_sum + (uint32_t)(int32_t)d);
    if (s->loop == LOOP_MCU && s->phase != PHASE_REST && s->law_mode != FW_MODE_OFF &&
        s->rep_law < 0xFFFF)
        s->rep_law++;
}

void fw_watch(fw_state *s, uint32_t heard_us)
{
    /* Signed: a stamp a few us after the clock read is not a silence of 2^32 us. */
    int32_t since = (int32_t)(heard_us - s->last_command_us);
    uint8_t silent = s->armed && since >= (int32_t)FW_WATCHDOG_US;
    if (silent && s->loop == LOOP_PC) {
        latch(s, F_WATCHDOG);
    } else if (silent && s->phase == PHASE_LINKED) {
        s->phase = PHASE_HOLD;           /* the PC is lost: the MCU holds the rod */
        s->phase_ticks = 0;
        s->pc_duty = 0;
    }
}

void fw_tick(fw_state *s, uint32_t now_us, uint32_t heard_us, int32_t x, int32_t theta,
             uint8_t driver_ok)
{
    fw_watch(s, heard_us);
    if (x > s->x_limit || x < -s->x_limit)
        latch(s, F_END_OF_TRAVEL);
    if (!driver_ok)
        latch(s, F_DRIVER);
    expire_bad_frames(s, now_us);
    if (s->armed && s->loop == LOOP_MCU)
        loop_tick(s, x, theta);
    if (s->armed)
        record(s);
}
