/* json_loop.c: ArduPilot's JSON physics frames served in C (bridge.physics.json_loop).
 *
 * fmulink_json_serve does for every servo packet what bridge.physics.ardupilot.ArduPilotJson.serve
 * does in Python, without a Python call per frame: recvfrom on the UDP socket, the packet's
 * layout (<HHI16H, 40 bytes, magic 18458, or <HHI32H, 72 bytes, magic 29569), then
 *   - a new frame_count: PWM pwm_min..pwm_max of channel i -> (pwm - pwm_min) / span into the plant
 *     input motor_idx[i] (clamped; a PWM outside counted), one base step of the master through
 *     cosim/native/stepper.c's fmulink_run (one_step.h: every FMU sees what the Python loop gives it), the
 *     reply [t, *state] as JSON through cosim/native/floats.c's fmulink_fill (Python's repr of each
 *     double), sent to the packet's sender, and the recorded row kept in the block;
 *   - the same frame_count again: the last reply sent again, no step (resent).
 * It returns to Python with (see JSON_* below): the stop step reached, a full block (after the
 * frame's reply has gone: the observers run while ArduPilot works on it), a failed FMU call, a
 * packet for Python (not a servo packet, or a lower frame_count: a restart), no packet within
 * timeout_ms, a state that is not finite, or a socket error (errno in err).
 * The library is loaded with the GIL kept (ctypes.PyDLL): the FMUs' log callbacks and fmulink_fill's
 * fallback to PyOS_double_to_string are Python. Only the wait in recvfrom lets the GIL go (the
 * caller's PyEval_SaveThread / PyEval_RestoreThread), so that other Python threads of the process
 * run; it waits at most timeout_ms (the socket's SO_RCVTIMEO), and a signal interrupts it (Python
 * then raises KeyboardInterrupt).
 */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <stdint.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/types.h>

#include "one_step.h"

#define JSON_DONE 0
#define JSON_BLOCK 1
#define JSON_FAILED 2
#define JSON_PACKET 3
#define JSON_TIMEOUT 4
#define JSON_NOT_FINITE 5
#define JSON_IO_ERROR 6

#define MAGIC_16 18458
#define MAGIC_32 29569

typedef int64_t (*fill_f)(const double *x, int64_t n, const char *const *pieces, const int64_t *lens, char *out,
                          int64_t cap, void *d2s, void *pfree);

typedef struct { /* bridge.physics.json_loop._Loop mirrors this layout */
    Stepping st; /* the master's base step (one_step.h) */
    int64_t fd, timeout_ms;
    save_thread_f save_thread;
    restore_thread_f restore_thread;
    /* the motors */
    double *const *motors; /* the plant inputs set from PWM channels 1.. */
    int64_t n_motors, pwm_min, pwm_max;
    /* the reply */
    fill_f fill;
    const char *const *pieces;
    const int64_t *lens;
    void *d2s, *pfree;
    const double *const *state; /* the outputs after the timestamp, in the reply's order */
    int64_t n_state;
    double *values; /* 1 + n_state */
    char *reply;
    int64_t reply_cap, reply_len;
    /* frames */
    int64_t last_count;
    int64_t frames, replies, resent, lost, pwm_out_of_range;
    /* the last packet and its sender */
    uint8_t packet[80];
    int64_t packet_len; /* its real length (it may be longer than packet) */
    uint8_t addr[128];
    int64_t addr_len, err;
} Loop;

static unsigned rd16(const uint8_t *p) { return (unsigned)p[0] | (unsigned)p[1] << 8; }
static uint32_t rd32(const uint8_t *p) {
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

/* the reply of the current state into lp->reply: 0, or JSON_NOT_FINITE */
int fmulink_json_reply(Loop *lp) {
    lp->values[0] = (double)(lp->st.k * lp->st.step_ns) / 1e9; /* time since the start, as the Python loop has it */
    for (int64_t i = 0; i < lp->n_state; i++) lp->values[i + 1] = *lp->state[i];
    int64_t n = lp->fill(lp->values, lp->n_state + 1, lp->pieces, lp->lens, lp->reply, lp->reply_cap, lp->d2s, lp->pfree);
    if (n < 0) return JSON_NOT_FINITE;
    lp->reply_len = n;
    return 0;
}

/* the reply to the last sender: 0, or JSON_IO_ERROR */
int fmulink_json_send(Loop *lp) {
    if (sendto((int)lp->fd, lp->reply, (size_t)lp->reply_len, 0, (const struct sockaddr *)lp->addr,
               (socklen_t)lp->addr_len) < 0) {
        lp->err = errno;
        return JSON_IO_ERROR;
    }
    lp->replies++;
    return 0;
}

int fmulink_json_serve(Loop *lp) {
    for (;;) {
        if (lp->st.k >= lp->st.k_end) return JSON_DONE;
        socklen_t alen = sizeof lp->addr;
        /* a blocking receive (the socket's SO_RCVTIMEO is timeout_ms), without the GIL */
        void *ts = lp->save_thread();
        ssize_t got = recvfrom((int)lp->fd, lp->packet, sizeof lp->packet, MSG_TRUNC, (struct sockaddr *)lp->addr,
                               &alen);
        int recv_err = errno;
        lp->restore_thread(ts);
        if (got < 0) {
            if (recv_err == EINTR || recv_err == EAGAIN || recv_err == EWOULDBLOCK) return JSON_TIMEOUT;
            lp->err = recv_err;
            return JSON_IO_ERROR;
        }
        lp->addr_len = alen;
        lp->packet_len = got; /* MSG_TRUNC: the datagram's own length */
        const uint8_t *p = lp->packet;
        int64_t channels = got == 40 ? 16 : got == 72 ? 32 : 0;
        if (!channels || rd16(p) != (channels == 16 ? MAGIC_16 : MAGIC_32)) return JSON_PACKET;
        int64_t count = rd32(p + 4);
        if (count == lp->last_count) {
            lp->resent++;
            if (fmulink_json_send(lp)) return JSON_IO_ERROR;
            continue;
        }
        if (count < lp->last_count) return JSON_PACKET; /* ArduPilot restarted */
        lp->lost += count - lp->last_count - 1;
        lp->last_count = count;
        for (int64_t i = 0; i < lp->n_motors; i++) {
            int64_t pwm = i < channels ? (int64_t)rd16(p + 8 + 2 * i) : 0;
            if (pwm < lp->pwm_min || pwm > lp->pwm_max) {
                lp->pwm_out_of_range++;
                pwm = pwm < lp->pwm_min ? lp->pwm_min : lp->pwm_max;
            }
            *lp->motors[i] = (double)(pwm - lp->pwm_min) / (double)(lp->pwm_max - lp->pwm_min);
        }
        if (one_step(&lp->st)) return JSON_FAILED;
        lp->frames++;
        if (fmulink_json_reply(lp)) return JSON_NOT_FINITE;
        if (fmulink_json_send(lp)) return JSON_IO_ERROR;
        if (block_full(&lp->st)) return JSON_BLOCK;
    }
}
