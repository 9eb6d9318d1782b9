/*
 * hal/xc.h -- host stand-in for XC16's <xc.h> on the dsPIC30F6014.
 *
 * Only the special function registers, bit fields and attributes that port/dspic30f6014 uses,
 * as plain variables (defined in hal/stub_sfr.c), so that the port compiles and its logic runs
 * on the host: a test writes U1RXREG and calls the interrupt handlers directly. On the target
 * the include path does not contain this folder and XC16's own <xc.h> (p30F6014.h) is used;
 * the names and bit positions here follow that header (dsPIC30F family reference manual).
 */
#ifndef FISH_HAL_XC_STUB_H
#define FISH_HAL_XC_STUB_H

#include <stdint.h>

#define FISH_HOST_STUB 1

/* configuration-bit macros: a harmless declaration on the host (the arguments, XC16's
 * constants, are not evaluated) */
#define _FOSC(x) extern int fish_stub_config_fosc
#define _FWDT(x) extern int fish_stub_config_fwdt
#define _FBORPOR(x) extern int fish_stub_config_fborpor
#define ClrWdt() ((void)0)
#define Nop() ((void)0)

typedef struct {
    unsigned INT0IF : 1, IC1IF : 1, OC1IF : 1, T1IF : 1, IC2IF : 1, OC2IF : 1, T2IF : 1, T3IF : 1;
    unsigned SPI1IF : 1, U1RXIF : 1, U1TXIF : 1, ADIF : 1, NVMIF : 1, SI2CIF : 1, MI2CIF : 1, CNIF : 1;
} fish_ifs0_bits;
typedef struct {
    unsigned INT0IE : 1, IC1IE : 1, OC1IE : 1, T1IE : 1, IC2IE : 1, OC2IE : 1, T2IE : 1, T3IE : 1;
    unsigned SPI1IE : 1, U1RXIE : 1, U1TXIE : 1, ADIE : 1, NVMIE : 1, SI2CIE : 1, MI2CIE : 1, CNIE : 1;
} fish_iec0_bits;

extern volatile fish_ifs0_bits IFS0bits;
extern volatile fish_iec0_bits IEC0bits;
extern volatile uint16_t U1MODE, U1STA, U1BRG, U1RXREG, U1TXREG;
extern volatile uint16_t T2CON, TMR2, PR2;
extern volatile uint16_t OC1CON, OC1R, OC1RS, OC2CON, OC2R, OC2RS;
extern volatile uint16_t TRISD, IPC2;
extern volatile uint16_t SR;


/* The UART data registers are FIFOs on the chip: reading U1RXREG pops a byte (and clears
 * URXDA when the FIFO empties), writing U1TXREG pushes one. The port accesses them through
 * these two functions on the host (the stub's FIFOs, hal/stub_sfr.c). */
uint16_t fish_stub_u1rxreg_read(void);
void fish_stub_u1txreg_write(uint16_t value);
/* Test helpers: queue bytes as received by the UART (sets URXDA and U1RXIF); take what the
 * port transmitted. */
void fish_stub_uart_inject(const uint8_t *data, unsigned len);
unsigned fish_stub_uart_take(uint8_t *out, unsigned cap);

#endif
