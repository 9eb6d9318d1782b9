/*
 * test_port.c -- the dsPIC30F6014 port on the host, against the stub registers of hal/xc.h:
 * bytes "received" by UART1 go through the receive interrupt, the ring buffer and the main loop
 * into the core; Timer2 interrupts tick it; the output-compare registers get the servo pulses;
 * status frames leave through the transmit interrupt. Built with -DFISH_AUTHENTICATED (and a
 * robot_key.h on the include path, e.g. the test key) it checks the authenticated build: only
 * frames with the key's MAC are obeyed, the status frames carry one.
 */
#include <stdio.h>
#include <string.h>
#include <xc.h>

#include "app.h"
#include "hal.h"
#include "robot_limits.h"
#ifdef FISH_AUTHENTICATED
#include "robot_key.h"
#endif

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

static fc_mac_key key; /* set in the authenticated build */

static size_t encode(const fc_command *k, uint8_t *wire, size_t cap)
{
    return fc_encode_command_mac(k, &key, wire, cap);
}

/* Status frames (by type) among the frames in tx[0..n): *limits gets the limits frames. */
static unsigned count_status(const uint8_t *tx, size_t n, unsigned *limits, int *all_signed)
{
    size_t i = 0, start;
    unsigned statuses = 0;
    uint8_t raw[FC_MAX_RAW_LEN];
    *limits = 0;
    *all_signed = 1;
    while (i < n) {
        long len;
        while (i < n && tx[i] == 0) {
            i++;
        }
        start = i;
        while (i < n && tx[i] != 0) {
            i++;
        }
        if (i == start || i == n) {
            continue;
        }
        len = fc_cobs_decode(tx + start, i - start, raw, sizeof raw);
        if (len < (long)FC_HEADER_LEN || fc_crc16(0xFFFFu, raw, (size_t)len) != 0) {
            continue;
        }
        statuses += (raw[1] & ~FC_TYPE_AUTH) == FC_TYPE_STATUS;
        *limits += (raw[1] & ~FC_TYPE_AUTH) == FC_TYPE_LIMITS;
        *all_signed &= (raw[1] & FC_TYPE_AUTH) != 0;
    }
    return statuses;
}

int main(void)
{
    fc_command k;
    uint8_t wire[FC_MAX_WIRE_LEN], tx[4096];
    size_t n;
    unsigned got, frames, limits;
    int all_signed;
    uint16_t neutral_counts;
#ifdef FISH_AUTHENTICATED
    static const uint8_t key_bytes[FC_KEY_LEN] = FISH_LINK_KEY_INIT;
    CHECK(fc_mac_key_init(&key, key_bytes, sizeof key_bytes) == 0, "robot_key.h");
#endif

    CHECK(app_init(&core) == 0, "core ready with robot_limits.h");
    CHECK(core.fingerprint == FISH_ROBOT_FINGERPRINT, "the core's limits fingerprint is robot_limits.h's: %lx",
          (unsigned long)core.fingerprint);
    CHECK(core.dec.key.set == key.set, "authenticated build: %d", key.set);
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
#ifdef FISH_AUTHENTICATED
    n = fc_encode_command(&k, wire, sizeof wire); /* without the MAC: refused */
    receive(wire, n);
    app_step(&core);
    CHECK(core.stats.accepted == 0 && core.dec.stats.missing_mac == 1, "a plain frame refused");
#endif
    n = encode(&k, wire, sizeof wire);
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
    frames = count_status(tx, got, &limits, &all_signed);
    /* 4 Hz over 2.5 s, plus the one answering the new session at once; a limits frame at 1 Hz and
     * after that answer */
    CHECK(frames >= 11 && frames <= 12, "status frames over 2.5 s: %u", frames);
    CHECK(limits >= 3 && limits <= 5, "limits frames over 2.5 s: %u", limits);
    CHECK(all_signed == key.set, "every frame signed in the authenticated build");
    /* ring overflow: more than FISH_RX_RING bytes before the main loop runs */
    {
        uint8_t flood[300];
        memset(flood, 0x55, sizeof flood);
        receive(flood, sizeof flood);
        CHECK(hal_rx_overruns() == sizeof flood - (FISH_RX_RING - 1u), "overruns %u", hal_rx_overruns());
        app_step(&core);
        k.seq = 2;
        n = encode(&k, wire, sizeof wire);
        receive(wire, n);
        app_step(&core);
        CHECK(core.stats.accepted == 2, "the next frame after a flood decoded");
    }
    printf("%d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
