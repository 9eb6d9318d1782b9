/*
 * fishcore.h -- the robot fish's firmware core: link protocol v2, command ordering and
 * validation, the 1.5 s watchdog, the fin-beat generator (eq. (9) of the paper) and the
 * fin-angle -> servo pulse-width mapping with the servo's rate limit, and the authenticated mode
 * (a keyed BLAKE2s MAC on every frame, the key provisioned at build time).
 *
 * Portable C99: no dynamic memory, no global state (everything lives in an fc_core the caller
 * owns), fixed-size buffers, no I/O. The same sources run on the dsPIC30F6014 (port/, built
 * with XC16) and on the host as a shared library (loaded by fishlab.hardware.firmware with
 * ctypes, which mirrors the structures below field by field).
 *
 * Units: time in microseconds (integers) inside the core; angles in rad (float); the wire
 * carries fixed-point counts (PROTOCOL.md): amplitudes, bias and servo angles in 1e-4 rad,
 * zeta in 1e-4, period in 1e-3 s.
 */
#ifndef FISHCORE_H
#define FISHCORE_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* ---- protocol v2 constants (PROTOCOL.md) ------------------------------------------------ */
#define FC_PROTOCOL_VERSION 2u
#define FC_TYPE_COMMAND 0x01u /* host -> robot: fin command */
#define FC_TYPE_STOP 0x02u    /* host -> robot: fins to neutral */
#define FC_TYPE_STATUS 0x81u  /* robot -> host: status */
#define FC_TYPE_LIMITS 0x82u  /* robot -> host: this robot's limits (1 Hz, and on a new session) */
/* Type bit of an authenticated frame: header, payload, an FC_MAC_LEN-byte MAC, the CRC. */
#define FC_TYPE_AUTH 0x40u
#define FC_MAC_LEN 8u  /* keyed BLAKE2s, 8-byte digest, over the header and the payload */
#define FC_KEY_LEN 32u /* the link key, bytes */

#define FC_HEADER_LEN 8u /* version, type, epoch (4), seq (2) */
#define FC_CRC_LEN 2u
#define FC_COMMAND_PAYLOAD_LEN 10u
#define FC_STOP_PAYLOAD_LEN 0u
#define FC_STATUS_PAYLOAD_LEN 29u
#define FC_LIMITS_PAYLOAD_LEN 28u
#define FC_COMMAND_RAW_LEN (FC_HEADER_LEN + FC_COMMAND_PAYLOAD_LEN + FC_CRC_LEN) /* 20 */
#define FC_STOP_RAW_LEN (FC_HEADER_LEN + FC_STOP_PAYLOAD_LEN + FC_CRC_LEN)       /* 10 */
#define FC_STATUS_RAW_LEN (FC_HEADER_LEN + FC_STATUS_PAYLOAD_LEN + FC_CRC_LEN)   /* 39 */
#define FC_LIMITS_RAW_LEN (FC_HEADER_LEN + FC_LIMITS_PAYLOAD_LEN + FC_CRC_LEN)   /* 38 */
/* The longest raw frame: an authenticated status (47 bytes). */
#define FC_MAX_RAW_LEN (FC_STATUS_RAW_LEN + FC_MAC_LEN)
/* COBS adds one byte per started 254-byte block; a frame on the wire is 0x00 COBS 0x00. */
#define FC_COBS_MAX_ENCODED(n) ((n) + (n) / 254u + 1u)
#define FC_MAX_WIRE_LEN (FC_COBS_MAX_ENCODED(FC_MAX_RAW_LEN) + 2u) /* 50 */
/* What fc_core_status_frame may write at once: a status frame and a limits frame (99 bytes). */
#define FC_STATUS_OUT_MAX (FC_MAX_WIRE_LEN + FC_COBS_MAX_ENCODED(FC_LIMITS_RAW_LEN + FC_MAC_LEN) + 2u)
/* Receive buffer: the longest encoded frame this robot accepts (an authenticated command, 29
 * bytes) plus margin; a longer run of non-zero bytes is dropped whole at its delimiter (counted
 * as malformed). */
#define FC_RX_BUF_LEN 40u

/* Protocol-level bounds in wire counts (any robot; the robot's limits come on top). */
#define FC_WIRE_AMP_MAX 15707u  /* < pi/2 rad */
#define FC_WIRE_ZETA_MIN 500u   /* 0.05 */
#define FC_WIRE_ZETA_MAX 65000u /* 6.5 */
#define FC_WIRE_BIAS_MIN 1u     /* > 0 rad */
#define FC_WIRE_ANGLE_MAX 31415u /* < pi rad: bias and bias + amplitude */
#define FC_WIRE_PERIOD_MIN 50u     /* 0.05 s */
#define FC_WIRE_PERIOD_MAX 60000u  /* 60 s */

#define FC_AMPLITUDE_UNIT 1e-4f /* rad per count */
#define FC_ZETA_UNIT 1e-4f
#define FC_BIAS_UNIT 1e-4f
#define FC_PERIOD_UNIT_US 1000u /* us per count */

/* Retired session epochs remembered (frames of these epochs are never obeyed again). In the
 * authenticated mode a new epoch must instead be ahead of the current one (PROTOCOL.md). */
#define FC_RETIRED_EPOCHS 4u
/* A limits frame follows every FC_LIMITS_EVERY-th status frame (1 Hz) and the status frame that
 * answers a new session. */
#define FC_LIMITS_EVERY 4u

/* Status frames are sent every FC_STATUS_PERIOD_US (4 Hz; PROTOCOL.md asks for 2-5 Hz). */
#define FC_STATUS_PERIOD_US 250000u
/* Supply voltage field when the robot cannot measure it. */
#define FC_SUPPLY_ABSENT 0xFFFFu

/* ---- servo constants: Hitec HS-5086WP ---------------------------------------------------- */
/* Speed from the HS-5086WP datasheet: 0.17 s/60 deg at 4.8 V, 0.14 s/60 deg at 6.0 V (no
 * load). The rate limit uses the 4.8 V figure, the slower end of the servo's 4.8-6.0 V range:
 * the robot feeds the servos from its 7.4 V Li-ion packs through a regulator whose voltage the
 * paper does not give, and a limiter that assumes the faster servo would command motion a
 * servo on a sagging supply cannot follow (its position would then differ from what the
 * firmware believes). (pi/3 rad) / 0.17 s = 6.16 rad/s. */
#define FC_SERVO_SECONDS_PER_60DEG 0.17f
#define FC_SERVO_RATE_MAX (1.0471975511965976f / FC_SERVO_SECONDS_PER_60DEG) /* rad/s */
/* Pulse width: the Hitec convention of 1500 us at the centre and 400 us per 45 deg
 * (509.3 us/rad); the servo horn is mounted so that the centre is the fin's neutral angle
 * (the bias). The left servo is mounted mirrored (direction -1). The pulse is clamped to
 * 750..2250 us (+-84 deg around the neutral). Calibrate per servo on the real robot. */
#define FC_SERVO_CENTER_US 1500.0f
#define FC_SERVO_US_PER_RAD 509.29581789406507f
#define FC_SERVO_PULSE_MIN_US 750.0f
#define FC_SERVO_PULSE_MAX_US 2250.0f
#define FC_PWM_PERIOD_US 20000u /* 50 Hz servo frame */

/* ---- CRC and COBS -------------------------------------------------------------------------- */
/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final XOR ("123456789" ->
 * 0x29B1). Pass crc = 0xFFFF to start; chain calls for data in pieces. */
uint16_t fc_crc16(uint16_t crc, const uint8_t *data, size_t len);

/* ---- BLAKE2s (RFC 7693) and the frame MAC ------------------------------------------------ */
/* BLAKE2s of in[0..inlen) with a key of keylen (0..32) bytes and a digest of outlen (1..32)
 * bytes into out (the digest length is part of the hash, as in RFC 7693). Inputs below 2^32
 * bytes. */
void fc_blake2s(uint8_t *out, size_t outlen, const uint8_t *key, size_t keylen, const uint8_t *in,
                size_t inlen);

/* A link key, prepared: the BLAKE2s state after the key block (one compression per MAC then). */
typedef struct {
    uint32_t h[8];
    uint8_t set; /* 1 once fc_mac_key_init succeeded */
    uint8_t pad[3];
} fc_mac_key;
/* Prepare a FC_KEY_LEN-byte key; returns 0, or -1 (and an unset key) for another length. */
int fc_mac_key_init(fc_mac_key *k, const uint8_t *key, size_t len);
/* The frame MAC: keyed BLAKE2s, FC_MAC_LEN-byte digest, of msg[0..len) (len >= 1). */
void fc_mac(const fc_mac_key *k, const uint8_t *msg, size_t len, uint8_t out[FC_MAC_LEN]);
/* 1 when a[0..n) == b[0..n); the time taken does not depend on the contents. */
int fc_equal_ct(const uint8_t *a, const uint8_t *b, size_t n);

/* COBS encode len bytes into out (capacity cap); returns the encoded length (no delimiter),
 * or 0 when out is too small. Never writes more than cap bytes. */
size_t fc_cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t cap);
/* COBS decode (no delimiter in in); returns the decoded length, or -1 on a zero byte, a code
 * byte pointing past the end, or an output larger than cap. */
long fc_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t cap);

/* ---- frames ------------------------------------------------------------------------------- */
/* A decoded host frame, fields in wire counts. */
typedef struct {
    uint32_t epoch;
    uint16_t seq;
    uint8_t type;          /* FC_TYPE_COMMAND or FC_TYPE_STOP (the authenticated bit cleared) */
    uint8_t authenticated; /* 1: it carried a valid MAC */
    uint16_t amp_right, amp_left, zeta, bias, period; /* counts; 0 for a stop */
} fc_command;

/* Decoder counters (since init; wrap at 2^32). */
typedef struct {
    uint32_t bytes_in;
    uint32_t frames;    /* frames decoded and passing the protocol checks */
    uint32_t crc_errors;
    uint32_t malformed; /* bad COBS, wrong length, version or type, too long */
    uint32_t invalid;   /* valid CRC but values outside the protocol bounds */
    uint32_t discarded_bytes; /* bytes of frames dropped for any reason */
    uint32_t bad_mac;     /* authenticated frames whose MAC is wrong (key set) */
    uint32_t missing_mac; /* frames without a MAC while a key is set */
    uint32_t unkeyed_mac; /* frames with a MAC while no key is set (cannot be checked) */
} fc_decoder_stats;

typedef struct {
    uint8_t buf[FC_RX_BUF_LEN];
    uint8_t len;
    uint8_t overflow; /* the current run of bytes exceeded FC_RX_BUF_LEN */
    uint16_t pad;
    fc_decoder_stats stats;
    fc_mac_key key; /* set: the authenticated mode (only frames with a valid MAC decode) */
} fc_decoder;

/* A decoder without a key: the plain mode. */
void fc_decoder_init(fc_decoder *d);
/* Put the decoder into the authenticated mode with key (FC_KEY_LEN bytes); returns 0 or -1. */
int fc_decoder_set_key(fc_decoder *d, const uint8_t *key, size_t len);
/* Feed one byte; returns 1 and fills *out when it completes a valid host frame, else 0. */
int fc_decoder_push(fc_decoder *d, uint8_t byte, fc_command *out);

/* Encode a host frame (command or stop) as it goes on the wire, delimiters included; returns
 * the length, 0 when cap is too small. (The robot needs it only in tests.) */
size_t fc_encode_command(const fc_command *cmd, uint8_t *out, size_t cap);
/* The same, authenticated with key (plain when key is NULL or not set). */
size_t fc_encode_command_mac(const fc_command *cmd, const fc_mac_key *key, uint8_t *out, size_t cap);

/* ---- the robot ---------------------------------------------------------------------------- */
/* This robot's limits, in wire counts (data/robot.toml; fishlab.hardware.firmware computes
 * them with RobotLimits.from_robot, port/robot_limits.h is generated from the same rule). A
 * field's limit is the robot's limit rounded to the wire unit; a fin may sweep beyond the servo
 * range by at most one count (the rounding of bias plus amplitude). */
typedef struct {
    uint16_t amp_max;               /* 1e-4 rad; the minimum is 0 */
    uint16_t zeta_min, zeta_max;    /* 1e-4 */
    uint16_t bias_min, bias_max;    /* 1e-4 rad */
    uint16_t period_min, period_max; /* 1e-3 s */
    uint16_t servo_min, servo_max;  /* 1e-4 rad: fin-angle range of the servos */
    uint16_t neutral;               /* 1e-4 rad: fin angle at rest (the bias) */
    uint32_t watchdog_us;           /* no valid command this long -> fins to neutral (1.5 s) */
    uint32_t status_period_us;      /* status frame interval (FC_STATUS_PERIOD_US) */
} fc_limits;

/* Fin state (status frame byte). */
enum { FC_FIN_NEUTRAL = 0, FC_FIN_BEATING = 1, FC_FIN_STOPPED = 2, FC_FIN_WATCHDOG = 3 };
/* Watchdog state (status frame byte). */
enum { FC_WD_DISARMED = 0, FC_WD_ARMED = 1, FC_WD_TRIPPED = 2 };

/* The limits fingerprint of the status frame: BLAKE2s with a 4-byte digest (big-endian here) of
 * the first ten fields of l (amp_max .. neutral, the robot file's limits) as the limits frame
 * carries them (uint16, big-endian). */
uint32_t fc_limits_fingerprint(const fc_limits *l);

/* Robot counters (since init; wrap at 2^32; the status frame carries the low 16 bits). */
typedef struct {
    uint32_t accepted; /* commands and stops obeyed */
    uint32_t rejected; /* in order but beyond this robot's limits (not obeyed) */
    uint32_t stale;    /* duplicates, older sequence numbers, retired epochs (not obeyed) */
    uint32_t lost;     /* sequence numbers skipped within an epoch */
    uint32_t sessions; /* epochs adopted (the first host and every restart) */
    uint32_t watchdog_trips;
} fc_robot_stats;

/* One fin's beat (eq. 9) in float, rad and s. */
typedef struct {
    float gamma0, gamma_a, period_s, zeta;
} fc_beat;

typedef struct {
    fc_limits limits;
    fc_decoder dec;
    fc_robot_stats stats;
    /* ordering */
    uint8_t have_session;
    uint8_t fin_state;
    uint8_t watchdog;
    uint8_t n_retired;
    uint8_t limits_due; /* a limits frame goes with the next status frame */
    uint8_t pad2[3];
    uint32_t fingerprint; /* fc_limits_fingerprint(&limits) */
    uint32_t epoch;
    uint32_t retired[FC_RETIRED_EPOCHS];
    uint16_t last_seq;
    uint16_t status_seq;
    /* the beat in force */
    fc_command cmd; /* the last obeyed command, as received */
    fc_beat right, left;
    uint32_t period_us;
    uint32_t beat_us;        /* time since the beat started, in [0, period_us) */
    uint32_t since_valid_us; /* time since the last obeyed fin command (saturates) */
    uint32_t uptime_ms;
    uint32_t uptime_rem_us;
    uint32_t status_timer_us;
    uint16_t supply_mv;
    uint8_t limited[2]; /* rate limiter active on the last tick: right, left */
    float target[2];    /* eq. (9) angles, rad: right, left */
    float angle[2];     /* rate-limited servo angles, rad: right, left */
} fc_core;

/* Check limits (returns 0) or return a negative code naming the bad field (README). */
int fc_limits_check(const fc_limits *lim);
/* Initialise the robot: fins neutral, no session, the plain mode; returns fc_limits_check's
 * result (the core is usable only when it is 0). */
int fc_core_init(fc_core *c, const fc_limits *lim);
/* The authenticated mode (after fc_core_init): only host frames with a valid MAC under key are
 * taken, a new session epoch must be ahead of the current one, status and limits frames carry
 * a MAC. key: FC_KEY_LEN bytes (provisioned at build time); returns 0, or -1 for another length. */
int fc_core_set_key(fc_core *c, const uint8_t *key, size_t len);

/* Feed one received byte; returns 1 and fills *obeyed (may be NULL) when it completes a frame
 * the robot obeys (a command within the limits and in order, or a stop), else 0. A command
 * takes effect at once: its beat starts at phase 0. */
int fc_core_push(fc_core *c, uint8_t byte, fc_command *obeyed);

/* Let dt_us microseconds pass: watchdog, beat generator (eq. 9) and rate limiter. */
void fc_core_tick(fc_core *c, uint32_t dt_us);

/* Servo pulse width of side 0 (right) or 1 (left), in 1/16 us. */
uint16_t fc_core_pulse_q4(const fc_core *c, int side);

/* Record the supply voltage in mV (FC_SUPPLY_ABSENT when not measured). */
void fc_core_set_supply(fc_core *c, uint16_t millivolts);

/* Returns 1 when a status frame is due (every limits.status_period_us of ticks, and at once
 * after a new session epoch was adopted). */
int fc_core_status_due(const fc_core *c);
/* Write the status frame (wire bytes, delimiters included) into out, followed by the limits
 * frame when one is due (FC_LIMITS_EVERY, a new session), and restart the status timer; returns
 * the length written (at most FC_STATUS_OUT_MAX), 0 when cap is too small (nothing changes). */
size_t fc_core_status_frame(fc_core *c, uint8_t *out, size_t cap);

/* Fin angle of eq. (9), rad, at tau seconds into the beat (0 <= tau < period). */
float fc_beat_angle(const fc_beat *b, float tau);

/* ---- for bindings (fishlab.hardware.firmware, ctypes) -------------------------------------- */
/* A flat snapshot of the robot's state and counters. */
typedef struct {
    uint32_t epoch, last_seq, status_seq, have_session, fin_state, watchdog;
    uint32_t limited_right, limited_left, beat_us, since_valid_us, uptime_ms, supply_mv;
    uint32_t bytes_in, frames, crc_errors, malformed, invalid, discarded_bytes;
    uint32_t bad_mac, missing_mac, unkeyed_mac;
    uint32_t accepted, rejected, stale, lost, sessions, watchdog_trips;
    uint32_t authenticated, fingerprint;
} fc_status;

/* Sizes of the structures a binding allocates or mirrors. */
size_t fc_core_size(void);
size_t fc_decoder_size(void);
size_t fc_command_size(void);
size_t fc_limits_size(void);
size_t fc_status_size(void);
size_t fc_decoder_stats_size(void);
void fc_core_get_status(const fc_core *c, fc_status *s);
/* Rate-limited servo angle (rad) and the eq. (9) target (rad) of side 0 (right) or 1 (left). */
float fc_core_angle(const fc_core *c, int side);
float fc_core_target(const fc_core *c, int side);
/* Feed len bytes; the frames obeyed go to obeyed[0 .. max_obeyed-1] in order (more are obeyed
 * but not reported); returns how many were obeyed. */
size_t fc_core_feed(fc_core *c, const uint8_t *data, size_t len, fc_command *obeyed, size_t max_obeyed);
void fc_decoder_get_stats(const fc_decoder *d, fc_decoder_stats *s);
/* Decoder alone: the frames decoded from len bytes, as fc_core_feed. */
size_t fc_decoder_feed(fc_decoder *d, const uint8_t *data, size_t len, fc_command *out, size_t max_out);

#ifdef __cplusplus
}
#endif
#endif /* FISHCORE_H */
