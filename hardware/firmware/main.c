/* The rig's ATmega16 firmware: protocol v1.1 over the USART, two x2 quadrature encoders on
 * INT0/INT1, the VNH3SP30's PWM and direction, and the MCU duties of fw_core.c.
 * Pins and clocks are the hardware annex of hardware/PROTOCOL.md:
 *   PD0 RXD, PD1 TXD        115200 8N1 (14.7456 MHz crystal: UBRR 7, 0 % baud error)
 *   PD2 INT0 / PD4          cart encoder A / B
 *   PD3 INT1 / PD5          rod encoder A / B
 *   PB3 OC0                 VNH3SP30 PWM, Timer0 fast PWM at 7.2 kHz
 *   PC0 INA, PC1 INB        direction; both low at duty 0 (brake to ground)
 *   PC2, PC3                ARMED and FAULT lamps
 * Timer1 (clk/8, 1.8432 MHz) is the microsecond clock; the hardware WDT resets a hung MCU
 * after 30 ms. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "fw_core.h"

#ifndef F_CPU
#define F_CPU 14745600UL
#endif
#define BAUD 115200UL
#define UBRR_VALUE ((F_CPU / (16UL * BAUD)) - 1)
#define PWM_LEVELS 255
#define X_LIMIT_COUNTS 4475   /* 0.486 m / 0.1091 mm + 20 */
#define RX_RING 64

static volatile int32_t x_count, theta_count;
static volatile uint16_t tick_hi;              /* Timer1 overflows */
static volatile uint8_t rx_ring[RX_RING];
static volatile uint8_t rx_head, rx_tail;
static uint32_t us_now, ticks_last;
static uint16_t us_rem;
static fw_state state;

ISR(INT0_vect)
{
    uint8_t p = PIND;
    x_count += fw_quad_step((p >> PD2) & 1, (p >> PD4) & 1);
}

ISR(INT1_vect)
{
    uint8_t p = PIND;
    theta_count += fw_quad_step((p >> PD3) & 1, (p >> PD5) & 1);
}

ISR(TIMER1_OVF_vect) { tick_hi++; }

ISR(USART_RXC_vect)
{
    uint8_t byte = UDR;
    uint8_t next = (uint8_t)((rx_head + 1) % RX_RING);
    if (next != rx_tail) {           /* a full ring drops the byte: the frame fails its CRC */
        rx_ring[rx_head] = byte;
        rx_head = next;
    }
}

static uint32_t ticks(void)
{
    uint16_t hi, lo;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        hi = tick_hi;
        lo = TCNT1;
        if ((TIFR & _BV(TOV1)) && lo < 0x8000)
            hi++;                    /* an overflow not yet serviced */
    }
    return ((uint32_t)hi << 16) | lo;
}

/* Microseconds since boot, wrapping at 2^32: 1.8432 MHz ticks, 625 us per 1152 ticks. */
static uint32_t now_us(void)
{
    uint32_t t = ticks();
    uint32_t scaled = (t - ticks_last) * 625UL + us_rem;   /* called every < 1 ms */
    ticks_last = t;
    us_now += scaled / 1152;
    us_rem = (uint16_t)(scaled % 1152);
    return us_now;
}

static void sample(int32_t *x, int32_t *theta, uint32_t *t_us)
{
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        *x = x_count;
        *theta = theta_count;
    }
    *t_us = now_us();
}

static void drive(int16_t duty)
{
    uint8_t c = PORTC & (uint8_t)~(_BV(PC0) | _BV(PC1) | _BV(PC2) | _BV(PC3));
    if (duty > 0)
        c |= _BV(PC0);
    else if (duty < 0)
        c |= _BV(PC1);
    if (state.armed)
        c |= _BV(PC2);
    if (state.faults)
        c |= _BV(PC3);
    OCR0 = (uint8_t)(duty < 0 ? -duty : duty);
    PORTC = c;
}

static void send(const uint8_t *data, uint8_t n)
{
    for (uint8_t i = 0; i < n; i++) {
        while (!(UCSRA & _BV(UDRE)))
            wdt_reset();
        UDR = data[i];
    }
}

static void setup(void)
{
    MCUCSR = 0;                                  /* the BOOTED flag reports every reset */
    wdt_enable(WDTO_30MS);
    DDRB |= _BV(PB3);
    DDRC |= _BV(PC0) | _BV(PC1) | _BV(PC2) | _BV(PC3);
    /* The encoders drive their lines push-pull (5 V TTL): no pull-ups on PD2..PD5. */
    TCCR0 = _BV(WGM00) | _BV(WGM01) | _BV(COM01) | _BV(CS01);   /* fast PWM, clk/8 */
    OCR0 = 0;
    TCCR1A = 0;
    TCCR1B = _BV(CS11);                          /* clk/8, free running */
    TIMSK |= _BV(TOIE1);
    MCUCR |= _BV(ISC00) | _BV(ISC10);            /* INT0, INT1 on any edge */
    GIFR = _BV(INTF0) | _BV(INTF1);              /* forget edges from before the set-up */
    GICR |= _BV(INT0) | _BV(INT1);
    UBRRH = (uint8_t)(UBRR_VALUE >> 8);
    UBRRL = (uint8_t)UBRR_VALUE;
    UCSRB = _BV(RXEN) | _BV(TXEN) | _BV(RXCIE);
    UCSRC = _BV(URSEL) | _BV(UCSZ1) | _BV(UCSZ0);  /* 8N1 */
    fw_init(&state, X_LIMIT_COUNTS, PWM_LEVELS, sample);
    drive(0);
    sei();
}

int main(void)
{
    uint8_t reply[FW_MAX_REPLY];
    setup();
    for (;;) {
        wdt_reset();
        while (rx_tail != rx_head) {
            uint8_t byte = rx_ring[rx_tail];
            rx_tail = (uint8_t)((rx_tail + 1) % RX_RING);
            uint8_t n = fw_rx_byte(&state, byte, now_us(), reply);
            drive(state.duty);
            if (n)
                send(reply, n);
        }
        int32_t x;
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { x = x_count; }
        fw_tick(&state, now_us(), x);
        drive(state.duty);
    }
}
