/* floats.c: doubles as text, byte for byte Python's repr, without a Python call per value
 * (cosim.floats: the rows of results.csv, the ArduPilot physics backend's JSON state).
 *
 * repr is Python's own float repr: the shortest decimal that reads back as the same double (the
 * nearest such when several have that length), laid out as CPython's float_repr_style 'short' does
 * (exponent form below 1e-4 and from 1e16 on, "e-05", ".0" after an integral value).
 *
 * The digits come from Grisu3 (F. Loitsch, "Printing floating-point numbers quickly and accurately
 * with integers", PLDI 2010; the procedure of double-conversion's fast-dtoa, the shortest mode V8
 * uses), which either proves its digits are the shortest and nearest or gives up (about 0.5 % of
 * doubles, and the cases where the shortest digits lie exactly on a rounding boundary). Then, and for
 * zero, infinities and NaN, the caller's PyOS_double_to_string (format 'r', Py_DTSF_ADD_DOT_0: the
 * very function float.__repr__ calls) formats the value, with PyMem_Free for its string; the library
 * is loaded with ctypes.PyDLL, so that call runs with the GIL held. tests/test_floats.py compares the
 * text with repr on every kind of double.
 */
#include <stdint.h>
#include <string.h>

typedef char *(*double_to_string_f)(double, char, int, int, int *);
typedef void (*mem_free_f)(void *);

#define ADD_DOT_0 0x02 /* Py_DTSF_ADD_DOT_0 */

/* ---- Grisu3 ------------------------------------------------------------------------------------ */

typedef struct {
    uint64_t f;
    int e;
} DiyFp; /* f * 2^e */

/* 10^k for k = -348, -340, ..., 340: the 64-bit significand rounded to nearest and its binary exponent
 * (generated from exact integers: tests/test_floats.py::test_cached_powers_of_ten regenerates them) */
static const struct {
    uint64_t f;
    int16_t e, k;
} POWERS[87] = {
    {0xfa8fd5a0081c0288u, -1220, -348},
    {0xbaaee17fa23ebf76u, -1193, -340},
    {0x8b16fb203055ac76u, -1166, -332},
    {0xcf42894a5dce35eau, -1140, -324},
    {0x9a6bb0aa55653b2du, -1113, -316},
    {0xe61acf033d1a45dfu, -1087, -308},
    {0xab70fe17c79ac6cau, -1060, -300},
    {0xff77b1fcbebcdc4fu, -1034, -292},
    {0xbe5691ef416bd60cu, -1007, -284},
    {0x8dd01fad907ffc3cu, -980, -276},
    {0xd3515c2831559a83u, -954, -268},
    {0x9d71ac8fada6c9b5u, -927, -260},
    {0xea9c227723ee8bcbu, -901, -252},
    {0xaecc49914078536du, -874, -244},
    {0x823c12795db6ce57u, -847, -236},
    {0xc21094364dfb5637u, -821, -228},
    {0x9096ea6f3848984fu, -794, -220},
    {0xd77485cb25823ac7u, -768, -212},
    {0xa086cfcd97bf97f4u, -741, -204},
    {0xef340a98172aace5u, -715, -196},
    {0xb23867fb2a35b28eu, -688, -188},
    {0x84c8d4dfd2c63f3bu, -661, -180},
    {0xc5dd44271ad3cdbau, -635, -172},
    {0x936b9fcebb25c996u, -608, -164},
    {0xdbac6c247d62a584u, -582, -156},
    {0xa3ab66580d5fdaf6u, -555, -148},
    {0xf3e2f893dec3f126u, -529, -140},
    {0xb5b5ada8aaff80b8u, -502, -132},
    {0x87625f056c7c4a8bu, -475, -124},
    {0xc9bcff6034c13053u, -449, -116},
    {0x964e858c91ba2655u, -422, -108},
    {0xdff9772470297ebdu, -396, -100},
    {0xa6dfbd9fb8e5b88fu, -369, -92},
    {0xf8a95fcf88747d94u, -343, -84},
    {0xb94470938fa89bcfu, -316, -76},
    {0x8a08f0f8bf0f156bu, -289, -68},
    {0xcdb02555653131b6u, -263, -60},
    {0x993fe2c6d07b7facu, -236, -52},
    {0xe45c10c42a2b3b06u, -210, -44},
    {0xaa242499697392d3u, -183, -36},
    {0xfd87b5f28300ca0eu, -157, -28},
    {0xbce5086492111aebu, -130, -20},
    {0x8cbccc096f5088ccu, -103, -12},
    {0xd1b71758e219652cu, -77, -4},
    {0x9c40000000000000u, -50, 4},
    {0xe8d4a51000000000u, -24, 12},
    {0xad78ebc5ac620000u, 3, 20},
    {0x813f3978f8940984u, 30, 28},
    {0xc097ce7bc90715b3u, 56, 36},
    {0x8f7e32ce7bea5c70u, 83, 44},
    {0xd5d238a4abe98068u, 109, 52},
    {0x9f4f2726179a2245u, 136, 60},
    {0xed63a231d4c4fb27u, 162, 68},
    {0xb0de65388cc8ada8u, 189, 76},
    {0x83c7088e1aab65dbu, 216, 84},
    {0xc45d1df942711d9au, 242, 92},
    {0x924d692ca61be758u, 269, 100},
    {0xda01ee641a708deau, 295, 108},
    {0xa26da3999aef774au, 322, 116},
    {0xf209787bb47d6b85u, 348, 124},
    {0xb454e4a179dd1877u, 375, 132},
    {0x865b86925b9bc5c2u, 402, 140},
    {0xc83553c5c8965d3du, 428, 148},
    {0x952ab45cfa97a0b3u, 455, 156},
    {0xde469fbd99a05fe3u, 481, 164},
    {0xa59bc234db398c25u, 508, 172},
    {0xf6c69a72a3989f5cu, 534, 180},
    {0xb7dcbf5354e9beceu, 561, 188},
    {0x88fcf317f22241e2u, 588, 196},
    {0xcc20ce9bd35c78a5u, 614, 204},
    {0x98165af37b2153dfu, 641, 212},
    {0xe2a0b5dc971f303au, 667, 220},
    {0xa8d9d1535ce3b396u, 694, 228},
    {0xfb9b7cd9a4a7443cu, 720, 236},
    {0xbb764c4ca7a44410u, 747, 244},
    {0x8bab8eefb6409c1au, 774, 252},
    {0xd01fef10a657842cu, 800, 260},
    {0x9b10a4e5e9913129u, 827, 268},
    {0xe7109bfba19c0c9du, 853, 276},
    {0xac2820d9623bf429u, 880, 284},
    {0x80444b5e7aa7cf85u, 907, 292},
    {0xbf21e44003acdd2du, 933, 300},
    {0x8e679c2f5e44ff8fu, 960, 308},
    {0xd433179d9c8cb841u, 986, 316},
    {0x9e19db92b4e31ba9u, 1013, 324},
    {0xeb96bf6ebadf77d9u, 1039, 332},
    {0xaf87023b9bf0ee6bu, 1066, 340},
};
#define POWERS_MIN_K (-348)
#define POWERS_STEP 8

static DiyFp times(DiyFp a, DiyFp b) { /* the product's upper 64 bits, rounded */
    unsigned __int128 p = (unsigned __int128)a.f * b.f;
    DiyFp r = {(uint64_t)(p >> 64) + (uint64_t)((p >> 63) & 1), a.e + b.e + 64};
    return r;
}

static DiyFp normalize(DiyFp a) { /* a.f != 0 */
    int shift = __builtin_clzll(a.f);
    a.f <<= shift;
    a.e -= shift;
    return a;
}

/* x / 10^k for k = 0..9, by constants (the compiler turns each into a multiplication) */
static uint32_t div_pow10(uint32_t x, int k) {
    switch (k) {
    case 1: return x / 10u;
    case 2: return x / 100u;
    case 3: return x / 1000u;
    case 4: return x / 10000u;
    case 5: return x / 100000u;
    case 6: return x / 1000000u;
    case 7: return x / 10000000u;
    case 8: return x / 100000000u;
    case 9: return x / 1000000000u;
    default: return x;
    }
}

static const uint32_t POW10[10] = {1u, 10u, 100u, 1000u, 10000u, 100000u, 1000000u, 10000000u, 100000000u,
                                   1000000000u};

/* Grisu3's weeding: nudges the last digit toward w; whether the digits are proven shortest and nearest */
static int round_weed(char *buf, int len, uint64_t distance_too_high_w, uint64_t unsafe_interval, uint64_t rest,
                      uint64_t ten_kappa, uint64_t unit) {
    uint64_t small_distance = distance_too_high_w - unit;
    uint64_t big_distance = distance_too_high_w + unit;
    while (rest < small_distance && unsafe_interval - rest >= ten_kappa &&
           (rest + ten_kappa < small_distance || small_distance - rest >= rest + ten_kappa - small_distance)) {
        buf[len - 1]--;
        rest += ten_kappa;
    }
    if (rest < big_distance && unsafe_interval - rest >= ten_kappa &&
        (rest + ten_kappa < big_distance || big_distance - rest > rest + ten_kappa - big_distance))
        return 0;
    return 2 * unit <= rest && rest <= unsafe_interval - 4 * unit;
}

static int digit_gen(DiyFp low, DiyFp w, DiyFp high, char *buf, int *len, int *kappa) {
    uint64_t unit = 1;
    DiyFp too_low = {low.f - unit, low.e}, too_high = {high.f + unit, high.e};
    uint64_t unsafe_interval = too_high.f - too_low.f;
    int shift = -w.e;
    uint64_t one = (uint64_t)1 << shift;
    uint32_t integrals = (uint32_t)(too_high.f >> shift);
    uint64_t fractionals = too_high.f & (one - 1);
    *kappa = 0; /* the number of integral digits */
    while (*kappa < 10 && POW10[*kappa] <= integrals) (*kappa)++;
    *len = 0;
    while (*kappa > 0) {
        uint32_t digit = div_pow10(integrals, *kappa - 1);
        buf[(*len)++] = (char)('0' + digit);
        integrals -= digit * POW10[*kappa - 1];
        (*kappa)--;
        uint64_t rest = ((uint64_t)integrals << shift) + fractionals;
        if (rest < unsafe_interval)
            return round_weed(buf, *len, too_high.f - w.f, unsafe_interval, rest, (uint64_t)POW10[*kappa] << shift,
                              unit);
    }
    for (;;) {
        fractionals *= 10;
        unit *= 10;
        unsafe_interval *= 10;
        buf[(*len)++] = (char)('0' + (fractionals >> shift));
        fractionals &= one - 1;
        (*kappa)--;
        if (fractionals < unsafe_interval)
            return round_weed(buf, *len, (too_high.f - w.f) * unit, unsafe_interval, fractionals, one, unit);
        if (*len >= 18) return 0;
    }
}

/* the shortest digits of a finite, positive v: buf[0..len) times 10^exp10; 0 when Grisu3 gives up */
static int grisu3(double v, char *buf, int *len, int *exp10) {
    uint64_t bits;
    memcpy(&bits, &v, 8);
    uint64_t mant = bits & 0xFFFFFFFFFFFFFull;
    int biased = (int)(bits >> 52) & 0x7FF;
    DiyFp x;
    if (biased) {
        x.f = mant | 0x10000000000000ull;
        x.e = biased - 1075;
    } else {
        x.f = mant;
        x.e = -1074;
    }
    DiyFp w = normalize(x);
    DiyFp plus = normalize((DiyFp){(x.f << 1) + 1, x.e - 1});
    DiyFp minus = (mant == 0 && biased > 1) ? (DiyFp){(x.f << 2) - 1, x.e - 2} : (DiyFp){(x.f << 1) - 1, x.e - 1};
    minus.f <<= minus.e - plus.e;
    minus.e = plus.e;
    /* a cached power c = 10^k with -60 <= w.e + c.e + 64 <= -32 */
    int min_e = -60 - (w.e + 64), max_e = -32 - (w.e + 64);
    int k = 0;
    {
        /* ceil((min_e + 63) * log10(2)) without floating point */
        long num = (long)(min_e + 63) * 30103L;
        k = (int)(num / 100000L);
        if (num > 0 && num % 100000L) k++;
    }
    int idx = (k - POWERS_MIN_K + POWERS_STEP - 1) / POWERS_STEP;
    if (idx < 0) idx = 0;
    if (idx > 86) idx = 86;
    while (idx > 0 && POWERS[idx].e > max_e) idx--;
    while (idx < 86 && POWERS[idx].e < min_e) idx++;
    if (POWERS[idx].e < min_e || POWERS[idx].e > max_e) return 0;
    DiyFp c = {POWERS[idx].f, POWERS[idx].e};
    int kappa;
    if (!digit_gen(times(minus, c), times(w, c), times(plus, c), buf, len, &kappa)) return 0;
    *exp10 = kappa - POWERS[idx].k;
    return 1;
}

/* repr(v) into out (at least 32 bytes) for a finite nonzero v Grisu3 can do; its length, else -1 */
static int fast_repr(double v, char *out) {
    char digits[20];
    int n, exp10, at = 0;
    if (!(v == v) || v == 0.0 || v - v != 0.0) return -1; /* NaN, zero, infinities */
    if (v < 0) {
        out[at++] = '-';
        v = -v;
    }
    if (!grisu3(v, digits, &n, &exp10)) return -1;
    int decpt = n + exp10; /* v = 0.d1d2...dn * 10^decpt */
    if (decpt <= -4 || decpt > 16) {
        int e = decpt - 1;
        out[at++] = digits[0];
        if (n > 1) {
            out[at++] = '.';
            memcpy(out + at, digits + 1, (size_t)(n - 1));
            at += n - 1;
        }
        out[at++] = 'e';
        out[at++] = e < 0 ? '-' : '+';
        if (e < 0) e = -e;
        if (e >= 100) {
            out[at++] = (char)('0' + e / 100);
            e %= 100;
        }
        out[at++] = (char)('0' + e / 10);
        out[at++] = (char)('0' + e % 10);
    } else if (decpt <= 0) {
        out[at++] = '0';
        out[at++] = '.';
        for (int i = 0; i < -decpt; i++) out[at++] = '0';
        memcpy(out + at, digits, (size_t)n);
        at += n;
    } else if (decpt >= n) {
        memcpy(out + at, digits, (size_t)n);
        at += n;
        for (int i = n; i < decpt; i++) out[at++] = '0';
        out[at++] = '.';
        out[at++] = '0';
    } else {
        memcpy(out + at, digits, (size_t)decpt);
        at += decpt;
        out[at++] = '.';
        memcpy(out + at, digits + decpt, (size_t)(n - decpt));
        at += n - decpt;
    }
    return at;
}

/* ---- rows ------------------------------------------------------------------------------------- */

static int64_t put(char *out, int64_t at, int64_t cap, double x, double_to_string_f d2s, mem_free_f pfree) {
    if (at + 32 <= cap) {
        int len = fast_repr(x, out + at);
        if (len >= 0) return at + len;
    }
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

/* pieces[0] repr(x[0]) pieces[1] ... repr(x[n-1]) pieces[n] in out (piece i is lens[i] bytes): the text's
 * length, -1 when it does not fit or formatting failed, -2 when a value is not finite */
int64_t fmulink_fill(const double *x, int64_t n, const char *const *pieces, const int64_t *lens, char *out,
                     int64_t cap, double_to_string_f d2s, mem_free_f pfree) {
    int64_t at = 0;
    for (int64_t i = 0; i <= n; i++) {
        if (at + lens[i] > cap) return -1;
        memcpy(out + at, pieces[i], (size_t)lens[i]);
        at += lens[i];
        if (i == n) break;
        if (x[i] - x[i] != 0.0) return -2; /* NaN or an infinity */
        if ((at = put(out, at, cap, x[i], d2s, pfree)) < 0) return -1;
    }
    return at;
}

/* the rows' text in out (at most cap bytes): its length, or -1 when it does not fit or formatting failed */
int64_t fmulink_csv_rows(const int64_t *times, const double *rows, int64_t n, int64_t ncol, char *out, int64_t cap,
                         double_to_string_f d2s, mem_free_f pfree) {
    int64_t at = 0;
    for (int64_t i = 0; i < n; i++) {
        if ((at = put(out, at, cap, (double)times[i] / 1e9, d2s, pfree)) < 0) return -1;
        const double *row = rows + i * ncol;
        for (int64_t c = 0; c < ncol; c++) {
            if (at + 1 > cap) return -1;
            out[at++] = ',';
            if ((at = put(out, at, cap, row[c], d2s, pfree)) < 0) return -1;
        }
        if (at + 1 > cap) return -1;
        out[at++] = '\n';
    }
    return at;
}
