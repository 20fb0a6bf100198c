/* The rig's ATmega16 firmware: protocol v1.2 over the USART, two x2 quadrature encoders on
 * INT0/INT1, the VNH3SP30's PWM, direction and fault lines, and the MCU duties of fw_core.c.
 * Pins and clocks are the hardware annex of hardware/PROTOCOL.md:
 *   PD0 RXD, PD1 TXD        115200 8N1 (14.7456 MHz crystal: UBRR 7, 0 % baud error)
 *   PD2 INT0 / PD4          cart encoder A / B
 *   PD3 INT1 / PD5          rod encoder A / B
 *   PD7 OC2                 VNH3SP30 PWM, Timer2 fast PWM at 7.2 kHz
 *   PC0 INA, PC1 INB        direction; duty 0 is brake to ground (INA = INB = 0, PWM high)
 *   PC2, PC3                ARMED and FAULT lamps
 *   PC4, PC5                VNH3SP30 DIAGA/ENA, DIAGB/ENB (inputs, pulled up; low: a fault)
 *
 * Where each duty runs, so that no traffic can starve it:
 *   Timer1 compare A         the microsecond clock (625 us a period, TCNT1 the fraction).
 *   Timer1 compare B         the safety tick, 1600 Hz, half a period after the clock's:
 *                            watchdog, end of travel, driver fault (fw_tick), and the bridge
 *                            cut at once. Its vector outranks the USART's, so a busy line
 *                            cannot hold it pending; it runs with interrupts enabled, so the
 *                            encoders keep priority; the main loop holds it off only while it
 *                            handles one frame's 0x00, and runs a tick that came due meanwhile
 *                            itself at the hold's end.
 *   USART RX                 bytes into a ring with their line errors; the counts and clock at
 *                            each frame's 0x00 (T1), so the sample does not wait for the loop.
 *   USART UDRE               transmission from a ring; a reply that does not fit is lost (D11).
 *   Timer2 overflow          a new direction is applied only at a PWM period's start (after a
 *                            reversal's brake), when the new magnitude is in OCR2.
 *   main loop                one received byte a pass; the hardware WDT (30 ms) is kicked once a
 *                            pass and only if the safety tick has run since the last kick.
 */
#include <stddef.h>

#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "fw_core.h"

/* Timer2 is 8 bits: its fast PWM period is 256 counts, so duty d drives d/256 of the supply
 * (OCR2 = d - 1). The PC, the twin and the emulators convert with pwm_levels + 1
 * (controller/rig.py pwm_period): this firmware is right only for pwm_levels = 255. */
#if FW_PWM_LEVELS != 255
#error "pwm_levels must be 255 for this firmware: Timer2's fast PWM period is 256 counts"
#endif

/* The crystal is hardware/firmware.py's F_CPU, through the generated FW_F_CPU: a -DF_CPU
 * (make F_CPU=...) that differs is refused, as it would run the clock, the safety tick and the
 * UART off their rates. Timer1's period is FW_TIMER1_COUNTS at clk/8 (hardware/fw_header.py
 * derives it from F_CPU and controller/mcu_law.py's TICK_US, or refuses them). */
#ifndef F_CPU
#define F_CPU FW_F_CPU
#elif F_CPU != FW_F_CPU
#error "F_CPU differs from hardware/firmware.py's F_CPU (FW_F_CPU): change the crystal there"
#endif
#if FW_TIMER1_PRESCALE != 8
#error "Timer1 runs at clk/8 (TCCR1B's CS11): hardware/firmware.py's TIMER1_PRESCALE must be 8"
#endif
#define BAUD FW_BAUD  /* hardware/protocol.py BAUD, through the generated fw_protocol.h */
#define UBRR_VALUE ((F_CPU / (16UL * BAUD)) - 1)
/* The UART's rate on this crystal within 2 % of BAUD (8N1 fails past about 4 %). */
#define BAUD_REAL (F_CPU / (16UL * (UBRR_VALUE + 1)))
#if BAUD_REAL * 100 > BAUD * 102 || BAUD_REAL * 100 < BAUD * 98
#error "the crystal F_CPU gives no UBRR within 2 % of FW_BAUD"
#endif
#define RX_RING 64            /* bytes; a power of two */
#define TX_RING 128           /* bytes; a power of two */
#define STAMPS 8              /* frames ended but not yet handled */
#define RX_ERROR 0x100        /* ring entry flags: a line error at this byte, */
#define RX_STAMPED 0x200      /* a 0x00 with its sample in stamps[] */
#define CLOCK_TOP (FW_TIMER1_COUNTS - 1)  /* Timer1 at clk/8: FW_TICK_US exactly a period */
#define TICK_AT (CLOCK_TOP / 2)           /* the safety tick's compare, half a period in */
#define DIAG_MASK (_BV(PC4) | _BV(PC5))

typedef struct {
    uint16_t x16, theta16;           /* the encoders' 16-bit counts at the frame's 0x00 */
    uint32_t t_us;
} stamp_t;

/* The encoder interrupts count in 16 bits (fewer registers to save: they read the pins
 * sooner and end sooner); counts() extends them to 32 bits from the last safety tick's. */
static volatile uint16_t x16, theta16;
static volatile uint8_t a_last;                 /* PIND at the last read: both encoders' A */
static int32_t x_base, theta_base;             /* the 32-bit counts at the last tick's read */
static uint16_t x16_base, theta16_base;
static volatile uint32_t base_us;              /* the clock at the start of Timer1's period */
static volatile uint16_t rx_ring[RX_RING];
static volatile uint8_t rx_head, rx_tail;
static volatile uint8_t rx_lost, rx_in_frame;
static volatile stamp_t stamps[STAMPS];
static volatile uint8_t stamp_head, stamp_tail;
static volatile uint8_t tx_ring[TX_RING];
static volatile uint8_t tx_head, tx_tail;
static volatile uint8_t ticked;
static volatile uint8_t frame_busy;            /* the main loop handles a frame's 0x00 */
static volatile uint8_t tick_due;              /* a tick came while it did: run it after */
volatile uint8_t rx_active;                    /* the receive interrupt runs (its stamp) */
static uint8_t watch_due;                      /* the watchdog waits for a received frame */
static volatile uint8_t skip_overflow;         /* a reversal's brake began after this one */
static volatile int8_t dir_now, dir_pending;
static int16_t applied = 0x7FFF;               /* the duty drive() last set (none yet) */
static int32_t current_x, current_theta;       /* the sample of the frame being handled */
static uint32_t current_t_us;
static fw_state state;
/* The CPU budget, read by the harness (scripts/bench_firmware.py, tests/test_mcu_budget.py):
 * main-loop passes that found no byte to handle, and the safety tick's time from its start to
 * its end (nested interrupts included) in Timer1 counts of 8 cycles: the longest, the sum and
 * how many. About 20 cycles a tick. */
volatile uint32_t fw_idle_passes;
volatile uint32_t fw_tick_sum;
volatile uint16_t fw_tick_longest, fw_ticks;
/* Where a simulator finds the state's members in SRAM (hardware/emulator/avr.py reads this from
 * the ELF: the layout is this compiler's, not a copy). Kept by the linker's -u. */
const uint8_t fw_state_layout[5] = {offsetof(fw_state, armed), offsetof(fw_state, faults),
                                    offsetof(fw_state, duty), offsetof(fw_state, loop),
                                    offsetof(fw_state, phase)};

/* x2 decoding of both encoders from one read of PIND, with the last levels of A kept: whichever
 * encoder's edge entered, the read decodes both, so coincident edges wait for nobody, and an
 * A back at its last level (a glitch, or two edges too fast to decode) counts nothing. INT1 is
 * the same code, so its own flag, left set by an edge this read already decoded, finds no
 * change. Reading PIND is the handler's first access: E3's margin is vector-to-read plus the
 * longest time interrupts are off (hardware/PROTOCOL.md). */
ISR(INT0_vect)
{
    uint8_t p = PIND;
    uint8_t changed = p ^ a_last;
    a_last = p;
    if (changed & _BV(PD2))
        x16 += fw_quad_step(p >> PD2, p >> PD4);
    if (changed & _BV(PD3))
        theta16 += fw_quad_step(p >> PD3, p >> PD5);
}

ISR(INT1_vect, ISR_ALIASOF(INT0_vect));

/* Both encoders' 16-bit counts, read together: the only place besides the encoder interrupt
 * that touches them, and interrupts are off for just the four loads. */
static void counts16(uint16_t *x, uint16_t *theta)
{
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        *x = x16;
        *theta = theta16;
    }
}

/* A 32-bit count from a 16-bit one read within 32767 counts of the last safety tick's read
 * (625 us makes about 30.5 at the cart's top speed, and a frame waits a few ms at most). Only
 * the tick moves the bases; a caller other than the tick holds it off. */
static int32_t extend(int32_t base, uint16_t base16, uint16_t count16)
{
    return base + (int16_t)(uint16_t)(count16 - base16);
}

ISR(TIMER1_COMPA_vect) { base_us += FW_TICK_US; }

/* Microseconds since boot, wrapping at 2^32, with no division: FW_TICK_US per Timer1 period
 * plus floor(TCNT1 * FW_TICK_US / FW_TIMER1_COUNTS), which (TCNT1 * FW_CLOCK_MUL) >>
 * FW_CLOCK_SHIFT equals exactly for every TCNT1 of a period (hardware/fw_header.py checks). */
static uint32_t now_us(void)
{
    uint32_t b;
    uint16_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        b = base_us;
        t = TCNT1;
        if ((TIFR & _BV(OCF1A)) && t < (CLOCK_TOP + 1) / 2)
            b += FW_TICK_US;         /* the period ended and its interrupt is still pending */
    }
    return b + (uint32_t)(((uint32_t)t * FW_CLOCK_MUL) >> FW_CLOCK_SHIFT);
}

/* Each byte with its line errors; at each 0x00 that ends a frame, the counts and the clock. A
 * byte that finds the ring full is lost, and the next one carries a line error, so the frame
 * it belonged to is rejected instead of being read wrongly. Runs with interrupts enabled and
 * the receive interrupt masked (rx_vector below), so the encoders are not held up. */
__attribute__((used, noinline)) static void rx_interrupt(void)
{
    uint8_t flags = UCSRA;           /* FE and DOR belong to the byte in UDR: read them first */
    uint8_t byte = UDR;
    uint8_t next = (uint8_t)((rx_head + 1) % RX_RING);
    if (next == rx_tail) {
        rx_lost = 1;
    } else {
        uint16_t entry = byte;
        if ((flags & (_BV(FE) | _BV(DOR))) || rx_lost)
            entry |= RX_ERROR;
        if (byte == 0 && rx_in_frame) {
            uint8_t s = (uint8_t)((stamp_head + 1) % STAMPS);
            if (s != stamp_tail) {
                uint16_t x, theta;
                counts16(&x, &theta);
                stamps[stamp_head].x16 = x;
                stamps[stamp_head].theta16 = theta;
                stamps[stamp_head].t_us = now_us();
                stamp_head = s;
                entry |= RX_STAMPED;
            } else {
                entry |= RX_ERROR;   /* no room for its sample: the frame is rejected */
            }
        }
        rx_ring[rx_head] = entry;
        rx_head = next;
        rx_lost = 0;
        rx_in_frame = byte != 0;
    }
}

/* The receive vector keeps interrupts off for 8 cycles: it masks its own interrupt (RXC stays
 * set until UDR is read) and enables the others before it saves the registers a C call
 * clobbers. The mask is lifted as the last state change, so a byte that arrived meanwhile
 * enters again only after this one's work is done. */
ISR(USART_RXC_vect, ISR_NAKED)
{
    __asm__ __volatile__(
        "push r24\n\t"
        "in r24, __SREG__\n\t"
        "push r24\n\t"
        "cbi %[ucsrb], %[rxcie]\n\t"
        "ldi r24, 1\n\t"
        "sts rx_active, r24\n\t"    /* a tick that comes now waits for the stamp (T1) */
        "sei\n\t"
        "push r0\n\t" "push r1\n\t" "clr r1\n\t"
        "push r18\n\t" "push r19\n\t" "push r20\n\t" "push r21\n\t" "push r22\n\t"
        "push r23\n\t" "push r25\n\t" "push r26\n\t" "push r27\n\t" "push r30\n\t"
        "push r31\n\t"
        "call rx_interrupt\n\t"
        "sbi %[ucsrb], %[rxcie]\n\t"
        "sts rx_active, r1\n\t"     /* only now: a tick between would hold RXCIE off */
        "pop r31\n\t" "pop r30\n\t" "pop r27\n\t" "pop r26\n\t" "pop r25\n\t"
        "pop r23\n\t" "pop r22\n\t" "pop r21\n\t" "pop r20\n\t" "pop r19\n\t"
        "pop r18\n\t" "pop r1\n\t" "pop r0\n\t"
        "pop r24\n\t"
        "out __SREG__, r24\n\t"
        "pop r24\n\t"
        "reti\n\t"
        :
        : [ucsrb] "I"(_SFR_IO_ADDR(UCSRB)), [rxcie] "I"(RXCIE));
}

ISR(USART_UDRE_vect)
{
    if (tx_tail != tx_head) {
        UDR = tx_ring[tx_tail];
        tx_tail = (uint8_t)((tx_tail + 1) % TX_RING);
    }
    if (tx_tail == tx_head)
        UCSRB &= (uint8_t)~_BV(UDRIE);
}

/* A whole reply into the TX ring, or nothing if it does not fit (D11: never wait). */
static void send(const uint8_t *data, uint8_t n)
{
    uint8_t free_bytes = (uint8_t)(tx_tail - tx_head - 1) & (TX_RING - 1);
    if (n > free_bytes)
        return;
    for (uint8_t i = 0; i < n; i++) {
        tx_ring[tx_head] = data[i];
        tx_head = (uint8_t)((tx_head + 1) % TX_RING);
    }
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { UCSRB |= _BV(UDRIE); }
}

static void sample(int32_t *x, int32_t *theta, uint32_t *t_us)
{
    *x = current_x;
    *theta = current_theta;
    *t_us = current_t_us;
}

static void lamps(void)
{
    uint8_t c = PORTC & (uint8_t)~(_BV(PC2) | _BV(PC3));
    if (state.armed)
        c |= _BV(PC2);
    if (state.faults)
        c |= _BV(PC3);
    PORTC = c;
}

/* Brake to ground: INA = INB = 0 with the PWM input held high (a low PWM input would turn off
 * both low-side switches: coast). INA/INB go low first, so no instant drives at 100 %. */
static void brake(void)
{
    PORTC &= (uint8_t)~(_BV(PC0) | _BV(PC1));
    PORTD |= _BV(PD7);
    TCCR2 &= (uint8_t)~(_BV(COM21) | _BV(COM20));   /* PD7 from PORTD: a true 0 % or 100 % */
    dir_now = 0;
}

/* The bridge for a signed duty. Duty 0 brakes at once. Within one direction only OCR2 changes
 * (double-buffered: the next period). A new direction brakes now, loads the new magnitude and
 * connects INA/INB and the PWM at the next period's start (Timer2 overflow), so the old
 * magnitude never drives the new direction. Duty d drives d/256 of each period (OCR2 = d - 1). */
static void drive(int16_t duty)
{
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        if (duty != applied) {
            int8_t dir = duty > 0 ? 1 : (duty < 0 ? -1 : 0);
            uint8_t mag = (uint8_t)(duty < 0 ? -duty : duty);
            applied = duty;
            if (dir == 0) {
                brake();
                dir_pending = 0;
            } else if (dir == dir_now) {
                OCR2 = (uint8_t)(mag - 1);
            } else {
                brake();
                OCR2 = (uint8_t)(mag - 1);
                dir_pending = dir;
                /* An overflow already pending began its period before this brake: the new
                 * direction waits for the next one (read only: see the overflow's note). */
                skip_overflow = (TIFR & _BV(TOV2)) != 0;
            }
        }
        lamps();
    }
}

/* Every PWM period's start (7.2 kHz, enabled always, so its flag is never stale and the
 * firmware never writes TIFR: TIFR is shared by the three timers, and simavr's write of it
 * drops the other timers' flags raised meanwhile; a Timer1 compare A lost so cost the clock
 * 625 us, a WATCHDOG 1 ms after a command at one phase of a flood). */
ISR(TIMER2_OVF_vect, ISR_NOBLOCK)
{
    if (!dir_pending)
        return;
    if (skip_overflow) {
        skip_overflow = 0;
        return;
    }
    TCCR2 |= _BV(COM21);             /* OC2 was set at this period's start: the pin stays high */
    PORTC |= dir_pending > 0 ? _BV(PC0) : _BV(PC1);
    dir_now = dir_pending;
    dir_pending = 0;
}

/* The watchdog's time (fw_watch): the arrival of the oldest frame received but not yet
 * handled, which may be a command that came before the deadline, or now. Then the verdict is
 * given again as soon as that frame is handled (handle_byte). Without it a tick that fell
 * between a command's 0x00 and its handling latched WATCHDOG on a command 30 us early. */
static uint32_t heard_us(void)
{
    if (stamp_tail != stamp_head) {
        watch_due = 1;
        return stamps[stamp_tail].t_us;
    }
    watch_due = 0;
    return now_us();
}

/* The safety tick's work, every 625 us whatever the traffic: from its interrupt, or from
 * handle_byte when it came while a frame was handled. */
static void safety_tick(void)
{
    static uint8_t busy;
    if (frame_busy || rx_active) {
        /* handle_byte runs it the moment the frame is done; the main loop, the moment the
         * receive interrupt has taken its stamp: the law (up to a third of a tick) must not
         * hold a request's sample (T1: 324 us late, before) */
        tick_due = 1;
        return;
    }
    if (busy)
        return;                      /* interrupts kept it past a whole period: never nest */
    busy = 1;
    uint16_t began = TCNT1;
    uint16_t cx, ct;
    counts16(&cx, &ct);
    x_base = extend(x_base, x16_base, cx);
    theta_base = extend(theta_base, theta16_base, ct);
    x16_base = cx;
    theta16_base = ct;
    fw_tick(&state, now_us(), heard_us(), x_base, theta_base, (PINC & DIAG_MASK) == DIAG_MASK);
    drive(state.duty);
    uint16_t ended = TCNT1;
    uint16_t took = ended >= began ? ended - began : (uint16_t)(ended + CLOCK_TOP + 1 - began);
    if (took > fw_tick_longest)
        fw_tick_longest = took;
    fw_tick_sum += took;
    fw_ticks++;
    ticked = 1;
    busy = 0;
}

ISR(TIMER1_COMPB_vect, ISR_NOBLOCK) { safety_tick(); }

/* Handle one received byte. A 0x00 is handled with the safety tick held off (frame_busy: its
 * interrupt still comes, and leaves the tick to run here after), so the tick never sees (or
 * makes) half a change of the armed state, the duty, the counts' bases or the storm window. */
static void handle_byte(void)
{
    uint8_t reply[FW_MAX_REPLY];
    uint16_t entry = rx_ring[rx_tail];
    rx_tail = (uint8_t)((rx_tail + 1) % RX_RING);
    if (entry & RX_ERROR)
        fw_rx_line_error(&state);
    if (entry & 0xFF) {
        fw_rx_byte(&state, (uint8_t)entry, 0, reply);   /* buffered: never a reply */
        return;
    }
    frame_busy = 1;
    if (entry & RX_STAMPED) {
        stamp_t *f = (stamp_t *)&stamps[stamp_tail];
        current_x = extend(x_base, x16_base, f->x16);
        current_theta = extend(theta_base, theta16_base, f->theta16);
        current_t_us = f->t_us;
        stamp_tail = (uint8_t)((stamp_tail + 1) % STAMPS);
    } else {
        current_t_us = now_us();     /* an empty frame, or one rejected for want of a stamp */
    }
    uint8_t n = fw_rx_byte(&state, 0, current_t_us, reply);
    if (watch_due)
        fw_watch(&state, heard_us());   /* the verdict a tick left to this frame */
    drive(state.duty);
    uint8_t due;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        /* A tick that came meanwhile runs here, at once. (It is never masked: simavr drops an
         * interrupt raised while masked, and under a flood the tick then fell in the hold-offs
         * period after period, the watchdog 4 ms late.) */
        frame_busy = 0;
        due = tick_due;
        tick_due = 0;
    }
    if (due)
        safety_tick();
    if (n)
        send(reply, n);
}

static void setup(void)
{
    MCUCSR = 0;                                  /* the BOOTED flag reports every reset */
    wdt_enable(WDTO_30MS);
    /* Until here the pins are inputs and the board's pull-downs hold INA, INB and PWM low:
     * the driver coasts. From here on the motor brakes (duty 0). */
    PORTD |= _BV(PD7);
    DDRD |= _BV(PD7);
    DDRC |= _BV(PC0) | _BV(PC1) | _BV(PC2) | _BV(PC3);   /* PC4/PC5 stay inputs, no pull-up */
    /* The encoders drive their lines push-pull (5 V TTL): no pull-ups on PD2..PD5. */
    a_last = PIND;
    TCCR2 = _BV(WGM20) | _BV(WGM21) | _BV(CS21);   /* fast PWM, clk/8: 7.2 kHz, OC2 off */
    OCR2 = 0;
    TCCR1A = 0;
    OCR1A = CLOCK_TOP;
    TCCR1B = _BV(WGM12) | _BV(CS11);             /* CTC, clk/8 */
    OCR1B = TICK_AT;
    TIMSK |= _BV(OCIE1A) | _BV(OCIE1B) | _BV(TOIE2);
    MCUCR |= _BV(ISC00) | _BV(ISC10);            /* INT0, INT1 on any edge */
    GIFR = _BV(INTF0) | _BV(INTF1);              /* forget edges from before the set-up */
    GICR |= _BV(INT0) | _BV(INT1);
    UBRRH = (uint8_t)(UBRR_VALUE >> 8);
    UBRRL = (uint8_t)UBRR_VALUE;
    UCSRB = _BV(RXEN) | _BV(TXEN) | _BV(RXCIE);
    UCSRC = _BV(URSEL) | _BV(UCSZ1) | _BV(UCSZ0);  /* 8N1 */
    fw_init(&state, FW_X_LIMIT_COUNTS, FW_PWM_LEVELS, sample);
    drive(0);
    sei();
}

int main(void)
{
    setup();
    /* The law's identity, a CRC of its tables (about 1 ms), with the interrupts on: bytes that
     * arrive meanwhile wait in the ring, and the safety tick runs. (Computed before the
     * interrupts were on, it held off Timer1's first periods and lost the first bytes.) */
    fw_law_identify(&state);
    for (;;) {
        if (rx_tail != rx_head)
            handle_byte();
        else
            fw_idle_passes++;
        if (tick_due) {              /* a tick that came during a receive interrupt */
            uint8_t due;
            ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
                due = !frame_busy;
                if (due)
                    tick_due = 0;
            }
            if (due)
                safety_tick();
        }
        if (ticked) {                /* the safety checks ran since the last kick */
            ticked = 0;
            wdt_reset();
        }
    }
}
