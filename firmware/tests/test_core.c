/*
 * test_core.c -- unit tests of the firmware core, and the shared test vectors
 * (firmware/test_vectors/, written by `python -m fishlab.hardware.firmware --write-vectors`).
 *
 * Usage: test_core <test_vectors directory>. Prints one line per failed check and, last,
 * "N passed, N failed"; exits 1 on any failure.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fishcore.h"

static int passed, failed;

#define CHECK(cond, ...)                                                                        \
    do {                                                                                        \
        if (cond) {                                                                             \
            passed++;                                                                           \
        } else {                                                                                \
            failed++;                                                                           \
            printf("FAIL %s:%d: %s: ", __FILE__, __LINE__, #cond);                              \
            printf(__VA_ARGS__);                                                                \
            printf("\n");                                                                       \
        }                                                                                       \
    } while (0)

static const char *vector_dir = "test_vectors";
static uint8_t test_key[FC_KEY_LEN]; /* test_vectors/key.txt */
static fc_mac_key test_mac_key;

/* ---- helpers ------------------------------------------------------------------------------ */
static size_t unhex(const char *s, uint8_t *out, size_t cap)
{
    size_t n = 0;
    if (strcmp(s, "-") == 0) {
        return 0;
    }
    while (s[0] && s[1] && n < cap) {
        unsigned v;
        if (sscanf(s, "%2x", &v) != 1) {
            break;
        }
        out[n++] = (uint8_t)v;
        s += 2;
    }
    return n;
}

static FILE *open_vectors(const char *name)
{
    char path[1024];
    FILE *f;
    snprintf(path, sizeof path, "%s/%s", vector_dir, name);
    f = fopen(path, "r");
    CHECK(f != NULL, "cannot open %s", path);
    return f;
}

/* next non-comment line into buf; 0 at the end */
static int next_line(FILE *f, char *buf, size_t cap)
{
    while (fgets(buf, (int)cap, f)) {
        size_t n = strlen(buf);
        while (n > 0 && (buf[n - 1] == '\n' || buf[n - 1] == '\r')) {
            buf[--n] = 0;
        }
        if (n == 0 || buf[0] == '#') {
            continue;
        }
        return 1;
    }
    return 0;
}

static fc_limits paper_limits(void)
{
    fc_limits l;
    l.amp_max = 6981;
    l.zeta_min = 2857;
    l.zeta_max = 35000;
    l.bias_min = l.bias_max = 7854;
    l.period_min = l.period_max = 1000;
    l.servo_min = 0;
    l.servo_max = 31416;
    l.neutral = 7854;
    l.watchdog_us = 1500000u;
    l.status_period_us = FC_STATUS_PERIOD_US;
    return l;
}

static fc_command command(uint32_t epoch, uint16_t seq, uint16_t ar, uint16_t al, uint16_t z)
{
    fc_command k;
    memset(&k, 0, sizeof k);
    k.type = FC_TYPE_COMMAND;
    k.epoch = epoch;
    k.seq = seq;
    k.amp_right = ar;
    k.amp_left = al;
    k.zeta = z;
    k.bias = 7854;
    k.period = 1000;
    return k;
}

static fc_command stop(uint32_t epoch, uint16_t seq)
{
    fc_command k;
    memset(&k, 0, sizeof k);
    k.type = FC_TYPE_STOP;
    k.epoch = epoch;
    k.seq = seq;
    return k;
}

static uint16_t get16(const uint8_t *p)
{
    return (uint16_t)(((unsigned)p[0] << 8) | p[1]);
}

static uint32_t get32(const uint8_t *p)
{
    return ((uint32_t)p[0] << 24) | ((uint32_t)p[1] << 16) | ((uint32_t)p[2] << 8) | (uint32_t)p[3];
}

/* Feed a frame to the core byte by byte; returns how many frames it obeyed. */
static int feed(fc_core *c, const uint8_t *data, size_t n, fc_command *last)
{
    int obeyed = 0;
    size_t i;
    for (i = 0; i < n; i++) {
        obeyed += fc_core_push(c, data[i], last);
    }
    return obeyed;
}

static int send(fc_core *c, fc_command k)
{
    uint8_t wire[FC_MAX_WIRE_LEN];
    size_t n = fc_encode_command(&k, wire, sizeof wire);
    return feed(c, wire, n, NULL);
}

static int send_signed(fc_core *c, fc_command k, const fc_mac_key *key)
{
    uint8_t wire[FC_MAX_WIRE_LEN];
    size_t n = fc_encode_command_mac(&k, key, wire, sizeof wire);
    return feed(c, wire, n, NULL);
}

static void read_test_key(void)
{
    char line[256];
    FILE *f = open_vectors("key.txt");
    size_t n = 0;
    if (!f) {
        return;
    }
    while (next_line(f, line, sizeof line)) {
        n = unhex(line, test_key, sizeof test_key);
    }
    fclose(f);
    CHECK(n == FC_KEY_LEN, "key.txt holds a %u-byte key (%zu)", FC_KEY_LEN, n);
    CHECK(fc_mac_key_init(&test_mac_key, test_key, sizeof test_key) == 0 && test_mac_key.set, "test key");
}

/* The frames of a wire byte string: each frame's raw bytes (COBS decoded) into raws[k]. */
static int split_frames(const uint8_t *w, size_t n, uint8_t raws[][FC_MAX_RAW_LEN], long *lens, int max)
{
    size_t i = 0, start;
    int k = 0;
    while (i < n && k < max) {
        while (i < n && w[i] == 0) {
            i++;
        }
        start = i;
        while (i < n && w[i] != 0) {
            i++;
        }
        if (i > start) {
            lens[k] = fc_cobs_decode(w + start, i - start, raws[k], FC_MAX_RAW_LEN);
            k++;
        }
    }
    return k;
}

static int same_command(const fc_command *a, const fc_command *b)
{
    return a->epoch == b->epoch && a->seq == b->seq && a->type == b->type && a->amp_right == b->amp_right
           && a->amp_left == b->amp_left && a->zeta == b->zeta && a->bias == b->bias && a->period == b->period;
}

/* ---- vectors ------------------------------------------------------------------------------ */
static void test_crc_vectors(void)
{
    static const uint8_t check[] = "123456789";
    char line[8192];
    uint8_t data[4096];
    int count = 0;
    FILE *f;
    CHECK(fc_crc16(0xFFFFu, check, 9) == 0x29B1u, "CRC-16/CCITT-FALSE check value");
    CHECK(fc_crc16(0xFFFFu, check, 4) == fc_crc16(fc_crc16(0xFFFFu, check, 2), check + 2, 2), "chaining");
    f = open_vectors("crc.txt");
    if (!f) {
        return;
    }
    while (next_line(f, line, sizeof line)) {
        char hex[8192];
        unsigned crc;
        size_t n;
        if (sscanf(line, "%8191s %x", hex, &crc) != 2) {
            CHECK(0, "bad line in crc.txt: %s", line);
            continue;
        }
        n = unhex(hex, data, sizeof data);
        CHECK(fc_crc16(0xFFFFu, data, n) == crc, "crc of %s", hex);
        count++;
    }
    fclose(f);
    CHECK(count >= 5, "crc.txt has %d vectors", count);
}

static void test_cobs_vectors(void)
{
    char line[8192], rawhex[4096], enchex[4096];
    uint8_t raw[2048], enc[2100], out[2100];
    int count = 0;
    FILE *f = open_vectors("cobs.txt");
    if (!f) {
        return;
    }
    while (next_line(f, line, sizeof line)) {
        size_t nr, ne, k;
        long nd;
        if (sscanf(line, "%4095s %4095s", rawhex, enchex) != 2) {
            CHECK(0, "bad line in cobs.txt: %.60s", line);
            continue;
        }
        nr = unhex(rawhex, raw, sizeof raw);
        ne = unhex(enchex, enc, sizeof enc);
        k = fc_cobs_encode(raw, nr, out, sizeof out);
        CHECK(k == ne && memcmp(out, enc, ne) == 0, "encode %zu bytes: got %zu, want %zu", nr, k, ne);
        CHECK(memchr(out, 0, k) == NULL, "encoded bytes contain no zero");
        nd = fc_cobs_decode(enc, ne, out, sizeof out);
        CHECK(nd == (long)nr && memcmp(out, raw, nr) == 0, "decode %zu bytes: got %ld", ne, nd);
        if (ne > 1) { /* a too small buffer is refused, never overrun */
            CHECK(fc_cobs_encode(raw, nr, out, ne - 1) == 0, "encode with cap %zu", ne - 1);
        }
        if (nr > 0) {
            CHECK(fc_cobs_decode(enc, ne, out, nr - 1) == -1, "decode with cap %zu", nr - 1);
        }
        count++;
    }
    fclose(f);
    CHECK(count >= 10, "cobs.txt has %d vectors", count);
    /* malformed encodings */
    {
        static const uint8_t past_end[] = {0x05, 0x11, 0x22};
        static const uint8_t with_zero[] = {0x03, 0x11, 0x00};
        CHECK(fc_cobs_decode(past_end, sizeof past_end, out, sizeof out) == -1, "code past the end");
        CHECK(fc_cobs_decode(with_zero, sizeof with_zero, out, sizeof out) == -1, "zero inside");
    }
}

static void test_frame_vectors(void)
{
    char line[8192], kind[32], hex[4096];
    uint8_t wire[256], mine[FC_MAX_WIRE_LEN];
    int frames = 0, rejects = 0, aframes = 0, arejects = 0;
    FILE *f = open_vectors("frames.txt");
    if (!f) {
        return;
    }
    while (next_line(f, line, sizeof line)) {
        if (sscanf(line, "%31s", kind) != 1) {
            continue;
        }
        if (strcmp(kind, "frame") == 0 || strcmp(kind, "aframe") == 0) {
            unsigned type, seq, ar, al, z, b, p;
            unsigned long epoch;
            fc_command k, got;
            fc_decoder d;
            size_t n, m, i;
            int hits = 0, auth = kind[0] == 'a';
            if (sscanf(line, "%*s %u %lu %u %u %u %u %u %u %4095s", &type, &epoch, &seq, &ar, &al, &z, &b, &p,
                       hex) != 9) {
                CHECK(0, "bad frame line: %.60s", line);
                continue;
            }
            memset(&k, 0, sizeof k);
            k.type = (uint8_t)type;
            k.epoch = (uint32_t)epoch;
            k.seq = (uint16_t)seq;
            k.amp_right = (uint16_t)ar;
            k.amp_left = (uint16_t)al;
            k.zeta = (uint16_t)z;
            k.bias = (uint16_t)b;
            k.period = (uint16_t)p;
            n = unhex(hex, wire, sizeof wire);
            m = fc_encode_command_mac(&k, auth ? &test_mac_key : NULL, mine, sizeof mine);
            CHECK(m == n && memcmp(mine, wire, n) == 0, "encoding of %s seq %u", kind, seq);
            fc_decoder_init(&d);
            if (auth) {
                fc_decoder_set_key(&d, test_key, sizeof test_key);
            }
            memset(&got, 0, sizeof got);
            for (i = 0; i < n; i++) {
                hits += fc_decoder_push(&d, wire[i], &got);
            }
            CHECK(hits == 1 && same_command(&got, &k) && got.authenticated == auth, "decoding of %s seq %u (%d hits)",
                  kind, seq, hits);
            if (auth) { /* a decoder without the key refuses it, counted */
                fc_decoder_init(&d);
                for (i = 0, hits = 0; i < n; i++) {
                    hits += fc_decoder_push(&d, wire[i], &got);
                }
                CHECK(hits == 0 && d.stats.unkeyed_mac == 1, "%s seq %u without the key", kind, seq);
            }
            frames += !auth;
            aframes += auth;
        } else if (strcmp(kind, "reject") == 0 || strcmp(kind, "areject") == 0) {
            char counter[32];
            fc_decoder d;
            fc_command got;
            size_t n, i;
            int hits = 0;
            uint32_t before, after;
            if (sscanf(line, "%*s %31s %4095s", counter, hex) != 2) {
                CHECK(0, "bad reject line: %.60s", line);
                continue;
            }
            n = unhex(hex, wire, sizeof wire);
            fc_decoder_init(&d);
            if (kind[0] == 'a') {
                fc_decoder_set_key(&d, test_key, sizeof test_key);
            }
            for (i = 0; i < n; i++) {
                hits += fc_decoder_push(&d, wire[i], &got);
            }
            before = 0;
            if (strcmp(counter, "crc_errors") == 0) {
                after = d.stats.crc_errors;
            } else if (strcmp(counter, "malformed") == 0) {
                after = d.stats.malformed;
            } else if (strcmp(counter, "invalid") == 0) {
                after = d.stats.invalid;
            } else if (strcmp(counter, "bad_mac") == 0) {
                after = d.stats.bad_mac;
            } else if (strcmp(counter, "missing_mac") == 0) {
                after = d.stats.missing_mac;
            } else if (strcmp(counter, "unkeyed_mac") == 0) {
                after = d.stats.unkeyed_mac;
            } else {
                CHECK(0, "unknown counter %s", counter);
                continue;
            }
            CHECK(hits == 0 && after == before + 1, "%s %s: hits %d, counter %u (%.40s)", kind, counter, hits,
                  (unsigned)after, hex);
            rejects += kind[0] != 'a';
            arejects += kind[0] == 'a';
        }
    }
    fclose(f);
    CHECK(frames >= 10 && rejects >= 5, "frames.txt: %d frames, %d rejects", frames, rejects);
    CHECK(aframes >= 5 && arejects >= 8, "frames.txt: %d authenticated frames, %d rejects", aframes, arejects);
}

static void test_status_vectors(void)
{
    char line[8192], hex[4096], mode[16];
    uint8_t wire[512], mine[FC_STATUS_OUT_MAX];
    int count = 0, with_limits = 0;
    FILE *f = open_vectors("status.txt");
    if (!f) {
        return;
    }
    while (next_line(f, line, sizeof line)) {
        unsigned long epoch, uptime, fingerprint;
        unsigned sseq, last, fin, wd, flags, remaining, supply, acc, bad, rej, stale, lost, authf;
        fc_limits lim = paper_limits();
        fc_core c;
        size_t n, m;
        if (sscanf(line, "status %15s %lu %u %u %u %u %u %u %u %lu %u %u %u %u %u %u %lu %4095s", mode, &epoch, &sseq,
                   &last, &fin, &wd, &flags, &remaining, &supply, &uptime, &acc, &bad, &rej, &stale, &lost, &authf,
                   &fingerprint, hex) != 18) {
            CHECK(0, "bad status line: %.60s", line);
            continue;
        }
        fc_core_init(&c, &lim);
        if (strcmp(mode, "auth") == 0) {
            fc_core_set_key(&c, test_key, sizeof test_key);
        }
        c.epoch = (uint32_t)epoch;
        c.status_seq = (uint16_t)sseq;
        c.last_seq = (uint16_t)last;
        c.fin_state = (uint8_t)fin;
        c.watchdog = (uint8_t)wd;
        c.have_session = (uint8_t)(flags & 1u);
        c.limited[0] = (uint8_t)((flags >> 1) & 1u);
        c.limited[1] = (uint8_t)((flags >> 2) & 1u);
        c.since_valid_us = wd == FC_WD_ARMED ? lim.watchdog_us - remaining * 1000u : 0u;
        c.supply_mv = (uint16_t)supply;
        c.uptime_ms = (uint32_t)uptime;
        c.stats.accepted = acc;
        c.dec.stats.crc_errors = bad;
        c.stats.rejected = rej;
        c.stats.stale = stale;
        c.stats.lost = lost;
        c.dec.stats.bad_mac = authf;
        c.fingerprint = (uint32_t)fingerprint;
        n = unhex(hex, wire, sizeof wire);
        m = fc_core_status_frame(&c, mine, sizeof mine);
        CHECK(m == n && memcmp(mine, wire, n) == 0, "%s status frame seq %u (%zu bytes, want %zu)", mode, sseq, m,
              n);
        CHECK(c.status_seq == (uint16_t)(sseq + 1u), "status seq advances");
        with_limits += n > FC_MAX_WIRE_LEN;
        count++;
    }
    fclose(f);
    CHECK(count >= 6 && with_limits >= 3, "status.txt has %d vectors, %d with the limits frame", count, with_limits);
}

static void test_blake2s_vectors(void)
{
    /* independent of Python: RFC 7693 appendix B and the BLAKE2 reference's keyed test values */
    static const uint8_t abc_digest[32] = {0x50, 0x8C, 0x5E, 0x8C, 0x32, 0x7C, 0x14, 0xE2, 0xE1, 0xA7, 0x2B,
                                           0xA3, 0x4E, 0xEB, 0x45, 0x2F, 0x37, 0x45, 0x8B, 0x20, 0x9E, 0xD6,
                                           0x3A, 0x29, 0x4D, 0x99, 0x9B, 0x4C, 0x86, 0x67, 0x59, 0x82};
    static const uint8_t keyed_empty[4] = {0x48, 0xa8, 0x99, 0x7d};
    char line[8192], keyhex[256], datahex[4096], dighex[256];
    uint8_t key[64], data[2048], want[64], got[64];
    int count = 0;
    unsigned size;
    FILE *f;
    fc_blake2s(got, 32, NULL, 0, (const uint8_t *)"abc", 3);
    CHECK(memcmp(got, abc_digest, 32) == 0, "BLAKE2s-256(\"abc\") of RFC 7693");
    {
        uint8_t k[32];
        unsigned i;
        for (i = 0; i < 32; i++) {
            k[i] = (uint8_t)i;
        }
        fc_blake2s(got, 32, k, 32, NULL, 0);
        CHECK(memcmp(got, keyed_empty, 4) == 0, "keyed BLAKE2s of the empty message");
    }
    f = open_vectors("blake2s.txt");
    if (!f) {
        return;
    }
    while (next_line(f, line, sizeof line)) {
        size_t nk, nd, nw;
        if (sscanf(line, "%255s %u %4095s %255s", keyhex, &size, datahex, dighex) != 4) {
            CHECK(0, "bad blake2s line: %.60s", line);
            continue;
        }
        nk = unhex(keyhex, key, sizeof key);
        nd = unhex(datahex, data, sizeof data);
        nw = unhex(dighex, want, sizeof want);
        memset(got, 0, sizeof got);
        fc_blake2s(got, size, key, nk, data, nd);
        CHECK(nw == size && memcmp(got, want, size) == 0, "blake2s key %zu data %zu size %u", nk, nd, size);
        if (nk == FC_KEY_LEN && size == FC_MAC_LEN && nd > 0) { /* the prepared key gives the same MAC */
            fc_mac_key mk;
            fc_mac_key_init(&mk, key, nk);
            fc_mac(&mk, data, nd, got);
            CHECK(memcmp(got, want, FC_MAC_LEN) == 0, "fc_mac data %zu", nd);
        }
        count++;
    }
    fclose(f);
    CHECK(count >= 12, "blake2s.txt has %d vectors", count);
    {
        uint8_t a[8] = {1, 2, 3, 4, 5, 6, 7, 8}, b[8] = {1, 2, 3, 4, 5, 6, 7, 8};
        CHECK(fc_equal_ct(a, b, 8) == 1, "equal");
        b[7] ^= 0x80;
        CHECK(fc_equal_ct(a, b, 8) == 0, "last bit differs");
        b[7] ^= 0x80;
        b[0] ^= 1;
        CHECK(fc_equal_ct(a, b, 8) == 0, "first bit differs");
    }
    {
        fc_mac_key mk;
        CHECK(fc_mac_key_init(&mk, test_key, 16) == -1 && !mk.set, "a short key refused");
    }
}

static void test_beat_vectors(void)
{
    char line[512];
    int count = 0;
    double worst = 0.0;
    FILE *f = open_vectors("beats.txt");
    if (!f) {
        return;
    }
    while (next_line(f, line, sizeof line)) {
        double g0, ga, tp, z, tau, want, got;
        fc_beat b;
        if (sscanf(line, "%lf %lf %lf %lf %lf %lf", &g0, &ga, &tp, &z, &tau, &want) != 6) {
            CHECK(0, "bad beats line: %s", line);
            continue;
        }
        b.gamma0 = (float)g0;
        b.gamma_a = (float)ga;
        b.period_s = (float)tp;
        b.zeta = (float)z;
        got = fc_beat_angle(&b, (float)tau);
        if (fabs(got - want) > worst) {
            worst = fabs(got - want);
        }
        CHECK(fabs(got - want) < 2e-5, "eq. (9) at tau %.6f: %.7f vs %.7f", tau, got, want);
        count++;
    }
    fclose(f);
    CHECK(count >= 100, "beats.txt has %d samples", count);
    printf("beat vectors: %d samples, worst |C - Python| = %.2e rad\n", count, worst);
}

static void test_limit_vectors(void)
{
    char line[256], name[64];
    unsigned long value, fingerprint = 0;
    fc_limits l = paper_limits(), read;
    int count = 0;
    FILE *f = open_vectors("limits.txt");
    if (!f) {
        return;
    }
    memset(&read, 0, sizeof read);
    while (next_line(f, line, sizeof line)) {
        if (sscanf(line, "%63s %lu", name, &value) != 2) {
            continue;
        }
        count++;
        if (strcmp(name, "fingerprint") == 0) {
            fingerprint = value;
            continue;
        }
#define FIELD(x, type)                 \
    if (strcmp(name, #x) == 0) {       \
        read.x = (type)value;          \
        continue;                      \
    }
        FIELD(amp_max, uint16_t) FIELD(zeta_min, uint16_t) FIELD(zeta_max, uint16_t)
        FIELD(bias_min, uint16_t) FIELD(bias_max, uint16_t) FIELD(period_min, uint16_t)
        FIELD(period_max, uint16_t) FIELD(servo_min, uint16_t) FIELD(servo_max, uint16_t)
        FIELD(neutral, uint16_t) FIELD(watchdog_us, uint32_t) FIELD(status_period_us, uint32_t)
#undef FIELD
        CHECK(0, "unknown limit %s", name);
    }
    fclose(f);
    CHECK(count == 13, "limits.txt has %d entries", count);
    CHECK(fingerprint == fc_limits_fingerprint(&l), "the fingerprint of limits.txt: %lu vs %lu", fingerprint,
          (unsigned long)fc_limits_fingerprint(&l));
    CHECK(memcmp(&read, &l, sizeof l) == 0, "limits.txt equals the paper robot's limits used here");
    CHECK(fc_limits_check(&l) == 0, "paper limits pass the check");
}

/* ---- behaviour ---------------------------------------------------------------------------- */
static void test_embedded_stop_and_lost_crc_byte(void)
{
    /* A command whose payload is, byte for byte, the raw stop frame of the same epoch: fed one
     * byte at a time, only the command is decoded (COBS: no delimiter inside a frame). */
    uint8_t raw_stop[FC_STOP_RAW_LEN], wire[FC_MAX_WIRE_LEN * 2];
    fc_command k = command(0x0F0F0F0Fu, 7854, 0, 0, 0), got = k;
    fc_decoder d;
    size_t n, m, i;
    int hits = 0;
    raw_stop[0] = FC_PROTOCOL_VERSION;
    raw_stop[1] = FC_TYPE_STOP;
    raw_stop[2] = raw_stop[3] = raw_stop[4] = raw_stop[5] = 0x0F;
    raw_stop[6] = 0x1E;
    raw_stop[7] = 0xAE;
    {
        uint16_t crc = fc_crc16(0xFFFFu, raw_stop, 8);
        raw_stop[8] = (uint8_t)(crc >> 8);
        raw_stop[9] = (uint8_t)crc;
    }
    k.amp_right = (uint16_t)((raw_stop[0] << 8) | raw_stop[1]);
    k.amp_left = (uint16_t)((raw_stop[2] << 8) | raw_stop[3]);
    k.zeta = (uint16_t)((raw_stop[4] << 8) | raw_stop[5]);
    k.bias = (uint16_t)((raw_stop[6] << 8) | raw_stop[7]);
    k.period = (uint16_t)((raw_stop[8] << 8) | raw_stop[9]);
    n = fc_encode_command(&k, wire, sizeof wire);
    fc_decoder_init(&d);
    for (i = 0; i < n; i++) {
        hits += fc_decoder_push(&d, wire[i], &got);
    }
    /* the values may be out of the protocol range: either way no stop may come out */
    CHECK(d.stats.frames + d.stats.invalid == 1 && (hits == 0 || got.type == FC_TYPE_COMMAND),
          "embedded stop: %d frames decoded", hits);

    /* the final CRC byte of a command lost: that frame is dropped, the next one survives */
    k = command(1, 5, 1000, 2000, 20000);
    n = fc_encode_command(&k, wire, sizeof wire);
    wire[n - 2] = 0; /* drop the last CRC byte: the delimiter moves up */
    n -= 1;
    {
        fc_command next = command(1, 6, 3000, 100, 30000);
        m = fc_encode_command(&next, wire + n, sizeof wire - n);
        fc_decoder_init(&d);
        hits = 0;
        for (i = 0; i < n + m; i++) {
            hits += fc_decoder_push(&d, wire[i], &got);
        }
        CHECK(hits == 1 && same_command(&got, &next), "frame after a lost CRC byte decoded");
        CHECK(d.stats.malformed + d.stats.crc_errors == 1, "the short frame counted once");
        /* and with the trailing delimiter lost as well (the next frame's leading one ends it) */
        n = fc_encode_command(&k, wire, sizeof wire) - 2; /* no CRC byte, no trailing delimiter */
        m = fc_encode_command(&next, wire + n, sizeof wire - n);
        fc_decoder_init(&d);
        hits = 0;
        for (i = 0; i < n + m; i++) {
            hits += fc_decoder_push(&d, wire[i], &got);
        }
        CHECK(hits == 1 && same_command(&got, &next), "frame after a lost delimiter decoded");
    }
}

static void test_ordering(void)
{
    fc_limits lim = paper_limits();
    fc_core c;
    fc_command late;
    fc_core_init(&c, &lim);
    CHECK(send(&c, command(100, 0, 3000, 3000, 10000)) == 1, "first command of a session");
    CHECK(c.have_session && c.epoch == 100, "session adopted");
    CHECK(send(&c, command(100, 0, 3000, 3000, 10000)) == 0 && c.stats.stale == 1, "duplicate dropped");
    late = command(100, 1, 6000, 6000, 30000);
    CHECK(send(&c, command(100, 2, 3000, 3000, 10000)) == 1 && c.stats.lost == 1, "gap counted");
    CHECK(send(&c, stop(100, 3)) == 1 && c.fin_state == FC_FIN_STOPPED, "stop obeyed");
    CHECK(send(&c, late) == 0 && c.fin_state == FC_FIN_STOPPED, "a late command from before the stop ignored");
    CHECK(send(&c, command(100, 4, 3000, 3000, 10000)) == 1 && c.fin_state == FC_FIN_BEATING,
          "a newer command after the stop obeyed");
    /* host restart: a new epoch, numbering from 0 */
    CHECK(send(&c, command(200, 0, 1000, 1000, 10000)) == 1 && c.epoch == 200, "new epoch adopted");
    CHECK(c.stats.lost == 1 && c.stats.sessions == 2, "restart not counted as lost (lost %u)",
          (unsigned)c.stats.lost);
    CHECK(send(&c, command(100, 5, 3000, 3000, 10000)) == 0, "frame of the retired epoch ignored");
    CHECK(send(&c, stop(100, 60000)) == 0 && c.fin_state == FC_FIN_BEATING, "retired epoch's stop ignored too");
    /* wrap-around */
    c.last_seq = 65535;
    CHECK(send(&c, command(200, 0, 1000, 1000, 10000)) == 1 && c.stats.lost == 1, "65535 -> 0 loses nothing");
    CHECK(send(&c, command(200, 40000, 1000, 1000, 10000)) == 0, "a jump of half the sequence space is old");
    /* retired epochs are remembered up to FC_RETIRED_EPOCHS */
    {
        unsigned e;
        for (e = 0; e < FC_RETIRED_EPOCHS; e++) {
            CHECK(send(&c, command(300 + e, 0, 1000, 1000, 10000)) == 1, "epoch %u", 300 + e);
        }
        CHECK(send(&c, command(200, 100, 1000, 1000, 10000)) == 0, "epoch 200 still retired");
        CHECK(send(&c, command(100, 100, 1000, 1000, 10000)) == 1, "the oldest epoch fell off the list");
    }
}

static void test_authenticated_mode(void)
{
    fc_limits lim = paper_limits();
    fc_core c;
    fc_mac_key other;
    uint8_t other_key[FC_KEY_LEN], out[FC_STATUS_OUT_MAX], raws[4][FC_MAX_RAW_LEN], mac[FC_MAC_LEN];
    long lens[4];
    size_t len;
    int k, nf;
    unsigned i;
    fc_command first = command(1000, 0, 3000, 3000, 10000);
    for (i = 0; i < FC_KEY_LEN; i++) {
        other_key[i] = (uint8_t)(i + 1u);
    }
    fc_mac_key_init(&other, other_key, sizeof other_key);
    fc_core_init(&c, &lim);
    CHECK(fc_core_set_key(&c, test_key, 7) == -1, "a key of the wrong length refused");
    CHECK(fc_core_set_key(&c, test_key, sizeof test_key) == 0, "key set");
    fc_core_status_frame(&c, out, sizeof out); /* the boot status: nothing due after it */
    CHECK(!fc_core_status_due(&c), "no status due");
    CHECK(send(&c, first) == 0 && c.dec.stats.missing_mac == 1 && !c.have_session, "a plain frame refused");
    CHECK(send_signed(&c, first, &other) == 0 && c.dec.stats.bad_mac == 1, "another key's MAC refused");
    CHECK(send_signed(&c, first, &test_mac_key) == 1 && c.epoch == 1000, "a signed frame obeyed");
    CHECK(fc_core_status_due(&c), "a new session is answered at once");
    len = fc_core_status_frame(&c, out, sizeof out);
    nf = split_frames(out, len, raws, lens, 4);
    CHECK(nf == 2 && lens[0] == (long)(FC_STATUS_RAW_LEN + FC_MAC_LEN) && lens[1] == (long)(FC_LIMITS_RAW_LEN + FC_MAC_LEN),
          "an authenticated status and limits frame (%d frames)", nf);
    if (nf == 2) {
        CHECK(raws[0][1] == (FC_TYPE_STATUS | FC_TYPE_AUTH) && raws[1][1] == (FC_TYPE_LIMITS | FC_TYPE_AUTH), "types");
        for (k = 0; k < 2; k++) {
            size_t body = (size_t)lens[k] - FC_CRC_LEN - FC_MAC_LEN;
            fc_mac(&test_mac_key, raws[k], body, mac);
            CHECK(memcmp(mac, raws[k] + body, FC_MAC_LEN) == 0 && fc_crc16(0xFFFFu, raws[k], (size_t)lens[k]) == 0,
                  "frame %d: MAC and CRC", k);
        }
        CHECK(get32(raws[0] + 2) == 1000u && get32(raws[0] + FC_HEADER_LEN + 25) == fc_limits_fingerprint(&lim),
              "the status echoes the epoch and carries the fingerprint");
        CHECK(get16(raws[0] + FC_HEADER_LEN + 23) == 2, "auth failures in the status: %u", get16(raws[0] + FC_HEADER_LEN + 23));
    }
    /* replays and earlier epochs are stale; only an epoch ahead starts a session */
    CHECK(send_signed(&c, first, &test_mac_key) == 0 && c.stats.stale == 1, "the same frame again: stale");
    CHECK(send_signed(&c, command(999, 5, 1000, 1000, 10000), &test_mac_key) == 0 && c.stats.stale == 2,
          "an epoch behind: stale");
    CHECK(send_signed(&c, command(1000u + 0x80000000ul, 0, 1000, 1000, 10000), &test_mac_key) == 0
              && c.stats.stale == 3,
          "half the epoch space ahead counts as behind");
    CHECK(send_signed(&c, command(1001, 0, 1000, 1000, 10000), &test_mac_key) == 1 && c.epoch == 1001,
          "an epoch ahead: a new session");
    CHECK(send_signed(&c, command(1000, 9, 1000, 1000, 10000), &test_mac_key) == 0 && c.epoch == 1001,
          "the previous session's later frame: stale");
    CHECK(send_signed(&c, command(0xFFFFFFF0ul, 0, 1000, 1000, 10000), &test_mac_key) == 0, "far behind, wrapped");
    /* a plain robot refuses authenticated frames (it has no key to check them) */
    fc_core_init(&c, &lim);
    CHECK(send_signed(&c, first, &test_mac_key) == 0 && c.dec.stats.unkeyed_mac == 1, "no key: refused, counted");
    CHECK(send(&c, first) == 1 && fc_core_status_due(&c), "a plain session, answered at once");
}

static void test_limits(void)
{
    fc_limits lim = paper_limits();
    fc_core c;
    uint16_t seq = 0;
    fc_command k;
    fc_core_init(&c, &lim);
    CHECK(send(&c, command(1, seq++, 6981, 0, 35000)) == 1, "at amplitude_max and zeta_max");
    CHECK(send(&c, command(1, seq++, 6982, 0, 10000)) == 0 && c.stats.rejected == 1, "amplitude 1 count over");
    CHECK(send(&c, command(1, seq++, 0, 6982, 10000)) == 0, "left amplitude over");
    CHECK(send(&c, command(1, seq++, 100, 100, 2857)) == 1, "zeta_min as rounded on the wire");
    CHECK(send(&c, command(1, seq++, 100, 100, 2856)) == 0, "zeta below zeta_min");
    CHECK(send(&c, command(1, seq++, 100, 100, 35001)) == 0, "zeta above zeta_max");
    k = command(1, seq++, 100, 100, 10000);
    k.period = 999;
    CHECK(send(&c, k) == 0, "another period than the robot's");
    k = command(1, seq++, 100, 100, 10000);
    k.bias = 7853;
    CHECK(send(&c, k) == 0, "another bias than the robot's");
    k = command(1, seq++, 15708, 100, 10000);
    CHECK(send(&c, k) == 0 && c.dec.stats.invalid == 1, "beyond pi/2: invalid on the wire");
    CHECK(c.stats.rejected == 6, "rejected %u", (unsigned)c.stats.rejected);
    /* servo range with the one-count allowance */
    lim.servo_max = 7854 + 6000;
    lim.bias_min = 1;
    lim.bias_max = 20000;
    fc_core_init(&c, &lim);
    CHECK(send(&c, command(1, 1, 6001, 0, 10000)) == 1, "one count beyond the servo range allowed");
    CHECK(send(&c, command(1, 2, 6002, 0, 10000)) == 0, "two counts beyond refused");
    /* bad limits */
    lim = paper_limits();
    lim.zeta_min = 40000;
    CHECK(fc_core_init(&c, &lim) == -2, "zeta_min > zeta_max refused");
    lim = paper_limits();
    lim.watchdog_us = 0;
    CHECK(fc_limits_check(&lim) == -7, "zero watchdog refused");
}

static void test_watchdog(void)
{
    fc_limits lim = paper_limits();
    fc_core c;
    int i;
    fc_core_init(&c, &lim);
    send(&c, command(9, 1, 5000, 5000, 10000));
    CHECK(c.watchdog == FC_WD_ARMED, "armed by a command");
    for (i = 0; i < 74; i++) {
        fc_core_tick(&c, 20000);
    }
    CHECK(c.fin_state == FC_FIN_BEATING, "still beating at 1.48 s");
    fc_core_tick(&c, 19999);
    CHECK(c.fin_state == FC_FIN_BEATING, "still beating 1 us before 1.5 s");
    fc_core_tick(&c, 1);
    CHECK(c.fin_state == FC_FIN_WATCHDOG && c.watchdog == FC_WD_TRIPPED, "neutral at 1.5 s");
    CHECK(c.stats.watchdog_trips == 1, "trip counted");
    CHECK(c.target[0] == (float)7854 * 1e-4f && c.target[1] == c.target[0], "targets at neutral");
    for (i = 0; i < 50; i++) {
        fc_core_tick(&c, 20000);
    }
    CHECK(fabsf(c.angle[0] - c.target[0]) < 1e-6f && c.fin_state == FC_FIN_WATCHDOG, "servos at neutral");
    /* a stop disarms: no trip afterwards */
    send(&c, command(9, 2, 5000, 5000, 10000));
    send(&c, stop(9, 3));
    for (i = 0; i < 100; i++) {
        fc_core_tick(&c, 20000);
    }
    CHECK(c.fin_state == FC_FIN_STOPPED && c.stats.watchdog_trips == 1, "stopped, not tripped");
}

static void test_generator_and_rate_limit(void)
{
    fc_limits lim = paper_limits();
    fc_core c;
    int i, limited_after_catch_up = 0;
    float max_step = 0.0f, step = FC_SERVO_RATE_MAX * 0.02f;
    fc_core_init(&c, &lim);
    /* gentle beat (peak rate 20 deg * 2 pi = 2.2 rad/s < 6.16 rad/s): after the initial jump
     * to gamma0 - gammaA, the servo follows eq. (9) exactly */
    send(&c, command(5, 1, 3491, 3491, 10000));
    for (i = 0; i < 150; i++) {
        float before = c.angle[0];
        if (i % 50 == 0 && i > 0) {
            send(&c, command(5, (uint16_t)(1 + i / 50), 3491, 3491, 10000));
        }
        fc_core_tick(&c, 20000);
        if (fabsf(c.angle[0] - before) > max_step) {
            max_step = fabsf(c.angle[0] - before);
        }
        if (i > 10 && c.limited[0]) {
            limited_after_catch_up++;
        }
    }
    CHECK(max_step <= step * 1.0001f, "step %.5f <= rate * dt %.5f", max_step, step);
    CHECK(limited_after_catch_up == 0, "gentle beat never rate limited after the catch-up (%d)",
          limited_after_catch_up);
    /* strong beat: 40 deg, zeta 3.5 -> power-stroke peak 9.9 rad/s: limited, never faster */
    max_step = 0.0f;
    {
        int limited = 0;
        for (i = 0; i < 150; i++) {
            float before = c.angle[1];
            if (i % 50 == 0) {
                send(&c, command(5, (uint16_t)(10 + i), 6981, 6981, 35000));
            }
            fc_core_tick(&c, 20000);
            if (fabsf(c.angle[1] - before) > max_step) {
                max_step = fabsf(c.angle[1] - before);
            }
            limited += c.limited[1];
        }
        CHECK(limited > 10 && max_step <= step * 1.0001f, "strong beat limited %d ticks, step %.5f", limited,
              max_step);
    }
    /* pulses: neutral = 1500 us, right and left mirrored, clamped */
    fc_core_init(&c, &lim);
    CHECK(fc_core_pulse_q4(&c, 0) == 1500u * 16u && fc_core_pulse_q4(&c, 1) == 1500u * 16u, "neutral pulse");
    c.angle[0] = c.angle[1] = (float)7854 * 1e-4f + 0.5f;
    CHECK(abs((int)fc_core_pulse_q4(&c, 0) - (int)((1500.0 + 0.5 * FC_SERVO_US_PER_RAD) * 16)) <= 1, "right +");
    CHECK(abs((int)fc_core_pulse_q4(&c, 1) - (int)((1500.0 - 0.5 * FC_SERVO_US_PER_RAD) * 16)) <= 1, "left -");
    c.angle[0] = 3.0f;
    c.angle[1] = 3.0f;
    CHECK(fc_core_pulse_q4(&c, 0) == 2250u * 16u && fc_core_pulse_q4(&c, 1) == 750u * 16u, "clamped");
}

static void test_status_schedule(void)
{
    fc_limits lim = paper_limits();
    fc_core c;
    uint8_t out[FC_STATUS_OUT_MAX], raw[FC_MAX_RAW_LEN];
    int i, frames = 0;
    long n;
    size_t len;
    fc_core_init(&c, &lim);
    CHECK(fc_core_status_due(&c), "first status due at start");
    len = fc_core_status_frame(&c, out, sizeof out);
    /* the first status frame (seq 0) and the limits frame after it */
    CHECK(len == FC_STATUS_RAW_LEN + 3 + FC_LIMITS_RAW_LEN + 3 && out[0] == 0 && out[len - 1] == 0,
          "status and limits frames %zu bytes", len);
    n = fc_cobs_decode(out + 1, FC_STATUS_RAW_LEN + 1, raw, sizeof raw);
    CHECK(n == (long)FC_STATUS_RAW_LEN && raw[0] == 2 && raw[1] == FC_TYPE_STATUS, "status decodes");
    CHECK(fc_crc16(0xFFFFu, raw, (size_t)n) == 0, "status CRC (residue 0 over data and CRC)");
    CHECK(raw[FC_HEADER_LEN + 7] == 0xFF && raw[FC_HEADER_LEN + 8] == 0xFF, "supply absent = 0xFFFF");
    CHECK(fc_core_status_frame(&c, out, 10) == 0, "too small a buffer refused");
    CHECK(fc_core_status_frame(&c, out, FC_MAX_WIRE_LEN + 5) == FC_STATUS_RAW_LEN + 3 && c.status_seq == 2,
          "seq 1: no limits frame");
    c.status_seq = 1;
    c.status_timer_us = 0;
    for (i = 0; i < 500; i++) { /* 10 s in 20 ms ticks */
        fc_core_tick(&c, 20000);
        if (fc_core_status_due(&c)) {
            fc_core_status_frame(&c, out, sizeof out);
            frames++;
        }
    }
    CHECK(frames == 40, "4 Hz: %d status frames in 10 s", frames);
    fc_core_tick(&c, 5000000u);
    frames = 0;
    while (fc_core_status_due(&c) && frames < 10) {
        fc_core_status_frame(&c, out, sizeof out);
        frames++;
    }
    CHECK(frames == 1, "no burst after a long tick (%d)", frames);
    CHECK(c.uptime_ms == 15000u, "uptime %u ms", (unsigned)c.uptime_ms);
}

int main(int argc, char **argv)
{
    if (argc > 1) {
        vector_dir = argv[1];
    }
    CHECK(fc_core_size() == sizeof(fc_core), "size");
    read_test_key();
    test_crc_vectors();
    test_blake2s_vectors();
    test_cobs_vectors();
    test_frame_vectors();
    test_status_vectors();
    test_beat_vectors();
    test_limit_vectors();
    test_embedded_stop_and_lost_crc_byte();
    test_ordering();
    test_authenticated_mode();
    test_limits();
    test_watchdog();
    test_generator_and_rate_limit();
    test_status_schedule();
    printf("%d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
