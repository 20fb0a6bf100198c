/* The firmware in the loop: the rig's ELF on simavr's ATmega16, with the rig's wiring.
 * A small C library for hardware/avr.py (ctypes). The caller owns the clock and the physics:
 * it runs the AVR to a cycle, queues bytes for its RX line (fed at the line rate), collects
 * the bytes it sends (each with the cycle it was sent), sets where each encoder should be (in
 * quarter steps of its quadrature cycle; the harness walks the pins there, one edge at a
 * time), and reads the motor's PWM duty and direction pins back.
 *   cart encoder A/B: PD2 (INT0) / PD4     rod encoder A/B: PD3 (INT1) / PD5
 *   PWM: OCR0 (OC0, PB3)                   direction: PC0 INA, PC1 INB */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "avr_extint.h"
#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_irq.h"

#define OCR0_ADDR 0x5C            /* I/O 0x3C + 0x20 */
#define PORTC_ADDR 0x35          /* I/O 0x15 + 0x20 */
/* Edges of one encoder at least this far apart: 13.6 us at 14.7456 MHz, 73.7 k quarter steps
 * a second (cart 4.0 m/s, rod 129 rad/s); both encoders' interrupts fit in the gap. */
#define EDGE_GAP_CYCLES 200
#define RING 4096

typedef struct {
    avr_t *avr;
    avr_irq_t *uart_in;
    avr_irq_t *pin[2][2];         /* [encoder][A, B] */
    int64_t pos[2], target[2];    /* quarter steps */
    uint64_t next_edge[2];
    uint64_t byte_cycles, next_rx;
    uint8_t rx[RING];             /* to the AVR */
    int rx_head, rx_tail;
    uint8_t tx[RING];             /* from the AVR */
    uint64_t tx_cycle[RING];
    int tx_head, tx_tail;
} fwsim;

static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    fwsim *s = param;
    int next = (s->tx_head + 1) % RING;
    if (next == s->tx_tail)
        return;                   /* nobody reads: the byte is lost, as on a real line */
    s->tx[s->tx_head] = (uint8_t)value;
    s->tx_cycle[s->tx_head] = s->avr->cycle;
    s->tx_head = next;
}

/* Pin levels (A, B) of quarter-step position p: 00 -> 10 -> 11 -> 01 counts up. */
static void levels(int64_t p, int *a, int *b)
{
    static const int A[4] = {0, 1, 1, 0}, B[4] = {0, 0, 1, 1};
    int phase = (int)(((p % 4) + 4) % 4);
    *a = A[phase];
    *b = B[phase];
}

static void set_pins(fwsim *s, int which)
{
    int a, b;
    levels(s->pos[which], &a, &b);
    avr_raise_irq(s->pin[which][1], (uint32_t)b);
    avr_raise_irq(s->pin[which][0], (uint32_t)a);
}

fwsim *fwsim_new(const char *elf_path, uint32_t frequency, uint32_t baud)
{
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(elf_path, &fw) != 0)
        return NULL;
    avr_t *avr = avr_make_mcu_by_name("atmega16");
    if (!avr)
        return NULL;
    avr_init(avr);
    avr->log = 0;
    avr_load_firmware(avr, &fw);
    avr->frequency = frequency;
    fwsim *s = calloc(1, sizeof *s);
    s->avr = avr;
    s->byte_cycles = (uint64_t)frequency * 10 / baud;
    s->uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            on_uart_out, s);
    /* simavr polls a low INT pin while its mode reads "low level" (as at reset) and keeps
     * raising the interrupt after the firmware picks "any edge": turn that polling off. */
    avr_extint_set_strict_lvl_trig(avr, 0, 0);
    avr_extint_set_strict_lvl_trig(avr, 1, 0);
    static const int pins[2][2] = {{2, 4}, {3, 5}};
    for (int e = 0; e < 2; e++) {
        for (int k = 0; k < 2; k++) {
            s->pin[e][k] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), pins[e][k]);
            avr_raise_irq(s->pin[e][k], 1);   /* an IRQ ignores a raise to its own value: */
        }                                     /* drive each pin high, then to its level */
        set_pins(s, e);
    }
    return s;
}

void fwsim_free(fwsim *s)
{
    if (!s)
        return;
    avr_terminate(s->avr);
    free(s);
}

uint64_t fwsim_cycles(fwsim *s) { return s->avr->cycle; }

void fwsim_reset(fwsim *s)
{
    avr_reset(s->avr);
    s->rx_head = s->rx_tail = 0;
}

void fwsim_uart_write(fwsim *s, const uint8_t *data, int n)
{
    for (int i = 0; i < n; i++) {
        int next = (s->rx_head + 1) % RING;
        if (next == s->rx_tail)
            return;
        s->rx[s->rx_head] = data[i];
        s->rx_head = next;
    }
}

int fwsim_uart_read(fwsim *s, uint8_t *out, uint64_t *cycles, int max)
{
    int n = 0;
    while (s->tx_tail != s->tx_head && n < max) {
        out[n] = s->tx[s->tx_tail];
        cycles[n] = s->tx_cycle[s->tx_tail];
        s->tx_tail = (s->tx_tail + 1) % RING;
        n++;
    }
    return n;
}

void fwsim_set_encoder(fwsim *s, int which, int64_t quarter_steps)
{
    s->target[which] = quarter_steps;
}

int64_t fwsim_encoder(fwsim *s, int which) { return s->pos[which]; }

/* The signed duty the pins drive: OCR0, with the sign of INA/INB (both low: 0, braked). */
int fwsim_motor(fwsim *s)
{
    uint8_t c = s->avr->data[PORTC_ADDR], ocr = s->avr->data[OCR0_ADDR];
    int ina = c & 1, inb = (c >> 1) & 1;
    if (ina && !inb)
        return ocr;
    if (inb && !ina)
        return -(int)ocr;
    return 0;
}

uint8_t fwsim_portc(fwsim *s) { return s->avr->data[PORTC_ADDR]; }

/* A byte of the AVR's data space (SRAM from 0x60), for the harness's event trace. */
uint8_t fwsim_peek(fwsim *s, uint16_t addr) { return s->avr->data[addr]; }

/* Run to ``cycle``: feed RX bytes at the line rate, walk the encoders one edge at a time.
 * Returns 0, or the simavr state if the core stopped (crashed). */
int fwsim_run_to(fwsim *s, uint64_t cycle)
{
    avr_t *avr = s->avr;
    while (avr->cycle < cycle) {
        if (s->rx_tail != s->rx_head && avr->cycle >= s->next_rx) {
            avr_raise_irq(s->uart_in, s->rx[s->rx_tail]);
            s->rx_tail = (s->rx_tail + 1) % RING;
            s->next_rx = avr->cycle + s->byte_cycles;
        }
        for (int e = 0; e < 2; e++) {
            if (s->pos[e] != s->target[e] && avr->cycle >= s->next_edge[e]) {
                s->pos[e] += s->pos[e] < s->target[e] ? 1 : -1;
                set_pins(s, e);
                s->next_edge[e] = avr->cycle + EDGE_GAP_CYCLES;
            }
        }
        int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed)
            return state;
    }
    return 0;
}
