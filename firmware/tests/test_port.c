/*
 * test_port.c -- the dsPIC30F6014 port on the host, against the stub registers of hal/xc.h:
 * bytes "received" by UART1 go through the receive interrupt, the ring buffer and the main loop
 * into the core; Timer2 interrupts tick it; the output-compare registers get the servo pulses;
 * status frames leave through the transmit interrupt.
 */
#include <stdio.h>
#include <string.h>
#include <xc.h>

#include "app.h"
#include "hal.h"

static int passed, failed;
#define CHECK(cond, ...)                                             \
    do {                                                             \
        if (cond) {                                                  \
            passed++;                                                \
        } else {                                                     \
            failed++;                                                \
            printf("FAIL %s:%d: %s: ", __FILE__, __LINE__, #cond);   \
            printf(__VA_ARGS__);                                     \
            printf("\n");                                            \
        }                                                            \
    } while (0)

static fc_core core;

static void tick(int n)
{
    while (n-- > 0) {
        IFS0bits.T2IF = 1;
        _T2Interrupt();
        app_step(&core);
        while (IEC0bits.U1TXIE) {
            _U1TXInterrupt();
        }
    }
}

static void receive(const uint8_t *data, size_t n)
{
    fish_stub_uart_inject(data, (unsigned)n);
    _U1RXInterrupt();
}

int main(void)
{
    fc_command k;
    uint8_t wire[FC_MAX_WIRE_LEN], tx[4096];
    size_t n;
    unsigned got, frames = 0, i;
    uint16_t neutral_counts;

    CHECK(app_init(&core) == 0, "core ready with robot_limits.h");
    CHECK(FISH_U1BRG == 191 && FISH_PR2 == 9215, "UART divisor %u, PR2 %u", FISH_U1BRG, FISH_PR2);
    CHECK(hal_pulse_counts(1500u * 16u) == 691, "1500 us = %u counts", hal_pulse_counts(1500u * 16u));
    neutral_counts = OC1RS;
    CHECK(OC1RS == 691 && OC2RS == 691 && OC1CON == 6 && OC2CON == 6, "PWM at neutral after init");

    memset(&k, 0, sizeof k);
    k.type = FC_TYPE_COMMAND;
    k.epoch = 77;
    k.seq = 1;
    k.amp_right = 5236; /* 30 deg */
    k.amp_left = 1745;  /* 10 deg */
    k.zeta = 20000;
    k.bias = 7854;
    k.period = 1000;
    n = fc_encode_command(&k, wire, sizeof wire);
    receive(wire, n);
    app_step(&core);
    CHECK(core.stats.accepted == 1 && core.fin_state == FC_FIN_BEATING, "command through the UART ring");
    tick(25); /* 0.5 s */
    CHECK(OC1RS != neutral_counts && OC2RS != neutral_counts, "servos driven: %u %u", OC1RS, OC2RS);
    CHECK(OC1RS == hal_pulse_counts(fc_core_pulse_q4(&core, 0)), "OC1RS from the core's pulse");
    tick(75); /* 2 s in all: the watchdog tripped at 1.5 s */
    CHECK(core.fin_state == FC_FIN_WATCHDOG, "watchdog through the timer interrupt");
    tick(25);
    CHECK(OC1RS == neutral_counts && OC2RS == neutral_counts, "back at neutral: %u %u", OC1RS, OC2RS);
    got = fish_stub_uart_take(tx, sizeof tx);
    for (i = 0; i < got; i++) {
        frames += tx[i] == 0 && i > 0 && tx[i - 1] != 0; /* a trailing delimiter */
    }
    CHECK(frames >= 10 && frames <= 11, "status frames at 4 Hz over 2.5 s: %u", frames);
    /* ring overflow: more than FISH_RX_RING bytes before the main loop runs */
    {
        uint8_t flood[300];
        memset(flood, 0x55, sizeof flood);
        receive(flood, sizeof flood);
        CHECK(hal_rx_overruns() == sizeof flood - (FISH_RX_RING - 1u), "overruns %u", hal_rx_overruns());
        app_step(&core);
        k.seq = 2;
        n = fc_encode_command(&k, wire, sizeof wire);
        receive(wire, n);
        app_step(&core);
        CHECK(core.stats.accepted == 2, "the next frame after a flood decoded");
    }
    printf("%d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
