/* runner/fmt.h - the output files' numbers without printf: "%.9g" of a
   double, the same characters as printf prints (C99 7.19.6.1: the exact
   binary value rounded to nine significant digits, to nearest), and
   unsigned integers; and a buffered writer for them. The files of a
   Fig. 4(b) run hold about 10 such numbers per agent per frame, and glibc's
   exact conversion (multiple precision) takes about 170 ns a number here,
   rn_g9 about 43 (the files of a frame at 83k agents 2.5-2.9x faster).

   Fast path: |x| scaled by a power of ten into [1e8, 1e9) in long double
   (the power exact: 10^k for |k| <= 27 has 5^k < 2^64), one rounding, so
   the scaled value is off by at most 1e9 * 2^-64 < 6e-11; its fraction
   then decides the rounding unless it is within 1e-9 of one half (a tie or
   too close to tell). Those values, zero, non-finite ones, the few beyond
   the exact powers (|x| outside about 1e-19 to 1e35) and platforms whose
   long double is not the 64-bit-mantissa format, or does not compute in it
   (valgrind), go to snprintf; zero is "0" or "-0", as printf prints it.
   Part of examples/ibm.c (one translation unit); tests/test_runner.c
   compares it with snprintf. */
#ifndef RN_FMT_H
#define RN_FMT_H

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#if LDBL_MANT_DIG >= 64
/* Whether long double arithmetic keeps its 64-bit mantissa at run time:
   valgrind runs x87 code in double precision, where the fast path's error
   bound would not hold (checked once; volatile, so not folded). */
static int rn_ld_exact(void)
{
    static int ok = -1;
    if (ok < 0) {
        volatile long double one = 1.0L, tiny = 0x1p-60L, sum = one + tiny;
        ok = sum != one;
    }
    return ok;
}
#endif

/* "%.9g" of x into out (at least 32 bytes); returns the length. */
static int rn_g9(char *out, double x)
{
#if LDBL_MANT_DIG >= 64
    static const long double p10[28] = { 1e0L, 1e1L, 1e2L, 1e3L, 1e4L, 1e5L, 1e6L, 1e7L, 1e8L, 1e9L, 1e10L, 1e11L, 1e12L, 1e13L,
                                         1e14L, 1e15L, 1e16L, 1e17L, 1e18L, 1e19L, 1e20L, 1e21L, 1e22L, 1e23L, 1e24L, 1e25L, 1e26L, 1e27L };
    double a = fabs(x);
    long double s = 0;
    int e, k, tries, n = 0, i, nd, point;
    uint32_t d;
    char dig[9];
    if (a == 0) {   /* many agents carry no EPS: printf's "0" and "-0" */
        if (signbit(x)) out[n++] = '-';
        out[n++] = '0';
        out[n] = '\0';
        return n;
    }
    if (!isfinite(a) || !rn_ld_exact()) return snprintf(out, 32, "%.9g", x);   /* inf, nan */
    {
        /* floor(log10 a) is e2 log10(2) rounded down, or one more (the loop below
           settles which); no log10 call */
        uint64_t bits;
        double t;
        memcpy(&bits, &a, sizeof bits);
        t = (double)((int)((bits >> 52) & 0x7FF) - 1023) * 0.30102999566398120;
        e = (int)t;
        if ((double)e > t) e--;
    }
    for (tries = 0; tries < 3; tries++) {
        k = 8 - e;
        if (k > 27 || k < -27) return snprintf(out, 32, "%.9g", x);
        s = k >= 0 ? (long double)a * p10[k] : (long double)a / p10[-k];
        if (s < 1e8L) e--;
        else if (s >= 1e9L) e++;
        else break;
    }
    /* too near a decade's edge to trust the scaling's last bits */
    if (tries == 3 || s < 1e8L + 1 || s > 1e9L - 1) return snprintf(out, 32, "%.9g", x);
    {
        /* s's integer part and fraction, exactly, through doubles: x87's floorl
           and integer conversions change the control word (slow). hi is s to 53
           bits, lo = s - hi exactly (a few bits below hi's last), and
           hi - trunc(hi) + lo needs fewer than 53 bits: fr = s - fi exactly */
        const double hi = (double)s, lo = (double)(s - (long double)hi);
        int64_t fi = (int64_t)hi;   /* hi >= 1e8: truncation is the floor */
        double fr = (hi - (double)fi) + lo;
        if (fr < 0) { fi--; fr += 1; }
        if (fabs(fr - 0.5) < 1e-9) return snprintf(out, 32, "%.9g", x);
        d = (uint32_t)fi + (fr > 0.5);
    }
    /* s <= 1e9 - 1, so d has nine digits: no rounding into the next decade */
    for (i = 8; i >= 0; i--) { dig[i] = (char)('0' + d % 10); d /= 10; }
    for (nd = 9; nd > 1 && dig[nd - 1] == '0'; nd--) {}   /* %g drops trailing zeros */
    if (x < 0) out[n++] = '-';
    if (e < -4 || e >= 9) {
        /* d.dddddddde+XX */
        out[n++] = dig[0];
        if (nd > 1) { out[n++] = '.'; for (i = 1; i < nd; i++) out[n++] = dig[i]; }
        out[n++] = 'e';
        out[n++] = e < 0 ? '-' : '+';
        k = e < 0 ? -e : e;
        if (k >= 100) { out[n++] = (char)('0' + k / 100); k %= 100; out[n++] = (char)('0' + k / 10); out[n++] = (char)('0' + k % 10); }
        else { out[n++] = (char)('0' + k / 10); out[n++] = (char)('0' + k % 10); }
    } else if (e >= 0) {
        /* e + 1 digits before the point */
        point = e + 1;
        for (i = 0; i < point; i++) out[n++] = dig[i];
        if (nd > point) { out[n++] = '.'; for (i = point; i < nd; i++) out[n++] = dig[i]; }
    } else {
        /* 0.000ddd: -e - 1 zeros after the point */
        out[n++] = '0';
        out[n++] = '.';
        for (i = 0; i < -e - 1; i++) out[n++] = '0';
        for (i = 0; i < nd; i++) out[n++] = dig[i];
    }
    out[n] = '\0';
    return n;
#else
    return snprintf(out, 32, "%.9g", x);
#endif
}

/* The decimal digits of v into out (at least 21 bytes); returns the length. */
static int rn_u64(char *out, uint64_t v)
{
    char t[20];
    int n = 0, i;
    do { t[n++] = (char)('0' + v % 10); v /= 10; } while (v);
    for (i = 0; i < n; i++) out[i] = t[n - 1 - i];
    out[n] = '\0';
    return n;
}

/* A buffered writer: numbers and separators appended, written in blocks. */
typedef struct rn_out { FILE *f; size_t n; int fail; char buf[1 << 16]; } rn_out;

/* A writer on f (malloc'ed: the buffer is 64 KiB), or NULL. */
static rn_out *rn_out_new(FILE *f)
{
    rn_out *o = (rn_out *)malloc(sizeof *o);
    if (o) { o->f = f; o->n = 0; o->fail = 0; }
    return o;
}

static void rn_out_flush(rn_out *o)
{
    if (o->n && fwrite(o->buf, 1, o->n, o->f) != o->n) o->fail = 1;
    o->n = 0;
}

static void rn_out_room(rn_out *o)
{
    if (o->n + 64 > sizeof o->buf) rn_out_flush(o);
}

static void rn_out_g9(rn_out *o, double x, char sep)
{
    rn_out_room(o);
    o->n += (size_t)rn_g9(o->buf + o->n, x);
    o->buf[o->n++] = sep;
}

static void rn_out_u64(rn_out *o, uint64_t v, char sep)
{
    rn_out_room(o);
    o->n += (size_t)rn_u64(o->buf + o->n, v);
    o->buf[o->n++] = sep;
}

static void rn_out_i(rn_out *o, long long v, char sep)
{
    rn_out_room(o);
    if (v < 0) { o->buf[o->n++] = '-'; o->n += (size_t)rn_u64(o->buf + o->n, (uint64_t)0 - (uint64_t)v); }
    else o->n += (size_t)rn_u64(o->buf + o->n, (uint64_t)v);
    o->buf[o->n++] = sep;
}

#endif /* RN_FMT_H */
