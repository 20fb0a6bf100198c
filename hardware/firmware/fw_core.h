/* The rig's MCU duties, protocol v1.2 (hardware/PROTOCOL.md), free of any hardware: framing,
 * CRC, the message handlers, the watchdog, latched faults and the quadrature step. main.c
 * runs it on the ATmega16; the tests build the same file for the host (tests/test_fw_core.py)
 * and the simulator runs main.c's ELF (hardware/firmware/sim). */
#ifndef FW_CORE_H
#define FW_CORE_H

#include <stdint.h>

/* Generated (hardware/fw_header.py, make does it), so that no number is typed twice:
 * fw_params.h from controller/params.py and hardware/firmware.py (FW_X_LIMIT_COUNTS, the
 * watchdog, the storm, the phases PHASE_* of the MCU's loop, the law's tables), fw_protocol.h
 * from hardware/protocol.py (FW_VERSION_BYTE, FW_MAX_*, MSG_* with their MSG_*_LEN, ST_*,
 * F_*, LOOP_*). */
#include "fw_params.h"
#include "fw_protocol.h"
#include "fw_law.h"

/* The encoders and the clock, read by the platform at the moment of a request. */
typedef void (*fw_sample_fn)(int32_t *x, int32_t *theta, uint32_t *t_us);

typedef struct {
    uint8_t armed, booted, faults;
    int16_t duty;
    uint32_t last_command_us;    /* the watchdog runs from here (a command, or the ARM) */
    uint32_t bad_us[FW_STORM_FRAMES];  /* times of the last rejected frames, a ring */
    uint8_t bad_count, bad_head;
    uint8_t rx[FW_MAX_ENCODED];
    uint8_t rx_len, rx_overflow;
    int16_t pwm_levels;
    int32_t x_limit;             /* |x| above this many counts is beyond the rail */
    fw_sample_fn sample;
    /* v1.2: the MCU's own loop, its law (generated into the build) and its phases. */
    uint8_t loop, phase, law_mode;
    int16_t pc_duty;             /* the PC's last duty: applied where the law is off */
    uint16_t phase_ticks, still;
    uint16_t ident;              /* CRC-16 of the law's tables (fw_law_identify) */
    uint8_t identified;          /* until then LOOP_SELECT's MCU loop is refused */
    fw_law_config law;
    fw_law_state law_state;
    uint16_t ring_x[FW_LAW_WINDOW], ring_c[FW_LAW_WINDOW];
    /* LOOP_REPORT: the armed ticks since the last report, the duty's range and sum, and the
     * ticks the MCU's own law drove. */
    uint16_t rep_ticks, rep_law;
    int16_t rep_low, rep_high;
    int32_t rep_sum;
} fw_state;

void fw_init(fw_state *s, int32_t x_limit, int16_t pwm_levels, fw_sample_fn sample);
/* One received byte; now_us is when it arrived (for a 0x00: when the frame ended). Returns the
 * length of the reply written to out (0: none). */
uint8_t fw_rx_byte(fw_state *s, uint8_t byte, uint32_t now_us, uint8_t *out);
/* A line error (framing error, overrun, a byte lost to a full ring) at the next byte: the frame
 * that byte belongs to, or ends if it is the 0x00, is rejected (F4), counted once. */
void fw_rx_line_error(fw_state *s);
/* Periodic duties, every safety tick (625 us, from a timer interrupt on the MCU): the watchdog,
 * the end-of-travel check, the driver's fault lines (driver_ok 0: DIAGA/ENA or DIAGB/ENB low),
 * the expiry of the storm window's old entries, and in the MCU's loop its law on the counts
 * (cart x, rod theta: 0 hanging) with the hold, rest and disarm after the PC is lost. The
 * watchdog judges the silence up to heard_us (fw_watch). */
void fw_tick(fw_state *s, uint32_t now_us, uint32_t heard_us, int32_t x, int32_t theta,
             uint8_t driver_ok);
/* The watchdog (D4, L5-L6) on the frames heard up to heard_us: the arrival of the oldest frame
 * the platform has received but not yet handled, or now_us if there is none (F6: a frame's
 * time is its 0x00's, so one that arrived before the deadline may still feed it). fw_tick
 * calls it; a platform calls it again once it has handled such a frame. */
void fw_watch(fw_state *s, uint32_t heard_us);
uint8_t fw_status(const fw_state *s);
/* For callers that cannot see the struct (the host tests over ctypes). */
uint16_t fw_state_size(void);
int16_t fw_duty(const fw_state *s);

uint16_t fw_crc16(const uint8_t *data, uint8_t n);
uint16_t fw_crc16_byte(uint16_t crc, uint8_t byte);   /* one byte more of a CRC-16 */
uint16_t fw_law_ident(const fw_state *s);            /* the law's identity (LOOP_SELECT) */
/* Compute the identity from the tables (about 1 ms on the ATmega16: call it once after fw_init
 * with the interrupts on, before the first frame is handled). */
void fw_law_identify(fw_state *s);
uint8_t fw_cobs_encode(const uint8_t *in, uint8_t n, uint8_t *out);
/* Returns the decoded length, or -1 if the input is not valid COBS. */
int16_t fw_cobs_decode(const uint8_t *in, uint8_t n, uint8_t *out);
/* x2 decoding: the count step after an edge of channel A, from the levels of A and B now.
 * A leads B when counting up (AB: 00 -> 10 -> 11 -> 01), so after an edge of A, A != B is +1.
 * Inline: the encoder interrupts call it, and a call would double their cost. */
static inline int8_t fw_quad_step(uint8_t a, uint8_t b)
{
    return ((a ^ b) & 1) ? 1 : -1;
}
/* The same, exported for the host tests. */
int8_t fw_quad_step_exported(uint8_t a, uint8_t b);

#endif
