/* hal/stub_sfr.c -- the host's special function registers (see hal/xc.h). */
#include "xc.h"

volatile fish_ifs0_bits IFS0bits;
volatile fish_iec0_bits IEC0bits;
volatile uint16_t U1MODE, U1STA, U1BRG, U1RXREG, U1TXREG;
volatile uint16_t T2CON, TMR2, PR2;
volatile uint16_t OC1CON, OC1R, OC1RS, OC2CON, OC2R, OC2RS;
volatile uint16_t TRISD, IPC2;
volatile uint16_t SR;

#define STUB_FIFO 4096u
static uint8_t rx_fifo[STUB_FIFO], tx_fifo[STUB_FIFO];
static unsigned rx_head, rx_tail, tx_len;

uint16_t fish_stub_u1rxreg_read(void)
{
    uint16_t b = 0;
    if (rx_tail != rx_head) {
        b = rx_fifo[rx_tail];
        rx_tail = (rx_tail + 1u) % STUB_FIFO;
    }
    if (rx_tail == rx_head) {
        U1STA = (uint16_t)(U1STA & ~0x0001u); /* URXDA */
    }
    U1RXREG = b;
    return b;
}

void fish_stub_u1txreg_write(uint16_t value)
{
    U1TXREG = value;
    if (tx_len < STUB_FIFO) {
        tx_fifo[tx_len++] = (uint8_t)value;
    }
}

void fish_stub_uart_inject(const uint8_t *data, unsigned len)
{
    unsigned i;
    for (i = 0; i < len; i++) {
        unsigned next = (rx_head + 1u) % STUB_FIFO;
        if (next == rx_tail) {
            break;
        }
        rx_fifo[rx_head] = data[i];
        rx_head = next;
    }
    if (rx_head != rx_tail) {
        U1STA = (uint16_t)(U1STA | 0x0001u);
        IFS0bits.U1RXIF = 1;
    }
}

unsigned fish_stub_uart_take(uint8_t *out, unsigned cap)
{
    unsigned n = tx_len < cap ? tx_len : cap, i;
    for (i = 0; i < n; i++) {
        out[i] = tx_fifo[i];
    }
    for (i = n; i < tx_len; i++) {
        tx_fifo[i - n] = tx_fifo[i];
    }
    tx_len -= n;
    return n;
}
