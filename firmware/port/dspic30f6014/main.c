/* main.c -- dsPIC30F6014 entry point (XC16). Build and flash: firmware/README.md. */
#include <xc.h>

#include "app.h"

/* Configuration bits: XT crystal with the x16 PLL, fail-safe clock monitor off; the hardware
 * watchdog timer on (~2 s: WDTPSA 1:64, WDTPSB 1:16 of the 2 ms LPRC period), cleared by the
 * main loop, so a hung loop resets the chip and the fins restart at neutral; brown-out reset
 * at 2.7 V, 64 ms power-up timer, MCLR enabled. */
_FOSC(CSW_FSCM_OFF & XT_PLL16);
_FWDT(WDT_ON & WDTPSA_64 & WDTPSB_16);
_FBORPOR(PBOR_ON & BORV_27 & PWRT_64 & MCLR_EN);

static fc_core core;

int main(void)
{
    if (app_init(&core) != 0) {
        for (;;) { /* limits rejected: hold the fins at neutral (hal_init), obey nothing */
            ClrWdt();
        }
    }
    for (;;) {
        app_step(&core);
        ClrWdt();
    }
    return 0;
}
