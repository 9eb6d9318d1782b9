/*
 * fuzz_decoder.c -- random-stream fuzz of the frame decoder and the robot core.
 *
 * Usage: fuzz_decoder [frames [seed]] (default 1200000 frames, seed 20261212), run twice: in the
 * plain mode, then in the authenticated mode (decoder and core with a test key, every intact
 * frame signed with it). Deterministic: the stream comes from a seeded splitmix64 generator.
 * Each step emits one of
 *   - an intact frame (command or stop, random fields, some outside the protocol bounds),
 *   - random garbage (any bytes, zeros included), a long run without delimiter,
 *   - a frame with 1-3 flipped bits, a truncated frame, a frame with a dropped or replaced
 *     byte, a frame without its trailing delimiter,
 *   - authenticated mode only: a forged frame (a random MAC under a valid CRC: a transmitter
 *     without the key), a frame signed with another key, a plain frame (no MAC), a frame whose
 *     MAC is cut short (CRC made valid again), and a replay of an earlier intact frame,
 * all fed one byte at a time to a decoder and to a robot core (ticked every 20 ms of stream).
 *
 * Checked: every intact frame is decoded, with its fields, at its trailing delimiter (an
 * intact frame whose values are outside the protocol bounds is counted invalid instead);
 * nothing else is decoded except corrupted frames that pass the CRC by chance (reported; with
 * CRC-16 about 2^-16 of the corrupted frames that survive COBS and the length check; in the
 * authenticated mode none at all: a chance acceptance needs the CRC and the 64-bit MAC); the
 * robot never obeys a command beyond its limits, obeys sequence numbers in order within an
 * epoch, and its servo angles stay finite and within the servo range. Run under
 * AddressSanitizer + UndefinedBehaviorSanitizer by `make sanitize`.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fishcore.h"

static uint64_t rng_state;

static uint64_t next64(void)
{
    uint64_t z = (rng_state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static uint32_t below(uint32_t n)
{
    return (uint32_t)(next64() % n);
}

static fc_decoder dec;
static fc_core core;
static fc_limits lim;
static int auth_mode;
static fc_mac_key key, other_key;
static unsigned long stream_bytes, tick_bytes;
static unsigned long decoded_unexpected, recovered, obeyed, intact, intact_invalid, corrupted, failures;
static unsigned long forged, decoded_forged, obeyed_forged;
static int last_obeyed_valid;
static uint32_t last_epoch;
static uint16_t last_seq;
static fc_command recent[2]; /* the frames of the last two steps */

static void fail(const char *what)
{
    failures++;
    if (failures <= 20) {
        printf("FAIL: %s\n", what);
    }
}

static void check_obeyed(const fc_command *k)
{
    uint16_t amp = k->amp_right > k->amp_left ? k->amp_right : k->amp_left;
    obeyed++;
    if (k->type == FC_TYPE_COMMAND
        && (amp > lim.amp_max || k->zeta < lim.zeta_min || k->zeta > lim.zeta_max || k->bias < lim.bias_min
            || k->bias > lim.bias_max || k->period < lim.period_min || k->period > lim.period_max)) {
        fail("obeyed a command beyond the limits");
    }
    if (last_obeyed_valid && k->epoch == last_epoch) {
        uint16_t d = (uint16_t)(k->seq - last_seq);
        if (d == 0 || d >= 0x8000u) {
            fail("obeyed an old sequence number");
        }
    }
    last_obeyed_valid = 1;
    last_epoch = k->epoch;
    last_seq = k->seq;
}

/* push one byte to both; returns 1 when the decoder completed a frame (fills *got) */
static int push(uint8_t b, fc_command *got)
{
    fc_command k;
    uint32_t rejected = core.stats.rejected;
    int hit = fc_decoder_push(&dec, b, got);
    if (fc_core_push(&core, b, &k)) {
        check_obeyed(&k);
    } else if (core.stats.rejected != rejected) { /* in order, beyond the limits: numbering moves on */
        last_obeyed_valid = 1;
        last_epoch = core.epoch;
        last_seq = core.last_seq;
    }
    stream_bytes++;
    if (++tick_bytes == 20) { /* ~20 bytes per 20 ms at 9600 baud */
        tick_bytes = 0;
        fc_core_tick(&core, 20000);
        if (fc_core_status_due(&core)) {
            uint8_t st[FC_STATUS_OUT_MAX];
            if (fc_core_status_frame(&core, st, sizeof st) == 0) {
                fail("status frame");
            }
        }
        {
            int s;
            for (s = 0; s < 2; s++) {
                float a = core.angle[s];
                if (!(a >= (float)lim.servo_min * 1e-4f - 2e-4f && a <= (float)lim.servo_max * 1e-4f + 2e-4f)) {
                    fail("servo angle outside the servo range");
                }
            }
        }
    }
    return hit;
}

static int same(const fc_command *a, const fc_command *b);

/* a frame decoded outside an intact frame: one of the last frames sent, its damage outside its
 * COBS bytes (a lost delimiter, a bit flipped twice), or a corrupted frame passing by chance */
static void unexpected(const fc_command *got)
{
    if (same(got, &recent[0]) || same(got, &recent[1])) {
        recovered++;
    } else {
        decoded_unexpected++;
    }
}

static void push_garbage(const uint8_t *p, size_t n)
{
    fc_command got;
    size_t i;
    for (i = 0; i < n; i++) {
        if (push(p[i], &got)) {
            unexpected(&got);
        }
    }
}

/* A frame no one without the key can make valid: nothing may be decoded or obeyed from it. */
static void push_forged(const uint8_t *p, size_t n)
{
    fc_command got;
    size_t i;
    for (i = 0; i < n; i++) {
        uint32_t before = core.stats.accepted;
        if (push(p[i], &got)) {
            if (i + 1 < n && (same(&got, &recent[0]) || same(&got, &recent[1]))) {
                recovered++; /* the leading delimiter ended an earlier, intact frame */
            } else {
                decoded_forged++;
                fail("a forged frame decoded");
            }
        }
        if (i + 1 == n && core.stats.accepted != before) {
            obeyed_forged++;
        }
    }
    forged++;
}

/* Re-seal raw[0..n) (header, payload and n_mac MAC bytes) with a valid CRC into a wire frame. */
static size_t reseal(uint8_t *raw, size_t n, uint8_t *w, size_t cap)
{
    uint16_t crc = fc_crc16(0xFFFFu, raw, n);
    size_t k;
    raw[n] = (uint8_t)(crc >> 8);
    raw[n + 1] = (uint8_t)crc;
    if (cap < n + 5) {
        return 0;
    }
    w[0] = 0;
    k = fc_cobs_encode(raw, n + 2, w + 1, cap - 2);
    w[k + 1] = 0;
    return k + 2;
}

static fc_command random_command(void)
{
    fc_command k;
    uint32_t r = below(100);
    memset(&k, 0, sizeof k);
    k.epoch = below(4) == 0 ? (uint32_t)next64() : 0xC0FFEE00u + below(3);
    k.seq = (uint16_t)below(65536);
    if (r < 15) {
        k.type = FC_TYPE_STOP;
        return k;
    }
    k.type = FC_TYPE_COMMAND;
    if (r < 85) { /* mostly plausible values, some beyond the robot's limits */
        k.amp_right = (uint16_t)below(7200);
        k.amp_left = (uint16_t)below(7200);
        k.zeta = (uint16_t)(2800 + below(32400));
        k.bias = below(8) ? 7854 : (uint16_t)(7000 + below(2000));
        k.period = below(8) ? 1000 : (uint16_t)(900 + below(200));
    } else { /* anything: often outside the protocol bounds */
        k.amp_right = (uint16_t)below(65536);
        k.amp_left = (uint16_t)below(65536);
        k.zeta = (uint16_t)below(65536);
        k.bias = (uint16_t)below(65536);
        k.period = (uint16_t)below(65536);
    }
    return k;
}

static int protocol_valid(const fc_command *k)
{
    uint16_t amp = k->amp_right > k->amp_left ? k->amp_right : k->amp_left;
    if (k->type == FC_TYPE_STOP) {
        return 1;
    }
    return amp <= FC_WIRE_AMP_MAX && k->zeta >= FC_WIRE_ZETA_MIN && k->zeta <= FC_WIRE_ZETA_MAX
           && k->bias >= FC_WIRE_BIAS_MIN && k->bias <= FC_WIRE_ANGLE_MAX && k->period >= FC_WIRE_PERIOD_MIN
           && k->period <= FC_WIRE_PERIOD_MAX && amp <= k->bias && (uint32_t)k->bias + amp <= FC_WIRE_ANGLE_MAX;
}

static int same(const fc_command *a, const fc_command *b)
{
    return a->epoch == b->epoch && a->seq == b->seq && a->type == b->type && a->amp_right == b->amp_right
           && a->amp_left == b->amp_left && a->zeta == b->zeta && a->bias == b->bias && a->period == b->period;
}

static void push_intact(const fc_command *k, const uint8_t *w, size_t n)
{
    fc_command got;
    size_t i;
    int valid = protocol_valid(k);
    uint32_t invalid_before = 0;
    for (i = 0; i < n; i++) {
        int hit;
        invalid_before = dec.stats.invalid;
        hit = push(w[i], &got);
        if (i + 1 < n) {
            if (hit) {
                unexpected(&got); /* the leading delimiter ended an earlier frame */
            }
        } else if (valid) {
            if (!hit || !same(&got, k)) {
                fail("intact frame not decoded");
            }
        } else if (hit || dec.stats.invalid != invalid_before + 1) {
            fail("intact frame outside the protocol bounds not counted invalid");
        }
    }
    intact++;
    intact_invalid += !valid;
}

static void run(unsigned long frames, unsigned long seed)
{
    unsigned long f;
    uint8_t w[FC_MAX_WIRE_LEN], g[300];
    rng_state = seed;
    stream_bytes = tick_bytes = 0;
    decoded_unexpected = recovered = obeyed = intact = intact_invalid = corrupted = 0;
    forged = decoded_forged = obeyed_forged = 0;
    last_obeyed_valid = 0;
    memset(recent, 0, sizeof recent);
    lim.amp_max = 6981;
    lim.zeta_min = 2857;
    lim.zeta_max = 35000;
    lim.bias_min = lim.bias_max = 7854;
    lim.period_min = lim.period_max = 1000;
    lim.servo_min = 0;
    lim.servo_max = 31416;
    lim.neutral = 7854;
    lim.watchdog_us = 1500000u;
    lim.status_period_us = FC_STATUS_PERIOD_US;
    fc_decoder_init(&dec);
    if (fc_core_init(&core, &lim) != 0) {
        fail("limits");
    }
    if (auth_mode) {
        uint8_t k[FC_KEY_LEN];
        unsigned i;
        for (i = 0; i < FC_KEY_LEN; i++) {
            k[i] = (uint8_t)i; /* the test key of test_vectors/key.txt */
        }
        fc_mac_key_init(&key, k, sizeof k);
        fc_decoder_set_key(&dec, k, sizeof k);
        fc_core_set_key(&core, k, sizeof k);
        k[0] ^= 0x80u;
        fc_mac_key_init(&other_key, k, sizeof k);
    } else {
        memset(&key, 0, sizeof key);
    }
    for (f = 0; f < frames; f++) {
        fc_command k = random_command();
        size_t n = fc_encode_command_mac(&k, auth_mode ? &key : NULL, w, sizeof w), i;
        uint32_t r = below(100);
        if (auth_mode && below(10) == 0) { /* an attack without the key (not a step of r) */
            uint8_t raw[FC_MAX_RAW_LEN + 2], fw[FC_MAX_WIRE_LEN];
            long len = fc_cobs_decode(w + 1, n - 2, raw, sizeof raw);
            size_t body = (size_t)len - FC_CRC_LEN - FC_MAC_LEN, m = 0;
            uint32_t kind = below(5);
            if (kind == 0) { /* a random MAC under a valid CRC */
                for (i = 0; i < FC_MAC_LEN; i++) {
                    raw[body + i] = (uint8_t)below(256);
                }
                m = reseal(raw, body + FC_MAC_LEN, fw, sizeof fw);
            } else if (kind == 1) { /* signed with another key */
                m = fc_encode_command_mac(&k, &other_key, fw, sizeof fw);
            } else if (kind == 2) { /* no MAC at all */
                m = fc_encode_command(&k, fw, sizeof fw);
            } else if (kind == 3) { /* the MAC cut short, the CRC made valid */
                m = reseal(raw, body + below(FC_MAC_LEN), fw, sizeof fw);
            } else { /* a header or payload bit flipped, the CRC made valid: only the MAC can tell */
                raw[below((uint32_t)body)] ^= (uint8_t)(1u << below(8));
                m = reseal(raw, body + FC_MAC_LEN, fw, sizeof fw);
            }
            push_forged(fw, m);
        }
        if (r < 55 || r >= 66) { /* the steps that send (part of) frame k */
            recent[1] = recent[0];
            recent[0] = k;
        }
        if (n == 0) {
            fail("encode");
            continue;
        }
        if (r < 55) {
            push_intact(&k, w, n);
        } else if (r < 63) { /* garbage */
            size_t len = below(80);
            for (i = 0; i < len; i++) {
                g[i] = below(4) == 0 ? 0 : (uint8_t)below(256);
            }
            push_garbage(g, len);
        } else if (r < 66) { /* a long run without delimiter */
            size_t len = 41 + below(250);
            for (i = 0; i < len; i++) {
                g[i] = (uint8_t)(1 + below(255));
            }
            push_garbage(g, len);
        } else if (r < 80) { /* 1-3 flipped bits anywhere, delimiters included */
            int bits = 1 + (int)below(3), b;
            for (b = 0; b < bits; b++) {
                uint32_t bit = below((uint32_t)(8 * n));
                w[bit / 8] ^= (uint8_t)(1u << (bit % 8));
            }
            push_garbage(w, n);
            corrupted++;
        } else if (r < 86) { /* truncated: the end cut off (the next frame's delimiter ends it) */
            push_garbage(w, 1 + below((uint32_t)(n - 1)));
            corrupted++;
        } else if (r < 92) { /* one byte dropped */
            size_t at = below((uint32_t)n);
            memmove(w + at, w + at + 1, n - at - 1);
            push_garbage(w, n - 1);
            corrupted++;
        } else if (r < 97) { /* one byte replaced */
            w[below((uint32_t)n)] = (uint8_t)below(256);
            push_garbage(w, n);
            corrupted++;
        } else { /* no trailing delimiter */
            push_garbage(w, n - 1);
            corrupted++;
        }
    }
    {
        fc_command got;
        push(0, &got); /* end the last frame */
    }
    printf("fuzz (%s mode): %lu frames (%lu intact, %lu of them outside the protocol bounds, %lu corrupted), "
           "%lu bytes\n",
           auth_mode ? "authenticated" : "plain", frames, intact, intact_invalid, corrupted, stream_bytes);
    printf("decoder: %lu frames, %lu crc errors, %lu malformed, %lu invalid; damaged frames recovered whole: "
           "%lu; corrupted frames accepted by chance: %lu\n",
           (unsigned long)dec.stats.frames, (unsigned long)dec.stats.crc_errors, (unsigned long)dec.stats.malformed,
           (unsigned long)dec.stats.invalid, recovered, decoded_unexpected);
    printf("robot: %lu obeyed, %lu rejected, %lu stale, %lu sessions, %lu watchdog trips\n", obeyed,
           (unsigned long)core.stats.rejected, (unsigned long)core.stats.stale, (unsigned long)core.stats.sessions,
           (unsigned long)core.stats.watchdog_trips);
    if (auth_mode) {
        printf("authentication: %lu forged, foreign-key, plain or cut frames, %lu decoded, %lu obeyed; %lu bad MAC, "
               "%lu missing MAC\n",
               forged, decoded_forged, obeyed_forged,
               (unsigned long)dec.stats.bad_mac, (unsigned long)dec.stats.missing_mac);
        /* with the MAC a chance acceptance needs the CRC and 64 bits: none may happen */
        if (decoded_unexpected != 0 || decoded_forged != 0 || obeyed_forged != 0) {
            fail("a frame without the key accepted");
        }
        if (forged < frames / 20) {
            fail("too few forged frames");
        }
    } else if ((double)decoded_unexpected > 4.0 + 4.0 * (double)dec.stats.crc_errors / 65536.0) {
        /* chance acceptances: each needs a corrupted frame that passes COBS, the length, version
         * and type checks and then the CRC (2^-16); allow four times the expectation */
        fail("too many corrupted frames accepted");
    }
    if (frames >= 1000000ul && intact < frames / 2) {
        fail("too few intact frames");
    }
}

int main(int argc, char **argv)
{
    unsigned long frames = argc > 1 ? strtoul(argv[1], NULL, 10) : 1200000ul;
    unsigned long seed = argc > 2 ? strtoul(argv[2], NULL, 10) : 20261212ul;
    auth_mode = 0;
    run(frames, seed);
    auth_mode = 1;
    run(frames, seed + 1u);
    printf("%lu passed, %lu failed\n", failures ? 0ul : 1ul, failures);
    return failures ? 1 : 0;
}
