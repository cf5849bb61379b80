/* csv_rows.c: recorded samples as the rows of results.csv (cosim.observers.CsvRecorder), in one call.
 *
 * Row i is  repr(times[i] / 1e9) then "," repr(value) for each of the ncol values, then "\n", where
 * repr is Python's own float repr: the caller passes CPython's PyOS_double_to_string (format 'r',
 * Py_DTSF_ADD_DOT_0: the shortest string that reads back as the same double) and PyMem_Free, and
 * calls with the GIL held (the library is loaded with ctypes.PyDLL). The text is therefore byte for
 * byte what the recorder's Python formatting writes, without a Python call per value.
 */
#include <stdint.h>
#include <string.h>

typedef char *(*double_to_string_f)(double, char, int, int, int *);
typedef void (*mem_free_f)(void *);

#define ADD_DOT_0 0x02 /* Py_DTSF_ADD_DOT_0 */

static int64_t put(char *out, int64_t at, int64_t cap, double x, double_to_string_f d2s, mem_free_f pfree) {
    char *s = d2s(x, 'r', 0, ADD_DOT_0, NULL);
    if (!s) return -1;
    size_t len = strlen(s);
    if (at + (int64_t)len + 1 > cap) {
        pfree(s);
        return -1;
    }
    memcpy(out + at, s, len);
    pfree(s);
    return at + (int64_t)len;
}

/* the rows' text in out (at most cap bytes): its length, or -1 when it does not fit or formatting failed */
int64_t fmulink_csv_rows(const int64_t *times, const double *rows, int64_t n, int64_t ncol, char *out, int64_t cap,
                         double_to_string_f d2s, mem_free_f pfree) {
    int64_t at = 0;
    for (int64_t i = 0; i < n; i++) {
        if ((at = put(out, at, cap, (double)times[i] / 1e9, d2s, pfree)) < 0) return -1;
        const double *row = rows + i * ncol;
        for (int64_t c = 0; c < ncol; c++) {
            out[at++] = ',';
            if ((at = put(out, at, cap, row[c], d2s, pfree)) < 0) return -1;
        }
        out[at++] = '\n';
    }
    return at;
}
