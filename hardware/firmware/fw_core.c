/* Protocol v1.1 and the MCU duties; see fw_core.h and hardware/PROTOCOL.md. */
#include "fw_core.h"

#include <string.h>

uint16_t fw_crc16(const uint8_t *data, uint8_t n)
{
    /* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final XOR. */
    uint16_t crc = 0xFFFF;
    for (uint8_t i = 0; i < n; i++) {
        crc ^= (uint16_t)data[i] << 8;
        for (uint8_t bit = 0; bit < 8; bit++)
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
    return crc;
}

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
}

uint8_t fw_status(const fw_state *s)
{
    return (s->armed ? ST_ARMED : 0) | (s->duty ? ST_MOTOR_ON : 0) |
           (s->faults ? ST_FAULT : 0) | (s->booted ? ST_BOOTED : 0);
}

uint16_t fw_state_size(void) { return (uint16_t)sizeof(fw_state); }

int16_t fw_duty(const fw_state *s) { return s->duty; }

static void disarm(fw_state *s)
{
    s->armed = 0;
    s->duty = 0;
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
    uint8_t p[4] = {fw_status(s), s->faults, (uint8_t)s->duty, (uint8_t)(s->duty >> 8)};
    return frame(MSG_ACK, seq, p, 4, out);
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
}

static uint8_t handle(fw_state *s, const uint8_t *body, uint8_t n, uint32_t now_us,
                      uint8_t *out)
{
    static const int8_t payload_len[6] = {-1, 0, 2, 0, 0, 0};
    static const int8_t reply_len[3] = {14, 4, 4};   /* STATE_REPLY, ACK, VERSION_REPLY */
    uint8_t type = body[1], seq = body[2], plen = (uint8_t)(n - 3);
    if (type >= MSG_STATE_REPLY && type <= MSG_VERSION_REPLY) {
        if (reply_len[type - MSG_STATE_REPLY] != plen)
            bad_frame(s, now_us); /* F4 before M3: a reply type of the wrong length */
        return 0;                /* a valid reply type sent to the MCU: ignored (M3) */
    }
    if (type < 1 || type > 5 || payload_len[type] != plen) {
        bad_frame(s, now_us);
        return 0;
    }
    if (type == MSG_MOTOR_COMMAND) {
        int16_t duty = (int16_t)(body[3] | (body[4] << 8));
        if (duty > s->pwm_levels || duty < -s->pwm_levels) {
            bad_frame(s, now_us);         /* out of range: rejected, not clipped */
            return 0;
        }
        if (s->armed) {
            s->duty = duty;
            s->last_command_us = now_us;
        }
        return ack(s, seq, out);
    }
    if (type == MSG_STATE_REQUEST) {
        int32_t x, theta;
        uint32_t t;
        uint8_t p[14];
        s->sample(&x, &theta, &t);
        put_u32(p, (uint32_t)x);
        put_u32(p + 4, (uint32_t)theta);
        put_u32(p + 8, t);
        p[12] = fw_status(s);
        p[13] = s->faults;
        return frame(MSG_STATE_REPLY, seq, p, 14, out);
    }
    if (type == MSG_VERSION_REQUEST) {
        uint8_t p[4] = {FW_PROTOCOL_MAJOR, FW_PROTOCOL_MINOR, (uint8_t)s->pwm_levels,
                        (uint8_t)(s->pwm_levels >> 8)};
        return frame(MSG_VERSION_REPLY, seq, p, 4, out);
    }
    if (type == MSG_ARM)
        arm(s, now_us);
    else
        disarm(s);               /* DISARM: faults stay latched */
    return ack(s, seq, out);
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
    return handle(s, body, (uint8_t)(n - 2), now_us, out);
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

void fw_tick(fw_state *s, uint32_t now_us, int32_t x, uint8_t driver_ok)
{
    if (s->armed && (uint32_t)(now_us - s->last_command_us) >= FW_WATCHDOG_US)
        latch(s, F_WATCHDOG);
    if (x > s->x_limit || x < -s->x_limit)
        latch(s, F_END_OF_TRAVEL);
    if (!driver_ok)
        latch(s, F_DRIVER);
    expire_bad_frames(s, now_us);
}
