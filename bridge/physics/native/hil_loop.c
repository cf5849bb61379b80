/* hil_loop.c: PX4's simulator_mavlink lockstep served in C (bridge.physics.hil_loop).
 *
 * fmulink_hil_serve runs what bridge.physics.px4.Px4Hil.serve does once PX4's controls flow, one
 * step at a time without a Python call:
 *   SENSORS  HIL_SENSOR (fields_updated from the sensors whose sample counters moved) and, at the
 *            interval PX4 asked for, HIL_STATE_QUATERNION, encoded as MAVLink 2 frames byte for byte
 *            as pymavlink packs them (fields in wire order, float32, trailing zero bytes trimmed,
 *            CRC-16/MCRF4XX with the message's CRC_EXTRA), sent in one write;
 *   WAIT     the TCP stream read until it holds HIL_ACTUATOR_CONTROLS frames (CRC checked);
 *   STEP     controls[i] clamped to [0, 1] into the plant input of motor i, one base step of the
 *            master through cosim/native/stepper.c's fmulink_run (one_step.h), the recorded row kept.
 * Each step's sensors wait for its wall-clock time at the pace Python sets ([physics] speed).
 * It returns to Python (HIL_* below): at the stop step; with a full block once the sensors are sent
 * (the observers run while PX4 works on them); when a GPS sample is due (Python encodes that step's
 * messages, HIL_GPS among them, as the Python loop does); with bytes that are not only controls
 * frames (another message, a partial or bad frame: Python's channel parses them); after timeout_ms
 * without a byte (the socket's SO_RCVTIMEO; the peer timeout and Ctrl-C are Python's); when PX4
 * closes the connection; on a failed FMU call or a socket error (errno in err).
 * Loaded with the GIL kept (ctypes.PyDLL); only the wait in recv lets it go.
 */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <time.h>
#include <sys/socket.h>
#include <sys/types.h>

#include "one_step.h"

enum { HIL_DONE, HIL_BLOCK, HIL_FAILED, HIL_GPS, HIL_BYTES, HIL_TIMEOUT, HIL_CLOSED, HIL_IO_ERROR };
enum { AT_SENSORS, AT_WAIT, AT_STEP }; /* where fmulink_hil_serve starts */

/* the outputs it reads, in this order (bridge.physics.hil_loop.ROLES) */
enum { ACC_X, ACC_Y, ACC_Z, GYRO_X, GYRO_Y, GYRO_Z, MAG_X, MAG_Y, MAG_Z, BARO_P, BARO_T, QW, QX, QY, QZ, P, Q, R,
       LAT, LON, ALT, VX, VY, VZ, AX, AY, AZ, IMU_N, MAG_N, BARO_N, GPS_N, N_ROLES };

#define ACCEL 0x7
#define GYRO 0x38
#define MAG 0x1C0
#define BARO 0x1A00

typedef struct { /* bridge.physics.hil_loop._Loop mirrors this layout */
    Stepping st; /* the master's base step (one_step.h) */
    int64_t fd, timeout_ms;
    save_thread_f save_thread;
    restore_thread_f restore_thread;
    /* the plant */
    double *const *motors;
    int64_t n_motors;
    const double *const *y; /* N_ROLES outputs */
    /* the simulator's MAVLink state, shared with Python between calls */
    int64_t system, component, seq;
    double counts[4]; /* the last imu, mag, baro, gps sample counters seen */
    int64_t last_state_us; /* -1: none sent yet */
    int64_t state_interval_us;
    double controls[16];
    /* the pace: step k's sensors not before pace_t0_ns + (k - pace_k0) * pace_ns (CLOCK_MONOTONIC; 0: free) */
    int64_t pace_k0, pace_t0_ns;
    double pace_ns;
    /* counters */
    int64_t steps, hil_sensor, hil_state, n_controls, frames_sent;
    /* bytes for Python */
    uint8_t buf[4096];
    int64_t buf_len, err;
} Loop;

static uint16_t crc_add(uint16_t crc, const uint8_t *p, size_t n) { /* CRC-16/MCRF4XX (MAVLink's X.25) */
    for (size_t i = 0; i < n; i++) {
        uint8_t t = p[i] ^ (uint8_t)(crc & 0xff);
        t ^= (uint8_t)(t << 4);
        crc = (uint16_t)((crc >> 8) ^ ((uint16_t)t << 8) ^ ((uint16_t)t << 3) ^ (t >> 4));
    }
    return crc;
}

static uint8_t *put_u64(uint8_t *p, uint64_t v) {
    for (int i = 0; i < 8; i++) p[i] = (uint8_t)(v >> (8 * i));
    return p + 8;
}
static uint8_t *put_u32(uint8_t *p, uint32_t v) {
    for (int i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i));
    return p + 4;
}
static uint8_t *put_u16(uint8_t *p, uint16_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    return p + 2;
}
static uint8_t *put_f32(uint8_t *p, double v) {
    float f = (float)v;
    uint32_t u;
    memcpy(&u, &f, 4);
    return put_u32(p, u);
}

/* Python's round() of a float (half to even), as an integer */
static int64_t py_round(double x) {
    double r = round(x);
    if (fabs(x - r) == 0.5) r = 2.0 * round(x / 2.0);
    return (int64_t)r;
}

/* one MAVLink 2 frame of payload[0..n) at out, as pymavlink's MAVLink_message.pack: its length */
static size_t frame(Loop *lp, uint8_t *out, uint32_t msgid, uint8_t crc_extra, const uint8_t *payload, size_t n) {
    while (n > 1 && payload[n - 1] == 0) n--;
    out[0] = 0xFD;
    out[1] = (uint8_t)n;
    out[2] = out[3] = 0;
    out[4] = (uint8_t)lp->seq;
    out[5] = (uint8_t)lp->system;
    out[6] = (uint8_t)lp->component;
    out[7] = (uint8_t)msgid;
    out[8] = (uint8_t)(msgid >> 8);
    out[9] = (uint8_t)(msgid >> 16);
    memcpy(out + 10, payload, n);
    uint16_t crc = crc_add(0xFFFF, out + 1, 9 + n);
    crc = crc_add(crc, &crc_extra, 1);
    out[10 + n] = (uint8_t)crc;
    out[11 + n] = (uint8_t)(crc >> 8);
    lp->seq = (lp->seq + 1) % 256;
    lp->frames_sent++;
    return 12 + n;
}

static int send_all(Loop *lp, const uint8_t *p, size_t n) {
    while (n) {
        ssize_t w = send((int)lp->fd, p, n, MSG_NOSIGNAL);
        if (w < 0) {
            if (errno == EINTR) continue;
            lp->err = errno;
            return errno == EPIPE || errno == ECONNRESET ? HIL_CLOSED : HIL_IO_ERROR;
        }
        p += w;
        n -= (size_t)w;
    }
    return 0;
}

/* the step's HIL_SENSOR (+ HIL_STATE_QUATERNION), as bridge.physics.px4.Px4Hil._send_sensors: 0, HIL_GPS
 * (nothing sent: a GPS sample is due, Python sends this step) or an error */
static int sensors(Loop *lp) {
    double v[N_ROLES];
    for (int i = 0; i < N_ROLES; i++) v[i] = *lp->y[i];
    if (v[GPS_N] != lp->counts[3]) return HIL_GPS;
    const int64_t t_us = (lp->st.k * lp->st.step_ns) / 1000 + lp->st.step_ns / 1000;
    uint32_t fields = 0;
    const int count_role[3] = {IMU_N, MAG_N, BARO_N};
    const uint32_t bits[3] = {ACCEL | GYRO, MAG, BARO};
    for (int i = 0; i < 3; i++)
        if (v[count_role[i]] != lp->counts[i]) {
            lp->counts[i] = v[count_role[i]];
            fields |= bits[i];
        }
    const double pressure = v[BARO_P];
    const double alt = 44330.0 * (1.0 - pow(pressure / 1013.25, 0.190263));
    uint8_t out[2 * 80], pl[80], *p = pl;
    p = put_u64(p, (uint64_t)t_us);
    const int order[9] = {ACC_X, ACC_Y, ACC_Z, GYRO_X, GYRO_Y, GYRO_Z, MAG_X, MAG_Y, MAG_Z};
    for (int i = 0; i < 9; i++) p = put_f32(p, v[order[i]]);
    p = put_f32(p, pressure);
    p = put_f32(p, 0.0);
    p = put_f32(p, alt);
    p = put_f32(p, v[BARO_T]);
    p = put_u32(p, fields);
    *p++ = 0; /* id */
    size_t n = frame(lp, out, 107, 108, pl, (size_t)(p - pl));
    lp->hil_sensor++;
    if (lp->last_state_us < 0 || t_us - lp->last_state_us >= lp->state_interval_us) {
        lp->last_state_us = t_us;
        p = put_u64(pl, (uint64_t)t_us);
        const int f[7] = {QW, QX, QY, QZ, P, Q, R};
        for (int i = 0; i < 7; i++) p = put_f32(p, v[f[i]]);
        p = put_u32(p, (uint32_t)(int32_t)py_round(v[LAT] * 1e7));
        p = put_u32(p, (uint32_t)(int32_t)py_round(v[LON] * 1e7));
        p = put_u32(p, (uint32_t)(int32_t)py_round(v[ALT] * 1000));
        p = put_u16(p, (uint16_t)(int16_t)py_round(v[VX] * 100));
        p = put_u16(p, (uint16_t)(int16_t)py_round(v[VY] * 100));
        p = put_u16(p, (uint16_t)(int16_t)py_round(v[VZ] * 100));
        p = put_u16(p, 0);
        p = put_u16(p, 0);
        p = put_u16(p, (uint16_t)(int16_t)py_round(v[AX] / 9.80665 * 1000));
        p = put_u16(p, (uint16_t)(int16_t)py_round(v[AY] / 9.80665 * 1000));
        p = put_u16(p, (uint16_t)(int16_t)py_round(v[AZ] / 9.80665 * 1000));
        n += frame(lp, out + n, 115, 4, pl, (size_t)(p - pl));
        lp->hil_state++;
    }
    return send_all(lp, out, n);
}

static float rd_f32(const uint8_t *p) {
    uint32_t u = (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
    float f;
    memcpy(&f, &u, 4);
    return f;
}

/* read until the stream holds controls: 0 (lp->controls set), or why not (HIL_BYTES: buf holds bytes
 * that are not only unsigned MAVLink 2 HIL_ACTUATOR_CONTROLS frames, from the first such byte on) */
static int wait_controls(Loop *lp) {
    void *ts = lp->save_thread();
    ssize_t got = recv((int)lp->fd, lp->buf, sizeof lp->buf, 0);
    int e = errno;
    lp->restore_thread(ts);
    if (got == 0) return HIL_CLOSED;
    if (got < 0) {
        if (e == EAGAIN || e == EWOULDBLOCK || e == EINTR) return HIL_TIMEOUT;
        lp->err = e;
        return e == ECONNRESET ? HIL_CLOSED : HIL_IO_ERROR;
    }
    size_t at = 0, n = (size_t)got;
    int taken = 0;
    while (at + 12 <= n) {
        const uint8_t *f = lp->buf + at;
        size_t len = f[1];
        uint32_t id = (uint32_t)f[7] | (uint32_t)f[8] << 8 | (uint32_t)f[9] << 16;
        if (f[0] != 0xFD || f[2] != 0 || id != 93 || len > 81 || at + 12 + len > n) break;
        uint8_t extra = 47;
        uint16_t crc = crc_add(crc_add(0xFFFF, f + 1, 9 + len), &extra, 1);
        if ((f[10 + len] | f[11 + len] << 8) != crc) break;
        uint8_t pl[81] = {0};
        memcpy(pl, f + 10, len);
        for (int i = 0; i < 16; i++) lp->controls[i] = (double)rd_f32(pl + 16 + 4 * i);
        taken++;
        at += 12 + len;
    }
    lp->n_controls += taken;
    if (at < n) { /* for Python's parser: what is left, and whether controls were taken before it */
        memmove(lp->buf, lp->buf + at, n - at);
        lp->buf_len = (int64_t)(n - at);
        lp->err = taken;
        return HIL_BYTES;
    }
    return taken ? 0 : HIL_TIMEOUT;
}

/* wait, without the GIL, until step k's wall-clock time at the pace */
static void wait_pace(Loop *lp) {
    if (lp->pace_ns <= 0) return;
    const int64_t due = lp->pace_t0_ns + (int64_t)((double)(lp->st.k - lp->pace_k0) * lp->pace_ns);
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    if ((int64_t)now.tv_sec * 1000000000 + now.tv_nsec >= due) return;
    struct timespec until = {(time_t)(due / 1000000000), (long)(due % 1000000000)};
    void *ts = lp->save_thread();
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &until, NULL) == EINTR) {
    }
    lp->restore_thread(ts);
}

int fmulink_hil_serve(Loop *lp, int at) {
    for (;;) {
        int rc;
        if (at == AT_SENSORS) {
            wait_pace(lp);
            if ((rc = sensors(lp))) return rc;
            at = AT_WAIT;
            if (block_full(&lp->st)) return HIL_BLOCK;
        }
        if (at == AT_WAIT) {
            if ((rc = wait_controls(lp))) return rc;
            at = AT_STEP;
        }
        for (int64_t i = 0; i < lp->n_motors; i++) {
            double c = lp->controls[i];
            if (0.0 > c) c = 0.0; /* min(max(c, 0.0), 1.0) as Python has it (a NaN stays NaN) */
            if (1.0 < c) c = 1.0;
            *lp->motors[i] = c;
        }
        if (one_step(&lp->st)) return HIL_FAILED;
        lp->steps++;
        if (lp->st.k >= lp->st.k_end) return HIL_DONE;
        at = AT_SENSORS;
    }
}
