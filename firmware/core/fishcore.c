/*
 * fishcore.c -- see fishcore.h and PROTOCOL.md. Portable C99, no dynamic memory.
 *
 * The executable specification of everything here is the Python model
 * fishlab.hardware.firmware.FirmwareModel; the differential tests hold the two together.
 */
#include "fishcore.h"

#include <math.h>
#include <string.h>

#define FC_PI_F 3.14159265358979323846f

/* ---- CRC-16/CCITT-FALSE -------------------------------------------------------------------- */
uint16_t fc_crc16(uint16_t crc, const uint8_t *data, size_t len)
{
    size_t i;
    int bit;
    for (i = 0; i < len; i++) {
        crc = (uint16_t)(crc ^ ((uint16_t)data[i] << 8));
        for (bit = 0; bit < 8; bit++) {
            if (crc & 0x8000u) {
                crc = (uint16_t)((crc << 1) ^ 0x1021u);
            } else {
                crc = (uint16_t)(crc << 1);
            }
        }
    }
    return crc;
}

/* ---- BLAKE2s (RFC 7693) --------------------------------------------------------------------- */
static const uint32_t blake2s_iv[8] = {0x6A09E667ul, 0xBB67AE85ul, 0x3C6EF372ul, 0xA54FF53Aul,
                                       0x510E527Ful, 0x9B05688Cul, 0x1F83D9ABul, 0x5BE0CD19ul};

static const uint8_t blake2s_sigma[10][16] = {
    {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15}, {14, 10, 4, 8, 9, 15, 13, 6, 1, 12, 0, 2, 11, 7, 5, 3},
    {11, 8, 12, 0, 5, 2, 15, 13, 10, 14, 3, 6, 7, 1, 9, 4}, {7, 9, 3, 1, 13, 12, 11, 14, 2, 6, 5, 10, 4, 0, 15, 8},
    {9, 0, 5, 7, 2, 4, 10, 15, 14, 1, 11, 12, 6, 8, 3, 13}, {2, 12, 6, 10, 0, 11, 8, 3, 4, 13, 7, 5, 15, 14, 1, 9},
    {12, 5, 1, 15, 14, 13, 4, 10, 0, 7, 6, 3, 9, 2, 8, 11}, {13, 11, 7, 14, 12, 1, 3, 9, 5, 0, 15, 4, 8, 6, 2, 10},
    {6, 15, 14, 9, 11, 3, 0, 8, 12, 2, 13, 7, 1, 4, 10, 5}, {10, 2, 8, 4, 7, 6, 1, 5, 15, 11, 9, 14, 3, 12, 13, 0},
};

static uint32_t rotr32(uint32_t x, unsigned n)
{
    return (x >> n) | (x << (32u - n));
}

static uint32_t load32_le(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

static void blake2s_g(uint32_t *v, int a, int b, int c, int d, uint32_t x, uint32_t y)
{
    v[a] = v[a] + v[b] + x;
    v[d] = rotr32(v[d] ^ v[a], 16);
    v[c] = v[c] + v[d];
    v[b] = rotr32(v[b] ^ v[c], 12);
    v[a] = v[a] + v[b] + y;
    v[d] = rotr32(v[d] ^ v[a], 8);
    v[c] = v[c] + v[d];
    v[b] = rotr32(v[b] ^ v[c], 7);
}

/* One compression; t = bytes hashed so far, including this block (inputs below 2^32 bytes). */
static void blake2s_compress(uint32_t h[8], const uint8_t block[64], uint32_t t, int last)
{
    uint32_t v[16], m[16];
    int i, r;
    for (i = 0; i < 16; i++) {
        m[i] = load32_le(block + 4 * i);
    }
    for (i = 0; i < 8; i++) {
        v[i] = h[i];
        v[i + 8] = blake2s_iv[i];
    }
    v[12] ^= t; /* the counter's high word is 0 */
    if (last) {
        v[14] = ~v[14];
    }
    for (r = 0; r < 10; r++) {
        const uint8_t *s = blake2s_sigma[r];
        blake2s_g(v, 0, 4, 8, 12, m[s[0]], m[s[1]]);
        blake2s_g(v, 1, 5, 9, 13, m[s[2]], m[s[3]]);
        blake2s_g(v, 2, 6, 10, 14, m[s[4]], m[s[5]]);
        blake2s_g(v, 3, 7, 11, 15, m[s[6]], m[s[7]]);
        blake2s_g(v, 0, 5, 10, 15, m[s[8]], m[s[9]]);
        blake2s_g(v, 1, 6, 11, 12, m[s[10]], m[s[11]]);
        blake2s_g(v, 2, 7, 8, 13, m[s[12]], m[s[13]]);
        blake2s_g(v, 3, 4, 9, 14, m[s[14]], m[s[15]]);
    }
    for (i = 0; i < 8; i++) {
        h[i] ^= v[i] ^ v[i + 8];
    }
}

/* Overwrite n bytes (not optimised away: through a volatile pointer). */
static void wipe(void *p, size_t n)
{
    volatile uint8_t *q = (volatile uint8_t *)p;
    while (n-- > 0) {
        *q++ = 0;
    }
}

/* The message blocks after t bytes already hashed; the last block (partial, or empty when
 * inlen == 0) is the final one. Writes outlen bytes of the digest. */
static void blake2s_finish(uint32_t h[8], uint32_t t, const uint8_t *in, size_t inlen, uint8_t *out,
                           size_t outlen)
{
    uint8_t block[64];
    size_t i;
    while (inlen > 64u) {
        t += 64u;
        blake2s_compress(h, in, t, 0);
        in += 64;
        inlen -= 64u;
    }
    memset(block, 0, sizeof block);
    if (inlen > 0) {
        memcpy(block, in, inlen);
    }
    t += (uint32_t)inlen;
    blake2s_compress(h, block, t, 1);
    for (i = 0; i < outlen; i++) {
        out[i] = (uint8_t)((h[i / 4u] >> (8u * (unsigned)(i % 4u))) & 0xFFu);
    }
    wipe(block, sizeof block);
}

static void blake2s_start(uint32_t h[8], size_t outlen, size_t keylen)
{
    int i;
    for (i = 0; i < 8; i++) {
        h[i] = blake2s_iv[i];
    }
    h[0] ^= 0x01010000ul ^ ((uint32_t)keylen << 8) ^ (uint32_t)outlen;
}

void fc_blake2s(uint8_t *out, size_t outlen, const uint8_t *key, size_t keylen, const uint8_t *in,
                size_t inlen)
{
    uint32_t h[8];
    uint8_t block[64];
    if (outlen < 1u || outlen > 32u || keylen > 32u) {
        return;
    }
    blake2s_start(h, outlen, keylen);
    if (keylen == 0) {
        blake2s_finish(h, 0, in, inlen, out, outlen);
        return;
    }
    memset(block, 0, sizeof block);
    memcpy(block, key, keylen);
    if (inlen == 0) {
        blake2s_finish(h, 0, block, sizeof block, out, outlen); /* the key block is the last */
    } else {
        blake2s_compress(h, block, 64u, 0);
        blake2s_finish(h, 64u, in, inlen, out, outlen);
    }
    wipe(block, sizeof block);
    wipe(h, sizeof h);
}

int fc_mac_key_init(fc_mac_key *k, const uint8_t *key, size_t len)
{
    uint8_t block[64];
    memset(k, 0, sizeof *k);
    if (key == NULL || len != FC_KEY_LEN) {
        return -1;
    }
    blake2s_start(k->h, FC_MAC_LEN, FC_KEY_LEN);
    memset(block, 0, sizeof block);
    memcpy(block, key, FC_KEY_LEN);
    blake2s_compress(k->h, block, 64u, 0); /* the key block: every MAC starts from here */
    wipe(block, sizeof block);
    k->set = 1;
    return 0;
}

void fc_mac(const fc_mac_key *k, const uint8_t *msg, size_t len, uint8_t out[FC_MAC_LEN])
{
    uint32_t h[8];
    memcpy(h, k->h, sizeof h);
    blake2s_finish(h, 64u, msg, len, out, FC_MAC_LEN);
    wipe(h, sizeof h);
}

int fc_equal_ct(const uint8_t *a, const uint8_t *b, size_t n)
{
    volatile uint8_t diff = 0; /* every byte compared, no early exit */
    size_t i;
    for (i = 0; i < n; i++) {
        diff = (uint8_t)(diff | (a[i] ^ b[i]));
    }
    return diff == 0;
}

/* ---- COBS ----------------------------------------------------------------------------------- */
size_t fc_cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t cap)
{
    /* Canonical COBS: a block that fills up (code 0xFF) at the very end of the input is not
     * followed by an empty block. */
    size_t code_at = 0, o = 1, i;
    uint8_t code = 1;
    if (cap < 1) {
        return 0;
    }
    for (i = 0; i < len; i++) {
        if (in[i] != 0) {
            if (o >= cap) {
                return 0;
            }
            out[o++] = in[i];
            code++;
        }
        if (in[i] == 0 || code == 0xFFu) {
            out[code_at] = code;
            code = 1;
            code_at = o;
            if (in[i] == 0 || i + 1u < len) {
                if (o >= cap) {
                    return 0;
                }
                o++;
            } else {
                return o; /* the input ended with a full block */
            }
        }
    }
    out[code_at] = code;
    return o;
}

long fc_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t cap)
{
    size_t i = 0, o = 0, k;
    while (i < len) {
        uint8_t code = in[i++];
        if (code == 0) {
            return -1;
        }
        if ((size_t)(code - 1u) > len - i) {
            return -1; /* the block runs past the end */
        }
        for (k = 1; k < code; k++) {
            uint8_t b = in[i++];
            if (b == 0 || o >= cap) {
                return -1;
            }
            out[o++] = b;
        }
        if (code != 0xFFu && i < len) {
            if (o >= cap) {
                return -1;
            }
            out[o++] = 0;
        }
    }
    return (long)o;
}

/* ---- frames --------------------------------------------------------------------------------- */
static uint16_t get16(const uint8_t *p)
{
    return (uint16_t)(((uint16_t)p[0] << 8) | p[1]);
}

static uint32_t get32(const uint8_t *p)
{
    return ((uint32_t)p[0] << 24) | ((uint32_t)p[1] << 16) | ((uint32_t)p[2] << 8) | (uint32_t)p[3];
}

static void put16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v >> 8);
    p[1] = (uint8_t)(v & 0xFFu);
}

static void put32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v >> 24);
    p[1] = (uint8_t)((v >> 16) & 0xFFu);
    p[2] = (uint8_t)((v >> 8) & 0xFFu);
    p[3] = (uint8_t)(v & 0xFFu);
}

void fc_decoder_init(fc_decoder *d)
{
    memset(d, 0, sizeof *d);
}

int fc_decoder_set_key(fc_decoder *d, const uint8_t *key, size_t len)
{
    return fc_mac_key_init(&d->key, key, len);
}

/* Protocol-level value checks of a fin command (any robot). */
static int wire_values_ok(const fc_command *c)
{
    uint16_t amp;
    if (c->amp_right > FC_WIRE_AMP_MAX || c->amp_left > FC_WIRE_AMP_MAX) {
        return 0;
    }
    if (c->zeta < FC_WIRE_ZETA_MIN || c->zeta > FC_WIRE_ZETA_MAX) {
        return 0;
    }
    if (c->bias < FC_WIRE_BIAS_MIN || c->bias > FC_WIRE_ANGLE_MAX) {
        return 0;
    }
    if (c->period < FC_WIRE_PERIOD_MIN || c->period > FC_WIRE_PERIOD_MAX) {
        return 0;
    }
    amp = c->amp_right > c->amp_left ? c->amp_right : c->amp_left;
    if (amp > c->bias || (uint32_t)c->bias + amp > FC_WIRE_ANGLE_MAX) {
        return 0; /* the sweep bias +- amplitude leaves [0, pi] */
    }
    return 1;
}

/* Decode the frame held in d->buf (d->len bytes, the delimiter excluded). */
static int decode_frame(fc_decoder *d, fc_command *out)
{
    uint8_t raw[FC_RX_BUF_LEN];
    long n = fc_cobs_decode(d->buf, d->len, raw, sizeof raw);
    long expected;
    uint16_t crc;
    uint8_t type, auth;
    if (n < (long)(FC_HEADER_LEN + FC_CRC_LEN)) {
        d->stats.malformed++;
        return 0;
    }
    type = (uint8_t)(raw[1] & ~FC_TYPE_AUTH);
    auth = (uint8_t)((raw[1] & FC_TYPE_AUTH) != 0);
    expected = type == FC_TYPE_COMMAND ? (long)FC_COMMAND_RAW_LEN : type == FC_TYPE_STOP ? (long)FC_STOP_RAW_LEN : 0;
    if (auth && expected > 0) {
        expected += (long)FC_MAC_LEN;
    }
    if (raw[0] != FC_PROTOCOL_VERSION || expected == 0 || n != expected) {
        d->stats.malformed++;
        return 0;
    }
    crc = fc_crc16(0xFFFFu, raw, (size_t)n - FC_CRC_LEN);
    if (crc != get16(raw + n - FC_CRC_LEN)) {
        d->stats.crc_errors++;
        return 0;
    }
    if (d->key.set) {
        uint8_t mac[FC_MAC_LEN];
        size_t signed_len = (size_t)n - FC_CRC_LEN - FC_MAC_LEN;
        if (!auth) {
            d->stats.missing_mac++; /* the authenticated mode takes no frame without a MAC */
            return 0;
        }
        fc_mac(&d->key, raw, signed_len, mac);
        if (!fc_equal_ct(mac, raw + signed_len, FC_MAC_LEN)) {
            d->stats.bad_mac++;
            return 0;
        }
    } else if (auth) {
        d->stats.unkeyed_mac++; /* no key to check it with */
        return 0;
    }
    memset(out, 0, sizeof *out);
    out->type = type;
    out->authenticated = auth;
    out->epoch = get32(raw + 2);
    out->seq = get16(raw + 6);
    if (type == FC_TYPE_COMMAND) {
        out->amp_right = get16(raw + 8);
        out->amp_left = get16(raw + 10);
        out->zeta = get16(raw + 12);
        out->bias = get16(raw + 14);
        out->period = get16(raw + 16);
        if (!wire_values_ok(out)) {
            d->stats.invalid++;
            return 0;
        }
    }
    d->stats.frames++;
    return 1;
}

int fc_decoder_push(fc_decoder *d, uint8_t byte, fc_command *out)
{
    int ok;
    d->stats.bytes_in++;
    if (byte != 0) {
        if (d->len < FC_RX_BUF_LEN) {
            d->buf[d->len++] = byte;
        } else {
            d->overflow = 1;
            d->stats.discarded_bytes++;
        }
        return 0;
    }
    /* a delimiter */
    if (d->len == 0 && !d->overflow) {
        return 0; /* empty frame: the leading delimiter of a frame, or idle line */
    }
    if (d->overflow) {
        d->stats.malformed++;
        ok = 0;
    } else {
        ok = decode_frame(d, out);
    }
    if (!ok) {
        d->stats.discarded_bytes += d->len;
    }
    d->len = 0;
    d->overflow = 0;
    return ok;
}

static size_t wire_frame(const uint8_t *raw, size_t n, uint8_t *out, size_t cap)
{
    size_t k;
    if (cap < 3) {
        return 0;
    }
    out[0] = 0;
    k = fc_cobs_encode(raw, n, out + 1, cap - 2);
    if (k == 0) {
        return 0;
    }
    out[k + 1] = 0;
    return k + 2;
}

size_t fc_encode_command(const fc_command *cmd, uint8_t *out, size_t cap)
{
    return fc_encode_command_mac(cmd, NULL, out, cap);
}

size_t fc_encode_command_mac(const fc_command *cmd, const fc_mac_key *key, uint8_t *out, size_t cap)
{
    uint8_t raw[FC_COMMAND_RAW_LEN + FC_MAC_LEN];
    size_t n = FC_HEADER_LEN;
    int auth = key != NULL && key->set;
    raw[0] = FC_PROTOCOL_VERSION;
    raw[1] = (uint8_t)(cmd->type | (auth ? FC_TYPE_AUTH : 0u));
    put32(raw + 2, cmd->epoch);
    put16(raw + 6, cmd->seq);
    if (cmd->type == FC_TYPE_COMMAND) {
        put16(raw + 8, cmd->amp_right);
        put16(raw + 10, cmd->amp_left);
        put16(raw + 12, cmd->zeta);
        put16(raw + 14, cmd->bias);
        put16(raw + 16, cmd->period);
        n += FC_COMMAND_PAYLOAD_LEN;
    }
    if (auth) {
        fc_mac(key, raw, n, raw + n);
        n += FC_MAC_LEN;
    }
    put16(raw + n, fc_crc16(0xFFFFu, raw, n));
    return wire_frame(raw, n + FC_CRC_LEN, out, cap);
}

/* ---- eq. (9) -------------------------------------------------------------------------------- */
float fc_beat_angle(const fc_beat *b, float tau)
{
    float t_power = b->period_s / (b->zeta + 1.0f);
    if (tau <= t_power) {
        /* power stroke: gamma = gamma0 - gammaA cos(pi (zeta + 1) tau / T) */
        return b->gamma0 - b->gamma_a * cosf(FC_PI_F * (b->zeta + 1.0f) * tau / b->period_s);
    }
    /* recovery: gamma = gamma0 + gammaA cos(pi (zeta + 1) (tau - T / (zeta + 1)) / (zeta T)) */
    return b->gamma0
           + b->gamma_a * cosf(FC_PI_F * (b->zeta + 1.0f) * (tau - t_power) / (b->zeta * b->period_s));
}

/* ---- the robot ------------------------------------------------------------------------------ */
int fc_limits_check(const fc_limits *l)
{
    if (l->amp_max == 0 || l->amp_max > FC_WIRE_AMP_MAX) {
        return -1;
    }
    if (l->zeta_min < FC_WIRE_ZETA_MIN || l->zeta_min > l->zeta_max || l->zeta_max > FC_WIRE_ZETA_MAX) {
        return -2;
    }
    if (l->bias_min < FC_WIRE_BIAS_MIN || l->bias_min > l->bias_max || l->bias_max > FC_WIRE_ANGLE_MAX) {
        return -3;
    }
    if (l->period_min < FC_WIRE_PERIOD_MIN || l->period_min > l->period_max
        || l->period_max > FC_WIRE_PERIOD_MAX) {
        return -4;
    }
    if (l->servo_min >= l->servo_max || l->servo_max > FC_WIRE_ANGLE_MAX + 1u) {
        return -5;
    }
    if (l->neutral < l->servo_min || l->neutral > l->servo_max) {
        return -6;
    }
    if (l->watchdog_us == 0 || l->status_period_us == 0) {
        return -7;
    }
    return 0;
}

static float neutral_angle(const fc_core *c)
{
    return (float)c->limits.neutral * FC_BIAS_UNIT;
}

static void go_neutral(fc_core *c, uint8_t state)
{
    fc_beat still;
    still.gamma0 = neutral_angle(c);
    still.gamma_a = 0.0f;
    still.period_s = 1.0f;
    still.zeta = 1.0f;
    c->right = still;
    c->left = still;
    c->period_us = 1000000u;
    c->beat_us = 0;
    c->fin_state = state;
    c->target[0] = c->target[1] = still.gamma0;
}

static void put_limits(uint8_t *p, const fc_limits *l)
{
    put16(p + 0, l->amp_max);
    put16(p + 2, l->zeta_min);
    put16(p + 4, l->zeta_max);
    put16(p + 6, l->bias_min);
    put16(p + 8, l->bias_max);
    put16(p + 10, l->period_min);
    put16(p + 12, l->period_max);
    put16(p + 14, l->servo_min);
    put16(p + 16, l->servo_max);
    put16(p + 18, l->neutral);
    put32(p + 20, l->watchdog_us);
    put32(p + 24, l->status_period_us);
}

uint32_t fc_limits_fingerprint(const fc_limits *l)
{
    uint8_t p[FC_LIMITS_PAYLOAD_LEN], digest[4];
    put_limits(p, l);
    fc_blake2s(digest, sizeof digest, NULL, 0, p, 20u); /* amp_max .. neutral */
    return get32(digest);
}

int fc_core_init(fc_core *c, const fc_limits *lim)
{
    int rc = fc_limits_check(lim);
    memset(c, 0, sizeof *c);
    c->limits = *lim;
    c->fingerprint = fc_limits_fingerprint(lim);
    fc_decoder_init(&c->dec);
    c->supply_mv = FC_SUPPLY_ABSENT;
    c->status_timer_us = lim->status_period_us; /* the first status frame is due at once */
    go_neutral(c, FC_FIN_NEUTRAL);
    c->angle[0] = c->angle[1] = neutral_angle(c);
    c->watchdog = FC_WD_DISARMED;
    return rc;
}

int fc_core_set_key(fc_core *c, const uint8_t *key, size_t len)
{
    return fc_decoder_set_key(&c->dec, key, len);
}


/* This robot's limits (wire counts). */
static int within_limits(const fc_core *c, const fc_command *k)
{
    const fc_limits *l = &c->limits;
    uint16_t amp = k->amp_right > k->amp_left ? k->amp_right : k->amp_left;
    if (amp > l->amp_max) {
        return 0;
    }
    if (k->zeta < l->zeta_min || k->zeta > l->zeta_max) {
        return 0;
    }
    if (k->bias < l->bias_min || k->bias > l->bias_max) {
        return 0;
    }
    if (k->period < l->period_min || k->period > l->period_max) {
        return 0;
    }
    /* the sweep bias +- amplitude within the servo range, one count of rounding allowed */
    if ((int32_t)k->bias - (int32_t)amp < (int32_t)l->servo_min - 1
        || (int32_t)k->bias + (int32_t)amp > (int32_t)l->servo_max + 1) {
        return 0;
    }
    return 1;
}

static int epoch_retired(const fc_core *c, uint32_t epoch)
{
    unsigned i;
    for (i = 0; i < c->n_retired; i++) {
        if (c->retired[i] == epoch) {
            return 1;
        }
    }
    return 0;
}

static void retire_epoch(fc_core *c, uint32_t epoch)
{
    unsigned i;
    if (c->n_retired < FC_RETIRED_EPOCHS) {
        c->n_retired++;
    }
    for (i = c->n_retired - 1u; i > 0; i--) { /* newest first; the oldest falls off */
        c->retired[i] = c->retired[i - 1u];
    }
    c->retired[0] = epoch;
}

/* A new host session: its numbering starts afresh (nothing is lost); the host hears of it at
 * once (a status frame, with the limits frame, is due now). */
static void adopt(fc_core *c, const fc_command *k)
{
    c->have_session = 1;
    c->epoch = k->epoch;
    c->last_seq = k->seq;
    c->stats.sessions++;
    c->status_timer_us = c->limits.status_period_us;
    c->limits_due = 1;
}

/* Ordering: 1 when the frame is newer than everything obeyed so far (PROTOCOL.md). */
static int in_order(fc_core *c, const fc_command *k)
{
    uint16_t d;
    if (!c->have_session) {
        adopt(c, k);
        return 1;
    }
    if (k->epoch == c->epoch) {
        d = (uint16_t)(k->seq - c->last_seq);
        if (d == 0 || d >= 0x8000u) {
            c->stats.stale++; /* a duplicate or a late frame sent before the last one obeyed */
            return 0;
        }
        c->stats.lost += (uint32_t)(d - 1u);
        c->last_seq = k->seq;
        return 1;
    }
    if (c->dec.key.set) {
        /* authenticated: a new session's epoch is ahead of the current one (the host reads the
         * robot's epoch and takes a later one), so no recorded frame of an earlier session is
         * ever taken again */
        if ((uint32_t)(k->epoch - c->epoch) >= 0x80000000ul) {
            c->stats.stale++;
            return 0;
        }
    } else if (epoch_retired(c, k->epoch)) {
        c->stats.stale++; /* a frame of an earlier host session */
        return 0;
    }
    /* a new host session (the host restarted) */
    retire_epoch(c, c->epoch);
    adopt(c, k);
    return 1;
}

static void apply(fc_core *c, const fc_command *k)
{
    c->cmd = *k;
    if (k->type == FC_TYPE_STOP) {
        go_neutral(c, FC_FIN_STOPPED);
        c->watchdog = FC_WD_DISARMED;
        c->since_valid_us = 0;
        return;
    }
    {
        fc_beat b;
        b.gamma0 = (float)k->bias * FC_BIAS_UNIT;
        b.period_s = (float)k->period * ((float)FC_PERIOD_UNIT_US * 1e-6f);
        b.zeta = (float)k->zeta * FC_ZETA_UNIT;
        b.gamma_a = (float)k->amp_right * FC_AMPLITUDE_UNIT;
        c->right = b;
        b.gamma_a = (float)k->amp_left * FC_AMPLITUDE_UNIT;
        c->left = b;
    }
    c->period_us = (uint32_t)k->period * FC_PERIOD_UNIT_US;
    c->beat_us = 0;
    c->fin_state = FC_FIN_BEATING;
    c->watchdog = FC_WD_ARMED;
    c->since_valid_us = 0;
    c->target[0] = fc_beat_angle(&c->right, 0.0f);
    c->target[1] = fc_beat_angle(&c->left, 0.0f);
}

int fc_core_push(fc_core *c, uint8_t byte, fc_command *obeyed)
{
    fc_command k;
    if (!fc_decoder_push(&c->dec, byte, &k)) {
        return 0;
    }
    if (!in_order(c, &k)) {
        return 0;
    }
    if (k.type == FC_TYPE_COMMAND && !within_limits(c, &k)) {
        c->stats.rejected++;
        return 0;
    }
    c->stats.accepted++;
    apply(c, &k);
    if (obeyed != NULL) {
        *obeyed = k;
    }
    return 1;
}

static uint32_t sat_add(uint32_t a, uint32_t b)
{
    return (a > 0xFFFFFFFFu - b) ? 0xFFFFFFFFu : a + b;
}

void fc_core_tick(fc_core *c, uint32_t dt_us)
{
    int s;
    float step;
    c->uptime_rem_us += dt_us % 1000u;
    c->uptime_ms += dt_us / 1000u + c->uptime_rem_us / 1000u;
    c->uptime_rem_us %= 1000u;
    c->status_timer_us = sat_add(c->status_timer_us, dt_us);
    c->since_valid_us = sat_add(c->since_valid_us, dt_us);
    if (c->watchdog == FC_WD_ARMED && c->since_valid_us >= c->limits.watchdog_us) {
        go_neutral(c, FC_FIN_WATCHDOG);
        c->watchdog = FC_WD_TRIPPED;
        c->stats.watchdog_trips++;
    }
    if (c->fin_state == FC_FIN_BEATING) {
        c->beat_us = (c->beat_us + dt_us % c->period_us) % c->period_us; /* < 2^32: period <= 60 s */
        c->target[0] = fc_beat_angle(&c->right, (float)c->beat_us * 1e-6f);
        c->target[1] = fc_beat_angle(&c->left, (float)c->beat_us * 1e-6f);
    }
    /* the servo follows at most FC_SERVO_RATE_MAX */
    step = FC_SERVO_RATE_MAX * ((float)dt_us * 1e-6f);
    for (s = 0; s < 2; s++) {
        float e = c->target[s] - c->angle[s];
        if (e > step) {
            c->angle[s] += step;
            c->limited[s] = 1;
        } else if (e < -step) {
            c->angle[s] -= step;
            c->limited[s] = 1;
        } else {
            c->angle[s] = c->target[s];
            c->limited[s] = 0;
        }
    }
}

uint16_t fc_core_pulse_q4(const fc_core *c, int side)
{
    float dir = side == 0 ? 1.0f : -1.0f;
    float us = FC_SERVO_CENTER_US + dir * (c->angle[side ? 1 : 0] - neutral_angle(c)) * FC_SERVO_US_PER_RAD;
    if (us < FC_SERVO_PULSE_MIN_US) {
        us = FC_SERVO_PULSE_MIN_US;
    }
    if (us > FC_SERVO_PULSE_MAX_US) {
        us = FC_SERVO_PULSE_MAX_US;
    }
    return (uint16_t)(us * 16.0f + 0.5f);
}

void fc_core_set_supply(fc_core *c, uint16_t millivolts)
{
    c->supply_mv = millivolts;
}

int fc_core_status_due(const fc_core *c)
{
    return c->status_timer_us >= c->limits.status_period_us;
}

/* Finish a robot -> host raw frame of n bytes (header and payload): the MAC when a key is set,
 * the CRC; returns the raw length. */
static size_t seal(const fc_core *c, uint8_t *raw, size_t n)
{
    if (c->dec.key.set) {
        raw[1] = (uint8_t)(raw[1] | FC_TYPE_AUTH);
        fc_mac(&c->dec.key, raw, n, raw + n);
        n += FC_MAC_LEN;
    }
    put16(raw + n, fc_crc16(0xFFFFu, raw, n));
    return n + FC_CRC_LEN;
}

static void robot_header(const fc_core *c, uint8_t *raw, uint8_t type)
{
    raw[0] = FC_PROTOCOL_VERSION;
    raw[1] = type;
    put32(raw + 2, c->epoch);
    put16(raw + 6, c->status_seq);
}

size_t fc_core_status_frame(fc_core *c, uint8_t *out, size_t cap)
{
    uint8_t raw[FC_MAX_RAW_LEN];
    uint8_t *p = raw + FC_HEADER_LEN;
    uint32_t remaining_ms = 0;
    uint8_t flags = 0;
    int with_limits = c->limits_due || c->status_seq % FC_LIMITS_EVERY == 0u;
    const fc_decoder_stats *ds = &c->dec.stats;
    size_t n, m = 0;
    if (c->watchdog == FC_WD_ARMED && c->since_valid_us < c->limits.watchdog_us) {
        remaining_ms = (c->limits.watchdog_us - c->since_valid_us + 999u) / 1000u;
        if (remaining_ms > 0xFFFFu) {
            remaining_ms = 0xFFFFu;
        }
    }
    flags = (uint8_t)((c->have_session ? 1u : 0u) | (c->limited[0] ? 2u : 0u) | (c->limited[1] ? 4u : 0u));
    robot_header(c, raw, FC_TYPE_STATUS);
    put16(p + 0, c->last_seq);
    p[2] = c->fin_state;
    p[3] = c->watchdog;
    p[4] = flags;
    put16(p + 5, (uint16_t)remaining_ms);
    put16(p + 7, c->supply_mv);
    put32(p + 9, c->uptime_ms);
    put16(p + 13, (uint16_t)(c->stats.accepted & 0xFFFFu));
    put16(p + 15, (uint16_t)((ds->crc_errors + ds->malformed) & 0xFFFFu));
    put16(p + 17, (uint16_t)((c->stats.rejected + ds->invalid) & 0xFFFFu));
    put16(p + 19, (uint16_t)(c->stats.stale & 0xFFFFu));
    put16(p + 21, (uint16_t)(c->stats.lost & 0xFFFFu));
    put16(p + 23, (uint16_t)((ds->bad_mac + ds->missing_mac + ds->unkeyed_mac) & 0xFFFFu));
    put32(p + 25, c->fingerprint);
    n = wire_frame(raw, seal(c, raw, FC_HEADER_LEN + FC_STATUS_PAYLOAD_LEN), out, cap);
    if (n == 0) {
        return 0;
    }
    if (with_limits) {
        robot_header(c, raw, FC_TYPE_LIMITS);
        put_limits(raw + FC_HEADER_LEN, &c->limits);
        m = wire_frame(raw, seal(c, raw, FC_HEADER_LEN + FC_LIMITS_PAYLOAD_LEN), out + n, cap - n);
        if (m == 0) {
            return 0;
        }
        c->limits_due = 0;
    }
    c->status_seq++;
    if (c->status_timer_us >= c->limits.status_period_us) {
        c->status_timer_us -= c->limits.status_period_us;
    }
    if (c->status_timer_us >= c->limits.status_period_us) {
        c->status_timer_us = 0; /* fell behind (a long tick): do not send a burst */
    }
    return n + m;
}

/* ---- for bindings --------------------------------------------------------------------------- */
size_t fc_core_size(void)
{
    return sizeof(fc_core);
}

size_t fc_decoder_size(void)
{
    return sizeof(fc_decoder);
}

size_t fc_command_size(void)
{
    return sizeof(fc_command);
}

size_t fc_limits_size(void)
{
    return sizeof(fc_limits);
}

size_t fc_status_size(void)
{
    return sizeof(fc_status);
}

size_t fc_decoder_stats_size(void)
{
    return sizeof(fc_decoder_stats);
}

void fc_decoder_get_stats(const fc_decoder *d, fc_decoder_stats *s)
{
    *s = d->stats;
}

void fc_core_get_status(const fc_core *c, fc_status *s)
{
    s->epoch = c->epoch;
    s->last_seq = c->last_seq;
    s->status_seq = c->status_seq;
    s->have_session = c->have_session;
    s->fin_state = c->fin_state;
    s->watchdog = c->watchdog;
    s->limited_right = c->limited[0];
    s->limited_left = c->limited[1];
    s->beat_us = c->beat_us;
    s->since_valid_us = c->since_valid_us;
    s->uptime_ms = c->uptime_ms;
    s->supply_mv = c->supply_mv;
    s->bytes_in = c->dec.stats.bytes_in;
    s->frames = c->dec.stats.frames;
    s->crc_errors = c->dec.stats.crc_errors;
    s->malformed = c->dec.stats.malformed;
    s->invalid = c->dec.stats.invalid;
    s->discarded_bytes = c->dec.stats.discarded_bytes;
    s->bad_mac = c->dec.stats.bad_mac;
    s->missing_mac = c->dec.stats.missing_mac;
    s->unkeyed_mac = c->dec.stats.unkeyed_mac;
    s->accepted = c->stats.accepted;
    s->rejected = c->stats.rejected;
    s->stale = c->stats.stale;
    s->lost = c->stats.lost;
    s->sessions = c->stats.sessions;
    s->watchdog_trips = c->stats.watchdog_trips;
    s->authenticated = c->dec.key.set;
    s->fingerprint = c->fingerprint;
}

float fc_core_angle(const fc_core *c, int side)
{
    return c->angle[side ? 1 : 0];
}

float fc_core_target(const fc_core *c, int side)
{
    return c->target[side ? 1 : 0];
}

size_t fc_core_feed(fc_core *c, const uint8_t *data, size_t len, fc_command *obeyed, size_t max_obeyed)
{
    size_t i, n = 0;
    fc_command k;
    for (i = 0; i < len; i++) {
        if (fc_core_push(c, data[i], &k)) {
            if (n < max_obeyed) {
                obeyed[n] = k;
            }
            n++;
        }
    }
    return n;
}

size_t fc_decoder_feed(fc_decoder *d, const uint8_t *data, size_t len, fc_command *out, size_t max_out)
{
    size_t i, n = 0;
    fc_command k;
    for (i = 0; i < len; i++) {
        if (fc_decoder_push(d, data[i], &k)) {
            if (n < max_out) {
                out[n] = k;
            }
            n++;
        }
    }
    return n;
}
