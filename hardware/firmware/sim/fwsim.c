/* The firmware in the loop: the rig's ELF on simavr's ATmega16, with the rig's wiring.
 * A small C library for hardware/emulator/avr.py (ctypes). The caller owns the clock and the physics:
 * it runs the AVR to a cycle, queues bytes for its RX line (fed at the line rate), collects
 * the bytes it sends (each with the cycle it was sent), sets where each encoder should be (in
 * quarter steps of its quadrature cycle; the harness walks the pins there, one edge at a
 * time), and reads the motor's PWM duty and direction pins back.
 *   cart encoder A/B: PD2 (INT0) / PD4     rod encoder A/B: PD3 (INT1) / PD5
 *   PWM: OC2 (PD7, Timer2)                  direction: PC0 INA, PC1 INB
 *   driver fault lines DIAGA/ENA, DIAGB/ENB: PC4, PC5 (pulled up: high unless a fault)
 * For the conformance tests it can also: record every change of the bridge's three inputs
 * (INA, INB, the PWM pin) with its cycle, put a line error (framing error, overrun) on a
 * received byte, glitch an encoder line, set the gap between encoder edges, and paint the
 * stack's SRAM so that its deepest use can be read back. */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "avr_extint.h"
#include "avr_ioport.h"
#include "avr_timer.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_irq.h"

#define OCR2_ADDR 0x43            /* I/O 0x23 + 0x20 */
#define TCCR2_ADDR 0x45           /* I/O 0x25 + 0x20 */
#define PORTC_ADDR 0x35           /* I/O 0x15 + 0x20 */
#define PORTD_ADDR 0x32           /* I/O 0x12 + 0x20 */
#define UCSRA_ADDR 0x2B           /* I/O 0x0B + 0x20 */
#define UCSRA_DOR 0x08
#define UCSRA_RXC 0x80
#define UDR_ADDR 0x2C              /* I/O 0x0C + 0x20 */
#define COM21 0x20
#define SRAM_START 0x60
#define SRAM_END 0x45F
#define STACK_PAINT 0xA5
#define TRACE 8192
/* Edges of one encoder at least this far apart: 13.6 us at 14.7456 MHz, 73.7 k quarter steps
 * a second (cart 4.0 m/s, rod 129 rad/s); both encoders' interrupts fit in the gap. */
#define EDGE_GAP_CYCLES 200
#define RING 4096
enum { LINE_OK = 0, LINE_FRAMING = 1, LINE_OVERRUN = 2 };

typedef struct {
    avr_t *avr;
    avr_irq_t *uart_in;
    avr_irq_t *pin[2][2];         /* [encoder][A, B] */
    avr_irq_t *pwm;               /* Timer2's compare output (OC2) */
    avr_irq_t *diag[2];           /* PC4, PC5 */
    int diag_level[2];
    int64_t pos[2], target[2];    /* quarter steps */
    uint64_t next_edge[2];
    uint64_t edge_gap;
    uint64_t byte_cycles, next_rx;
    uint8_t rx[RING];             /* to the AVR */
    uint8_t rx_line[RING];        /* LINE_* of each byte */
    int rx_head, rx_tail;
    uint8_t tx[RING];             /* from the AVR */
    uint64_t tx_cycle[RING];      /* when each byte is on the line, paced at the line rate */
    uint64_t tx_free;
    int tx_head, tx_tail;
    int glitch_which, glitch_channel; /* -1: none */
    uint64_t glitch_cycles, glitch_end;
    int tracing, bridge_last, trace_n;
    uint64_t trace_cycle[TRACE];
    uint8_t trace_bits[TRACE];    /* INA | INB << 1 | PWM pin << 2 */
    /* E3's latency: from each edge of an encoder's A to the first read of PIND after it */
    avr_io_read_t pind_read;      /* simavr's own handler of PIND, called through */
    void *pind_param;
    uint64_t a_edge[2];           /* the cycle of an A edge not read yet, or 0 */
    uint64_t latency_max, latency_n;
    /* T1's witness: when the last 0x00 the firmware read from UDR had set RXC */
    avr_io_read_t udr_read;       /* simavr's own handler of UDR, called through */
    void *udr_param;
    uint64_t rxc_rose, udr_last_read, delimiter_at;
    int rxc_was;
    uint64_t off_since, off_max;  /* interrupts off: since which cycle, the longest stretch */
    uint32_t off_pc, off_max_pc;  /* where each stretch began */
} fwsim;

#define PIND_IO 0x10

/* Every read of UDR by the firmware: when did a 0x00 become the firmware's to read? */
static uint8_t on_udr_read(struct avr_t *avr, avr_io_addr_t addr, void *param)
{
    fwsim *s = param;
    uint8_t v = s->udr_read(avr, addr, s->udr_param);
    if (v == 0)   /* in UDR since RXC rose, or since the byte before it left, if RXC stayed set */
        s->delimiter_at = s->rxc_rose > s->udr_last_read ? s->rxc_rose : s->udr_last_read;
    s->udr_last_read = avr->cycle;
    return v;
}

/* Every read of PIND by the firmware: the edges of A since the last read are decoded now. */
static uint8_t on_pind_read(struct avr_t *avr, avr_io_addr_t addr, void *param)
{
    fwsim *s = param;
    for (int e = 0; e < 2; e++) {
        if (s->a_edge[e]) {
            uint64_t late = avr->cycle - s->a_edge[e];
            if (late > s->latency_max)
                s->latency_max = late;
            s->latency_n++;
            s->a_edge[e] = 0;
        }
    }
    return s->pind_read ? s->pind_read(avr, addr, s->pind_param) : avr->data[addr];
}

static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    fwsim *s = param;
    int next = (s->tx_head + 1) % RING;
    if (next == s->tx_tail)
        return;                   /* nobody reads: the byte is lost, as on a real line */
    /* simavr's UART frees its data register faster than a 10-bit character takes at the line
     * rate; the bytes reach the PC no faster than the line carries them. */
    uint64_t on_line = s->avr->cycle > s->tx_free ? s->avr->cycle : s->tx_free;
    s->tx_free = on_line + s->byte_cycles;
    s->tx[s->tx_head] = (uint8_t)value;
    s->tx_cycle[s->tx_head] = on_line + s->byte_cycles;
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

/* The driver's fault lines at their levels (again after a reset, which clears the PIN latch). */
static void drive_diag(fwsim *s)
{
    for (int k = 0; k < 2; k++) {
        avr_raise_irq(s->diag[k], (uint32_t)!s->diag_level[k]);  /* an IRQ ignores a raise */
        avr_raise_irq(s->diag[k], (uint32_t)s->diag_level[k]);   /* to its own value */
    }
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
    s->edge_gap = EDGE_GAP_CYCLES;
    s->glitch_which = -1;
    s->bridge_last = -1;
    s->pwm = avr_io_getirq(avr, AVR_IOCTL_TIMER_GETIRQ('2'), TIMER_IRQ_OUT_COMP);
    for (int k = 0; k < 2; k++) {
        s->diag[k] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('C'), 4 + k);
        s->diag_level[k] = 1;          /* the pull-ups: no driver fault */
    }
    drive_diag(s);
    s->pind_read = avr->io[AVR_DATA_TO_IO(PIND_IO + 0x20)].r.c;
    s->pind_param = avr->io[AVR_DATA_TO_IO(PIND_IO + 0x20)].r.param;
    avr->io[AVR_DATA_TO_IO(PIND_IO + 0x20)].r.c = on_pind_read;  /* simavr refuses a second */
    avr->io[AVR_DATA_TO_IO(PIND_IO + 0x20)].r.param = s;         /* registration: chain it */
    s->udr_read = avr->io[AVR_DATA_TO_IO(UDR_ADDR)].r.c;
    s->udr_param = avr->io[AVR_DATA_TO_IO(UDR_ADDR)].r.param;
    avr->io[AVR_DATA_TO_IO(UDR_ADDR)].r.c = on_udr_read;
    avr->io[AVR_DATA_TO_IO(UDR_ADDR)].r.param = s;
    /* simavr's UART takes 11 bit times a character (it counts a parity bit even in 8N1) and
     * queues bytes that come faster: feed it at its own rate, so that each byte is the AVR's
     * one character time after it is raised, as on a line (10.9 % slower than 115200 8N1). */
    s->byte_cycles = (uint64_t)frequency * 11 / baud;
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

/* Paint the SRAM from ``from`` (the end of .bss) to RAMEND with 0xA5 before the AVR runs: the
 * lowest byte no longer 0xA5 is then the stack's deepest reach. */
void fwsim_paint_stack(fwsim *s, uint16_t from)
{
    if (from >= SRAM_START && from <= SRAM_END)
        memset(s->avr->data + from, STACK_PAINT, (size_t)(SRAM_END - from + 1));
}

/* Cycles a character takes on the harness's RX and TX lines. */
uint64_t fwsim_byte_cycles(fwsim *s) { return s->byte_cycles; }

void fwsim_reset(fwsim *s)
{
    avr_reset(s->avr);
    s->rx_head = s->rx_tail = 0;
    drive_diag(s);
}

/* Queue bytes for the AVR's RX line; ``line`` (LINE_*) applies to the first of them. */
void fwsim_uart_write_line(fwsim *s, const uint8_t *data, int n, int line)
{
    for (int i = 0; i < n; i++) {
        int next = (s->rx_head + 1) % RING;
        if (next == s->rx_tail)
            return;
        s->rx[s->rx_head] = data[i];
        s->rx_line[s->rx_head] = (uint8_t)(i == 0 ? line : LINE_OK);
        s->rx_head = next;
    }
}

void fwsim_uart_write(fwsim *s, const uint8_t *data, int n)
{
    fwsim_uart_write_line(s, data, n, LINE_OK);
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

/* The PWM input's level now: OC2 while Timer2's output is connected, else the PORTD7 latch. */
static int pwm_pin(fwsim *s)
{
    if (s->avr->data[TCCR2_ADDR] & COM21)
        return s->pwm->value ? 1 : 0;
    return (s->avr->data[PORTD_ADDR] >> 7) & 1;
}

static int bridge_bits(fwsim *s)
{
    uint8_t c = s->avr->data[PORTC_ADDR];
    return (c & 1) | (c & 2) | (pwm_pin(s) << 2);
}

/* The signed drive the bridge's inputs give, in 1/256 of the supply: with OC2 connected, the
 * pulse of OCR2 + 1 timer counts of 256 (fast PWM), signed by INA/INB; with OC2 off, 0 or 256
 * by the PORTD7 latch. INA = INB (brake) is 0. */
int fwsim_motor(fwsim *s)
{
    uint8_t c = s->avr->data[PORTC_ADDR];
    int ina = c & 1, inb = (c >> 1) & 1;
    int width = (s->avr->data[TCCR2_ADDR] & COM21) ? s->avr->data[OCR2_ADDR] + 1
                                                    : ((s->avr->data[PORTD_ADDR] >> 7) & 1) * 256;
    if (ina && !inb)
        return width;
    if (inb && !ina)
        return -width;
    return 0;
}

/* Record every change of (INA, INB, PWM pin) from now on (on != 0), or stop. */
void fwsim_trace_bridge(fwsim *s, int on)
{
    s->tracing = on;
    s->trace_n = 0;
    s->bridge_last = -1;
}

/* The recorded changes: up to ``max`` (cycle, bits) pairs; bits = INA | INB << 1 | PWM << 2. */
int fwsim_bridge_trace(fwsim *s, uint64_t *cycles, uint8_t *bits, int max)
{
    int n = s->trace_n < max ? s->trace_n : max;
    memcpy(cycles, s->trace_cycle, (size_t)n * sizeof *cycles);
    memcpy(bits, s->trace_bits, (size_t)n);
    return n;
}

/* The driver's fault lines: 1 high (pulled up, no fault), 0 pulled low by the driver. */
void fwsim_set_diag(fwsim *s, int a, int b)
{
    s->diag_level[0] = a != 0;
    s->diag_level[1] = b != 0;
    drive_diag(s);
}

/* The shortest time between two edges of one encoder, cycles. */
void fwsim_set_edge_gap(fwsim *s, uint64_t cycles) { s->edge_gap = cycles; }

/* The cycle at which the last 0x00 the firmware read had become its to read (RXC rose), for
 * T1: simavr moves a byte into UDR on its own schedule, not when the harness feeds it. */
uint64_t fwsim_delimiter_at(fwsim *s) { return s->delimiter_at; }

/* The longest stretch with interrupts off since the last call, in cycles, and the byte address
 * of the instruction before it; starts afresh. */
uint64_t fwsim_interrupts_off(fwsim *s, uint32_t *pc)
{
    uint64_t worst = s->off_max;
    *pc = s->off_max_pc;
    s->off_max = 0;
    return worst;
}

/* The longest time, in cycles, from an edge of an encoder's A to the firmware's read of PIND
 * that decodes it, over the edges read since the last call (and how many); starts afresh. */
uint64_t fwsim_edge_latency(fwsim *s, uint64_t *edges)
{
    uint64_t worst = s->latency_max;
    *edges = s->latency_n;
    s->latency_max = s->latency_n = 0;
    return worst;
}

/* A pulse of ``cycles`` on one channel (0 A, 1 B) of encoder ``which``, from now. */
void fwsim_glitch(fwsim *s, int which, int channel, uint64_t cycles)
{
    s->glitch_which = which;
    s->glitch_channel = channel;
    s->glitch_cycles = cycles;
    s->glitch_end = 0;
}

uint8_t fwsim_portc(fwsim *s) { return s->avr->data[PORTC_ADDR]; }

/* A byte of the AVR's data space (SRAM from 0x60), for the harness's event trace. */
uint8_t fwsim_peek(fwsim *s, uint16_t addr) { return s->avr->data[addr]; }

/* Bytes of the AVR's data space: written (a test's inputs) and read back. */
void fwsim_write(fwsim *s, uint16_t addr, const uint8_t *data, int n)
{
    memcpy(s->avr->data + addr, data, (size_t)n);
}

void fwsim_read(fwsim *s, uint16_t addr, uint8_t *out, int n)
{
    memcpy(out, s->avr->data + addr, (size_t)n);
}

/* Run to ``cycle``: feed RX bytes at the line rate, walk the encoders one edge at a time.
 * Returns 0, or the simavr state if the core stopped (crashed). */
int fwsim_run_to(fwsim *s, uint64_t cycle)
{
    avr_t *avr = s->avr;
    while (avr->cycle < cycle) {
        if (s->rx_tail != s->rx_head && avr->cycle >= s->next_rx) {
            int line = s->rx_line[s->rx_tail];
            uint32_t value = s->rx[s->rx_tail] | (line == LINE_FRAMING ? UART_INPUT_FE : 0);
            avr_raise_irq(s->uart_in, value);
            if (line == LINE_OVERRUN)
                avr->data[UCSRA_ADDR] |= UCSRA_DOR;  /* (simavr clears it as a byte arrives) */
            s->rx_tail = (s->rx_tail + 1) % RING;
            s->next_rx = avr->cycle + s->byte_cycles;
        }
        for (int e = 0; e < 2; e++) {
            if (s->pos[e] != s->target[e] && avr->cycle >= s->next_edge[e]) {
                int a_was, a_now, b;
                levels(s->pos[e], &a_was, &b);
                s->pos[e] += s->pos[e] < s->target[e] ? 1 : -1;
                set_pins(s, e);
                levels(s->pos[e], &a_now, &b);
                if (a_now != a_was && !s->a_edge[e])
                    s->a_edge[e] = avr->cycle ? avr->cycle : 1;
                s->next_edge[e] = avr->cycle + s->edge_gap;
            }
        }
        if (s->glitch_which >= 0) {
            int a, b, e = s->glitch_which;
            levels(s->pos[e], &a, &b);
            int level = s->glitch_channel ? b : a;
            if (!s->glitch_end) {
                s->glitch_end = avr->cycle + s->glitch_cycles;
                avr_raise_irq(s->pin[e][s->glitch_channel], (uint32_t)!level);
            } else if (avr->cycle >= s->glitch_end) {
                avr_raise_irq(s->pin[e][s->glitch_channel], (uint32_t)level);
                s->glitch_which = -1;
            }
        }
        uint32_t pc = avr->pc;
        int state = avr_run(avr);
        int rxc = (avr->data[UCSRA_ADDR] & UCSRA_RXC) != 0;
        if (rxc && !s->rxc_was)
            s->rxc_rose = avr->cycle;
        s->rxc_was = rxc;
        if (!avr->sreg[S_I]) {
            if (!s->off_since) {
                s->off_since = avr->cycle;
                s->off_pc = pc;
            } else if (avr->cycle - s->off_since > s->off_max) {
                s->off_max = avr->cycle - s->off_since;
                s->off_max_pc = s->off_pc;
            }
        } else {
            s->off_since = 0;
        }
        if (state == cpu_Done || state == cpu_Crashed)
            return state;
        if (s->tracing) {
            int bits = bridge_bits(s);
            if (bits != s->bridge_last && s->trace_n < TRACE) {
                s->trace_cycle[s->trace_n] = avr->cycle;
                s->trace_bits[s->trace_n++] = (uint8_t)bits;
                s->bridge_last = bits;
            }
        }
    }
    return 0;
}
