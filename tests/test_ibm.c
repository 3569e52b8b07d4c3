/* Tests of ibm.h, the core. Each test compares against an independent
   expectation: a closed form, a hand computation, a conservation law, or a
   published known-answer vector. */
/* zeroed blocks, so that the refusal tests' byte-for-byte comparisons of a
   whole world read no uninitialised scratch (valgrind would flag the memcmp;
   the library initialises everything it reads) */
#include <stdlib.h>
#define IBM_MALLOC(sz, ctx) ((void)(ctx), calloc(1, (sz)))
#define IBM_FREE(p, ctx) ((void)(ctx), free(p))
#define IBM_IMPLEMENTATION
#include "ibm.h"
#include "tests/crc32_ref.h"          /* crc32_ref: the CRC bit by bit, the reference for ibm_crc32 */

#include <stdarg.h>
#include <stddef.h>
#include <setjmp.h>
#include <stdint.h>
#include <cmocka.h>

#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <stdio.h>

#define PI 3.14159265358979323846

static double rel(double a, double b) { return fabs(a - b) / fmax(fabs(b), 1e-300); }

static ibm_world *make_world(const ibm_kinetics *k, size_t capacity, uint64_t seed)
{
    ibm_world_desc d = ibm_world_default_desc();
    ibm_world *w = NULL;
    if (k) d.kinetics = *k;
    d.capacity = capacity;
    d.seed = seed;
    assert_int_equal(ibm_world_create(&d, &w), IBM_OK);
    return w;
}

/* ---- results, formatting, logging ---------------------------------------- */

static void test_result_strings(void **state)
{
    int r;
    (void)state;
    for (r = IBM_ERR_CAPACITY; r <= IBM_STOP; r++)
        assert_string_not_equal(ibm_result_string((ibm_result)r), "unknown result");
    assert_string_equal(ibm_result_string((ibm_result)-100), "unknown result");
}

static void test_format_matches_printf(void **state)
{
    /* The stdio-free formatter against the C library's printf. */
    const double vals[] = { 0.0, 1.0, -2.5, 1e-4, 3.5e-5, 123456.0, 1234567.0, 0.1, 2.7777777777e-4,
                            6.3120604, 1e300, -7.25e-12, 99999.0 };
    char mine[64], ref[64];
    size_t i;
    (void)state;
    for (i = 0; i < sizeof vals / sizeof vals[0]; i++) {
        ibm_format(mine, sizeof mine, "%g", vals[i]);
        snprintf(ref, sizeof ref, "%g", vals[i]);
        assert_string_equal(mine, ref);
        ibm_format(mine, sizeof mine, "%.3e", vals[i]);
        snprintf(ref, sizeof ref, "%.3e", vals[i]);
        assert_string_equal(mine, ref);
    }
    /* Away from exact decimal ties the two agree to the letter; at ties
       (99999.95 is 99999.9499999...) the stdio-free formatter may round the
       other way, so over random values require only that the text reads
       back within half a unit of the 6th digit (5e-6 relative, plus the
       1e-16 of the scaling). */
    {
        ibm_rng r = ibm_rng_make(1, 1, 1, IBM_RNG_USER);
        for (i = 0; i < 20000; i++) {
            double v = (ibm_rng_uniform(&r) - 0.5) * pow(10.0, 40 * ibm_rng_uniform(&r) - 20);
            ibm_format(mine, sizeof mine, "%g", v);
            assert_true(fabs(strtod(mine, NULL) - v) <= 5.0000001e-6 * fabs(v));
        }
    }
    ibm_format(mine, sizeof mine, "%d|%u|%zu|%lld|%s|%c|%%|%x", -42, 7u, (size_t)99, -1234567890123LL, "ok", 'z', 255u);
    assert_string_equal(mine, "-42|7|99|-1234567890123|ok|z|%|ff");
    /* truncation: returns the full length, writes a terminated prefix */
    assert_int_equal(ibm_format(mine, 4, "%s", "abcdef"), 6);
    assert_string_equal(mine, "abc");
}

/* Keeps every message, newline-separated, in last[]. */
typedef struct { int n; char last[4096]; } log_box;
static void capture(void *user, ibm_log_level level, const char *msg)
{
    log_box *b = (log_box *)user;
    size_t len = strlen(b->last);
    (void)level;
    b->n++;
    if (len + strlen(msg) + 2 < sizeof b->last) { strcat(b->last, msg); strcat(b->last, "\n"); }
}

static void test_bad_desc_is_named(void **state)
{
    ibm_world_desc d = ibm_world_default_desc();
    ibm_world *w = NULL;
    log_box box;
    (void)state;
    memset(&box, 0, sizeof box);
    d.logger.fn = capture;
    d.logger.user = &box;
    d.capacity = 10;
    d.bio.dt = -5;
    assert_int_equal(ibm_world_create(&d, &w), IBM_ERR_INVALID);
    assert_null(w);
    assert_non_null(strstr(box.last, "dt = -5"));
    d.bio.dt = 1000;
    d.bio.split_min = 0.7;          /* above split_max */
    assert_int_equal(ibm_world_create(&d, &w), IBM_ERR_INVALID);
    assert_non_null(strstr(box.last, "[0.7, 0.6]"));
    d.bio.split_min = 0.4;
    d.kinetics.group[IBM_HET].death_diameter = 2e-6; /* above the division diameter */
    assert_int_equal(ibm_world_create(&d, &w), IBM_ERR_INVALID);
    assert_non_null(strstr(box.last, "HET"));
    d = ibm_world_default_desc();
    d.logger.fn = capture; d.logger.user = &box;
    d.capacity = 10;
    d.bio.dt = 1e6;                 /* b dt = 3.7 > 1: Euler would go negative */
    assert_int_equal(ibm_world_create(&d, &w), IBM_ERR_UNSTABLE);
    assert_non_null(strstr(box.last, "dt = 1e+06"));
    d.bio.integrator = IBM_EXACT;   /* the exact integrator has no such limit */
    assert_int_equal(ibm_world_create(&d, &w), IBM_OK);
    ibm_world_destroy(w);
    /* the default voxels follow the box: the detachment box 200 x 40 x 100 um
       gets 60 x 12 x 30 voxels of 100/30 um */
    d.box.lx = 200e-6;
    assert_int_equal(ibm_world_create(&d, &w), IBM_OK);
    assert_int_equal(w->voxels.nx, 60);
    assert_int_equal(w->voxels.ny, 12);
    assert_int_equal(w->voxels.nz, 30);
    /* h = lz / 30 with lz = 100e-6: the same one division (equal bits); 1e-15 = 9 u */
    assert_true(rel(w->voxels.h, 100e-6 / 30) < 1e-15);
    ibm_world_destroy(w);
    /* voxels that do not tile the box are refused */
    d.voxels.nx = 30; d.voxels.ny = 12; d.voxels.nz = 30; d.voxels.h = 3e-6;
    assert_int_equal(ibm_world_create(&d, &w), IBM_ERR_INVALID);
    assert_non_null(strstr(box.last, "do not tile the box"));
}

/* ---- random numbers ------------------------------------------------------ */

static void test_philox_known_answers(void **state)
{
    /* Known-answer vectors of Random123's kat_vectors for philox4x32_10. */
    const uint32_t c0[4] = { 0, 0, 0, 0 }, k0[2] = { 0, 0 };
    const uint32_t e0[4] = { 0x6627e8d5u, 0xe169c58du, 0xbc57ac4cu, 0x9b00dbd8u };
    const uint32_t c1[4] = { 0xffffffffu, 0xffffffffu, 0xffffffffu, 0xffffffffu }, k1[2] = { 0xffffffffu, 0xffffffffu };
    const uint32_t e1[4] = { 0x408f276du, 0x41c83b0eu, 0xa20bc7c6u, 0x6d5451fdu };
    const uint32_t c2[4] = { 0x243f6a88u, 0x85a308d3u, 0x13198a2eu, 0x03707344u }, k2[2] = { 0xa4093822u, 0x299f31d0u };
    const uint32_t e2[4] = { 0xd16cfe09u, 0x94fdccebu, 0x5001e420u, 0x24126ea1u };
    uint32_t out[4];
    int i;
    (void)state;
    ibm_philox4x32(c0, k0, out);
    for (i = 0; i < 4; i++) assert_int_equal(out[i], e0[i]);
    ibm_philox4x32(c1, k1, out);
    for (i = 0; i < 4; i++) assert_int_equal(out[i], e1[i]);
    ibm_philox4x32(c2, k2, out);
    for (i = 0; i < 4; i++) assert_int_equal(out[i], e2[i]);
}

static void test_rng_streams(void **state)
{
    ibm_rng a = ibm_rng_make(7, 42, 3, IBM_RNG_DIVIDE), b = ibm_rng_make(7, 42, 3, IBM_RNG_DIVIDE);
    ibm_rng c = ibm_rng_make(7, 42, 3, IBM_RNG_EXCRETE), e = ibm_rng_make(7, 42, 4, IBM_RNG_DIVIDE);
    double sum = 0, sum2 = 0, nsum = 0, nsum2 = 0, x;
    int i, n = 200000, same_c = 0, same_e = 0;
    (void)state;
    for (i = 0; i < 100; i++) {
        uint32_t va = ibm_rng_u32(&a);
        assert_int_equal(va, ibm_rng_u32(&b));      /* same key: same stream */
        same_c += va == ibm_rng_u32(&c);
        same_e += va == ibm_rng_u32(&e);
    }
    assert_true(same_c < 3 && same_e < 3);           /* other purpose or step: other stream */
    a = ibm_rng_make(1, 2, 3, IBM_RNG_USER);
    for (i = 0; i < n; i++) {
        x = ibm_rng_uniform(&a);
        assert_true(x >= 0 && x < 1);
        sum += x; sum2 += x * x;
        x = ibm_rng_normal(&a);
        nsum += x; nsum2 += x * x;
    }
    /* Moments: uniform mean 1/2 (sd of the mean 0.29/sqrt(n) = 6.5e-4),
       variance 1/12; normal mean 0 (sd 2.2e-3), variance 1 (sd 3.2e-3).
       Bounds at about 5 standard deviations. */
    assert_true(fabs(sum / n - 0.5) < 3.5e-3);
    assert_true(fabs(sum2 / n - sum * sum / ((double)n * n) - 1.0 / 12) < 1.5e-3);
    assert_true(fabs(nsum / n) < 1.2e-2);
    assert_true(fabs(nsum2 / n - 1) < 1.6e-2);
}

/* Chi-square of n points on the sphere in 200 equal-area bins (10 bands of z,
   each of equal area by Archimedes, times 20 sectors of azimuth). */
static double sphere_chi2(const double *dirs, int n)
{
    int counts[200] = { 0 }, i;
    double chi2 = 0, expect = n / 200.0;
    for (i = 0; i < n; i++) {
        const double *d = dirs + 3 * i;
        int band = (int)floor((d[2] + 1) / 2 * 10), sector;
        double phi = atan2(d[1], d[0]) + PI;
        if (band > 9) band = 9;
        if (band < 0) band = 0;
        sector = (int)floor(phi / (2 * PI) * 20);
        if (sector > 19) sector = 19;
        counts[band * 20 + sector]++;
    }
    for (i = 0; i < 200; i++) chi2 += (counts[i] - expect) * (counts[i] - expect) / expect;
    return chi2;
}

/* chi^2 quantile of 199 degrees of freedom at p = 0.999 by Wilson-Hilferty:
   199 (1 - 2/(9*199) + 3.090 sqrt(2/(9*199)))^3 = 266.4. A uniform generator
   exceeds it with probability 0.001 (the seed is fixed, so the outcome is
   reproducible). */
#define CHI2_199_P999 266.4

static void test_rng_direction_uniform(void **state)
{
    int n = 200000, i;
    double *d = (double *)malloc(sizeof(double) * 3 * (size_t)n);
    ibm_rng r = ibm_rng_make(11, 0, 0, IBM_RNG_USER);
    (void)state;
    for (i = 0; i < n; i++) {
        ibm_rng_direction(&r, d + 3 * i);
        /* s = sqrt(1 - z^2), (s cos, s sin, z): about 10 roundings of O(1)
           values and cos, sin within an ulp (u = 1.1e-16): |d|^2 - 1 within
           ~12 u = 1.3e-15 (measured 4.4e-16); asserted at 1e-14 */
        assert_true(fabs(d[3 * i] * d[3 * i] + d[3 * i + 1] * d[3 * i + 1] + d[3 * i + 2] * d[3 * i + 2] - 1) < 1e-14);
    }
    assert_true(sphere_chi2(d, n) < CHI2_199_P999);
    /* The test has power: NUFEB's draw (polar angle uniform in [0, pi))
       crowds the poles and fails it by far. */
    for (i = 0; i < n; i++) {
        double th = PI * ibm_rng_uniform(&r), ph = 2 * PI * ibm_rng_uniform(&r);
        d[3 * i] = sin(th) * cos(ph); d[3 * i + 1] = sin(th) * sin(ph); d[3 * i + 2] = cos(th);
    }
    assert_true(sphere_chi2(d, n) > 10 * CHI2_199_P999);
    free(d);
}

/* ---- pool ------------------------------------------------------------------ */

static void test_pool_add_remove_permute(void **state)
{
    ibm_pool p;
    size_t bytes = ibm_pool_mem_size(8, 2), i, idx;
    void *mem = malloc(bytes);
    ibm_agent a;
    size_t order[5] = { 4, 2, 0, 3, 1 }, bad[5] = { 0, 1, 1, 2, 3 };
    (void)state;
    assert_int_equal(ibm_pool_init(&p, 8, 2, mem, bytes), IBM_OK);
    memset(&a, 0, sizeof a);
    for (i = 0; i < 5; i++) {
        a.x = (double)i; a.mass = 10.0 + (double)i; a.group = (int32_t)i;
        assert_int_equal(ibm_pool_add(&p, &a, &idx), IBM_OK);
        assert_int_equal(idx, i);
        p.conc[2 * i] = 100.0 + (double)i; p.conc[2 * i + 1] = 200.0 + (double)i;
    }
    assert_int_equal(p.id[0], 1);
    assert_int_equal(ibm_pool_permute(&p, bad), IBM_ERR_INVALID);   /* not a permutation */
    for (i = 0; i < 5; i++) assert_int_equal(p.id[i], i + 1);        /* ... and nothing moved */
    assert_int_equal(ibm_pool_permute(&p, order), IBM_OK);
    for (i = 0; i < 5; i++) {
        assert_int_equal(p.id[i], order[i] + 1);
        assert_true(p.x[i] == (double)order[i] && p.mass[i] == 10.0 + (double)order[i]);
        assert_int_equal(p.group[i], (int32_t)order[i]);
        assert_true(p.conc[2 * i + 1] == 200.0 + (double)order[i]);
    }
    ibm_pool_remove(&p, 1);                     /* id 3: the last (id 2) moves in */
    assert_int_equal(p.count, 4);
    assert_int_equal(p.id[1], 2);
    assert_true(p.conc[2 * 1] == 101.0);
    assert_int_equal(ibm_pool_find(&p, 3), (size_t)-1);
    assert_int_equal(ibm_pool_find(&p, 4), 3);
    assert_int_equal(ibm_pool_add(&p, &a, &idx), IBM_OK);
    assert_int_equal(p.id[idx], 6);             /* ids are never reused */
    while (p.count < 8) ibm_pool_add(&p, &a, NULL);
    assert_int_equal(ibm_pool_add(&p, &a, NULL), IBM_ERR_POOL_FULL);
    free(mem);
}

/* ---- kinetics -------------------------------------------------------------- */

static void test_monod_forms(void **state)
{
    (void)state;
    assert_true(ibm_monod(1.0, 3.0) == 0.25);
    assert_true(ibm_inhibition(1.0, 3.0) == 0.75);
    assert_true(ibm_monod(0.0, 0.0) == 1.0);       /* K = 0: no limitation, even at S = 0 */
    assert_true(ibm_inhibition(5.0, 0.0) == 1.0);
    assert_true(ibm_monod(-1.0, 1.0) == 0.0);      /* negative read as zero */
}

static void test_table1_rates_by_hand(void **state)
{
    ibm_kinetics k;
    ibm_rates r;
    double S = 1e-4, mu = (1.0 / 3600) * S / (3.5e-5 + S), b = 1.33e-2 / 3600;
    (void)state;
    ibm_kinetics_preset_table1(&k);
    ibm_kinetics_eval(&k, &S, -1, &r);
    /* Round-off (u = 1.1e-16): mu_m = 1 / 3600 and K + S are the same
       operations here and in ibm.h; the rate mu_m (S / (K + S)) and the
       test's (mu_m S) / (K + S) differ by their last 2 roundings each: <= 4 u.
       The products with a shared constant (0.18 / 0.61, -1 / 0.61) add 1
       rounding a side and the constant's own (1 / 0.61 vs / 0.61) 1-2: the
       growth within 4 u, the EPS rate 6 u, q 7 u, all below 1e-15 = 9 u; b
       is the same division on both sides, and q of EPS and inert is 1.0 b
       (exact). The derivative: 4 roundings in ibm.h, 3 here, 7 u (< 1e-14). */
    assert_true(rel(r.growth[IBM_HET], mu) < 1e-15);
    assert_true(rel(r.loss[IBM_HET], b) < 1e-15);
    assert_true(rel(r.eps[IBM_HET], 0.18 / 0.61 * mu) < 1e-15);
    assert_true(rel(r.q[IBM_HET][IBM_SUB], -mu / 0.61) < 1e-15);
    /* d/dS of -mu_m S/(K+S)/Y = -mu_m K/(K+S)^2/Y */
    assert_true(rel(r.dq[IBM_HET][IBM_SUB], -(1.0 / 3600) * 3.5e-5 / ((3.5e-5 + S) * (3.5e-5 + S)) / 0.61) < 1e-14);
    assert_true(rel(r.q[IBM_EPS][IBM_SUB], b) < 1e-15);      /* EPS decays to substrate */
    assert_true(rel(r.q[IBM_INERT][IBM_SUB], b) < 1e-15);
    assert_true(r.growth[IBM_AOB] == 0 && r.growth[IBM_NOB] == 0);
}

/* The nitrifier preset's rates by hand. The constants are those of NUFEB's
   nitrifying-biofilm example as it gives them, in 1/s and kg/m^3 (mu 6.9e-5,
   2.3727e-5, 1.6782e-5; decay 9.17e-7, 1.27314e-6; maintenance 3.694e-6,
   1.505e-6, 6.94e-7; EPS decay 1.96759e-6; the affinities and yields), typed
   here from that source, not from ibm.h; the Monod factors and the
   stoichiometry are the paper's. Each rate is a few products and one sum,
   so 1e-14 relative (about 50 ulps) bounds the rounding of either order. */
static void test_nitrifier_rates_by_hand(void **state)
{
    ibm_kinetics k;
    ibm_rates r;
    /* S, O2, NH4, NO2, NO3 */
    double c[5] = { 2e-3, 3e-4, 5e-4, 1e-4, 2e-4 };
    double YH = 0.61, YA = 0.15, YN = 0.041, ox = 1 - 0.61 - 0.18;
    double MS = 2e-3 / (4e-3 + 2e-3), MO = 3e-4 / (2e-4 + 3e-4), IO = 2e-4 / (2e-4 + 3e-4);
    double aer = 6.9e-5 * MS * MO;
    double no3 = 0.6 * 6.9e-5 * MS * (2e-4 / (3e-4 + 2e-4)) * IO;
    double no2 = 0.6 * 6.9e-5 * MS * (1e-4 / (3e-4 + 1e-4)) * IO;
    double aob = 2.3727e-5 * (5e-4 / (1e-3 + 5e-4)) * (3e-4 / (5e-4 + 3e-4));
    double nob = 1.6782e-5 * (1e-4 / (1.3e-3 + 1e-4)) * (3e-4 / (6.8e-4 + 3e-4));
    double mH = 3.694e-6 * MO, mA = 1.505e-6 * (3e-4 / (5e-4 + 3e-4)), mN = 6.94e-7 * (3e-4 / (6.8e-4 + 3e-4));
    (void)state;
    ibm_kinetics_preset_nitrifier(&k);
    assert_int_equal(ibm_kinetics_validate(&k, NULL), IBM_OK);
    ibm_kinetics_eval(&k, c, -1, &r);
    assert_true(rel(r.growth[IBM_HET], aer + no3 + no2) < 1e-14);
    assert_true(rel(r.loss[IBM_HET], 9.17e-7 + mH) < 1e-14);
    assert_true(rel(r.q[IBM_HET][IBM_SUB], -(aer + no3 + no2) / YH) < 1e-14);
    assert_true(rel(r.q[IBM_HET][IBM_O2], -ox / YH * aer - mH) < 1e-14);
    assert_true(rel(r.q[IBM_HET][IBM_NO3], -ox / (2.86 * YH) * no3) < 1e-14);
    assert_true(rel(r.q[IBM_HET][IBM_NO2], -ox / (1.17 * YH) * no2) < 1e-14);
    assert_true(rel(r.growth[IBM_AOB], aob) < 1e-14);
    assert_true(rel(r.q[IBM_AOB][IBM_NH4], -aob / YA) < 1e-14);
    assert_true(rel(r.q[IBM_AOB][IBM_NO2], aob / YA) < 1e-14);
    assert_true(rel(r.q[IBM_AOB][IBM_O2], -(3.42 - YA) / YA * aob - mA) < 1e-14);
    assert_true(rel(r.growth[IBM_NOB], nob) < 1e-14);
    assert_true(rel(r.q[IBM_NOB][IBM_NO2], -nob / YN) < 1e-14);
    assert_true(rel(r.q[IBM_NOB][IBM_NO3], nob / YN) < 1e-14);
    assert_true(rel(r.q[IBM_NOB][IBM_O2], -(1.15 - YN) / YN * nob - mN) < 1e-14);
    assert_true(rel(r.q[IBM_EPS][IBM_SUB], 1.96759e-6) < 1e-15);
}

static void test_derivatives_match_differences(void **state)
{
    /* dq/dS against a central difference for every group and solute:
       h = 1e-6 S gives truncation ~ h^2 q''' ~ 1e-12 relative and rounding
       ~ 1e-16 / 1e-6 = 1e-10 relative, so 1e-7 is a safe bound. */
    ibm_kinetics k;
    ibm_rates r, rp, rm;
    double c[5] = { 2e-3, 3e-4, 5e-4, 1e-4, 2e-4 }, cp[5], cm[5];
    int g, s;
    (void)state;
    ibm_kinetics_preset_nitrifier(&k);
    ibm_kinetics_eval(&k, c, -1, &r);
    for (s = 0; s < 5; s++) {
        double h = 1e-6 * c[s];
        memcpy(cp, c, sizeof c); memcpy(cm, c, sizeof c);
        cp[s] += h; cm[s] -= h;
        ibm_kinetics_eval(&k, cp, -1, &rp);
        ibm_kinetics_eval(&k, cm, -1, &rm);
        for (g = 0; g < k.n_groups; g++) {
            double fd = (rp.q[g][s] - rm.q[g][s]) / (2 * h);
            if (fd == 0 && r.dq[g][s] == 0) continue;
            assert_true(fabs(fd - r.dq[g][s]) <= 1e-7 * fabs(fd) + 1e-20);
        }
    }
}

static void test_reaction_is_density_weighted_eval(void **state)
{
    ibm_kinetics k;
    ibm_rates r;
    double c[5] = { 2e-3, 3e-4, 5e-4, 1e-4, 2e-4 }, rho[5] = { 10, 20, 30, 40, 50 }, R[5], dR[5];
    int g, s;
    (void)state;
    ibm_kinetics_preset_nitrifier(&k);
    ibm_kinetics_eval(&k, c, -1, &r);
    ibm_kinetics_reaction(&k, c, rho, R, dR);
    for (s = 0; s < 5; s++) {
        double sum = 0, dsum = 0;
        double asum = 0, adsum = 0;
        for (g = 0; g < 5; g++) {
            sum += rho[g] * r.q[g][s]; dsum += rho[g] * r.dq[g][s];
            asum += fabs(rho[g] * r.q[g][s]); adsum += fabs(rho[g] * r.dq[g][s]);
        }
        /* a sum of 5 products, each way within 6 u sum |terms| (the standard
           bound (n + 1) u for n = 5), whatever the order: 12 u = 6 eps apart
           at most (the same order here: equal bits, measured) */
        assert_true(fabs(R[s] - sum) <= 6 * DBL_EPSILON * asum);
        assert_true(fabs(dR[s] - dsum) <= 6 * DBL_EPSILON * adsum);
    }
}

/* ---- growth (Eq. 1) -------------------------------------------------------- */

/* Table 1 kinetics without division, death or EPS, so that one agent grows. */
static ibm_kinetics growth_only(void)
{
    ibm_kinetics k;
    ibm_kinetics_preset_table1(&k);
    k.group[IBM_HET].div_diameter = 0;
    k.group[IBM_HET].death_diameter = 0;
    k.group[IBM_HET].eps_ratio = 0;
    return k;
}

static void test_growth_exact_and_euler(void **state)
{
    ibm_kinetics k = growth_only();
    double S = 1e-4, mu = (1.0 / 3600) * S / (3.5e-5 + S) - 1.33e-2 / 3600;
    int integ, n;
    (void)state;
    for (integ = 0; integ < 2; integ++) {
        ibm_world_desc d = ibm_world_default_desc();
        ibm_world *w = NULL;
        double m0, expect;
        d.kinetics = k;
        d.capacity = 4;
        d.bio.integrator = integ ? IBM_EXACT : IBM_EULER;
        d.bio.dt = 600;
        assert_int_equal(ibm_world_create(&d, &w), IBM_OK);
        ibm_world_add_agent(w, IBM_HET, 1e-6, 1e-6, 1e-6, 0, NULL);
        m0 = w->pool.mass[0];
        ibm_pool_fill_conc(&w->pool, &S);
        ibm_world_add_phase(w, "bio", ibm_bio_phase, NULL, 1, 0);
        for (n = 0; n < 50; n++) assert_int_equal(ibm_world_step(w), IBM_OK);
        /* 50 steps of relative rounding 1e-16 each stay well below 1e-12 */
        expect = integ ? m0 * exp(mu * 600 * 50) : m0 * pow(1 + mu * 600, 50);
        assert_true(rel(w->pool.mass[0], expect) < 1e-12);
        assert_true(rel(w->time, 50 * 600.0) < 1e-15);
        ibm_world_destroy(w);
    }
}

/* ---- division ----------------------------------------------------------------- */

static void test_division_conserves_and_is_isotropic(void **state)
{
    /* 1e5 cells just at the division diameter divide in one step. */
    ibm_kinetics k;
    ibm_world *w;
    const int n = 100000;
    double S = 1e-4, *dirs, eps0 = 1e-17;
    double mu, b = 1.33e-2 / 3600, dt = 1000;
    int i, pairs = 0;
    (void)state;
    ibm_kinetics_preset_table1(&k);
    k.group[IBM_HET].eps_ratio = 0;            /* shells stay on: EPS must split too */
    w = make_world(&k, 2 * (size_t)n, 5);
    for (i = 0; i < n; i++) {
        size_t j;
        ibm_world_add_agent(w, IBM_HET, 50e-6, 20e-6, 50e-6, ibm_world_mass_of_diameter(w, IBM_HET, 1.36e-6), &j);
        w->pool.eps_mass[j] = eps0;
    }
    ibm_pool_fill_conc(&w->pool, &S);
    assert_int_equal(ibm_bio_step(w), IBM_OK);
    assert_int_equal(w->pool.count, 2 * (size_t)n);
    assert_int_equal(w->ledger.divisions, (uint64_t)n);
    mu = (1.0 / 3600) * S / (3.5e-5 + S);
    dirs = (double *)malloc(sizeof(double) * 3 * (size_t)n);
    for (i = 0; i < n; i++) {
        /* the mother (id i+1) keeps slot i; its daughter has parent i+1 */
        size_t j = (size_t)n + (size_t)i;
        double m0 = ibm_world_mass_of_diameter(w, IBM_HET, 1.36e-6);
        double m1 = m0 + (mu - b) * m0 * dt, e1 = eps0 + 0.18 / 0.61 * mu * m0 * dt;
        double tot = w->pool.mass[i] + w->pool.mass[j], f = w->pool.mass[i] / tot;
        double dx = w->pool.x[i] - w->pool.x[j], dy = w->pool.y[i] - w->pool.y[j], dz = w->pool.z[i] - w->pool.z[j];
        double dist = sqrt(dx * dx + dy * dy + dz * dz);
        assert_int_equal(w->pool.parent[j], w->pool.id[i]);
        /* Round-off (u = 1.1e-16). The grown mass: m0 + mu I - b I with
           I = m0 dt in ibm.h, m0 + (mu - b) m0 dt here, within 4 u; the
           split m_b = m - f m, m_a = m - m_b, m_a + m_b adds <= 2 u: < 10 u
           = 1.1e-15 for the masses and the shells, asserted at 1e-14 */
        assert_true(rel(tot, m1) < 1e-14);                   /* biomass conserved */
        assert_true(rel(w->pool.eps_mass[i] + w->pool.eps_mass[j], e1) < 1e-14);
        /* the drawn fraction is in [split_min, split_max] = [0.4, 0.6]; the
           mass fraction m_a / (m_a + m_b) is within 5.1 u of it relative
           (the roundings of f m, m - f m, m - m_b, the sum and the quotient,
           that of m - f m weighted (1 - f) / f <= 1.5): 3.4e-16 at f = 0.6 */
        assert_true(f >= 0.4 - 1e-15 && f <= 0.6 + 1e-15);
        /* the shell split the same way: two fractions each 5.1 u from the
           draw, 10.2 u = 1.1e-15 apart at most */
        assert_true(rel(w->pool.eps_mass[i] / (w->pool.eps_mass[i] + w->pool.eps_mass[j]), f) < 1e-14);
        /* daughters touch (outer radii) and never coincide. The centres
           x +- dir (1 - f or f) L near 50 um round to half an ulp (3.4e-21 in
           x and z, 1.7e-21 in y); their differences are exact (Sterbenz), so
           dist is off by <= 1.1e-20 m, 1e-14 of L ~ 1.1 um, plus ~20 u for the
           products, |dir| - 1 and the sqrt: < 1.3e-14 (measured 6.7e-15) */
        assert_true(rel(dist, w->pool.outer_radius[i] + w->pool.outer_radius[j]) < 1e-13);
        /* centre of mass kept: the offsets weigh out to L |m_a / tot - f|,
           ~ 1e-6 x 5 u = 5e-22 m; the stored centres add half an ulp of 50 um
           (3.4e-21) and the weighted mean 4 roundings of 50 um (5.5e-21
           each): < 3e-20 m (measured 6.8e-21, one ulp); asserted at 1e-19 */
        assert_true(fabs((w->pool.mass[i] * w->pool.x[i] + w->pool.mass[j] * w->pool.x[j]) / tot - 50e-6) < 1e-19);
        dirs[3 * pairs] = dx / dist; dirs[3 * pairs + 1] = dy / dist; dirs[3 * pairs + 2] = dz / dist;
        pairs++;
    }
    assert_true(sphere_chi2(dirs, pairs) < CHI2_199_P999);
    free(dirs);
    ibm_world_destroy(w);
}

/* ---- death, removal, decay --------------------------------------------------- */

static void test_death_and_removal_thresholds(void **state)
{
    ibm_kinetics k;
    ibm_world *w;
    double S = 0, b = 1.33e-2 / 3600, dt = 1000, shrink = 1 - b * dt;
    double m_just_above, m_just_below, m_rm_above, m_rm_below;
    size_t i;
    (void)state;
    ibm_kinetics_preset_table1(&k);
    w = make_world(&k, 16, 3);
    /* masses that land just above / just below 0.8 um (death) and 0.1 um
       (removal) after one step of pure decay, m1 = m0 (1 - b dt) */
    m_just_above = ibm_world_mass_of_diameter(w, IBM_HET, 0.8e-6) * (1 + 1e-9) / shrink;
    m_just_below = ibm_world_mass_of_diameter(w, IBM_HET, 0.8e-6) * (1 - 1e-9) / shrink;
    m_rm_above = ibm_world_mass_of_diameter(w, IBM_INERT, 0.1e-6) * (1 + 1e-9) / shrink;
    m_rm_below = ibm_world_mass_of_diameter(w, IBM_INERT, 0.1e-6) * (1 - 1e-9) / shrink;
    ibm_world_add_agent(w, IBM_HET, 10e-6, 1e-6, 1e-6, m_just_above, NULL);
    ibm_world_add_agent(w, IBM_HET, 20e-6, 1e-6, 1e-6, m_just_below, NULL);
    ibm_world_add_agent(w, IBM_INERT, 30e-6, 1e-6, 1e-6, m_rm_above, NULL);
    ibm_world_add_agent(w, IBM_INERT, 40e-6, 1e-6, 1e-6, m_rm_below, NULL);
    ibm_pool_fill_conc(&w->pool, &S);
    assert_int_equal(ibm_bio_step(w), IBM_OK);
    assert_int_equal(w->pool.count, 3);
    i = ibm_pool_find(&w->pool, 1); assert_int_equal(w->pool.group[i], IBM_HET);
    i = ibm_pool_find(&w->pool, 2); assert_int_equal(w->pool.group[i], IBM_INERT);
    assert_true(ibm_pool_find(&w->pool, 3) != (size_t)-1);
    assert_int_equal(ibm_pool_find(&w->pool, 4), (size_t)-1);
    assert_int_equal(w->ledger.deaths, 1);
    assert_int_equal(w->ledger.removals, 1);
    /* m0 - b (m0 dt) in ibm.h (the decrement 4e-3 of m0, so ~1 u) against
       m0 (1 - b dt) here (~2 u): within 3 u = 3.3e-16 */
    assert_true(rel(w->ledger.removed, m_rm_below * shrink) < 1e-15);
    ibm_world_destroy(w);
}

static void test_decay_returns_what_it_removes(void **state)
{
    ibm_kinetics k;
    ibm_world *w;
    double S = 0, m0, lostsum = 0;
    int step;
    (void)state;
    ibm_kinetics_preset_table1(&k);
    w = make_world(&k, 4, 3);
    ibm_world_add_agent(w, IBM_EPS, 10e-6, 1e-6, 1e-6, 0, NULL);
    ibm_world_add_agent(w, IBM_INERT, 20e-6, 1e-6, 1e-6, 0, NULL);
    m0 = w->pool.mass[0] + w->pool.mass[1];
    ibm_pool_fill_conc(&w->pool, &S);
    for (step = 0; step < 20; step++) {
        double before = w->pool.mass[0] + w->pool.mass[1], after;
        assert_int_equal(ibm_bio_step(w), IBM_OK);
        after = w->pool.mass[0] + w->pool.mass[1];
        /* the substrate gained equals the mass the agents lost, exactly but for
           the rounding of two subtractions (1e-15 relative) */
        assert_true(rel(w->ledger.solute[IBM_SUB], before - after) < 1e-12);
        assert_true(w->ledger.solute[IBM_SUB] == w->ledger.lost[IBM_EPS] + w->ledger.lost[IBM_INERT]);
        lostsum += before - after;
    }
    assert_true(rel(w->total.solute[IBM_SUB], m0 - (w->pool.mass[0] + w->pool.mass[1])) < 1e-12);
    assert_true(rel(w->total.solute[IBM_SUB], lostsum) < 1e-12);
    ibm_world_destroy(w);
}

/* ---- the ledger in a closed system ------------------------------------------------ */

static double agent_mass(const ibm_world *w)
{
    double m = 0;
    size_t i;
    for (i = 0; i < w->pool.count; i++) m += w->pool.mass[i] + w->pool.eps_mass[i];
    return m;
}

static void test_ledger_closes(void **state)
{
    /* A closed system: all substrate taken up becomes biomass or EPS and all
       decay returns to the substrate (stoichiometry -(1 + Y_EPS/Y) and +1), so
       agents + substrate + removed mass is a conserved total. */
    ibm_kinetics k;
    ibm_world *w;
    double S = 5e-5, M0, S_total, removed = 0, m_before;
    int step, i;
    (void)state;
    ibm_kinetics_preset_table1(&k);
    k.process[0].stoich[IBM_SUB] = -(1 + k.process[0].eps_yield);   /* HET growth */
    k.process[1].stoich[IBM_SUB] = 1;                               /* HET decay returns too */
    /* fast decay, so that within 100 steps cells die and particles are removed */
    k.process[1].rate_max = 2e-5;                                   /* HET */
    k.process[2].rate_max = 2e-4;                                   /* EPS */
    k.process[3].rate_max = 2e-4;                                   /* inert */
    w = make_world(&k, 100000, 9);
    for (i = 0; i < 10; i++) ibm_world_add_agent(w, IBM_HET, (5 + 10 * i) * 1e-6, 20e-6, 0.5e-6, 0, NULL);
    ibm_pool_fill_conc(&w->pool, &S);
    M0 = agent_mass(w);
    S_total = 1e-12;        /* substrate mass in an imagined reactor (kg) */
    for (step = 0; step < 100; step++) {
        /* half the steps starve the agents so that some die, decay and are removed */
        double c = step < 35 ? S : 0;
        ibm_pool_fill_conc(&w->pool, &c);
        m_before = agent_mass(w);
        assert_int_equal(ibm_bio_step(w), IBM_OK);
        {
            double dm = agent_mass(w) - m_before, grown = 0, lost = 0;
            int g;
            for (g = 0; g < k.n_groups; g++) { grown += w->ledger.grown[g]; lost += w->ledger.lost[g]; }
            /* the step's own balance: rounding of sums over 1e4 agents ~ 1e-12 relative */
            assert_true(fabs(dm - (grown - lost + w->ledger.eps_produced - w->ledger.removed)) <= 1e-12 * m_before);
        }
        removed += w->ledger.removed;
    }
    assert_true(w->total.divisions > 0 && w->total.excretions > 0 && w->total.deaths > 0);
    /* agents + substrate + removed = initial, to 1e-12 of the total */
    assert_true(fabs(agent_mass(w) + (S_total + w->total.solute[IBM_SUB]) + removed - (M0 + S_total))
                <= 1e-12 * (M0 + S_total + fabs(w->total.solute[IBM_SUB])));
    ibm_world_destroy(w);
}

/* ---- determinism ------------------------------------------------------------------- */

static ibm_world *grown_colony(uint64_t seed, int steps_before, int permute, int steps_after)
{
    ibm_world *w = make_world(NULL, 50000, seed);
    double S = 1e-4;
    int i;
    for (i = 0; i < 8; i++) ibm_world_add_agent(w, IBM_HET, (5 + 12 * i) * 1e-6, 20e-6, 0.5e-6, 0, NULL);
    ibm_world_add_phase(w, "bio", ibm_bio_phase, NULL, 1, 0);
    for (i = 0; i < steps_before; i++) { ibm_pool_fill_conc(&w->pool, &S); assert_int_equal(ibm_world_step(w), IBM_OK); }
    if (permute) {
        /* a reversal and a rotation: every agent changes index */
        size_t n = w->pool.count, *order = (size_t *)malloc(n * sizeof(size_t)), j;
        for (j = 0; j < n; j++) order[j] = (n - 1 - j + n / 3) % n;
        assert_int_equal(ibm_pool_permute(&w->pool, order), IBM_OK);
        free(order);
    }
    for (i = 0; i < steps_after; i++) { ibm_pool_fill_conc(&w->pool, &S); assert_int_equal(ibm_world_step(w), IBM_OK); }
    return w;
}

static void test_same_seed_same_bytes(void **state)
{
    ibm_world *a = grown_colony(77, 30, 0, 0), *b = grown_colony(77, 30, 0, 0), *c = grown_colony(78, 30, 0, 0);
    size_t n = a->pool.count;
    (void)state;
    assert_true(n > 100);
    assert_int_equal(n, b->pool.count);
    assert_memory_equal(a->pool.x, b->pool.x, n * sizeof(double));
    assert_memory_equal(a->pool.y, b->pool.y, n * sizeof(double));
    assert_memory_equal(a->pool.z, b->pool.z, n * sizeof(double));
    assert_memory_equal(a->pool.mass, b->pool.mass, n * sizeof(double));
    assert_memory_equal(a->pool.eps_mass, b->pool.eps_mass, n * sizeof(double));
    assert_memory_equal(a->pool.id, b->pool.id, n * sizeof(uint64_t));
    assert_memory_equal(a->pool.group, b->pool.group, n * sizeof(int32_t));
    assert_memory_equal(&a->total, &b->total, sizeof a->total);
    /* another seed gives another colony */
    assert_true(c->pool.count != n || memcmp(a->pool.x, c->pool.x, n * sizeof(double)) != 0);
    ibm_world_destroy(a); ibm_world_destroy(b); ibm_world_destroy(c);
}

static void test_permuted_pool_same_state_per_id(void **state)
{
    ibm_world *a = grown_colony(5, 30, 0, 0), *b = grown_colony(5, 15, 1, 15);
    size_t i;
    (void)state;
    assert_int_equal(a->pool.count, b->pool.count);
    for (i = 0; i < a->pool.count; i++) {
        size_t j = ibm_pool_find(&b->pool, a->pool.id[i]);
        assert_true(j != (size_t)-1);
        assert_memory_equal(&a->pool.x[i], &b->pool.x[j], sizeof(double));
        assert_memory_equal(&a->pool.y[i], &b->pool.y[j], sizeof(double));
        assert_memory_equal(&a->pool.z[i], &b->pool.z[j], sizeof(double));
        assert_memory_equal(&a->pool.mass[i], &b->pool.mass[j], sizeof(double));
        assert_memory_equal(&a->pool.eps_mass[i], &b->pool.eps_mass[j], sizeof(double));
        assert_int_equal(a->pool.parent[i], b->pool.parent[j]);
        assert_int_equal(a->pool.group[i], b->pool.group[j]);
    }
    ibm_world_destroy(a); ibm_world_destroy(b);
}

/* ---- pool full ------------------------------------------------------------------------ */

static void test_pool_full_changes_nothing(void **state)
{
    ibm_world_desc d = ibm_world_default_desc();
    ibm_world w, before;
    size_t bytes;
    char *mem, *copy;
    double S = 1e-4;
    int i;
    ibm_result r = IBM_OK;
    log_box box;
    (void)state;
    memset(&box, 0, sizeof box);
    d.capacity = 40;
    d.logger.fn = capture; d.logger.user = &box;
    bytes = ibm_world_mem_size(&d);
    mem = (char *)calloc(1, bytes);
    copy = (char *)malloc(bytes);
    assert_int_equal(ibm_world_init(&d, mem, bytes, &w), IBM_OK);
    for (i = 0; i < 4; i++) ibm_world_add_agent(&w, IBM_HET, (10 + 20 * i) * 1e-6, 20e-6, 0.5e-6, 0, NULL);
    ibm_world_add_phase(&w, "bio", ibm_bio_phase, NULL, 1, 0);
    for (i = 0; i < 100 && r == IBM_OK; i++) {
        ibm_pool_fill_conc(&w.pool, &S);
        memcpy(copy, mem, bytes);
        before = w;
        r = ibm_world_step(&w);
    }
    assert_int_equal(r, IBM_ERR_POOL_FULL);
    assert_non_null(strstr(box.last, "capacity of 40"));
    /* every byte of the pool's arrays (x .. conc are laid out in one run,
       up to the pool's own scratch), over the whole capacity, and of the world
       struct as before the step; the step's scratch (next masses) may differ */
    {
        size_t off = (size_t)((char *)w.pool.x - mem), len = (size_t)((char *)w.pool.scratch - (char *)w.pool.x);
        assert_true(len >= (16 * 8 + 4) * d.capacity);  /* 13 reals, id, parent, conc; group */
        assert_memory_equal(copy + off, mem + off, len);
    }
    assert_memory_equal(&before.pool, &w.pool, sizeof w.pool);
    assert_memory_equal(&before.total, &w.total, sizeof w.total);
    assert_true(before.step == w.step && before.time == w.time);
    free(mem); free(copy);
}

/* ---- diagnostics (Eq. 8) ---------------------------------------------------------------- */

static void put(ibm_pool *p, double x, double y, double z)
{
    ibm_agent a;
    memset(&a, 0, sizeof a);
    a.x = x; a.y = y; a.z = z; a.mass = 1; a.radius = a.outer_radius = 0.1;
    ibm_pool_add(p, &a, NULL);
}

static void test_diagnostics_constructed(void **state)
{
    /* 4 x 2 columns of unit voxels, 5 high. Columns (i, j) get agents so that
       their heights are: (0,0) 3 (voxels 0 and 2 filled: a hole at 1),
       (1,0) 1, (2,0) 0, (3,0) 2 (two agents in voxel 1), (0,1) 5 (one agent
       above the top is ignored), (1,1) 1, (2,1) 0, (3,1) 4 (voxel 3 only).
       Heights sum 16: mean 2; squared deviations 1+1+4+0+9+1+4+4 = 24, so
       sigma = sqrt(24/8) = sqrt(3). Filled voxels: 2+1+1+5+1+1 = 11 and k_max = 5,
       so porosity = 1 - 11/(8*5) = 29/40. */
    ibm_pool p;
    size_t bytes = ibm_pool_mem_size(64, 0);
    void *mem = malloc(bytes);
    unsigned char filled[40];
    int column[8], k;
    ibm_voxels vx;
    ibm_stats s;
    (void)state;
    ibm_pool_init(&p, 64, 0, mem, bytes);
    vx.nx = 4; vx.ny = 2; vx.nz = 5; vx.h = 1.0;
    put(&p, 0.5, 0.5, 0.5); put(&p, 0.2, 0.7, 2.9);
    put(&p, 1.5, 0.5, 0.1);
    put(&p, 3.5, 0.5, 1.2); put(&p, 3.6, 0.4, 1.8);
    for (k = 0; k < 5; k++) put(&p, 0.5, 1.5, k + 0.5);
    put(&p, 0.5, 1.5, 7.0);                   /* above the voxels */
    put(&p, 1.5, 1.5, 0.5);
    put(&p, 3.5, 1.5, 3.5);
    put(&p, -0.2, 1.5, 0.5);                  /* outside in x: clamped into column (0,1) */
    memset(&s, 0, sizeof s);
    ibm_diag_structure(&p, vx, filled, column, &s);
    assert_true(fabs(s.mean_height - 2.0) < 1e-15);
    assert_true(fabs(s.max_height - 5.0) < 1e-15);
    assert_true(fabs(s.roughness - sqrt(3.0)) < 1e-15);
    assert_true(fabs(s.roughness_rel - sqrt(3.0) / 2) < 1e-15);
    assert_true(fabs(s.porosity - 29.0 / 40.0) < 1e-15);
    assert_int_equal(s.filled_voxels, 11);
    free(mem);
}

static void test_diag_structure_flat(void **state)
{
    /* A flat film, every column 7 voxels of h = 1/3 high: sigma is 0 exactly
       (Eq. 8 on equal heights), not the round-off of a mean 7/3 that a double
       cannot hold, and the porosity is 0. */
    ibm_pool p;
    size_t bytes = ibm_pool_mem_size(64, 0);
    void *mem = malloc(bytes);
    unsigned char filled[3 * 2 * 9];
    int column[6], a, b, k;
    ibm_voxels vx;
    ibm_stats s;
    (void)state;
    ibm_pool_init(&p, 64, 0, mem, bytes);
    vx.nx = 3; vx.ny = 2; vx.nz = 9; vx.h = 1.0 / 3.0;
    for (a = 0; a < 3; a++)
        for (b = 0; b < 2; b++)
            for (k = 0; k < 7; k++) put(&p, (a + 0.5) / 3.0, (b + 0.5) / 3.0, (k + 0.5) / 3.0);
    memset(&s, 0, sizeof s);
    ibm_diag_structure(&p, vx, filled, column, &s);
    assert_true(s.roughness == 0.0);
    assert_true(s.roughness_rel == 0.0);
    assert_true(s.porosity == 0.0);
    assert_true(fabs(s.mean_height - 7.0 / 3.0) < 1e-15);   /* 42 h / 6: two roundings of a value near 2.3, 4.4e-16 each at most */
    free(mem);
}

static void test_world_stats_volumes(void **state)
{
    ibm_world *w = make_world(NULL, 16, 1);
    ibm_stats s;
    double mH, vH, vshell, vE, vol;
    (void)state;
    ibm_world_add_agent(w, IBM_HET, 10e-6, 10e-6, 1e-6, 0, NULL);
    ibm_world_add_agent(w, IBM_EPS, 20e-6, 10e-6, 1e-6, 0, NULL);
    ibm_world_add_agent(w, IBM_INERT, 30e-6, 10e-6, 1e-6, 0, NULL);
    w->pool.eps_mass[0] = 1e-17;
    mH = w->pool.mass[0];
    vH = PI / 6 * 1e-18;               /* cells of 1 um diameter */
    vshell = 1e-17 / 30.0;
    vE = vH;
    vol = 2 * vH + vE + vshell;
    ibm_world_stats(w, &s);
    assert_int_equal(s.agents, 3);
    /* Round-off (u = 1.1e-16): the HET biomass is a sum of one term (equal
       bits). Each volume m / rho is 6 roundings from the 1 um cell's mass
       rho pi / 6 d d d, the expectation pi / 6 x 1e-18 2; sums of positive
       terms add 1 u each, the fractions 1-2: all within ~15 u = 1.7e-15, and
       the two volume fractions sum the same positive terms in other orders
       (<= 8 u apart); asserted at 1e-14 */
    assert_true(rel(s.biomass_group[IBM_HET], mH) < 1e-15);
    assert_true(rel(s.volume_group[IBM_EPS], vE + vshell) < 1e-14);
    assert_true(rel(s.biofilm_volume, vol) < 1e-14);
    assert_true(rel(s.volume_fraction[IBM_HET], vH / vol) < 1e-14);
    assert_true(rel(s.biofilm_volume_fraction, vol / (100e-6 * 40e-6 * 100e-6)) < 1e-14);
    assert_true(rel(ibm_world_volume_fraction(w), s.biofilm_volume_fraction) < 1e-14);
    ibm_world_destroy(w);
}

/* ---- scheduler -------------------------------------------------------------------------- */

typedef struct { char trace[256]; int n; int stop_at; } trace_box;

static ibm_result ph_a(ibm_world *w, void *u) { trace_box *t = (trace_box *)u; (void)w; if (t->n < 255) t->trace[t->n++] = 'a'; return IBM_OK; }
static ibm_result ph_b(ibm_world *w, void *u) { trace_box *t = (trace_box *)u; (void)w; if (t->n < 255) t->trace[t->n++] = 'b'; return IBM_OK; }
static ibm_result ph_c(ibm_world *w, void *u)
{
    trace_box *t = (trace_box *)u;
    if (t->n < 255) t->trace[t->n++] = 'c';
    return t->stop_at && (int)w->step + 1 >= t->stop_at ? IBM_STOP : IBM_OK;
}
static ibm_result ph_fail(ibm_world *w, void *u) { (void)w; (void)u; return IBM_ERR_DIVERGED; }

static void test_scheduler_order_period_stop(void **state)
{
    ibm_world *w = make_world(NULL, 16, 1);
    trace_box t;
    ibm_stop stop;
    ibm_stop_reason why;
    (void)state;
    memset(&t, 0, sizeof t);
    ibm_world_add_phase(w, "c", ph_c, &t, 2, 30);
    ibm_world_add_phase(w, "a", ph_a, &t, 1, 0);
    ibm_world_add_phase(w, "b", ph_b, &t, 1, 10);
    memset(&stop, 0, sizeof stop);
    stop.steps = 3;
    assert_int_equal(ibm_run(w, &stop, &why), IBM_OK);
    assert_int_equal(why, IBM_STOPPED_STEPS);
    assert_string_equal(t.trace, "abcababc");        /* c every 2nd step, after a and b */
    /* 3 steps of dt = 1000 s: sums of integers, exact in doubles */
    assert_true(w->time == 3000.0);
    /* a time limit */
    memset(&stop, 0, sizeof stop);
    stop.time = 7000;
    assert_int_equal(ibm_run(w, &stop, &why), IBM_OK);
    assert_int_equal(why, IBM_STOPPED_TIME);
    assert_int_equal(w->step, 7);
    /* a phase's verdict */
    t.stop_at = 10;
    memset(&stop, 0, sizeof stop);
    stop.steps = 100;
    assert_int_equal(ibm_run(w, &stop, &why), IBM_OK);
    assert_int_equal(why, IBM_STOPPED_PHASE);
    assert_int_equal(w->step, 11);               /* c runs at even steps: at step 10 */
    /* an error stops the step before time advances */
    ibm_world_add_phase(w, "fail", ph_fail, NULL, 1, 5);
    assert_int_equal(ibm_run(w, &stop, &why), IBM_ERR_DIVERGED);
    assert_int_equal(why, IBM_STOPPED_ERROR);
    assert_int_equal(w->step, 11);
    ibm_world_destroy(w);
}

static void test_stop_on_volume_fraction(void **state)
{
    ibm_world *w = make_world(NULL, 200000, 2);
    ibm_stop stop;
    ibm_stop_reason why;
    double S = 1e-4;
    (void)state;
    ibm_world_add_agent(w, IBM_HET, 50e-6, 20e-6, 0.5e-6, 0, NULL);
    ibm_pool_fill_conc(&w->pool, &S);
    ibm_world_add_phase(w, "bio", ibm_bio_phase, NULL, 1, 0);
    memset(&stop, 0, sizeof stop);
    stop.volume_fraction = 1e-3;
    assert_int_equal(ibm_run(w, &stop, &why), IBM_OK);
    assert_int_equal(why, IBM_STOPPED_VOLUME);
    assert_true(ibm_world_volume_fraction(w) >= 1e-3);
    ibm_world_destroy(w);
}

#ifndef IBM_NO_STDIO
static void test_csv_writers(void **state)
{
    ibm_world *w = grown_colony(3, 10, 0, 0);
    ibm_stats s;
    const char *path = "build/test_ibm_agents.csv", *spath = "build/test_ibm_stats.csv";
    FILE *f;
    char line[1024];
    size_t rows = 0;
    unsigned long long id;
    (void)state;
    assert_int_equal(ibm_write_agents_csv(&w->pool, path), IBM_OK);
    f = fopen(path, "r");
    assert_non_null(f);
    assert_non_null(fgets(line, sizeof line, f));
    assert_int_equal(strncmp(line, "id,parent,group,x,y,z,mass", 26), 0);
    while (fgets(line, sizeof line, f)) {
        double x, y, z, m;
        unsigned long long par;
        int g;
        assert_int_equal(sscanf(line, "%llu,%llu,%d,%lf,%lf,%lf,%lf", &id, &par, &g, &x, &y, &z, &m), 7);
        /* %.17g round-trips doubles exactly */
        assert_true(x == w->pool.x[rows] && m == w->pool.mass[rows]);
        rows++;
    }
    fclose(f);
    assert_int_equal(rows, w->pool.count);
    remove(spath);
    ibm_world_stats(w, &s);
    assert_int_equal(ibm_write_stats_csv(w, &s, spath), IBM_OK);
    assert_int_equal(ibm_write_stats_csv(w, &s, spath), IBM_OK);
    f = fopen(spath, "r");
    rows = 0;
    while (fgets(line, sizeof line, f)) rows++;
    fclose(f);
    assert_int_equal(rows, 3);               /* one header, two rows */
    assert_int_equal(ibm_write_agents_csv(&w->pool, "/nonexistent-dir/x.csv"), IBM_ERR_IO);
    ibm_world_destroy(w);
}
#endif

/* ---- snapshots and guards ------------------------------------------------------------ */

static void assert_same_world(const ibm_world *a, const ibm_world *b)
{
    size_t n = a->pool.count;
    assert_int_equal(n, b->pool.count);
    assert_int_equal(a->step, b->step);
    assert_memory_equal(&a->time, &b->time, sizeof a->time);
    assert_int_equal(a->pool.next_id, b->pool.next_id);
    assert_memory_equal(a->pool.x, b->pool.x, n * sizeof(double));
    assert_memory_equal(a->pool.z, b->pool.z, n * sizeof(double));
    assert_memory_equal(a->pool.mass, b->pool.mass, n * sizeof(double));
    assert_memory_equal(a->pool.eps_mass, b->pool.eps_mass, n * sizeof(double));
    assert_memory_equal(a->pool.radius, b->pool.radius, n * sizeof(double));
    assert_memory_equal(a->pool.outer_radius, b->pool.outer_radius, n * sizeof(double));
    assert_memory_equal(a->pool.id, b->pool.id, n * sizeof(uint64_t));
    assert_memory_equal(a->pool.parent, b->pool.parent, n * sizeof(uint64_t));
    assert_memory_equal(a->pool.group, b->pool.group, n * sizeof(int32_t));
    assert_memory_equal(a->pool.conc, b->pool.conc, n * sizeof(double));
    assert_memory_equal(&a->total, &b->total, sizeof a->total);
}

static void test_snapshot_round_trip(void **state)
{
    /* 2N steps in one go against N steps, save, load into a fresh world, N steps */
    ibm_world *a = grown_colony(21, 24, 0, 0), *half = grown_colony(21, 12, 0, 0), *fresh;
    ibm_snap_fn fns[1] = { ibm_world_snapshot };
    void *objs[1];
    size_t n, written = 0;
    unsigned char *buf;
    double S = 1e-4;
    int i;
    (void)state;
    objs[0] = half;
    n = ibm_snapshot_size(fns, objs, 1);
    buf = (unsigned char *)malloc(n);
    assert_int_equal(ibm_snapshot_save(fns, objs, 1, buf, n, &written, NULL), IBM_OK);
    assert_int_equal(written, n);
    fresh = make_world(NULL, 50000, 21);
    ibm_world_add_phase(fresh, "bio", ibm_bio_phase, NULL, 1, 0);
    objs[0] = fresh;
    assert_int_equal(ibm_snapshot_load(fns, objs, 1, buf, n, NULL), IBM_OK);
    for (i = 0; i < 12; i++) { ibm_pool_fill_conc(&fresh->pool, &S); assert_int_equal(ibm_world_step(fresh), IBM_OK); }
    assert_same_world(a, fresh);
    assert_int_equal(a->phase[0].calls, fresh->phase[0].calls);
    free(buf);
    ibm_world_destroy(a); ibm_world_destroy(half); ibm_world_destroy(fresh);
}

static void test_snapshot_bad_input_changes_nothing(void **state)
{
    ibm_world *src = grown_colony(4, 10, 0, 0), *dst = grown_colony(5, 3, 0, 0), *ref = grown_colony(5, 3, 0, 0);
    ibm_world *small;
    ibm_snap_fn fns[1] = { ibm_world_snapshot };
    void *objs[1];
    size_t n;
    unsigned char *buf, *bad;
    uint32_t v;
    log_box box;
    ibm_logger log;
    (void)state;
    memset(&box, 0, sizeof box);
    log.fn = capture; log.user = &box;
    objs[0] = src;
    n = ibm_snapshot_size(fns, objs, 1);
    buf = (unsigned char *)malloc(n);
    bad = (unsigned char *)malloc(n);
    assert_int_equal(ibm_snapshot_save(fns, objs, 1, buf, n, NULL, NULL), IBM_OK);
    assert_int_equal(ibm_snapshot_save(fns, objs, 1, buf, n - 1, NULL, &log), IBM_ERR_NO_MEMORY);
    objs[0] = dst;
    /* truncated */
    assert_int_equal(ibm_snapshot_load(fns, objs, 1, buf, n - 10, &log), IBM_ERR_FORMAT);
    assert_non_null(strstr(box.last, "truncated"));
    /* one flipped bit in the payload */
    memcpy(bad, buf, n); bad[n / 2] ^= 0x10;
    assert_int_equal(ibm_snapshot_load(fns, objs, 1, bad, n, &log), IBM_ERR_FORMAT);
    assert_non_null(strstr(box.last, "checksum"));
    /* another format version (with a correct checksum, so that the version is what fails) */
    memcpy(bad, buf, n); v = 99; memcpy(bad + 8, &v, 4);
    v = ibm_crc32(0, bad, n - 4); memcpy(bad + n - 4, &v, 4);
    assert_int_equal(ibm_snapshot_load(fns, objs, 1, bad, n, &log), IBM_ERR_FORMAT);
    assert_non_null(strstr(box.last, "format version 99"));
    /* not a snapshot */
    memset(bad, 'x', n);
    assert_int_equal(ibm_snapshot_load(fns, objs, 1, bad, n, &log), IBM_ERR_FORMAT);
    assert_int_equal(ibm_snapshot_load(fns, objs, 1, NULL, 0, &log), IBM_ERR_FORMAT);
    assert_same_world(dst, ref);
    /* a world too small for the snapshot's agents */
    small = make_world(NULL, 10, 4);
    objs[0] = small;
    assert_int_equal(ibm_snapshot_load(fns, objs, 1, buf, n, &log), IBM_ERR_INVALID);
    assert_non_null(strstr(box.last, "this world holds 10 agents"));
    assert_int_equal(small->pool.count, 0);
    assert_int_equal(small->step, 0);
    free(buf); free(bad);
    ibm_world_destroy(src); ibm_world_destroy(dst); ibm_world_destroy(ref); ibm_world_destroy(small);
}

static void test_crc32_check_value(void **state)
{
    (void)state;
    /* the standard check value of CRC-32/ISO-HDLC */
    assert_int_equal(ibm_crc32(0, "123456789", 9), 0xCBF43926u);
    /* incremental equals one pass */
    assert_int_equal(ibm_crc32(ibm_crc32(0, "1234", 4), "56789", 5), 0xCBF43926u);
}

static void test_crc32_long_buffers_match_bitwise(void **state)
{
    /* Buffers of 4096 bytes and more take the sliced loop: every length
       around the threshold and around a multiple of 8, at every alignment
       of the start, and split in two calls at an odd place, must give the
       bit-by-bit CRC exactly (an integer: no tolerance). */
    const size_t big = 70000;
    unsigned char *buf = (unsigned char *)malloc(big + 8);
    ibm_rng r = ibm_rng_make(7, 0, 0, IBM_RNG_USER);
    size_t i, n, off;
    (void)state;
    assert_non_null(buf);
    for (i = 0; i < big + 8; i++) buf[i] = (unsigned char)(ibm_rng_u32(&r) >> 24);
    for (off = 0; off < 8; off++)
        for (n = 4080; n < 4120; n++) assert_int_equal(ibm_crc32(0, buf + off, n), crc32_ref(buf + off, n));
    assert_int_equal(ibm_crc32(0, buf + 3, big), crc32_ref(buf + 3, big));
    assert_int_equal(ibm_crc32(ibm_crc32(0, buf, 12345), buf + 12345, big - 12345), crc32_ref(buf, big));
    free(buf);
}

static ibm_result poison(ibm_world *w, void *u)
{
    (void)u;
    if (w->step == 2) w->pool.vz[w->pool.count - 1] = 0.0 / (w->time * 0);   /* 0/0: NaN */
    return IBM_OK;
}

static void test_nan_stops_the_step_and_names_the_agent(void **state)
{
    ibm_world_desc d = ibm_world_default_desc();
    ibm_world *w = NULL;
    log_box box;
    ibm_stop stop;
    char want[64];
    (void)state;
    memset(&box, 0, sizeof box);
    d.capacity = 10;
    d.logger.fn = capture; d.logger.user = &box;
    assert_int_equal(ibm_world_create(&d, &w), IBM_OK);
    ibm_world_add_agent(w, IBM_HET, 1e-6, 1e-6, 1e-6, 0, NULL);
    ibm_world_add_agent(w, IBM_HET, 3e-6, 1e-6, 1e-6, 0, NULL);
    ibm_world_add_phase(w, "poison", poison, NULL, 1, 20);
    memset(&stop, 0, sizeof stop);
    stop.steps = 10;
    assert_int_equal(ibm_run(w, &stop, NULL), IBM_ERR_NOT_FINITE);
    assert_int_equal(w->step, 2);
    ibm_format(want, sizeof want, "agent id %llu (index 1): vz = nan", (unsigned long long)w->pool.id[1]);
    assert_non_null(strstr(box.last, want));
    assert_non_null(strstr(box.last, "phase poison failed"));
    ibm_world_destroy(w);
}

/* Every agent quantity, each of NaN, +Inf and -Inf: the step stops with the
   agent id and the quantity named, the step not counted. The poison is put
   in by a phase at step 2 on agent index 1 (id 2: ids count from 1). */
static int g_poison_q, g_poison_b;
static ibm_result poison_any(ibm_world *w, void *u)
{
    static const double bad[3] = { NAN, INFINITY, -INFINITY };
    ibm_pool *p = &w->pool;
    ibm_real *arr[14];
    (void)u;
    arr[0] = p->x; arr[1] = p->y; arr[2] = p->z; arr[3] = p->vx; arr[4] = p->vy; arr[5] = p->vz;
    arr[6] = p->fx; arr[7] = p->fy; arr[8] = p->fz; arr[9] = p->mass; arr[10] = p->radius;
    arr[11] = p->outer_radius; arr[12] = p->eps_mass; arr[13] = p->conc;   /* conc: agent 1, solute 0 */
    if (w->step == 2) arr[g_poison_q][g_poison_q == 13 ? (size_t)p->n_solutes : 1] = bad[g_poison_b];
    return IBM_OK;
}

static void test_every_agent_quantity_is_guarded(void **state)
{
    static const char *const names[14] = { "x", "y", "z", "vx", "vy", "vz", "fx", "fy", "fz",
                                           "mass", "radius", "outer_radius", "eps_mass", "sensed S" };
    static const char *const shown[3] = { "nan", "inf", "-inf" };
    (void)state;
    for (g_poison_q = 0; g_poison_q < 14; g_poison_q++)
        for (g_poison_b = 0; g_poison_b < 3; g_poison_b++) {
            ibm_world_desc d = ibm_world_default_desc();
            ibm_world *w = NULL;
            log_box box;
            char want[96];
            memset(&box, 0, sizeof box);
            d.capacity = 10;
            d.logger.fn = capture; d.logger.user = &box;
            assert_int_equal(ibm_world_create(&d, &w), IBM_OK);
            assert_int_equal(ibm_world_add_agent(w, IBM_HET, 1e-6, 1e-6, 1e-6, 0, NULL), IBM_OK);
            assert_int_equal(ibm_world_add_agent(w, IBM_HET, 3e-6, 1e-6, 1e-6, 0, NULL), IBM_OK);
            assert_int_equal(ibm_world_add_phase(w, "poison", poison_any, NULL, 1, 20), IBM_OK);
            assert_int_equal(ibm_world_step(w), IBM_OK);
            assert_int_equal(ibm_world_step(w), IBM_OK);
            assert_int_equal(ibm_world_step(w), IBM_ERR_NOT_FINITE);
            assert_int_equal(w->step, 2);                /* the failed step is not counted */
            ibm_format(want, sizeof want, "agent id %llu (index 1): %s = %s is not finite",
                       (unsigned long long)w->pool.id[1], names[g_poison_q], shown[g_poison_b]);
            if (!strstr(box.last, want)) fail_msg("want \"%s\" in:\n%s", want, box.last);
            assert_non_null(strstr(box.last, "phase poison failed"));
            ibm_world_destroy(w);
        }
}

/* ---- aggregates (flocs) ------------------------------------------------------------- */

/* Members that are all massless weigh 1 each: three at x = 1, 2 and 6 (y,
   z = 0) have their centre at x = 3 exactly (9 / 3) and R_g^2 = (4 + 1 + 9)
   / 3 + 3/5 a^2 with a = 0.5: the sums are of small integers and quarters,
   exact, so only the division and the sqrt round (2e-16 relative covers
   both, against an expectation rounded alike). Before, 0 / 0 made both NaN. */
static void test_aggregate_massless_members(void **state)
{
    ibm_kinetics k;
    ibm_pool p;
    size_t cap = 4, bytes = ibm_pool_mem_size(cap, 0), members[3] = { 0, 1, 2 }, i;
    void *mem = calloc(1, bytes);
    ibm_real scratch[6];
    ibm_aggregate ag;
    const double xs[3] = { 1, 2, 6 };
    (void)state;
    ibm_kinetics_preset_table1(&k);
    assert_int_equal(ibm_pool_init(&p, cap, 0, mem, bytes), IBM_OK);
    for (i = 0; i < 3; i++) {
        ibm_agent a0;
        memset(&a0, 0, sizeof a0);
        a0.x = xs[i]; a0.radius = a0.outer_radius = 0.5;
        ibm_pool_add(&p, &a0, NULL);
    }
    ibm_aggregate_measure(&p, &k, members, 3, NULL, scratch, &ag);
    assert_true(ag.mass == 0);
    assert_true(ag.centre[0] == 3 && ag.centre[1] == 0 && ag.centre[2] == 0);
    assert_true(fabs(ag.radius_gyration - sqrt(14.0 / 3 + 0.6 * 0.25)) <= 2e-16 * ag.radius_gyration);
    free(mem);
}

static void test_aggregate_sphere_and_chain(void **state)
{
    /* A dense sphere: agents of radius 0.5 on a unit cubic lattice inside
       radius R = 12 (7,000 agents). Its mass-radius dimension is 3; R_g of a
       solid sphere is sqrt(3/5) R. The lattice makes the sphere's surface
       ragged by about one spacing and M(r) steps at shells, so allow 0.15 on
       the dimension and 2 % on R_g (a surface error of half a spacing in 12
       moves R_g by about 4 % x 1/2). A straight chain of 400 agents has
       dimension 1 (M(r) = 2 r / spacing exactly but for the ends), within 0.02. */
    ibm_kinetics k;
    ibm_pool p;
    size_t cap = 9000, bytes = ibm_pool_mem_size(cap, 0), *members, n = 0, i;
    void *mem = malloc(bytes);
    ibm_real *scratch = (ibm_real *)malloc(2 * cap * sizeof(ibm_real));
    ibm_aggregate ag;
    double R = 12;
    int a, b, c;
    (void)state;
    ibm_kinetics_preset_table1(&k);
    k.group[0].density = 1;
    ibm_pool_init(&p, cap, 0, mem, bytes);
    members = (size_t *)malloc(cap * sizeof(size_t));
    for (a = -12; a <= 12; a++) for (b = -12; b <= 12; b++) for (c = -12; c <= 12; c++) {
        ibm_agent ag0;
        if (a * a + b * b + c * c > R * R) continue;
        memset(&ag0, 0, sizeof ag0);
        ag0.x = 50 + a; ag0.y = 50 + b; ag0.z = 50 + c;
        ag0.mass = 1; ag0.radius = ag0.outer_radius = 0.5;
        ibm_pool_add(&p, &ag0, NULL);
        members[n] = n; n++;
    }
    ibm_aggregate_measure(&p, &k, members, n, NULL, scratch, &ag);
    assert_int_equal(ag.agents, n);
    /* sum m x / sum m, m = 1 and x integers symmetric about 50: both sums
       are exact integers (below 2^53) and 50 n / n is exactly 50 */
    assert_true(ag.centre[0] == 50);
    assert_true(fabs(ag.fractal_dimension - 3) < 0.15);
    assert_true(fabs(ag.radius_gyration / (sqrt(0.6) * R) - 1) < 0.02);
    assert_true(ag.volume == (double)n);   /* mass 1 at density 1, no shells: n terms of 1.0, exact */
    /* the same operations (6 V exact, / pi, cbrt): equal bits expected;
       1e-15 (9 u) allows cbrt's last ulp or another rounding of pi */
    assert_true(rel(ag.eq_diameter, cbrt(6 * (double)n / PI)) < 1e-15);
    assert_true(ag.fit_rmin > 0 && ag.fit_rmax > ag.fit_rmin);

    /* the chain, laid across a periodic boundary in x (period 1000): the
       circular mean must find its middle and minimum images its extent */
    p.count = 0; n = 0;
    for (i = 0; i < 400; i++) {
        ibm_agent ag0;
        ibm_real period[3] = { 1000, 0, 0 };
        memset(&ag0, 0, sizeof ag0);
        ag0.x = fmod(700.0 + (double)i, 1000.0); ag0.y = 5; ag0.z = 5;
        ag0.mass = 1; ag0.radius = ag0.outer_radius = 0.5;
        ibm_pool_add(&p, &ag0, NULL);
        members[n] = n; n++;
        if (i == 399) {
            ibm_aggregate_measure(&p, &k, members, n, period, scratch, &ag);
            /* the middle of 700 .. 1099 is 899.5 (the ends wrap to 0 .. 99) */
            /* round-off of the circular mean: the angles 2 pi x / 1000 carry
               <= 1.4e-15, cos / sin 1 u, the 400-term sums <= 400 u sum |terms|
               = 1.8e-11 each; over the resultant |sum e^(i th)| = sin(0.4 pi) /
               sin(pi / 1000) = 303 that turns the mean angle by <= 9e-14 rad,
               times 1000 / (2 pi): <= 1.4e-11 (measured 1.1e-13) */
            assert_true(fabs(ag.centre[0] - 899.5) < 1e-10);
            assert_true(fabs(ag.fractal_dimension - 1) < 0.02);
            /* R_g^2 of a uniform rod of N unit spacings: (N^2 - 1)/12 + 3/5 a^2 */
            /* the centre's 1.4e-11 changes mean d^2 only to second order
               (2e-22; mean d = 0); each d = x - c (+ 1000) rounds by <= 1.1e-13,
               2e-15 of R_g^2 = 13,333 at most; the 400-term positive sum is
               within 400 u = 4.4e-14; the sqrt halves it all: < 2.5e-14
               (measured 6e-16) */
            assert_true(rel(ag.radius_gyration, sqrt((400.0 * 400 - 1) / 12 + 0.6 * 0.25)) < 1e-13);
        }
    }
    free(mem); free(scratch); free(members);
}

/* ---- floc tracking: splits and merges ------------------------------------------------ */

typedef struct floc_log {
    int n;
    ibm_floc_kind kind[32];
    ibm_floc_part whole[32];
    size_t n_parts[32];
    ibm_floc_part parts[32][8];
} floc_log;

static void floc_record(void *user, const ibm_floc_event *e)
{
    floc_log *L = (floc_log *)user;
    size_t q;
    assert_true(L->n < 32 && e->n_parts <= 8);
    L->kind[L->n] = e->kind;
    L->whole[L->n] = e->whole;
    L->n_parts[L->n] = e->n_parts;
    for (q = 0; q < e->n_parts; q++) L->parts[L->n][q] = e->parts[q];
    L->n++;
}

static void assert_part(const ibm_floc_part *p, uint32_t label, size_t agents, double mass)
{
    assert_int_equal(p->label, label);
    assert_int_equal(p->agents, agents);
    /* masses are sums of at most 5 small integers: exact in binary */
    assert_true(p->mass == mass);
}

/* A constructed interval: floc A splits in two; floc B splits in three, two
   of its parts holding only agents born since (a daughter and her own
   daughter); flocs C and D merge while an agent of D is removed; an agent of
   B dies (turns inert, same id); a new agent without ancestry forms a floc
   of its own (no event). The agents of after are given in a shuffled order. */
static void test_floc_split_merge_constructed(void **state)
{
    /* before: A = {1,2,3,4} label 2, B = {5,6} label 0, C = {7,8} label 3, D = {9,10} label 1 */
    const uint64_t bid[10] = { 1, 2, 3, 4, 5, 6, 7, 8, 9, 10 };
    const uint32_t blab[10] = { 2, 2, 2, 2, 0, 0, 3, 3, 1, 1 };
    const ibm_real bmass[10] = { 1, 1, 1, 1, 2, 2, 4, 4, 8, 8 };
    /* after: Y = {3,4,11} label 0 (11 a daughter of 1), X = {1,2} label 3,
       B' = {5,6} label 1, Z = {12} label 5 (daughter of 5), V = {13} label 4
       (daughter of 12), W = {7,8,9} label 2 (10 removed), U = {14} label 6 */
    const uint64_t aid[13] = { 13, 3, 9, 1, 11, 5, 14, 7, 2, 12, 4, 6, 8 };
    const uint64_t apar[13] = { 12, 0, 0, 0, 1, 0, 0, 0, 0, 5, 0, 0, 0 };
    const uint32_t alab[13] = { 4, 0, 2, 3, 0, 1, 6, 2, 3, 5, 0, 1, 2 };
    const ibm_real amass[13] = { 1, 1, 8, 1, 1, 2, 16, 4, 1, 1, 1, 2, 4 };
    ibm_floc_frame b = { 10, 4, bid, NULL, blab, bmass }, a = { 13, 7, aid, apar, alab, amass };
    size_t bytes = ibm_floc_match_mem_size(10, 13, 4, 7), ns = 9, nm = 9;
    void *scr = malloc(bytes);
    floc_log L;
    (void)state;
    memset(&L, 0, sizeof L);
    assert_int_equal(ibm_floc_match(&b, &a, scr, bytes, NULL, floc_record, &L, &ns, &nm), IBM_OK);
    assert_int_equal(ns, 2);
    assert_int_equal(nm, 1);
    assert_int_equal(L.n, 3);
    /* splits by the before label: B (0) first, then A (2) */
    assert_int_equal(L.kind[0], IBM_FLOC_SPLIT);
    assert_part(&L.whole[0], 0, 2, 4);
    assert_int_equal(L.n_parts[0], 3);
    assert_part(&L.parts[0][0], 1, 2, 4);        /* B' */
    assert_part(&L.parts[0][1], 4, 1, 1);        /* V: the granddaughter */
    assert_part(&L.parts[0][2], 5, 1, 1);        /* Z: the daughter */
    assert_int_equal(L.kind[1], IBM_FLOC_SPLIT);
    assert_part(&L.whole[1], 2, 4, 4);
    assert_int_equal(L.n_parts[1], 2);
    assert_part(&L.parts[1][0], 0, 3, 3);        /* Y with the daughter 11 */
    assert_part(&L.parts[1][1], 3, 2, 2);        /* X */
    /* the merge: W (2) from D (1) and C (3), with D at its size before */
    assert_int_equal(L.kind[2], IBM_FLOC_MERGE);
    assert_part(&L.whole[2], 2, 3, 16);
    assert_int_equal(L.n_parts[2], 2);
    assert_part(&L.parts[2][0], 1, 2, 16);
    assert_part(&L.parts[2][1], 3, 2, 8);

    /* without parents, the daughters have no ancestry: B does not split,
       and A still splits (3 and 4 are in Y) */
    a.parent = NULL;
    memset(&L, 0, sizeof L);
    assert_int_equal(ibm_floc_match(&b, &a, scr, bytes, NULL, floc_record, &L, &ns, &nm), IBM_OK);
    assert_int_equal(ns, 1);
    assert_int_equal(nm, 1);
    assert_part(&L.whole[0], 2, 4, 4);

    /* nothing changed: no events (the same frame twice) */
    assert_int_equal(ibm_floc_match(&b, &b, scr, bytes, NULL, NULL, NULL, &ns, &nm), IBM_OK);
    assert_int_equal(ns + nm, 0);
    free(scr);
}

/* A fragment breaks off A and joins C in one interval: a split of A and a
   merge into the fragment's new floc, both reported. */
static void test_floc_split_and_merge_at_once(void **state)
{
    const uint64_t id[4] = { 1, 2, 3, 4 };
    const uint32_t blab[4] = { 0, 0, 0, 1 }, alab[4] = { 0, 0, 1, 1 };
    ibm_floc_frame b = { 4, 2, id, NULL, blab, NULL }, a = { 4, 2, id, NULL, alab, NULL };
    size_t bytes = ibm_floc_match_mem_size(4, 4, 2, 2), ns, nm;
    void *scr = malloc(bytes);
    floc_log L;
    (void)state;
    memset(&L, 0, sizeof L);
    assert_int_equal(ibm_floc_match(&b, &a, scr, bytes, NULL, floc_record, &L, &ns, &nm), IBM_OK);
    assert_int_equal(ns, 1);
    assert_int_equal(nm, 1);
    assert_int_equal(L.kind[0], IBM_FLOC_SPLIT);
    assert_part(&L.whole[0], 0, 3, 0);
    assert_part(&L.parts[0][0], 0, 2, 0);
    assert_part(&L.parts[0][1], 1, 2, 0);
    assert_int_equal(L.kind[1], IBM_FLOC_MERGE);
    assert_part(&L.whole[1], 1, 2, 0);
    assert_part(&L.parts[1][0], 0, 3, 0);
    assert_part(&L.parts[1][1], 1, 1, 0);
    free(scr);
}

/* Bad input: a label out of range, an id twice, scratch too small; each is
   named in the log and reports no event. */
static void test_floc_match_bad_input(void **state)
{
    const uint64_t id[3] = { 1, 2, 3 }, dup[3] = { 1, 2, 2 };
    const uint32_t lab[3] = { 0, 1, 1 }, bad[3] = { 0, 2, 1 };
    ibm_floc_frame b = { 3, 2, id, NULL, lab, NULL }, a = { 3, 2, id, NULL, bad, NULL };
    size_t bytes = ibm_floc_match_mem_size(3, 3, 2, 2), ns = 9, nm = 9;
    void *scr = malloc(bytes);
    log_box box;
    ibm_logger log;
    floc_log L;
    (void)state;
    memset(&L, 0, sizeof L);
    memset(&box, 0, sizeof box);
    log.fn = capture; log.user = &box;
    assert_int_equal(ibm_floc_match(&b, &a, scr, bytes, &log, floc_record, &L, &ns, &nm), IBM_ERR_INVALID);
    assert_non_null(strstr(box.last, "after agent 1 (id 2) has label 2, not below its 2 components"));
    assert_int_equal(ns + nm, 0);
    a.label = lab;
    a.id = dup;
    assert_int_equal(ibm_floc_match(&b, &a, scr, bytes, &log, floc_record, &L, &ns, &nm), IBM_ERR_INVALID);
    assert_non_null(strstr(box.last, "id 2 appears twice in the after frame"));
    a.id = id;
    assert_int_equal(ibm_floc_match(&b, &a, scr, bytes - 1, &log, floc_record, &L, &ns, &nm), IBM_ERR_NO_MEMORY);
    assert_non_null(strstr(box.last, "below the"));
    assert_int_equal(L.n, 0);
    free(scr);
}

/* Random intervals against the definition evaluated by brute force: for
   every pair of components (before a, after b), a link exists when some
   after agent of b has an ancestor (itself or up its parents, looked up by
   linear search) in a. Splits: a with links to > 1 b; merges: b with links
   from > 1 a. */
static void test_floc_match_random_vs_brute_force(void **state)
{
    enum { NB = 120, NCB = 12, NCA = 15, NEW = 40 };
    uint64_t bid[NB], aid[NB + NEW], apar[NB + NEW];
    uint32_t blab[NB], alab[NB + NEW];
    size_t bytes = ibm_floc_match_mem_size(NB, NB + NEW, NCB, NCA);
    void *scr = malloc(bytes);
    size_t total_s = 0, total_m = 0, quiet_s = 0;
    int trial;
    (void)state;
    for (trial = 0; trial < 50; trial++) {
        ibm_rng rng = ibm_rng_make(99, (uint64_t)trial, 0, IBM_RNG_USER);
        size_t na = 0, i, j, ns, nm, want_s = 0, want_m = 0;
        unsigned char link[NCB][NCA];
        int x, y, cnt;
        ibm_floc_frame b, a;
        memset(link, 0, sizeof link);
        for (i = 0; i < NB; i++) { bid[i] = 3 * i + 1; blab[i] = (uint32_t)(ibm_rng_uniform(&rng) * NCB) % NCB; }
        /* most agents keep their floc (before label k is after label k), a
           few move to a random one, so that some flocs split or merge and
           others do not */
        for (i = 0; i < NB; i++) {            /* a fifth of the agents are gone */
            if (ibm_rng_uniform(&rng) < 0.2) continue;
            aid[na] = bid[i]; apar[na] = 0;
            alab[na] = ibm_rng_uniform(&rng) < 0.95 ? blab[i] : (uint32_t)(ibm_rng_uniform(&rng) * NCA) % NCA;
            na++;
        }
        for (i = 0; i < NEW; i++) {           /* newborns of survivors, of earlier newborns, or of none */
            double u = ibm_rng_uniform(&rng);
            size_t k = (size_t)(ibm_rng_uniform(&rng) * (double)na) % na;
            aid[na] = 1000 + i;
            apar[na] = u < 0.1 ? 0 : aid[k];
            alab[na] = ibm_rng_uniform(&rng) < 0.8 ? alab[k] : (uint32_t)(ibm_rng_uniform(&rng) * NCA) % NCA;
            na++;
        }
        for (i = 0; i < na; i++) {            /* brute force ancestry */
            uint64_t cur = aid[i];
            int hops;
            for (hops = 0; hops < 100; hops++) {
                for (j = 0; j < NB && bid[j] != cur; j++) {}
                if (j < NB) { link[blab[j]][alab[i]] = 1; break; }
                for (j = 0; j < na && aid[j] != cur; j++) {}
                if (j == na || apar[j] == 0) break;
                cur = apar[j];
            }
        }
        for (x = 0; x < NCB; x++) { for (cnt = 0, y = 0; y < NCA; y++) cnt += link[x][y]; want_s += cnt > 1; }
        for (y = 0; y < NCA; y++) { for (cnt = 0, x = 0; x < NCB; x++) cnt += link[x][y]; want_m += cnt > 1; }
        b.n = NB; b.n_components = NCB; b.id = bid; b.parent = NULL; b.label = blab; b.mass = NULL;
        a.n = na; a.n_components = NCA; a.id = aid; a.parent = apar; a.label = alab; a.mass = NULL;
        assert_int_equal(ibm_floc_match(&b, &a, scr, bytes, NULL, NULL, NULL, &ns, &nm), IBM_OK);
        assert_int_equal(ns, want_s);
        assert_int_equal(nm, want_m);
        total_s += ns; total_m += nm; quiet_s += ns < NCB;
    }
    /* the sample is not degenerate: events of both kinds, and trials where
       not every floc splits */
    assert_true(total_s > 0 && total_m > 0 && quiet_s > 0);
    free(scr);
}

/* ibm_all_finite against isfinite element by element: one NaN, +Inf or
   -Inf at every position of arrays of 0-19 and of 1001 entries (so that it
   lands in each of the four sums and in the tail), among finite values at
   the extremes (+-DBL_MAX, whose product with 0 is 0, the smallest
   subnormal, -0.0); the expectation is the plain loop, not the sums. */
static void test_all_finite_every_position(void **state)
{
    const double bad[3] = { NAN, INFINITY, -INFINITY };
    const double good[6] = { 1.0, -2.5e-7, 1.7976931348623157e308, -1.7976931348623157e308, 4.9406564584124654e-324, -0.0 };
    static double a[1001];
    size_t t, n, i, p;
    int b;
    (void)state;
    for (t = 0; t <= 20; t++) {
        n = t < 20 ? t : 1001;   /* 0-19 entries, then 1001 */
        for (i = 0; i < n; i++) a[i] = good[i % 6];
        assert_true(ibm_all_finite(a, n));
        for (p = 0; p < n; p++)
            for (b = 0; b < 3; b++) {
                bool expect = true;
                a[p] = bad[b];
                for (i = 0; i < n; i++) expect = expect && isfinite(a[i]);
                assert_false(expect);
                assert_int_equal(ibm_all_finite(a, n), expect);
                a[p] = good[p % 6];
            }
    }
}

/* ---- refusals that change nothing ---------------------------------------------------- */

/* A world in a block of its own, so that a test can compare every byte of
   its state (the struct and the block) before and after a refused call. */
typedef struct { ibm_world w; char *mem; size_t bytes; } own_world;
typedef struct { unsigned char w[sizeof(ibm_world)]; char *mem; } own_copy;

static void own_init(own_world *o, const ibm_world_desc *d)
{
    memset(o, 0, sizeof *o);   /* the struct's padding too: assert_own_unchanged compares its bytes */
    o->bytes = ibm_world_mem_size(d);
    o->mem = (char *)calloc(1, o->bytes);
    assert_non_null(o->mem);
    assert_int_equal(ibm_world_init(d, o->mem, o->bytes, &o->w), IBM_OK);
}

static void own_save(const own_world *o, own_copy *c)
{
    memcpy(c->w, &o->w, sizeof o->w);
    c->mem = (char *)malloc(o->bytes);
    memcpy(c->mem, o->mem, o->bytes);
}

static void assert_own_unchanged(const own_world *o, const own_copy *c)
{
    assert_memory_equal(c->w, &o->w, sizeof o->w);
    assert_memory_equal(c->mem, o->mem, o->bytes);
}

static ibm_world_desc logged_desc(size_t capacity, log_box *box)
{
    ibm_world_desc d = ibm_world_default_desc();
    memset(box, 0, sizeof *box);
    d.capacity = capacity;
    d.logger.fn = capture;
    d.logger.user = box;
    return d;
}

static void test_capacity_overflow_is_refused(void **state)
{
    /* Capacities whose bytes overflow a size_t. The sizes wrapped around
       (64 bytes for a pool of 2^62 agents, 12384 for the world), were
       accepted, and the first agents were written past the block. */
    static unsigned char buf[4096];
    const size_t huge[4] = { (size_t)1 << 62, SIZE_MAX / 8 + 2, SIZE_MAX, SIZE_MAX / 140 + 1 };
    ibm_pool p, before;
    ibm_world_desc d;
    ibm_world w;
    unsigned char wbefore[sizeof(ibm_world)];
    log_box box;
    size_t i, cap, sz, max = 0;
    const char *at;
    char want[96];
    (void)state;
    memset(&p, 0x5a, sizeof p);
    memcpy(&before, &p, sizeof p);
    /* A pool agent with one solute holds 13 reals, a sensed concentration and
       a scratch word (8 bytes each), an id and a parent (8 each) and a group
       (4): 140 bytes, so no capacity above SIZE_MAX / 140 has a size. */
    for (i = 0; i < 4; i++) {
        assert_true(ibm_pool_mem_size(huge[i], 1) == SIZE_MAX);
        assert_int_equal(ibm_pool_init(&p, huge[i], 1, buf, sizeof buf), IBM_ERR_INVALID);
        assert_memory_equal(&p, &before, sizeof p);             /* untouched */
    }
    /* below the bound the size is the 140 bytes per agent plus at most 63
       bytes of alignment for each of the 18 arrays and 64 for the block */
    cap = SIZE_MAX / 200;
    sz = ibm_pool_mem_size(cap, 1);
    assert_true(sz != SIZE_MAX && sz >= 140 * cap && sz - 140 * cap <= 18 * 63 + 64);

    d = logged_desc((size_t)1 << 62, &box);
    assert_true(ibm_world_mem_size(&d) == SIZE_MAX);
    {
        ibm_world *wp = NULL;
        assert_int_equal(ibm_world_create(&d, &wp), IBM_ERR_INVALID);
        assert_null(wp);
    }
    assert_non_null(strstr(box.last, "capacity = 4611686018427387904 agents needs more bytes than a size_t holds"));
    at = strstr(box.last, "at most ");
    assert_non_null(at);
    assert_int_equal(sscanf(at, "at most %zu agents fit", &max), 1);
    /* the limit named is one: it has a size, one more has none (or no room
       for create's struct before it) */
    d.capacity = max;
    assert_true(ibm_world_mem_size(&d) != SIZE_MAX);
    d.capacity = max + 1;
    memset(&w, 0x33, sizeof w);
    memcpy(wbefore, &w, sizeof w);
    box.last[0] = '\0';
    assert_int_equal(ibm_world_init(&d, buf, sizeof buf, &w), IBM_ERR_INVALID);
    assert_memory_equal(wbefore, &w, sizeof w);
    ibm_format(want, sizeof want, "capacity = %zu agents", max + 1);
    assert_non_null(strstr(box.last, want));
}

static void floc_never(void *user, const ibm_floc_event *e)
{
    (void)user; (void)e;
    fail_msg("no event may be reported for refused frames");
}

static void test_floc_match_component_count_refused(void **state)
{
    /* n_components = 2^62 for one agent: the scratch size wrapped around to
       about 40 bytes, 512 were accepted, and the component sums were written
       far past them. A component holds an agent, so n_components <= n. */
    const uint64_t id[1] = { 1 };
    const uint32_t lab[1] = { 0 };
    ibm_floc_frame b = { 1, (size_t)1 << 62, id, NULL, lab, NULL }, a = { 1, 1, id, NULL, lab, NULL };
    uint64_t scr[64], copy[64];
    size_t ns = 9, nm = 9;
    log_box box;
    ibm_logger log;
    (void)state;
    memset(&box, 0, sizeof box);
    log.fn = capture; log.user = &box;
    memset(scr, 0xa5, sizeof scr);
    memcpy(copy, scr, sizeof scr);
    assert_true(ibm_floc_match_mem_size(1, 1, (size_t)1 << 62, (size_t)1 << 62) == SIZE_MAX);
    assert_true(ibm_floc_match_mem_size(SIZE_MAX / 16 + 1, 0, 0, 0) == SIZE_MAX);   /* 16 bytes per before agent */
    assert_true(ibm_floc_match_mem_size(0, SIZE_MAX / 40 + 1, 0, 0) == SIZE_MAX);   /* 40 per after agent */
    assert_int_equal(ibm_floc_match(&b, &a, scr, sizeof scr, &log, floc_never, NULL, &ns, &nm), IBM_ERR_INVALID);
    assert_non_null(strstr(box.last, "before frame has n_components = 4611686018427387904, above its 1 agents"));
    assert_int_equal(ns + nm, 0);
    assert_memory_equal(scr, copy, sizeof scr);
    b.n_components = 1;
    a.n_components = 2;
    assert_int_equal(ibm_floc_match(&b, &a, scr, sizeof scr, &log, floc_never, NULL, &ns, &nm), IBM_ERR_INVALID);
    assert_non_null(strstr(box.last, "after frame has n_components = 2, above its 1 agents"));
    assert_memory_equal(scr, copy, sizeof scr);
    /* empty frames are fine */
    b.n = a.n = 0;
    b.n_components = a.n_components = 0;
    assert_int_equal(ibm_floc_match(&b, &a, scr, sizeof scr, &log, floc_never, NULL, &ns, &nm), IBM_OK);
}

static void test_diag_structure_refuses_bad_voxels(void **state)
{
    /* Voxels with a count <= 0 or a side that is not finite and > 0: nx = 0
       clamped a column index to -1 and wrote before the buffer. Refused with
       nothing written; and agents far outside the x-y extent are clamped
       into the edge columns (the conversion of 1e300 / h to int was
       undefined: x86 gave INT_MIN, column 0 instead of the last). */
    const ibm_voxels bad[7] = { { 0, 4, 4, 1e-6 }, { 4, 0, 4, 1.0 }, { 4, 4, 0, 1.0 }, { -1, 4, 4, 1.0 },
                                { 4, 4, 4, 0.0 }, { 4, 4, 4, NAN }, { 4, 4, 4, INFINITY } };
    ibm_pool p;
    size_t bytes = ibm_pool_mem_size(16, 0);
    void *mem = malloc(bytes);
    unsigned char filled[64], fcopy[64];
    int column[16], ccopy[16], k;
    ibm_stats s, scopy;
    ibm_voxels vx;
    (void)state;
    ibm_pool_init(&p, 16, 0, mem, bytes);
    put(&p, 0.5, 0.5, 0.5);
    memset(filled, 0xa5, sizeof filled); memcpy(fcopy, filled, sizeof filled);
    for (k = 0; k < 16; k++) column[k] = ccopy[k] = -7;
    memset(&s, 0x5a, sizeof s); memcpy(&scopy, &s, sizeof s);
    for (k = 0; k < 7; k++) {
        assert_int_equal(ibm_diag_structure(&p, bad[k], filled, column, &s), IBM_ERR_INVALID);
        assert_memory_equal(filled, fcopy, sizeof filled);
        assert_memory_equal(column, ccopy, sizeof column);
        assert_memory_equal(&s, &scopy, sizeof s);
    }
    /* 4 x 2 columns of unit voxels, 5 high: an agent at x = 1e300 in the
       third voxel up of row 0 makes column (3, 0) 3 high; one at
       y = -1e300, x = 3.5, in the lowest voxel, column (3, 0) still 3
       (clamped into row 0); one at x = -1e300, y = 1.5, column (0, 1) 1 high */
    p.count = 0;
    put(&p, 1e300, 0.5, 2.5);
    put(&p, 3.5, -1e300, 0.5);
    put(&p, -1e300, 1.5, 0.5);
    vx.nx = 4; vx.ny = 2; vx.nz = 5; vx.h = 1.0;
    assert_int_equal(ibm_diag_structure(&p, vx, filled, column, &s), IBM_OK);
    assert_int_equal(column[3], 3);
    assert_int_equal(column[4], 1);
    for (k = 0; k < 8; k++) if (k != 3 && k != 4) assert_int_equal(column[k], 0);
    assert_int_equal(s.filled_voxels, 3);
    free(mem);
}

/* The byte offsets in a snapshot of one world (ibm_snapshot_save with
   ibm_world_snapshot alone): the 32-byte header and the 16-byte section
   header, then seed, step, time (8 each), solutes and groups (4 each),
   count and next_id (8 each), the two ledgers, the phase count (4), a record
   of 32 bytes per phase, and the agents' arrays: 13 of reals, the groups,
   ids, parents and the sensed concentrations. */
typedef struct { size_t time, next_id, nph, agents; } snap_at;
static snap_at snap_offsets(const unsigned char *buf)
{
    snap_at o;
    uint32_t nph;
    o.time = 32 + 16 + 16;
    o.next_id = o.time + 8 + 8 + 8;
    o.nph = o.next_id + 8 + 2 * sizeof(ibm_ledger);
    memcpy(&nph, buf + o.nph, 4);
    o.agents = o.nph + 4 + 32 * (size_t)nph;
    return o;
}

static void reseal(unsigned char *buf, size_t n)
{
    uint32_t crc = ibm_crc32(0, buf, n - 4);
    memcpy(buf + n - 4, &crc, 4);
}

static unsigned char *snap_world(ibm_world *w, size_t *n)
{
    ibm_snap_fn fns[1] = { ibm_world_snapshot };
    void *objs[1];
    unsigned char *buf;
    objs[0] = w;
    *n = ibm_snapshot_size(fns, objs, 1);
    buf = (unsigned char *)malloc(*n);
    assert_int_equal(ibm_snapshot_save(fns, objs, 1, buf, *n, NULL, NULL), IBM_OK);
    return buf;
}

static void test_snapshot_refuses_bad_agents(void **state)
{
    /* A snapshot with a sound checksum but an agent no world can hold: a
       group of 1000000 loaded and crashed the next ibm_world_stats; next_id
       0 (ids reused), a NaN clock and two agents of one id loaded too.
       Each is refused with the agent or the field named, and the world
       keeps every byte. The
       offsets are checked against the values saved before each is changed. */
    enum { N = 3 };
    ibm_world *src = make_world(NULL, 16, 3), *dst = grown_colony(5, 3, 0, 0);
    ibm_snap_fn fns[1] = { ibm_world_snapshot };
    void *objs[1];
    size_t n, n0, m, R = N * sizeof(double), k;
    unsigned char *good, *bad, *dst0, *dst1;
    snap_at o;
    log_box box;
    ibm_logger log;
    ibm_stats st;
    double S = 1e-4;
    (void)state;
    memset(&box, 0, sizeof box);
    log.fn = capture; log.user = &box;
    ibm_world_add_agent(src, IBM_HET, 10e-6, 10e-6, 1e-6, 0, NULL);
    ibm_world_add_agent(src, IBM_EPS, 20e-6, 10e-6, 1e-6, 0, NULL);
    ibm_world_add_agent(src, IBM_INERT, 30e-6, 10e-6, 1e-6, 0, NULL);
    ibm_pool_fill_conc(&src->pool, &S);
    ibm_world_add_phase(src, "bio", ibm_bio_phase, NULL, 1, 0);
    good = snap_world(src, &n);
    bad = (unsigned char *)malloc(n);
    o = snap_offsets(good);
    assert_int_equal(o.agents + (13 + 1) * R + N * (4 + 8 + 8) + 4, n);   /* the layout: the arrays, then the CRC */
    dst0 = snap_world(dst, &n0);
    objs[0] = dst;
    for (k = 0; k < 10; k++) {
        const char *want[10] = { "agent id 1 (index 0) has group 1000000, not a group of this world (0..4)",
                                "agent id 3 (index 2) has group -1", "next_id = 0 must be >= 1", "time = nan s must be finite",
                                "time = -1000 s must be finite and >= 0", "agent id 2 (index 1): mass = -1e-15 kg must be >= 0",
                                "agent id 1 (index 0): x = inf is not finite", "agent index 1 has id 4, not in 1..3",
                                "agent id 3 (index 2): sensed S = nan is not finite",
                                "agents index 0 and 2 have the same id 1" };
        int32_t g;
        uint64_t u;
        double v;
        memcpy(bad, good, n);
        switch (k) {
        case 0: memcpy(&g, bad + o.agents + 13 * R, 4); assert_int_equal(g, IBM_HET);
                g = 1000000; memcpy(bad + o.agents + 13 * R, &g, 4); break;
        case 1: memcpy(&g, bad + o.agents + 13 * R + 8, 4); assert_int_equal(g, IBM_INERT);
                g = -1; memcpy(bad + o.agents + 13 * R + 8, &g, 4); break;
        case 2: memcpy(&u, bad + o.next_id, 8); assert_int_equal(u, 4);
                u = 0; memcpy(bad + o.next_id, &u, 8); break;
        case 3: memcpy(&v, bad + o.time, 8); assert_true(v == 0);
                v = NAN; memcpy(bad + o.time, &v, 8); break;
        case 4: v = -1000; memcpy(bad + o.time, &v, 8); break;
        case 5: memcpy(&v, bad + o.agents + 9 * R + 8, 8); assert_true(v == src->pool.mass[1]);
                v = -1e-15; memcpy(bad + o.agents + 9 * R + 8, &v, 8); break;
        case 6: memcpy(&v, bad + o.agents, 8); assert_true(v == 10e-6);
                v = INFINITY; memcpy(bad + o.agents, &v, 8); break;
        case 7: memcpy(&u, bad + o.agents + 13 * R + N * 4 + 8, 8); assert_int_equal(u, 2);
                u = 4; memcpy(bad + o.agents + 13 * R + N * 4 + 8, &u, 8); break;
        case 8: memcpy(&v, bad + o.agents + 13 * R + N * 20 + 16, 8); assert_true(v == S);
                v = NAN; memcpy(bad + o.agents + 13 * R + N * 20 + 16, &v, 8); break;
        default: memcpy(&u, bad + o.agents + 13 * R + N * 4 + 16, 8); assert_int_equal(u, 3);
                u = 1; memcpy(bad + o.agents + 13 * R + N * 4 + 16, &u, 8); break;
        }
        reseal(bad, n);
        box.last[0] = '\0';
        assert_int_equal(ibm_snapshot_load(fns, objs, 1, bad, n, &log), IBM_ERR_FORMAT);
        if (!strstr(box.last, want[k])) fail_msg("case %d: want \"%s\" in:\n%s", (int)k, want[k], box.last);
        dst1 = snap_world(dst, &m);
        assert_int_equal(m, n0);
        assert_memory_equal(dst1, dst0, n0);
        free(dst1);
    }
    ibm_world_stats(dst, &st);                         /* the world is whole */
    assert_int_equal(st.agents, dst->pool.count);
    /* the untouched snapshot loads */
    assert_int_equal(ibm_snapshot_load(fns, objs, 1, good, n, &log), IBM_OK);
    assert_int_equal(dst->pool.count, N);
    free(good); free(bad); free(dst0);
    ibm_world_destroy(src); ibm_world_destroy(dst);
}

static void test_snapshot_direct_load_failure_changes_nothing(void **state)
{
    /* A module may call ibm_world_snapshot in LOAD mode without the CHECK
       pass of ibm_snapshot_load. A section whose length field is 8 bytes
       short was found only at its end, after the phase counters, clocks and
       agents had been applied; and a bad group was not checked at all. */
    ibm_world *w = grown_colony(6, 4, 0, 0);
    size_t n, n0;
    unsigned char *buf, *before, *after;
    ibm_snapshot s;
    uint64_t len;
    int32_t g = 99;
    snap_at o;
    int round;
    (void)state;
    w->phase[0].calls = 5;
    buf = snap_world(w, &n);
    o = snap_offsets(buf);
    w->phase[0].calls = 77;
    w->step = 123;
    before = snap_world(w, &n0);
    for (round = 0; round < 2; round++) {
        unsigned char *b = (unsigned char *)malloc(n);
        memcpy(b, buf, n);
        if (round == 0) { memcpy(&len, b + 32 + 8, 8); len -= 8; memcpy(b + 32 + 8, &len, 8); }
        else memcpy(b + o.agents + 13 * w->pool.count * sizeof(double), &g, 4);
        memset(&s, 0, sizeof s);
        s.mode = IBM_SNAP_LOAD; s.buf = b; s.cap = n - 4; s.pos = 32;
        assert_int_equal(ibm_world_snapshot(w, &s), IBM_ERR_FORMAT);
        assert_int_equal(w->phase[0].calls, 77);
        after = snap_world(w, &n0);
        assert_memory_equal(after, before, n0);
        free(after);
        free(b);
    }
    free(buf); free(before);
    ibm_world_destroy(w);
}

static void test_box_must_be_finite_and_voxels_fit(void **state)
{
    /* An infinite box made the default voxel count a conversion of inf to
       int (undefined), and the message blamed "diagnostic voxels
       -2147483648 x 12 x 30"; a box 1e-3 m long and 1e-12 m high asks for
       3e10 voxels along x. Both are refused naming the box. */
    log_box box;
    ibm_world_desc d = logged_desc(8, &box);
    ibm_world *w = NULL;
    (void)state;
    d.box.lx = INFINITY;
    (void)ibm_world_mem_size(&d);   /* only defined: under make sanitize, UBSan fails the test at an inf-to-int conversion */
    assert_int_equal(ibm_world_create(&d, &w), IBM_ERR_INVALID);
    assert_null(w);
    assert_non_null(strstr(box.last, "box inf x 4e-05 x 0.0001 m must be finite"));
    assert_null(strstr(box.last, "voxels -"));
    d.box.lx = 1e-4; d.box.lz = INFINITY;
    assert_int_equal(ibm_world_create(&d, &w), IBM_ERR_INVALID);
    assert_non_null(strstr(box.last, "box 0.0001 x 4e-05 x inf m must be finite"));
    d.box.lx = 1e-3; d.box.lz = 1e-12;
    assert_int_equal(ibm_world_create(&d, &w), IBM_ERR_INVALID);
    assert_non_null(strstr(box.last, "box 0.001 x 4e-05 x 1e-12 m: the default voxels"));
    assert_non_null(strstr(box.last, "2147483647"));
    /* voxels of an infinite side, given by hand */
    d.box.lx = 100e-6; d.box.lz = 100e-6;
    d.voxels.nx = 30; d.voxels.ny = 12; d.voxels.nz = 30; d.voxels.h = INFINITY;
    assert_int_equal(ibm_world_create(&d, &w), IBM_ERR_INVALID);
    assert_non_null(strstr(box.last, "of side inf m must all be > 0 (and the side finite)"));
    /* voxels so many that their flags overflow a size_t: 2^31 - 1 on every side */
    d.box.lx = d.box.ly = d.box.lz = 1.0;
    d.voxels.nx = d.voxels.ny = d.voxels.nz = INT32_MAX; d.voxels.h = 1.0 / INT32_MAX;
    assert_true(ibm_world_mem_size(&d) == SIZE_MAX);
    assert_int_equal(ibm_world_create(&d, &w), IBM_ERR_INVALID);
    assert_non_null(strstr(box.last, "2147483647 x 2147483647 x 2147483647 diagnostic voxels need more bytes"));
}

/* Whether the exact decimal expansion of v (glibc prints it in full) is
   within 1e-7 of a unit of its sig-th significant digit of a rounding tie:
   the digits after the sig-th start 5000000 or 4999999. */
static int near_tie(double v, int sig)
{
    char e[64];
    const char *d;
    snprintf(e, sizeof e, "%.*e", sig + 12, fabs(v));
    d = e + sig + 1;   /* past the leading digit, the point and the next sig - 1 digits */
    return strncmp(d, "5000000", 7) == 0 || strncmp(d, "4999999", 7) == 0;
}

static void test_format_tiny_and_subnormal_match_printf(void **state)
{
    /* Below about 1e-303 the scaling by 10^(digits - exponent) overflowed to
       inf (a float-to-integer conversion of inf, undefined) and DBL_MIN
       printed as "0e-309". The formatter against the C library: exactly at
       the named values; over every binary exponent of the doubles (the
       subnormals included) except where v lies within 1e-12 relative of a
       decimal tie, where the formatter's scaled value (a few roundings of
       1.1e-16 each) may land on the other side of libc's exact rounding. */
    const double named[] = { 2.2250738585072014e-308, 4.9406564584124654e-324, 3e-310, 1e-300, 1e-303, 1e-305,
                             1e-308, 1e-320, 9.8813129168249309e-324, 2.2250738585072009e-308, 1.7976931348623157e308,
                             1e308, 1e-292, 1.2468e-301 };
    const char *fmts[4] = { "%g", "%e", "%.3e", "%.0e" };
    const int sig[4] = { 6, 7, 4, 1 };
    char mine[64], ref[64];
    size_t i;
    int f, e, sgn, j, loose = 0;
    ibm_rng r = ibm_rng_make(3, 1, 1, IBM_RNG_USER);
    (void)state;
    for (i = 0; i < sizeof named / sizeof named[0]; i++)
        for (sgn = 0; sgn < 2; sgn++)
            for (f = 0; f < 4; f++) {
                double v = sgn ? -named[i] : named[i];
                ibm_format(mine, sizeof mine, fmts[f], v);
                snprintf(ref, sizeof ref, fmts[f], v);
                if (strcmp(mine, ref)) fail_msg("%s of %.17g: \"%s\", the C library \"%s\"", fmts[f], v, mine, ref);
            }
    {
        const double odd[3] = { INFINITY, -INFINITY, NAN };   /* NAN: glibc prints "nan" for the positive NaN */
        for (i = 0; i < 3; i++)
            for (f = 0; f < 4; f++) {
                ibm_format(mine, sizeof mine, fmts[f], odd[i]);
                snprintf(ref, sizeof ref, fmts[f], odd[i]);
                assert_string_equal(mine, ref);
            }
    }
    for (e = -1074; e <= 1023; e++)
        for (j = 0; j < 4; j++) {
            /* a power of two, and three random mantissas (a subnormal keeps the bits above 2^-1074) */
            double v = ldexp(j == 0 ? 1.0 : 1.0 + ibm_rng_uniform(&r), e);
            if (v == 0 || isinf(v)) continue;
            for (f = 0; f < 4; f++) {
                ibm_format(mine, sizeof mine, fmts[f], j == 3 ? -v : v);
                snprintf(ref, sizeof ref, fmts[f], j == 3 ? -v : v);
                if (strcmp(mine, ref) == 0) continue;
                if (!near_tie(v, sig[f])) fail_msg("%s of %.17g: \"%s\", the C library \"%s\"", fmts[f], v, mine, ref);
                loose++;
            }
        }
    /* The mismatches are the six exact ties among the powers of two, 2^-2 =
       0.25 at one digit, 2^-6 and 2^-7 at four, 2^-9 and 2^-10 at six, 2^-11
       at seven, which libc rounds half to even and the formatter half up;
       the random mantissas (a fixed seed) come near no tie. */
    assert_int_equal(loose, 6);
}

static void test_kinetics_refuse_infinities(void **state)
{
    /* Infinite rates, yields, constants, densities, ratios and diameters were
       accepted; an infinite growth rate let create succeed and the first
       step return NOT_FINITE only after the state was lost. A process of
       kind 7 was blamed on its rates. */
    log_box box;
    ibm_logger log;
    ibm_kinetics k;
    int c;
    (void)state;
    memset(&box, 0, sizeof box);
    log.fn = capture; log.user = &box;
    for (c = 0; c < 10; c++) {
        const char *want[10] = { "rate_max = inf 1/s", "eps_yield = inf must be finite", "K = inf and kind 0",
                                 "density inf kg/m^3 must be finite", "eps_density = inf kg/m^3 must be finite",
                                 "eps_ratio = inf must be finite", "diameters inf and 8e-07 m finite",
                                 "diameters 1.36e-06 and inf m finite", "kind = 7 is neither IBM_GROWTH (0) nor IBM_LOSS (1)",
                                 "rate_max = -inf 1/s" };
        ibm_kinetics_preset_table1(&k);
        switch (c) {
        case 0: k.process[0].rate_max = INFINITY; break;
        case 1: k.process[0].eps_yield = INFINITY; break;
        case 2: k.process[0].factor[0].K = INFINITY; break;
        case 3: k.group[IBM_HET].density = INFINITY; break;
        case 4: k.eps_density = INFINITY; break;
        case 5: k.group[IBM_HET].eps_ratio = INFINITY; break;
        case 6: k.group[IBM_HET].div_diameter = INFINITY; break;
        case 7: k.group[IBM_HET].death_diameter = INFINITY; break;
        case 8: k.process[0].kind = (ibm_process_kind)7; break;
        default: k.process[1].rate_max = -INFINITY; break;
        }
        box.last[0] = '\0';
        assert_int_equal(ibm_kinetics_validate(&k, &log), IBM_ERR_INVALID);
        if (!strstr(box.last, want[c])) fail_msg("case %d: want \"%s\" in:\n%s", c, want[c], box.last);
    }
    /* through the world: refused at create, nothing to lose */
    {
        ibm_world_desc d = logged_desc(8, &box);
        ibm_world *w = NULL;
        d.kinetics.process[0].rate_max = INFINITY;
        assert_int_equal(ibm_world_create(&d, &w), IBM_ERR_INVALID);
        assert_null(w);
        d = logged_desc(8, &box);
        d.bio.removal_diameter = INFINITY;
        assert_int_equal(ibm_world_create(&d, &w), IBM_ERR_INVALID);
        assert_non_null(strstr(box.last, "removal_diameter = inf m must be finite and >= 0"));
    }
}

static void test_kinetics_add_refuses_never_valid(void **state)
{
    /* The add functions validated nothing: n_factors = 100 made every later
       evaluation read past factor[4]. What no table can make valid is
       refused, the table unchanged; indices to groups or solutes that may
       still be added are accepted and left to ibm_kinetics_validate. */
    ibm_kinetics k, copy;
    ibm_group g, good;
    ibm_process p, goodp;
    int idx = -5, c;
    (void)state;
    ibm_kinetics_preset_table1(&k);
    good = k.group[IBM_HET];
    goodp = k.process[0];
    memcpy(&copy, &k, sizeof k);
    for (c = 0; c < 7; c++) {
        g = good;
        switch (c) {
        case 0: g.density = -5; break;
        case 1: g.dead_group = 42; break;
        case 2: g.eps_ratio = NAN; break;
        case 3: g.density = INFINITY; break;
        case 4: g.death_diameter = 2e-6; break;                 /* above the division diameter */
        case 5: g.dead_group = k.n_groups; break;               /* itself */
        default: g.death_diameter = 0.5e-6; g.dead_group = -1; break;   /* dies into nothing */
        }
        assert_int_equal(ibm_kinetics_add_group(&k, &g, &idx), IBM_ERR_INVALID);
        assert_int_equal(idx, -5);
        assert_memory_equal(&k, &copy, sizeof k);
    }
    for (c = 0; c < 8; c++) {
        p = goodp;
        switch (c) {
        case 0: p.group = 99; break;
        case 1: p.n_factors = 100; break;
        case 2: p.n_factors = -1; break;
        case 3: p.rate_max = -1; break;
        case 4: p.kind = (ibm_process_kind)7; break;
        case 5: p.factor[0].solute = IBM_MAX_SOLUTES; break;
        case 6: p.factor[0].K = NAN; break;
        default: p.stoich[0] = INFINITY; break;
        }
        assert_int_equal(ibm_kinetics_add_process(&k, &p), IBM_ERR_INVALID);
        assert_memory_equal(&k, &copy, sizeof k);
    }
    /* a group that dies into group 6, not there yet, is accepted; validate
       names it until group 6 exists */
    g = good;
    g.dead_group = 6;
    assert_int_equal(ibm_kinetics_add_group(&k, &g, &idx), IBM_OK);
    assert_int_equal(idx, 5);
    assert_int_equal(ibm_kinetics_validate(&k, NULL), IBM_ERR_INVALID);
    g.dead_group = -1; g.death_diameter = 0;
    assert_int_equal(ibm_kinetics_add_group(&k, &g, &idx), IBM_OK);
    assert_int_equal(ibm_kinetics_validate(&k, NULL), IBM_OK);
    /* full tables: CAPACITY, unchanged */
    while (k.n_groups < IBM_MAX_GROUPS) assert_int_equal(ibm_kinetics_add_group(&k, &g, NULL), IBM_OK);
    while (k.n_processes < IBM_MAX_PROCESSES) assert_int_equal(ibm_kinetics_add_process(&k, &goodp), IBM_OK);
    memcpy(&copy, &k, sizeof k);
    assert_int_equal(ibm_kinetics_add_group(&k, &g, NULL), IBM_ERR_CAPACITY);
    assert_int_equal(ibm_kinetics_add_process(&k, &goodp), IBM_ERR_CAPACITY);
    assert_memory_equal(&k, &copy, sizeof k);
}

static void test_bio_step_refuses_non_finite_conc(void **state)
{
    /* A NaN sensed concentration made the agent's mass NaN; the removal test
       then removed every agent, the ledger turned NaN, and the step (even
       with the scheduler's finite check) returned OK. Refused before
       anything changes, the agent and the solute named. */
    const double bad[2] = { NAN, INFINITY };
    int b;
    (void)state;
    for (b = 0; b < 2; b++) {
        log_box box;
        ibm_world_desc d = logged_desc(8, &box);
        own_world o;
        own_copy c;
        double S = 1e-4;
        own_init(&o, &d);
        ibm_world_add_agent(&o.w, IBM_HET, 50e-6, 20e-6, 1e-6, 0, NULL);
        ibm_world_add_agent(&o.w, IBM_HET, 60e-6, 20e-6, 1e-6, 0, NULL);
        ibm_pool_fill_conc(&o.w.pool, &S);
        o.w.pool.conc[1] = bad[b];
        ibm_world_add_phase(&o.w, "bio", ibm_bio_phase, NULL, 1, 0);
        own_save(&o, &c);
        assert_int_equal(ibm_bio_step(&o.w), IBM_ERR_NOT_FINITE);
        assert_own_unchanged(&o, &c);
        assert_non_null(strstr(box.last, b ? "agent id 2 (index 1): sensed S = inf is not finite"
                                           : "agent id 2 (index 1): sensed S = nan is not finite"));
        assert_non_null(strstr(box.last, "biology: step 0 refused, nothing was changed"));
        assert_int_equal(ibm_world_step(&o.w), IBM_ERR_NOT_FINITE);   /* through the scheduler: the step not counted */
        assert_int_equal(o.w.step, 0);
        assert_int_equal(o.w.pool.count, 2);
        assert_true(o.w.total.grown[IBM_HET] == 0 && o.w.total.removed == 0);
        free(o.mem); free(c.mem);
    }
}

static void test_run_refuses_bad_stop(void **state)
{
    /* A NaN or negative stop time or volume fraction is never reached: the
       run did not end. Refused, no step run. */
    log_box box;
    ibm_world_desc d = logged_desc(8, &box);
    ibm_world *w = NULL;
    ibm_stop stop;
    ibm_stop_reason why = IBM_STOPPED_TIME;
    int c;
    (void)state;
    assert_int_equal(ibm_world_create(&d, &w), IBM_OK);
    ibm_world_add_phase(w, "biology", ibm_bio_phase, NULL, 1, 0);
    for (c = 0; c < 4; c++) {
        const char *want[4] = { "stop.time = nan s", "stop.time = -5 s", "stop.volume_fraction = -1 must",
                                "stop.volume_fraction = nan must" };
        memset(&stop, 0, sizeof stop);
        stop.steps = 1000;                                 /* would end it, were the others checked */
        if (c == 0) stop.time = NAN;
        if (c == 1) stop.time = -5;
        if (c == 2) stop.volume_fraction = -1;
        if (c == 3) stop.volume_fraction = NAN;
        assert_int_equal(ibm_run(w, &stop, &why), IBM_ERR_INVALID);
        assert_int_equal(why, IBM_STOPPED_ERROR);
        assert_int_equal(w->step, 0);
        if (!strstr(box.last, want[c])) fail_msg("case %d: want \"%s\" in:\n%s", c, want[c], box.last);
    }
    /* NULL is one step, and an infinite time is no limit, like 0 */
    assert_int_equal(ibm_run(w, NULL, &why), IBM_OK);
    assert_int_equal(w->step, 1);
    memset(&stop, 0, sizeof stop);
    stop.time = INFINITY; stop.steps = 2;
    assert_int_equal(ibm_run(w, &stop, &why), IBM_OK);
    assert_int_equal(why, IBM_STOPPED_STEPS);
    assert_int_equal(w->step, 3);
    ibm_world_destroy(w);
}

static void test_phase_names_fit_and_are_unique(void **state)
{
    /* Names were cut to 15 characters: "observer_stats_A" and
       "observer_stats_B" became one, and the snapshot restores the phases'
       counters by name. Too long and duplicate names are refused. */
    log_box box;
    ibm_world_desc d = logged_desc(8, &box);
    own_world o;
    own_copy c;
    (void)state;
    own_init(&o, &d);
    assert_int_equal(ibm_world_add_phase(&o.w, "observer_stats_", ibm_bio_phase, NULL, 1, 0), IBM_OK);  /* 15: fits */
    assert_string_equal(o.w.phase[0].name, "observer_stats_");
    own_save(&o, &c);
    assert_int_equal(ibm_world_add_phase(&o.w, "observer_stats_A", ibm_bio_phase, NULL, 1, 1), IBM_ERR_INVALID);
    assert_non_null(strstr(box.last, "phase name \"observer_stats_A\" has 16 characters, above the 15 a phase name holds"));
    assert_int_equal(ibm_world_add_phase(&o.w, "observer_stats_", ibm_bio_phase, NULL, 1, 1), IBM_ERR_INVALID);
    assert_non_null(strstr(box.last, "a phase named \"observer_stats_\" is registered already"));
    assert_own_unchanged(&o, &c);
    free(o.mem); free(c.mem);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_result_strings),
        cmocka_unit_test(test_format_matches_printf),
        cmocka_unit_test(test_bad_desc_is_named),
        cmocka_unit_test(test_philox_known_answers),
        cmocka_unit_test(test_rng_streams),
        cmocka_unit_test(test_rng_direction_uniform),
        cmocka_unit_test(test_pool_add_remove_permute),
        cmocka_unit_test(test_monod_forms),
        cmocka_unit_test(test_table1_rates_by_hand),
        cmocka_unit_test(test_nitrifier_rates_by_hand),
        cmocka_unit_test(test_derivatives_match_differences),
        cmocka_unit_test(test_reaction_is_density_weighted_eval),
        cmocka_unit_test(test_growth_exact_and_euler),
        cmocka_unit_test(test_division_conserves_and_is_isotropic),
        cmocka_unit_test(test_death_and_removal_thresholds),
        cmocka_unit_test(test_decay_returns_what_it_removes),
        cmocka_unit_test(test_ledger_closes),
        cmocka_unit_test(test_same_seed_same_bytes),
        cmocka_unit_test(test_permuted_pool_same_state_per_id),
        cmocka_unit_test(test_pool_full_changes_nothing),
        cmocka_unit_test(test_diagnostics_constructed),
        cmocka_unit_test(test_diag_structure_flat),
        cmocka_unit_test(test_world_stats_volumes),
        cmocka_unit_test(test_scheduler_order_period_stop),
        cmocka_unit_test(test_stop_on_volume_fraction),
        cmocka_unit_test(test_csv_writers),
        cmocka_unit_test(test_snapshot_round_trip),
        cmocka_unit_test(test_snapshot_bad_input_changes_nothing),
        cmocka_unit_test(test_crc32_check_value),
        cmocka_unit_test(test_crc32_long_buffers_match_bitwise),
        cmocka_unit_test(test_nan_stops_the_step_and_names_the_agent),
        cmocka_unit_test(test_every_agent_quantity_is_guarded),
        cmocka_unit_test(test_aggregate_massless_members),
        cmocka_unit_test(test_aggregate_sphere_and_chain),
        cmocka_unit_test(test_floc_split_merge_constructed),
        cmocka_unit_test(test_floc_split_and_merge_at_once),
        cmocka_unit_test(test_floc_match_bad_input),
        cmocka_unit_test(test_floc_match_random_vs_brute_force),
        cmocka_unit_test(test_all_finite_every_position),
        cmocka_unit_test(test_capacity_overflow_is_refused),
        cmocka_unit_test(test_floc_match_component_count_refused),
        cmocka_unit_test(test_diag_structure_refuses_bad_voxels),
        cmocka_unit_test(test_snapshot_refuses_bad_agents),
        cmocka_unit_test(test_snapshot_direct_load_failure_changes_nothing),
        cmocka_unit_test(test_box_must_be_finite_and_voxels_fit),
        cmocka_unit_test(test_format_tiny_and_subnormal_match_printf),
        cmocka_unit_test(test_kinetics_refuse_infinities),
        cmocka_unit_test(test_kinetics_add_refuses_never_valid),
        cmocka_unit_test(test_bio_step_refuses_non_finite_conc),
        cmocka_unit_test(test_run_refuses_bad_stop),
        cmocka_unit_test(test_phase_names_fit_and_are_unique),
    };
    return cmocka_run_group_tests_name("ibm.h", tests, NULL, NULL);
}
