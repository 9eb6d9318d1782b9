/* hal.c -- see hal.h. Compiles with XC16 for the dsPIC30F6014 and, against firmware/hal/xc.h,
 * on the host (tests drive the interrupt handlers directly). */
#include <xc.h>

#include "hal.h"

#define U1STA_URXDA 0x0001u
#define U1STA_OERR 0x0002u
#define U1STA_UTXBF 0x0200u
#define U1STA_UTXEN 0x0400u
#define U1MODE_UARTEN 0x8000u
#define T2CON_TON 0x8000u
#define T2CON_TCKPS_64 0x0020u /* TCKPS = 0b10 */
#define OCxCON_PWM 0x0006u     /* OCM = 0b110: PWM, fault pin disabled, Timer2 */

#ifdef FISH_HOST_STUB
#define U1RX_READ() fish_stub_u1rxreg_read()
#define U1TX_WRITE(b) fish_stub_u1txreg_write(b)
#else
#define U1RX_READ() U1RXREG
#define U1TX_WRITE(b) (U1TXREG = (b))
#endif

static volatile uint8_t rx_ring[FISH_RX_RING];
static volatile uint8_t rx_head, rx_tail; /* head: written by the ISR only; tail: main loop only */
static volatile uint16_t rx_overruns;
static volatile uint8_t tx_ring[FISH_TX_RING];
static volatile uint8_t tx_head, tx_tail; /* head: main loop only; tail: ISR only */
static volatile uint16_t ticks;

void hal_init(void)
{
    rx_head = rx_tail = 0;
    tx_head = tx_tail = 0;
    rx_overruns = 0;
    ticks = 0;
    /* servo pins RD0 (OC1) and RD1 (OC2) as outputs */
    TRISD = (uint16_t)(TRISD & ~0x0003u);
    /* UART1: 9600 8N1 */
    U1BRG = FISH_U1BRG;
    U1MODE = U1MODE_UARTEN;
    U1STA = U1STA_UTXEN;
    IFS0bits.U1RXIF = 0;
    IFS0bits.U1TXIF = 0;
    IEC0bits.U1RXIE = 1;
    /* Timer2: Fcy/64, 20 ms period */
    T2CON = 0;
    TMR2 = 0;
    PR2 = FISH_PR2;
    IFS0bits.T2IF = 0;
    IEC0bits.T2IE = 1;
    /* OC1, OC2: PWM on Timer2, fins at neutral until the core says otherwise */
    OC1R = OC1RS = hal_pulse_counts(1500u * 16u);
    OC2R = OC2RS = hal_pulse_counts(1500u * 16u);
    OC1CON = OCxCON_PWM;
    OC2CON = OCxCON_PWM;
    T2CON = T2CON_TCKPS_64 | T2CON_TON;
}

void FISH_ISR _U1RXInterrupt(void)
{
    IFS0bits.U1RXIF = 0;
    while (U1STA & U1STA_URXDA) {
        uint8_t b = (uint8_t)U1RX_READ();
        uint8_t next = (uint8_t)((rx_head + 1u) & (FISH_RX_RING - 1u));
        if (next != rx_tail) {
            rx_ring[rx_head] = b;
            rx_head = next;
        } else {
            rx_overruns++;
        }
    }
    if (U1STA & U1STA_OERR) {
        U1STA = (uint16_t)(U1STA & ~U1STA_OERR); /* clearing OERR resets the FIFO */
        rx_overruns++;
    }
}

void FISH_ISR _U1TXInterrupt(void)
{
    IFS0bits.U1TXIF = 0;
    while (!(U1STA & U1STA_UTXBF) && tx_tail != tx_head) {
        U1TX_WRITE(tx_ring[tx_tail]);
        tx_tail = (uint8_t)((tx_tail + 1u) & (FISH_TX_RING - 1u));
    }
    if (tx_tail == tx_head) {
        IEC0bits.U1TXIE = 0;
    }
}

void FISH_ISR _T2Interrupt(void)
{
    IFS0bits.T2IF = 0;
    if (ticks != 0xFFFFu) {
        ticks++;
    }
}

int hal_rx_pop(uint8_t *byte)
{
    if (rx_tail == rx_head) {
        return 0;
    }
    *byte = rx_ring[rx_tail];
    rx_tail = (uint8_t)((rx_tail + 1u) & (FISH_RX_RING - 1u));
    return 1;
}

uint16_t hal_rx_overruns(void)
{
    return rx_overruns;
}

size_t hal_uart_write(const uint8_t *data, size_t len)
{
    size_t i;
    for (i = 0; i < len; i++) {
        uint8_t next = (uint8_t)((tx_head + 1u) & (FISH_TX_RING - 1u));
        if (next == tx_tail) {
            break;
        }
        tx_ring[tx_head] = data[i];
        tx_head = next;
    }
    IEC0bits.U1TXIE = 1;
    IFS0bits.U1TXIF = 1; /* start: the handler fills the transmit FIFO */
    return i;
}

uint16_t hal_take_ticks(void)
{
    uint16_t n;
    IEC0bits.T2IE = 0; /* read and clear without losing a tick */
    n = ticks;
    ticks = 0;
    IEC0bits.T2IE = 1;
    return n;
}

uint16_t hal_pulse_counts(uint16_t pulse_q4)
{
    /* counts = pulse_us * Fcy / 64 / 1e6 = pulse_q4 * (Fcy / 6400) / 160000 */
    return (uint16_t)(((uint32_t)pulse_q4 * (FISH_FCY / 6400ul) + 80000ul) / 160000ul);
}

void hal_pwm_set(int side, uint16_t pulse_q4)
{
    uint16_t counts = hal_pulse_counts(pulse_q4);
    if (side == 0) {
        OC1RS = counts; /* takes effect at the next period */
    } else {
        OC2RS = counts;
    }
}

uint16_t hal_supply_mv(void)
{
    /* The paper's board has no documented battery monitor. With a divider on an analog pin,
     * read ADC12 here and return millivolts. */
    return 0xFFFFu;
}
