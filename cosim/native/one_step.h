/* one_step.h: one base step of the master at a time, for compiled loops that step once per frame of a
 * peer (bridge/physics/native: the ArduPilot JSON frames, the PX4 lockstep). A Stepping holds the
 * arguments of stepper.c's fmulink_run (cosim.stepper.OneStep mirrors it, CompiledLoop.one_step fills
 * it); one_step runs base step k, keeps its recorded row in the block and advances k. */
#include <stdint.h>

typedef int (*run_f)(const void *units, int64_t n_units, double *const *link_dst, const double *const *link_src,
                     int64_t n_links, const double *const *rec_src, int64_t n_rec, int64_t start_ns, int64_t step_ns,
                     int64_t k0, int64_t k_end, int64_t *times, double *rows, int64_t max_rows, int64_t max_span_ns,
                     int64_t *k_out, int64_t *rows_out, void *fail);
typedef void *(*save_thread_f)(void); /* PyEval_SaveThread */
typedef void (*restore_thread_f)(void *); /* PyEval_RestoreThread */

typedef struct { /* cosim.stepper.OneStep */
    run_f run;
    const void *units;
    int64_t n_units;
    double *const *link_dst;
    const double *const *link_src;
    int64_t n_links;
    const double *const *rec_src;
    int64_t n_rec, start_ns, step_ns, k, k_end;
    void *fail;
    int64_t *times; /* the block of recorded rows */
    double *rows;
    int64_t max_rows, max_span_ns, n_rows;
} Stepping;

/* base step s->k: 0, or 1 when a call failed (s->fail says which; fmulink_run's FMULINK_FAILED) */
static int one_step(Stepping *s) {
    int64_t k_out = s->k, n = 0, row = s->n_rows;
    int rc = s->run(s->units, s->n_units, s->link_dst, s->link_src, s->n_links, s->rec_src, s->n_rec, s->start_ns,
                    s->step_ns, s->k, s->k + 1, s->times + row, s->rows + row * s->n_rec, 1, s->max_span_ns, &k_out,
                    &n, s->fail);
    s->n_rows += n;
    s->k = k_out;
    return rc == 2;
}

/* whether the block holds max_rows rows or spans max_span_ns (the recorder's no-data-loss rule) */
static int block_full(const Stepping *s) {
    return s->n_rows && (s->n_rows == s->max_rows || s->times[s->n_rows - 1] - s->times[0] >= s->max_span_ns);
}
