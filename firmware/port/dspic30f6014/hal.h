/*
 * hal.h -- the dsPIC30F6014's peripherals as the robot uses them (XC16 conventions):
 *
 * - UART1 at 9600 baud 8N1 to the XBee (transparent mode): the receive interrupt puts every
 *   byte into a ring buffer, the main loop takes them out; transmission (status frames) through
 *   a second ring buffer drained by the transmit interrupt;
 * - Timer2 at Fcy/64 with a 20 ms period: the 50 Hz servo frame and the core's time tick
 *   (its interrupt counts ticks, the main loop runs fc_core_tick once per tick);
 * - OC1 (RD0, right fin) and OC2 (RD1, left fin) in PWM mode on Timer2: the servo pulses.
 *
 * FCY is the instruction clock: a 7.3728 MHz crystal with the x16 PLL gives Fosc = 117.96 MHz
 * and Fcy = Fosc/4 = 29.4912 MIPS (the part's maximum is 30 MIPS). Change FISH_FCY for another
 * crystal; it must be a multiple of 6400 Hz (exact PWM period and pulse arithmetic).
 */
#ifndef FISH_HAL_H
#define FISH_HAL_H

#include <stddef.h>
#include <stdint.h>

#ifndef FISH_FCY
#define FISH_FCY 29491200ul
#endif
#define FISH_BAUD 9600ul
#define FISH_T2_PRESCALE 64ul
#define FISH_PWM_HZ 50ul

#if (FISH_FCY % 6400ul) != 0
#error "FISH_FCY must be a multiple of 6400 Hz"
#endif

#define FISH_U1BRG ((uint16_t)(FISH_FCY / (16ul * FISH_BAUD) - 1ul))
#define FISH_PR2 ((uint16_t)(FISH_FCY / FISH_T2_PRESCALE / FISH_PWM_HZ - 1ul))

#define FISH_RX_RING 128u /* power of two */
#define FISH_TX_RING 256u /* power of two; a status and a limits frame are 99 bytes at most */

/* XC16 interrupt attribute (nothing with the host's stub headers) */
#ifdef FISH_HOST_STUB
#define FISH_ISR
#else
#define FISH_ISR __attribute__((__interrupt__, no_auto_psv))
#endif

void hal_init(void);
/* Pop one received byte; returns 0 when the ring is empty. */
int hal_rx_pop(uint8_t *byte);
/* Bytes dropped because the receive ring or the UART FIFO overflowed. */
uint16_t hal_rx_overruns(void);
/* Queue bytes for transmission; returns how many fitted (the rest is dropped). */
size_t hal_uart_write(const uint8_t *data, size_t len);
/* Number of 20 ms ticks since the last call (and reset it). */
uint16_t hal_take_ticks(void);
/* Set the pulse of servo 0 (right) or 1 (left), in 1/16 us. */
void hal_pwm_set(int side, uint16_t pulse_q4);
/* Timer2 counts for a pulse of pulse_q4 / 16 us. */
uint16_t hal_pulse_counts(uint16_t pulse_q4);
/* Supply voltage in mV, 0xFFFF when the board does not measure it (the paper's does not say). */
uint16_t hal_supply_mv(void);

void _U1RXInterrupt(void);
void _U1TXInterrupt(void);
void _T2Interrupt(void);

#endif
