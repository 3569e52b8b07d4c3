/* Tests of ibm_dem.h: each number is compared with an independent
   expectation (an analytic solution, a conservation law, a brute-force
   reference, or LAMMPS's published number), with the tolerance justified
   where it is set. */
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

/* cmocka's assert, so that a NULL the API must refuse can be tested
   (expect_assert_failure); an assertion that fails unexpectedly still fails
   its test */
#define IBM_ASSERT(c) mock_assert(!!(c), #c, __FILE__, __LINE__)
#define IBM_IMPLEMENTATION
#include "ibm.h"
#include "ibm_dem.h"

#define PI 3.14159265358979323846

/* ---- helpers ------------------------------------------------------------ */

static uint64_t sm64(uint64_t *s)
{
    uint64_t z = (*s += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static double uni(uint64_t *s) { return (double)(sm64(s) >> 11) * (1.0 / 9007199254740992.0); }

typedef struct logbuf { char last[512]; int n; } logbuf;

static void log_keep(void *user, ibm_log_level level, const char *msg)
{
    logbuf *b = (logbuf *)user;
    (void)level;
    strncpy(b->last, msg, sizeof b->last - 1);
    b->last[sizeof b->last - 1] = '\0';
    b->n++;
}

/* keeps the pool's block pointer to free it */
typedef struct tpool { ibm_pool p; void *mem; } tpool;

static tpool *tpool_new(size_t cap)
{
    size_t bytes = ibm_pool_mem_size(cap, 0);
    tpool *t = (tpool *)malloc(sizeof *t);
    assert_non_null(t);
    t->mem = malloc(bytes);
    assert_non_null(t->mem);
    assert_int_equal(ibm_pool_init(&t->p, cap, 0, t->mem, bytes), IBM_OK);
    return t;
}

static void tpool_free(tpool *t) { free(t->mem); free(t); }

static size_t add_sphere(ibm_pool *p, double x, double y, double z, double r, double m, double eps)
{
    ibm_agent a;
    size_t i;
    memset(&a, 0, sizeof a);
    a.x = x; a.y = y; a.z = z;
    a.radius = r; a.outer_radius = r; a.mass = m; a.eps_mass = eps;
    a.group = IBM_HET;
    assert_int_equal(ibm_pool_add(p, &a, &i), IBM_OK);
    return i;
}

/* A desc in LAMMPS-like reduced units: kn 2000, diameter-1 spheres of mass pi/6. */
static ibm_dem_desc reduced_desc(size_t cap, double lx, double ly)
{
    ibm_dem_desc d = ibm_dem_default_desc();
    d.capacity = cap;
    d.lx = lx; d.ly = ly;
    d.params.dt = 7e-4;
    d.params.kn = 2000;
    d.params.gamma_n = 50;
    d.params.k_eps = 0;
    d.params.mu = 0;
    d.params.skin = 0.2;
    d.params.link_slack = 0;
    return d;
}

/* ---- contact time and restitution ----------------------------------------- */

/* Head-on collision of two spheres (wall = 0) or of a sphere with the
   substratum (wall = 1): returns the contact time and restitution measured
   from the trajectory. The overlap delta(t) is sampled at every step and its
   zero crossings are located by linear interpolation (delta is C1 at both
   crossings, so the interpolation error is O(dt^2)). */
static void collide(int wall, double dt_over_tc, double *tc_meas, double *e_meas, double *tc_exact, double *e_exact)
{
    const double m = PI / 6, r = 0.5, kn = 2000, gn = 5, v0 = 1.0;
    const double meff = wall ? m : m / 2;
    const double wd = sqrt(kn / meff - gn * gn / 4), tc = PI / wd;
    tpool *t = tpool_new(4);
    ibm_dem_desc d = reduced_desc(4, 0, 0);
    ibm_dem *dem = NULL;
    double prev = 0, t_in = -1, t_out = -1, time = 0, vrel_in;
    size_t a, b = 0;
    uint64_t s, nmax;
    d.bx = d.by = IBM_DEM_UNBOUNDED;
    d.no_substratum = !wall;
    d.params.gamma_n = gn;
    d.params.dt = tc * dt_over_tc;
    d.params.sort_every = 0;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    /* start 0.1 apart (or 0.1 above the wall), approaching at v0 each */
    if (wall) {
        a = add_sphere(&t->p, 0, 0, r + 0.1, r, m, 0);
        t->p.vz[a] = -v0;
        vrel_in = v0;
    } else {
        a = add_sphere(&t->p, 0, 0, 5, r, m, 0);
        b = add_sphere(&t->p, 2 * r + 0.1, 0, 5, r, m, 0);
        t->p.vx[a] = v0; t->p.vx[b] = -v0;
        vrel_in = 2 * v0;
    }
    nmax = (uint64_t)(3.0 / dt_over_tc) + 1000;
    for (s = 0; s < nmax && t_out < 0; s++) {
        double delta;
        assert_int_equal(ibm_dem_steps(dem, &t->p, 1, NULL), IBM_OK);
        time += d.params.dt;
        delta = wall ? r - t->p.z[0] : 2 * r - fabs(t->p.x[1] - t->p.x[0]);
        if (prev <= 0 && delta > 0 && t_in < 0) t_in = time - d.params.dt * delta / (delta - prev);
        if (prev > 0 && delta <= 0 && t_in >= 0) t_out = time - d.params.dt * delta / (delta - prev);
        prev = delta;
    }
    assert_true(t_out > 0);
    /* after the contact nothing acts: the velocity is the outgoing one */
    *e_meas = wall ? t->p.vz[0] / vrel_in : (t->p.vx[ibm_pool_find(&t->p, 2)] - t->p.vx[ibm_pool_find(&t->p, 1)]) / vrel_in;
    *tc_meas = t_out - t_in;
    *tc_exact = tc;
    *e_exact = exp(-gn * tc / 2);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

static void test_collision_pair_and_wall(void **state)
{
    int wall;
    (void)state;
    for (wall = 0; wall <= 1; wall++) {
        double tm, em, te, ee;
        /* The issue's tolerances: 0.5 % at dt = tc/50, 0.05 % at tc/500.
           Derived: velocity Verlet's phase error is (omega dt)^2 / 24 (2e-4
           at tc/50); the force jumps at the two crossings (the dashpot
           m_eff gamma_n v_n is not 0 at delta = 0), which the step samples
           up to dt/2 off, so the impulse and restitution are off by at most
           gamma_n dt / 2 relative: 5 * tc/50 / 2 = 1.8e-3 at tc/50. Both
           errors are first order or better in dt, hence tc/500 -> 10x less. */
        /* measured: contact time -6e-4 / -8e-4, restitution -1.4e-4 / -3e-4 (pair / wall) */
        collide(wall, 1.0 / 50, &tm, &em, &te, &ee);
        assert_true(fabs(tm / te - 1) < 5e-3);
        assert_true(fabs(em / ee - 1) < 5e-3);
        collide(wall, 1.0 / 500, &tm, &em, &te, &ee);
        assert_true(fabs(tm / te - 1) < 5e-4);
        assert_true(fabs(em / ee - 1) < 5e-4);
    }
}

/* ---- conservation ------------------------------------------------------------ */

/* A random gas of spheres in a periodic box without walls or drag. */
static tpool *random_gas(uint64_t seed, size_t n, double L, double H, double vmax)
{
    tpool *t = tpool_new(n);
    size_t i;
    uint64_t s = seed;
    for (i = 0; i < n; i++) {
        size_t k = add_sphere(&t->p, L * uni(&s), L * uni(&s), H * uni(&s), 0.5, PI / 6, 0);
        t->p.vx[k] = vmax * (2 * uni(&s) - 1);
        t->p.vy[k] = vmax * (2 * uni(&s) - 1);
        t->p.vz[k] = vmax * (2 * uni(&s) - 1);
    }
    return t;
}

static void test_momentum_and_energy(void **state)
{
    const size_t n = 120;
    const double L = 6.0, H = 6.0, m = PI / 6, kn = 2000;
    tpool *t = random_gas(7, n, L, H, 2.0);
    ibm_dem_desc d = reduced_desc(n, L, L);
    ibm_dem *dem = NULL;
    double p0[3] = { 0, 0, 0 }, p1[3] = { 0, 0, 0 }, pscale = 0, e0, e1, emax_dev = 0, wmax, bound;
    size_t i;
    int k, c;
    (void)state;
    d.bx = d.by = IBM_DEM_PERIODIC;
    d.no_substratum = true;
    d.params.gamma_n = 0;
    d.params.dt = 7e-4;              /* tc / 51 */
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    /* E0 = kinetic + sum 1/2 kn delta^2 (a random gas starts with overlaps),
       the potential recomputed by brute force over periodic images */
    for (i = 0; i < n; i++) { p0[0] += m * t->p.vx[i]; p0[1] += m * t->p.vy[i]; p0[2] += m * t->p.vz[i]; }
    assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
    e0 = ibm_dem_kinetic_energy(&t->p);
    {   /* the potential energy sum 1/2 kn delta^2, brute force over images */
        size_t a, b;
        double pe = 0;
        for (a = 0; a < n; a++) for (b = a + 1; b < n; b++) {
            double dx = t->p.x[a] - t->p.x[b], dy = t->p.y[a] - t->p.y[b], dz = t->p.z[a] - t->p.z[b], dd;
            dx -= L * floor(dx / L + 0.5); dy -= L * floor(dy / L + 0.5);
            dd = sqrt(dx * dx + dy * dy + dz * dz);
            if (dd < 1) pe += 0.5 * kn * (1 - dd) * (1 - dd);
        }
        e0 += pe;
    }
    for (k = 0; k < 100; k++) {
        double pe = 0;
        size_t a, b;
        assert_int_equal(ibm_dem_steps(dem, &t->p, 100, NULL), IBM_OK);
        for (a = 0; a < n; a++) for (b = a + 1; b < n; b++) {
            double dx = t->p.x[a] - t->p.x[b], dy = t->p.y[a] - t->p.y[b], dz = t->p.z[a] - t->p.z[b], dd;
            dx -= L * floor(dx / L + 0.5); dy -= L * floor(dy / L + 0.5);
            dd = sqrt(dx * dx + dy * dy + dz * dz);
            if (dd < 1) pe += 0.5 * kn * (1 - dd) * (1 - dd);
        }
        e1 = ibm_dem_kinetic_energy(&t->p) + pe;
        if (fabs(e1 - e0) > emax_dev) emax_dev = fabs(e1 - e0);
    }
    for (i = 0; i < n; i++) {
        p1[0] += m * t->p.vx[i]; p1[1] += m * t->p.vy[i]; p1[2] += m * t->p.vz[i];
        pscale += m * (fabs(t->p.vx[i]) + fabs(t->p.vy[i]) + fabs(t->p.vz[i]));
    }
    /* Momentum: each pair force is added to i and subtracted from j exactly,
       so the total changes only by the rounding of the sums, at most a few
       ulps of sum m|v| per step: 1e4 steps x n x 2^-52 x pscale bounds it. */
    for (c = 0; c < 3; c++) assert_true(fabs(p1[c] - p0[c]) <= 1e4 * (double)n * 2.3e-16 * pscale);
    /* Energy (no damping): velocity Verlet conserves a shadow energy; for a
       linear spring network the energy error stays below (omega_max dt)^2 / 4
       of the energy in the springs, itself below E. By Gershgorin,
       omega_max^2 <= 2 z kn / m with z <= 12 contacts per sphere. The
       contacts switching on and off at delta = 0, where the force is
       continuous, add no first-order error. */
    wmax = sqrt(2 * 12 * kn / m);
    bound = 0.25 * (wmax * d.params.dt) * (wmax * d.params.dt) * e0;
    assert_true(emax_dev < bound);   /* measured: 4.7 against a bound of 154 (E0 = 1.4e4) */
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* ---- keeping the list past skin / 2 (keep_list) ---------------------------------- */

/* A projectile (an EPS carrier, so its pairs reach 2 R) shot at a resting
   block: it crosses skin / 2 within 15 steps and flies on alone, the list
   kept, until it nears the block, where a pair closes by more than the skin
   and the list is built again. Runs of 40, 80, ... 600 steps from the same
   start end at every stage of the flight and the collision; each run's last
   forces (from whatever list the call held) must be those of a fresh list
   on the final positions (ibm_dem_forces), to the rounding of the sums'
   order: the forces stay below kn x 0.12 (the collision's largest overlap,
   v sqrt(m_eff / kn) = 0.11), so a sum of at most 12 terms taken in another
   order differs by less than 12 x 2^-52 x 240 = 6e-13, under the tolerance
   1e-12 kn skin = 4e-10 (measured: 0, the same bits). The first pair a kept
   list would miss is the projectile's EPS bond as it comes within 2 R,
   where the bond's force is k_eps m_eps d0 = 5. Skipping the pair tests,
   the cell search, or allowing a closure of twice the skin fails it. The
   kept runs also build fewer lists than the runs without keep_list. */
static void test_kept_list_gives_fresh_forces(void **state)
{
    const double L = 12, kn = 2000;
    uint64_t kept = 0, builds_keep = 0, builds_lammps = 0;
    int run, keep;
    (void)state;
    for (keep = 0; keep < 2; keep++)
        for (run = 1; run <= 15; run++) {
            tpool *t = tpool_new(64);
            ibm_dem_desc d = reduced_desc(64, L, L);
            ibm_dem *dem = NULL, *fresh = NULL;
            ibm_dem_report rep;
            double fx[64], fy[64], fz[64];
            size_t i, a, b, c, n;
            d.bx = d.by = IBM_DEM_PERIODIC;
            d.no_substratum = true;
            d.params.k_eps = 100;
            d.params.gamma_n = 0;   /* the dashpot reads the half step's velocities, ibm_dem_forces the final ones */
            d.params.keep_list = keep != 0;
            for (a = 0; a < 3; a++) for (b = 0; b < 3; b++) for (c = 0; c < 2; c++)
                add_sphere(&t->p, 6 + a, 4.7 + b, 3 + c, 0.5, PI / 6, 0);
            i = add_sphere(&t->p, 1.5, 5.4, 3.3, 0.5, PI / 6, 0.05);
            t->p.vx[i] = 10;   /* 0.007 a step: at the block (4.5 away) after about 640 steps */
            assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
            assert_int_equal(ibm_dem_steps(dem, &t->p, (uint64_t)(40 * run), &rep), IBM_OK);
            if (keep) { kept += rep.list_kept; builds_keep += rep.list_builds; } else builds_lammps += rep.list_builds;
            if (!keep) assert_true(rep.list_kept == 0);
            n = t->p.count;
            for (i = 0; i < n; i++) { fx[t->p.id[i]] = t->p.fx[i]; fy[t->p.id[i]] = t->p.fy[i]; fz[t->p.id[i]] = t->p.fz[i]; }
            assert_int_equal(ibm_dem_create(&d, &fresh), IBM_OK);
            assert_int_equal(ibm_dem_forces(fresh, &t->p), IBM_OK);
            for (i = 0; i < n; i++) {
                const uint64_t id = t->p.id[i];
                assert_true(fabs(t->p.fx[i] - fx[id]) <= 1e-12 * kn * d.params.skin);
                assert_true(fabs(t->p.fy[i] - fy[id]) <= 1e-12 * kn * d.params.skin);
                assert_true(fabs(t->p.fz[i] - fz[id]) <= 1e-12 * kn * d.params.skin);
            }
            ibm_dem_destroy(fresh);
            ibm_dem_destroy(dem);
            tpool_free(t);
        }
    print_message("projectile: %llu steps with the list kept; %llu builds kept, %llu at skin / 2\n",
                  (unsigned long long)kept, (unsigned long long)builds_keep, (unsigned long long)builds_lammps);
    assert_true(kept > 0);
    assert_true(builds_keep < builds_lammps);
}

/* ---- EPS adhesion (Eq. 5) ---------------------------------------------------- */

static void test_eps_force_and_break(void **state)
{
    const double r = 0.5e-6, m = 150 * PI / 6 * 1e-18, me1 = 2e-17, me2 = 3e-17, keps = 5e9;
    tpool *t = tpool_new(4);
    ibm_dem_desc d = ibm_dem_default_desc();
    ibm_dem *dem = NULL;
    double g;
    (void)state;
    d.capacity = 4;
    d.bx = d.by = IBM_DEM_UNBOUNDED;
    d.no_substratum = true;
    d.params.mu = 0;
    d.params.sort_every = 0;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 0, 0, 5e-6, r, m, me1);
    add_sphere(&t->p, 1e-6, 0, 5e-6, r, m, me2);
    for (g = 0.05; g < 1.5; g += 0.1) {
        /* d = d0 (1 + g): attractive k_eps (m1 + m2) (d - d0) for g < 1, 0 beyond */
        double d0 = 2 * r, dist = d0 * (1 + g), expect = g < 1 ? keps * (me1 + me2) * (dist - d0) : 0;
        t->p.x[0] = 0; t->p.x[1] = dist;
        assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
        /* 1e-12 relative: a handful of roundings on the way */
        assert_true(fabs(t->p.fx[0] - expect) <= 1e-12 * keps * (me1 + me2) * d0);
        assert_true(fabs(t->p.fx[1] + expect) <= 1e-12 * keps * (me1 + me2) * d0);
        assert_true(t->p.fy[0] == 0 && t->p.fz[0] == 0);
    }
    /* only one carrier: m_eps of the other is 0 */
    t->p.eps_mass[1] = 0;
    t->p.x[1] = 2 * r * 1.5;
    assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
    assert_true(fabs(t->p.fx[0] - keps * me1 * r) <= 1e-12 * keps * me1 * r);
    /* wall adhesion: F = -k_eps m_eps (h - r) for r < h < 2r */
    ibm_dem_destroy(dem);
    d.no_substratum = false;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    t->p.count = 1;
    t->p.z[0] = 1.6 * r; t->p.x[0] = 0;
    assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
    assert_true(fabs(t->p.fz[0] + keps * me1 * 0.6 * r) <= 1e-12 * keps * me1 * r);
    t->p.z[0] = 2.1 * r;
    assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
    assert_true(t->p.fz[0] == 0);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

typedef struct events { int n; ibm_dem_detachment last; size_t left; uint64_t left_id; } events;

static void on_detach(void *user, const ibm_dem_detachment *e)
{
    events *ev = (events *)user;
    ev->n++;
    ev->last = *e;
}

static void on_leave(void *user, const ibm_agent *a)
{
    events *ev = (events *)user;
    ev->left++;
    ev->left_id = a->id;
}

static void test_eps_bond_breaks(void **state)
{
    /* Two EPS carriers pulled apart: the bond holds them in one cluster until
       d > 2 d0, then there are two clusters and a detachment event whose last
       link is the EPS bond. One of them rests on the substratum. */
    const double r = 0.5e-6, m = 150 * PI / 6 * 1e-18, me = 2e-17;
    tpool *t = tpool_new(4);
    ibm_dem_desc d = ibm_dem_default_desc();
    ibm_dem *dem = NULL;
    events ev;
    size_t nc = 0;
    uint32_t comp[2];
    unsigned char att[2];
    int k;
    (void)state;
    memset(&ev, 0, sizeof ev);
    d.capacity = 4;
    d.bx = d.by = IBM_DEM_UNBOUNDED;
    d.params.mu = 0;
    d.params.wall_adhesion = false;
    d.params.kn = 0;           /* no contact forces: the pair moves freely */
    d.params.k_eps = 0;        /* no adhesive force either: only the bond's links are tested */
    d.params.dt = 1e-4;
    d.params.skin = 1e-7;
    d.params.cluster_every = 1;
    d.on_detach = on_detach;
    d.user = &ev;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 5e-6, 0, r, r, m, me);
    add_sphere(&t->p, 5e-6, 0, 3 * r + 0.2e-6, r, m, me);
    t->p.vz[1] = 1e-6 / 1e-2;   /* 1 um per 100 steps */
    /* with k_eps = 0 nothing carries EPS: the bond range is the contact's,
       so they are separate clusters from the start */
    assert_int_equal(ibm_dem_clusters(dem, &t->p, comp, att, &nc), IBM_OK);
    assert_int_equal(nc, 2);
    ibm_dem_destroy(dem);
    d.params.k_eps = 5e9;
    d.params.max_disp = 0;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    t->p.vz[1] = 0;
    assert_int_equal(ibm_dem_clusters(dem, &t->p, comp, att, &nc), IBM_OK);
    assert_int_equal(nc, 1);
    assert_true(att[0] && att[1]);
    /* pull the upper one away at constant speed: both get a huge mass */
    t->p.mass[0] = t->p.mass[1] = 1e6;          /* neither feels the bond's pull */
    t->p.vz[ibm_pool_find(&t->p, 2)] = 1e-5;   /* 1 nm per step */
    for (k = 0; k < 40 && ev.n == 0; k++) assert_int_equal(ibm_dem_steps(dem, &t->p, 100, NULL), IBM_OK);
    assert_int_equal(ev.n, 1);
    assert_int_equal(ev.last.agents, 1);
    assert_int_equal(ev.last.id, 2);
    assert_int_equal(ev.last.last_link, IBM_DEM_LINK_EPS);
    assert_true(ev.last.link_a == 2 && ev.last.link_b == 1);
    /* distance / range 2 R = 4 r at the event: the gap bound below (within
       2e-9 beyond 4 r: at 1 nm a step the first check past the range) */
    assert_true(ev.last.link_ratio > 1 && ev.last.link_ratio < 1 + 2e-9 / (4 * r));
    {   /* the gap at the event is 2 d0 to within one step's 1 nm */
        size_t i1 = ibm_pool_find(&t->p, 1), i2 = ibm_pool_find(&t->p, 2);
        double dist = t->p.z[i2] - t->p.z[i1];
        assert_true(dist > 4 * r && dist < 4 * r + 2e-9);
        /* and the EPS force is 0 now */
        assert_true(fabs(t->p.fz[i1]) < 1e-30 || t->p.fz[i1] > 0);
    }
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* ---- Stokes drag in shear (Eq. 6) --------------------------------------------- */

static void test_shear_drag(void **state)
{
    /* u_x = G (z - shear_z0): once with the flow at rest on the substratum,
       once at rest 5 um higher (a floc's centre) */
    const double r = 0.5e-6, rho = 150, m = rho * 4.0 / 3.0 * PI * r * r * r, mu = 1e-3, G = 0.1, z0 = 20e-6;
    const double tau = m / (6 * PI * mu * r), rest[2] = { 0, 5e-6 };
    int c;
    (void)state;
    for (c = 0; c < 2; c++) {
        const double u = G * (z0 - rest[c]);
        tpool *t = tpool_new(2);
        ibm_dem_desc d = ibm_dem_default_desc();
        ibm_dem *dem = NULL;
        int k;
        d.capacity = 2;
        d.lx = 100e-6; d.ly = 40e-6;
        d.params.shear_rate = G;
        d.params.shear_z0 = rest[c];
        d.params.dt = tau / 20;
        assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
        add_sphere(&t->p, 50e-6, 20e-6, z0, r, m, 0);
        for (k = 1; k <= 100; k++) {
            double tt = k * d.params.dt, expect = u * (1 - exp(-tt / tau));
            assert_int_equal(ibm_dem_steps(dem, &t->p, 1, NULL), IBM_OK);
            /* the drag is integrated as an exact exponential over each half step
               and z stays at z0 (vz stays 0), so only rounding separates the two:
               1e-12 of u covers 100 steps of a few roundings each */
            assert_true(fabs(t->p.vx[0] - expect) <= 1e-12 * u);
            assert_true(t->p.vz[0] == 0 && t->p.vy[0] == 0);
        }
        ibm_dem_destroy(dem);
        tpool_free(t);
    }
}

static void test_viscous_and_displacement_cap(void **state)
{
    /* viscous damping alone: v(t) = v0 exp(-gamma t / m), exact per step */
    const double m = PI / 6, g = 2.0, v0 = 3.0;
    tpool *t = tpool_new(4);
    ibm_dem_desc d = reduced_desc(4, 10, 10);
    ibm_dem *dem = NULL;
    size_t a, b;
    int k;
    (void)state;
    d.no_substratum = true;
    d.params.viscous = g;
    d.params.sort_every = 0;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    a = add_sphere(&t->p, 5, 5, 5, 0.5, m, 0);
    t->p.vy[a] = v0;
    for (k = 1; k <= 50; k++) {
        assert_int_equal(ibm_dem_steps(dem, &t->p, 1, NULL), IBM_OK);
        /* two exact exponentials of dt/2 per step: rounding only */
        assert_true(fabs(t->p.vy[0] - v0 * exp(-g * k * d.params.dt / m)) <= 1e-13 * v0);
    }
    ibm_dem_destroy(dem);
    /* the cap (nve/limit): two spheres overlapping by half a diameter with a
       stiff spring fly apart, but no one moves more than max_disp per step */
    t->p.count = 0;
    d.params.viscous = 0;
    d.params.kn = 2e6;
    d.params.max_disp = 1e-3;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    a = add_sphere(&t->p, 5, 5, 5, 0.5, m, 0);
    b = add_sphere(&t->p, 5.5, 5, 5, 0.5, m, 0);
    for (k = 0; k < 100; k++) {
        double xa = t->p.x[a], xb = t->p.x[b];
        assert_int_equal(ibm_dem_steps(dem, &t->p, 1, NULL), IBM_OK);
        /* max_disp plus the rounding of x + dt v */
        assert_true(fabs(t->p.x[a] - xa) <= 1e-3 * (1 + 1e-12));
        assert_true(fabs(t->p.x[b] - xb) <= 1e-3 * (1 + 1e-12));
    }
    /* and at the cap for the first steps: without it the first step alone
       would move each by dt^2 kn delta / (2 m) = 0.47 */
    assert_true(t->p.x[b] - t->p.x[a] > 0.5 + 2 * 50 * 1e-3);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* The forces of the pool evaluated again equal f (fx, fy, fz of n agents, in
   a row) bit for bit. */
static void expect_same_forces(ibm_dem *dem, ibm_pool *p, const double *f)
{
    const size_t n = p->count;
    assert_int_equal(ibm_dem_forces(dem, p), IBM_OK);
    assert_memory_equal(f, p->fx, n * sizeof(double));
    assert_memory_equal(f + n, p->fy, n * sizeof(double));
    assert_memory_equal(f + 2 * n, p->fz, n * sizeof(double));
}

/* ---- brute force --------------------------------------------------------------- */

/* The list of the pool built again without the trimmed columns of dense
   cells (every candidate of the +-2 stencil tested) equals the current one,
   entry for entry: the trim only leaves out candidates out of reach. */
static void expect_same_list_untrimmed(ibm_dem *dem, ibm_pool *p)
{
    const size_t n = p->count, pairs = dem->n_pairs;
    const int trim = dem->trim;
    uint32_t *start = (uint32_t *)malloc((n + 1) * sizeof(uint32_t)), *nb = (uint32_t *)malloc((pairs + 1) * sizeof(uint32_t));
    assert_true(dem->trim > 0 && dem->cell_m == 2);
    memcpy(start, dem->nb_start, (n + 1) * sizeof(uint32_t));
    memcpy(nb, dem->nb, pairs * sizeof(uint32_t));
    dem->trim = 0;
    assert_int_equal(ibm_dem_forces(dem, p), IBM_OK);
    dem->trim = trim;
    assert_int_equal(dem->cell_m, 2);
    assert_int_equal(dem->n_pairs, pairs);
    assert_memory_equal(start, dem->nb_start, (n + 1) * sizeof(uint32_t));
    assert_memory_equal(nb, dem->nb, pairs * sizeof(uint32_t));
    free(start);
    free(nb);
}

/* The forces of p, copied (3 n: fx, fy, fz). */
static double *forces_copy(const ibm_pool *p)
{
    const size_t n = p->count;
    double *f = (double *)malloc(3 * n * sizeof(double) + 1);
    assert_non_null(f);
    memcpy(f, p->fx, n * sizeof(double));
    memcpy(f + n, p->fy, n * sizeof(double));
    memcpy(f + 2 * n, p->fz, n * sizeof(double));
    return f;
}

/* The same step bound and forces, bit for bit, as recorded before. */
static void expect_same_bound_and_forces(const ibm_dem *dem, const ibm_pool *p, double dt_bound, double k_bound, const double *f)
{
    const size_t n = p->count;
    assert_memory_equal(&dt_bound, &dem->dt_bound, sizeof dt_bound);
    assert_memory_equal(&k_bound, &dem->k_bound, sizeof k_bound);
    assert_memory_equal(f, p->fx, n * sizeof(double));
    assert_memory_equal(f + n, p->fy, n * sizeof(double));
    assert_memory_equal(f + 2 * n, p->fz, n * sizeof(double));
}

/* Where the CPU has AVX (simd 2), the list build and the step bound run in
   AVX encoding; built again in plain SSE2 encoding (simd 1), the list, the
   bound and the forces are the same bits. And with the scalar kernel (simd
   0) the step bound comes from its own pass over the list
   (ibm__dem_od_bound) instead of the SSE2 kernel's BOUND sums: the same
   K_i of every agent, the same bound, and the same forces. */
static void expect_same_build_plain(ibm_dem *dem, ibm_pool *p)
{
    const size_t n = p->count, pairs = dem->n_pairs;
    const int simd = dem->simd;
    const double dt_bound = dem->dt_bound, k_bound = dem->k_bound;
    uint32_t *start, *nb;
    double *f = forces_copy(p);
    if (simd >= 1) {
        double *K = (double *)malloc((n + 1) * sizeof(double));
        size_t k;
        /* each agent's K_i, not only the largest: both leave them in the
           packed F's fourth slot (the same slots: both builds are unsorted
           builds of one pool) */
        for (k = 0; k < n; k++) K[k] = dem->F[4 * k + 3];
        dem->simd = 0;
        assert_int_equal(ibm_dem_forces(dem, p), IBM_OK);
        dem->simd = simd;
        assert_int_equal(dem->n_pairs, pairs);
        if (dem->p.overdamped)
            for (k = 0; k < n; k++) assert_memory_equal(&K[k], &dem->F[4 * k + 3], sizeof(double));
        free(K);
        expect_same_bound_and_forces(dem, p, dt_bound, k_bound, f);
    }
    if (simd < 2) { free(f); return; }   /* no AVX here: nothing more to compare */
    start = (uint32_t *)malloc((n + 1) * sizeof(uint32_t));
    nb = (uint32_t *)malloc((pairs + 1) * sizeof(uint32_t));
    memcpy(start, dem->nb_start, (n + 1) * sizeof(uint32_t));
    memcpy(nb, dem->nb, pairs * sizeof(uint32_t));
    dem->simd = 1;
    assert_int_equal(ibm_dem_forces(dem, p), IBM_OK);
    dem->simd = simd;
    assert_int_equal(dem->n_pairs, pairs);
    assert_memory_equal(start, dem->nb_start, (n + 1) * sizeof(uint32_t));
    assert_memory_equal(nb, dem->nb, pairs * sizeof(uint32_t));
    expect_same_bound_and_forces(dem, p, dt_bound, k_bound, f);
    free(start);
    free(nb);
    free(f);
}

/* The pairs within range + skin, by brute force: periodic in y (length L)
   and in x too unless open_x. */
static size_t brute_pairs_in_range(const ibm_pool *p, const ibm_dem_params *q, double L, bool open_x)
{
    size_t i, j, n = p->count, cnt = 0;
    for (i = 0; i < n; i++) for (j = i + 1; j < n; j++) {
        double dx = p->x[i] - p->x[j], dy = p->y[i] - p->y[j], dz = p->z[i] - p->z[j], R, rng;
        if (!open_x) dx -= L * floor(dx / L + 0.5);
        dy -= L * floor(dy / L + 0.5);
        R = p->outer_radius[i] + p->outer_radius[j];
        rng = (p->eps_mass[i] + p->eps_mass[j] > 0 && q->k_eps > 0 ? 2 * R : R * (1 + q->link_slack)) + q->skin;
        cnt += sqrt(dx * dx + dy * dy + dz * dz) < rng;
    }
    return cnt;
}

/* The overdamped step bound by brute force (the formula in ibm_dem.h's
   ibm__dem_od_bound, from all pairs and the substratum): 1 / max_i K_i
   mob_i, with the mobility 1 / viscous (mu = 0) and no EPS group agents. */
static double brute_od_dt_bound(const ibm_pool *p, const ibm_dem_params *q, double L, bool open_x)
{
    size_t i, j, n = p->count;
    double *K = (double *)calloc(n, sizeof(double)), worst = 0;
    for (i = 0; i < n; i++) for (j = i + 1; j < n; j++) {
        double dx = p->x[i] - p->x[j], dy = p->y[i] - p->y[j], dz = p->z[i] - p->z[j], d, R, dplus, kij = 0;
        if (!open_x) dx -= L * floor(dx / L + 0.5);
        dy -= L * floor(dy / L + 0.5);
        d = sqrt(dx * dx + dy * dy + dz * dz);
        R = p->outer_radius[i] + p->outer_radius[j];
        dplus = R - d + q->skin;
        /* the norm of a link's 3 x 3 block, the larger of its normal and transverse
           stiffness, and the larger of a contact's and a bond's */
        if (dplus > 0) kij = q->kn * fmax(1, dplus / d);
        if (q->k_eps > 0 && d < 2 * R + q->skin) kij = fmax(kij, q->k_eps * (p->eps_mass[i] + p->eps_mass[j]));
        K[i] += kij; K[j] += kij;
    }
    for (i = 0; i < n; i++) {
        const double r = p->outer_radius[i];
        if (r - p->z[i] + q->skin > 0) K[i] += q->kn;
        if (q->wall_adhesion && q->k_eps > 0 && p->z[i] < 2 * r + q->skin) K[i] += q->k_eps * p->eps_mass[i];
        if (K[i] / q->viscous > worst) worst = K[i] / q->viscous;
    }
    free(K);
    return 1 / worst;
}

/* The Hessian of the contact, bond and wall energies (Eq. 4's Hookean
   spring, Eq. 5's EPS bond, the substratum's contact and adhesion) of the
   pool at its positions, by its formulas, all pairs, no periodic images:
   a link of normal stiffness a = U''(d) and force U'(d) adds the block
   a nn^T + U'(d) / d (I - nn^T) to H_ii and H_jj and subtracts it from H_ij. */
static void brute_hessian(const ibm_pool *p, const ibm_dem_params *q, double *H)
{
    const size_t n = p->count, m = 3 * n;
    size_t i, j, a, b;
    memset(H, 0, m * m * sizeof *H);
    for (i = 0; i < n; i++) for (j = i + 1; j < n; j++) {
        const double dx[3] = { p->x[i] - p->x[j], p->y[i] - p->y[j], p->z[i] - p->z[j] };
        const double d = sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]);
        const double R = p->outer_radius[i] + p->outer_radius[j], ke = q->k_eps * (p->eps_mass[i] + p->eps_mass[j]);
        double an, dU;   /* U''(d) and U'(d) */
        if (d < R) { an = q->kn; dU = -q->kn * (R - d); }
        else if (ke > 0 && d < 2 * R) { an = ke; dU = ke * (d - R); }
        else continue;
        for (a = 0; a < 3; a++) for (b = 0; b < 3; b++) {
            const double blk = an * dx[a] * dx[b] / (d * d) + dU / d * ((a == b) - dx[a] * dx[b] / (d * d));
            H[(3 * i + a) * m + 3 * i + b] += blk; H[(3 * j + a) * m + 3 * j + b] += blk;
            H[(3 * i + a) * m + 3 * j + b] -= blk; H[(3 * j + a) * m + 3 * i + b] -= blk;
        }
    }
    for (i = 0; i < n; i++) {
        const double r = p->outer_radius[i], z = p->z[i];
        if (z < r) H[(3 * i + 2) * m + 3 * i + 2] += q->kn;
        else if (q->wall_adhesion && z < 2 * r) H[(3 * i + 2) * m + 3 * i + 2] += q->k_eps * p->eps_mass[i];
    }
}

/* The largest eigenvalue of the symmetric m x m matrix A (destroyed), by
   cyclic Jacobi rotations until the off-diagonal is below 1e-14 of the norm. */
static double jacobi_max_eigenvalue(double *A, size_t m)
{
    size_t p, q, k, sweep;
    double norm = 0, off, big;
    for (k = 0; k < m * m; k++) norm += A[k] * A[k];
    for (sweep = 0; sweep < 100; sweep++) {
        off = 0;
        for (p = 0; p < m; p++) for (q = p + 1; q < m; q++) off += 2 * A[p * m + q] * A[p * m + q];
        if (off <= 1e-28 * norm) break;
        for (p = 0; p < m; p++) for (q = p + 1; q < m; q++) {
            const double apq = A[p * m + q];
            double theta, t, c, sn;
            if (apq == 0) continue;
            theta = (A[q * m + q] - A[p * m + p]) / (2 * apq);
            t = (theta >= 0 ? 1 : -1) / (fabs(theta) + sqrt(theta * theta + 1));
            c = 1 / sqrt(t * t + 1); sn = t * c;
            for (k = 0; k < m; k++) {   /* A <- A J (columns p, q) */
                const double akp = A[k * m + p], akq = A[k * m + q];
                A[k * m + p] = c * akp - sn * akq; A[k * m + q] = sn * akp + c * akq;
            }
            for (k = 0; k < m; k++) {   /* A <- J^T A (rows p, q) */
                const double apk = A[p * m + k], aqk = A[q * m + k];
                A[p * m + k] = c * apk - sn * aqk; A[q * m + k] = sn * apk + c * aqk;
            }
        }
    }
    assert_true(sweep < 100);
    big = A[0];
    for (k = 1; k < m; k++) if (A[k * m + k] > big) big = A[k * m + k];
    return big;
}

/* An overdamped desc in reduced units without periodic images (the brute
   force's pairs): mobility 1 / viscous = 1 / 5 for every agent, no
   dashpot, k_eps 1000, the step capped at 1 (the bound decides). */
static ibm_dem_desc overdamped_open_desc(size_t cap, bool adaptive)
{
    ibm_dem_desc d = reduced_desc(cap, 0, 0);
    d.bx = d.by = IBM_DEM_UNBOUNDED;
    d.params.overdamped = true;
    d.params.viscous = 5;
    d.params.gamma_n = 0;
    d.params.dt = 1.0;
    d.params.k_eps = 1000;
    d.params.od_adaptive = adaptive;
    return d;
}

/* The overdamped step bound against the spectrum it bounds. Explicit Euler
   on zeta dx/dt = F is stable while dt lambda_max(H) / zeta <= 2, and the
   bound claims dt_bound = 1 / max_i (K_i / zeta_i) gives
   dt_bound lambda_max <= 2 zeta at the build and at every state before the
   next one (each agent within skin / 2 of its place at the build). Checked
   on packings of 48 agents with deep overlaps, EPS bonds (k_eps m_eps from
   0.1 to 2.5 kn, so that either kind of link can be the stiffer), the
   substratum's contacts and adhesion: lambda_max of the brute-force Hessian
   by Jacobi rotations, at the build and at 5 states with every agent moved
   by up to skin / 2 in a random direction. Equal mobilities (mu = 0,
   viscous 5). With od_adaptive at each of those states the bound of that
   state (its own links) is within the limit for it and never shorter than
   the list's. The tolerance: Jacobi's eigenvalue is within 1e-12 relative
   of the exact one. The ratios printed are how tight the bounds are. */
static void test_step_bound_holds_the_spectrum(void **state)
{
    uint64_t seed;
    (void)state;
    for (seed = 1; seed <= 4; seed++) {
        enum { N = 48 };
        const size_t m = 3 * N;
        uint64_t s = seed * 7919;
        tpool *t = tpool_new(N);
        ibm_dem_desc d = overdamped_open_desc(N, false);
        ibm_dem *dem = NULL;
        double *H = (double *)malloc(m * m * sizeof *H), x0[3 * N], worst = 0, worst_adaptive = 0, longest = 0;
        size_t i, trial;
        for (i = 0; i < N; i++) {
            const double r = 0.4 + 0.2 * uni(&s);
            add_sphere(&t->p, 3.0 * uni(&s), 3.0 * uni(&s), 0.3 + 2.5 * uni(&s), r, PI / 6, uni(&s) < 0.7 ? 0.1 + 2.4 * uni(&s) : 0);
        }
        assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
        assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
        for (i = 0; i < N; i++) { x0[3 * i] = t->p.x[i]; x0[3 * i + 1] = t->p.y[i]; x0[3 * i + 2] = t->p.z[i]; }
        for (trial = 0; trial <= 5; trial++) {   /* a trial: two Jacobi solves of 144 x 144, about 50 ms */
            double lmax;
            if (trial > 0) for (i = 0; i < N; i++) {
                /* a random direction, a length up to skin / 2 (1 - 1e-9: within it) */
                double u[3], len;
                do { u[0] = 2 * uni(&s) - 1; u[1] = 2 * uni(&s) - 1; u[2] = 2 * uni(&s) - 1; len = sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]); } while (len > 1 || len < 1e-3);
                len = 0.5 * d.params.skin * (1 - 1e-9) * uni(&s) / len;
                t->p.x[i] = x0[3 * i] + len * u[0]; t->p.y[i] = x0[3 * i + 1] + len * u[1]; t->p.z[i] = x0[3 * i + 2] + len * u[2];
            }
            brute_hessian(&t->p, &d.params, H);
            lmax = jacobi_max_eigenvalue(H, m);
            assert_true(dem->dt_bound * lmax / d.params.viscous <= 2 * (1 + 1e-12));
            if (dem->dt_bound * lmax / d.params.viscous > worst) worst = dem->dt_bound * lmax / d.params.viscous;
            {
                /* od_adaptive: the bound of this state from its own links,
                   at least the list's (a subset of its terms, none larger),
                   and within the limit for this state */
                const double dt_list = dem->dt_bound;
                double wa;
                d.params.od_adaptive = true;
                assert_int_equal(ibm_dem_set_params(dem, &d.params), IBM_OK);
                assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
                brute_hessian(&t->p, &d.params, H);
                wa = dem->dt_bound * jacobi_max_eigenvalue(H, m) / d.params.viscous;
                assert_true(wa <= 2 * (1 + 1e-12));
                assert_true(dem->dt_bound >= dt_list);
                if (wa > worst_adaptive) worst_adaptive = wa;
                if (dem->dt_bound / dt_list > longest) longest = dem->dt_bound / dt_list;
                /* back to the list's bound, rebuilt at the build's positions
                   for the next trial (its claim is for states near the build) */
                d.params.od_adaptive = false;
                assert_int_equal(ibm_dem_set_params(dem, &d.params), IBM_OK);
                for (i = 0; i < N; i++) { t->p.x[i] = x0[3 * i]; t->p.y[i] = x0[3 * i + 1]; t->p.z[i] = x0[3 * i + 2]; }
                assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
            }
        }
        print_message("seed %llu: dt_bound lambda_max / zeta up to %.3f of the stability limit 2; od_adaptive up to %.3f, a step up to %.2fx longer\n",
                      (unsigned long long)seed, worst / 2, worst_adaptive / 2, longest);
        free(H);
        ibm_dem_destroy(dem);
        tpool_free(t);
    }
    {
        /* Two agents alone: lambda_max = 2 a, a the link's normal stiffness (the
           mode that moves them apart), and the bound is exact there, with the
           list's bound and with od_adaptive: a contact (overlap 0.1 and 1e-3 of
           R = 1: kn max(1, delta+ / d) = kn), an EPS bond (d = 1.5 R: k_eps
           (m_eps_i + m_eps_j) = 1.3 kn > its transverse F / d), far above the
           substratum. Rounding only: 1e-12. */
        static const double sep[3] = { 0.9, 1.5, 0.999 }, meps[3] = { 0, 1.3, 0 };
        int c;
        for (c = 0; c < 6; c++) {   /* c % 3: the pair; c / 3: od_adaptive (a contact of overlap 1e-3 R too) */
            tpool *t = tpool_new(2);
            ibm_dem_desc d = overdamped_open_desc(2, c >= 3);
            ibm_dem *dem = NULL;
            double lam;
            add_sphere(&t->p, 5, 5, 5, 0.5, PI / 6, meps[c % 3]);
            add_sphere(&t->p, 5 + sep[c % 3] * 0.6, 5 + sep[c % 3] * 0.8, 5, 0.5, PI / 6, meps[c % 3]);
            assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
            assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
            lam = 2 * (meps[c % 3] == 0 ? d.params.kn : d.params.k_eps * 2 * meps[c % 3]);
            assert_true(fabs(dem->dt_bound * lam / d.params.viscous - 2) <= 2e-12);
            ibm_dem_destroy(dem);
            tpool_free(t);
        }
    }
}

/* Pairs at 1 - 1e-7 of their range with one agent on the face of its cell
   nearest the other, level along x or y, or straight above in z, or across
   a corner (the half stencil's columns lie at dy >= 0, so a column's upper
   y face never binds): where the trim of the columns is as tight as it gets (the
   nearest point of the partner's column is the partner). All agents are EPS
   carriers of radius 0.4, in a dense film (cell_m 2); x periodic or open.
   The list holds the brute force's number of pairs in range and equals the
   untrimmed list. */
static void test_trimmed_columns_faces(void **state)
{
    uint64_t seed;
    (void)state;
    for (seed = 1; seed <= 6; seed++) {
        uint64_t s = seed * 15485863;
        const size_t nbg = 2000, npairs = 400, n = nbg + 2 * npairs;
        const double L = 12, H = 5, r = 0.4;
        const bool open_x = seed % 2 == 0;
        tpool *t = tpool_new(n);
        ibm_dem_desc d = reduced_desc(n, L, L);
        ibm_dem *dem = NULL;
        double wx, wy, cs, rng, dd;
        int ncx, ncy, ncz;
        size_t i, cnt;
        if (open_x) d.bx = IBM_DEM_OPEN;
        d.params.k_eps = 1e3;
        d.params.sort_every = 0;
        d.max_neighbors = n * n / 2;   /* room for every candidate, as above */
        rng = 2 * (2 * r) + d.params.skin;
        dd = rng * (1 - 1e-7);
        assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
        dem->trim = 2;   /* the trim in every dense cell (the default only where the columns are long) */
        /* the background, with agents at the corners of the box so that the
           open grid's origin and extent stay where the first build puts them */
        add_sphere(&t->p, 0, 0, 0.3, r, 1, 0.05);
        add_sphere(&t->p, L * (1 - 1e-12), L * (1 - 1e-12), 0.3 + H, r, 1, 0.05);
        for (i = 2; i < nbg; i++) add_sphere(&t->p, L * uni(&s), L * uni(&s), 0.3 + H * uni(&s), r, 1, 0.05);
        assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
        assert_int_equal(dem->cell_m, 2);
        ncx = dem->ncx; ncy = dem->ncy; ncz = dem->ncz; cs = dem->cell_size;
        wx = open_x ? cs : L / ncx; wy = L / ncy;
        for (i = 0; i < npairs; i++) {
            /* the partner j on a face (1e-9 of a cell inside it), i at dd from
               it on the face's far side: kind 0/1 along -x/+x, 2/3 along -y/+y,
               4/5 below/above in z, 6/7 across a corner in x and y (j up
               and right of i, or up and left: the column at dx < 0) */
            const int kind = (int)(i % 8);
            const int fx = 2 + (int)(sm64(&s) % (uint64_t)(ncx - 4)), fy = 2 + (int)(sm64(&s) % (uint64_t)(ncy - 4));
            const int fz = 2 + (int)(sm64(&s) % (uint64_t)(ncz - 4));
            double xj = dem->ox + (fx + 0.5) * wx, yj = dem->oy + (fy + 0.5) * wy, zj = dem->oz + (fz + 0.5) * cs, xi, yi, zi;
            const double eps = 1e-9;
            if (kind == 0) xj = dem->ox + (fx + eps) * wx;       /* i on the left, j on its cell's left face */
            if (kind == 1) xj = dem->ox + (fx + 1 - eps) * wx;   /* i on the right */
            if (kind == 2) yj = dem->oy + (fy + eps) * wy;
            if (kind == 3) yj = dem->oy + (fy + 1 - eps) * wy;
            if (kind == 4) zj = dem->oz + (fz + eps) * cs;        /* i below */
            if (kind == 5) zj = dem->oz + (fz + 1 - eps) * cs;
            if (kind == 6) { xj = dem->ox + (fx + eps) * wx; yj = dem->oy + (fy + eps) * wy; }
            if (kind == 7) { xj = dem->ox + (fx + 1 - eps) * wx; yj = dem->oy + (fy + eps) * wy; }
            xi = xj; yi = yj; zi = zj;
            if (kind == 0) xi = xj - dd;
            if (kind == 1) xi = xj + dd;
            if (kind == 2) yi = yj - dd;
            if (kind == 3) yi = yj + dd;
            if (kind == 4) zi = zj - dd;
            if (kind == 5) zi = zj + dd;
            if (kind == 6) { xi = xj - dd / sqrt(2.0); yi = yj - dd / sqrt(2.0); }
            if (kind == 7) { xi = xj + dd / sqrt(2.0); yi = yj - dd / sqrt(2.0); }
            add_sphere(&t->p, xi, yi, zi, r, 1, 0.05);
            add_sphere(&t->p, xj, yj, zj, r, 1, 0.05);
        }
        assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
        /* the same grid: the faces are still the cells' faces */
        assert_true(dem->ncx == ncx && dem->ncy == ncy && dem->ncz == ncz && dem->cell_size == cs && dem->cell_m == 2);
        cnt = brute_pairs_in_range(&t->p, &d.params, L, open_x);
        assert_int_equal(dem->n_pairs, cnt);
        expect_same_list_untrimmed(dem, &t->p);
        ibm_dem_destroy(dem);
        tpool_free(t);
    }
}

/* A film as Fig. 4(b)'s at 9 days, in miniature: most agents small EPS
   carriers, a few with a radius up to 2.6 times theirs (the largest sets the
   cells, so the trim of the columns matters most) or all of one radius (the
   trim then as tight as it gets), dense (cell_m 2), the
   x boundary open on some seeds, agents on cell edges and on the box's
   faces. The list holds the brute force's number of pairs in range and
   equals the untrimmed list entry for entry. */
static void test_trimmed_columns_film(void **state)
{
    uint64_t seed;
    (void)state;
    for (seed = 1; seed <= 12; seed++) {
        uint64_t s = seed * 104729;
        const size_t n = 2400;
        const double L = 12 + 2 * uni(&s), H = 4 + 2 * uni(&s);
        const bool open_x = seed % 2 == 0;
        tpool *t = tpool_new(n);
        ibm_dem_desc d = reduced_desc(n, L, L);
        ibm_dem *dem = NULL;
        size_t i, cnt;
        if (open_x) d.bx = IBM_DEM_OPEN;
        d.params.k_eps = 1e3;
        d.params.link_slack = 0.02;
        d.params.sort_every = 0;
        d.params.overdamped = seed % 4 == 1;   /* its list build also computes the step bound */
        d.params.viscous = d.params.overdamped ? 1 : 0;
        d.max_neighbors = n * n / 2;   /* room for every candidate, as above */
        assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
        dem->trim = 2;   /* the trim in every dense cell (the default only where the columns are long) */
        if (seed % 3 == 0) {
            /* pairs at 1 - 1e-7 of their range (all EPS carriers of radius
               0.4: the range 2 (0.8) + skin), half of them level (dz = 0),
               so that some lie on a column's face nearest to their partner:
               a trim that reached 1e-7 short anywhere would lose them */
            const double rng = 2 * 0.8 + d.params.skin, dd = rng * (1 - 1e-7);
            for (i = 0; i + 1 < 600; i += 2) {
                const double th = 2 * PI * uni(&s), ct = i % 4 == 0 ? 0 : 2 * uni(&s) - 1, st = sqrt(1 - ct * ct);
                double x = L * uni(&s), y = L * uni(&s), z = 0.3 + H * uni(&s), dx = dd * st * cos(th), xj;
                const double dy = dd * st * sin(th), dz = dd * ct;
                if (z + dz < 0.3) z -= 2 * dz;
                xj = x + dx;
                if (open_x && (xj < 0 || xj >= L)) xj = x - dx;
                if (!open_x) xj -= L * floor(xj / L);
                add_sphere(&t->p, x, y, z, 0.4, PI / 6 * 8 * 0.064, 0.05);
                add_sphere(&t->p, xj, y + dy - L * floor((y + dy) / L), z + dz, 0.4, PI / 6 * 8 * 0.064, 0.05);
            }
        }
        for (i = t->p.count; i < n; i++) {
            const bool big = uni(&s) < 0.05;
            /* a third of the seeds of one radius: the reach of each agent is
               then exactly its pairs' range, so a trim that cut anything in
               range would lose pairs */
            const double r = seed % 3 == 0 ? 0.4 : big ? 0.25 + 0.4 * uni(&s) : 0.25 + 0.2 * uni(&s);
            double x = L * uni(&s), y = L * uni(&s), z = 0.3 + H * uni(&s);
            if (i % 50 == 0) { x = 0; y = L * (double)(i % 7) / 7.0; }   /* on the box's faces and the cells' edges */
            if (open_x && i % 97 == 0) x = L * (1 - 1e-15);
            /* EPS masses of no round value, so that the step bound's sums
               (kn and k_eps (m_eps_i + m_eps_j) terms) round, and a kernel
               that added them in another order would give other bits */
            add_sphere(&t->p, x, y, z, r, PI / 6 * 8 * r * r * r, seed % 3 == 0 || big || uni(&s) < 0.8 ? 0.03 + 0.04 * uni(&s) : 0);
        }
        assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
        assert_int_equal(dem->cell_m, 2);
        cnt = brute_pairs_in_range(&t->p, &d.params, L, open_x);
        assert_int_equal(dem->n_pairs, cnt);
        if (d.params.overdamped) {
            /* the step bound the build computes (two lanes at a time), against
               the brute force: sums of about 30 terms in another order, 1e-12 */
            const double want = brute_od_dt_bound(&t->p, &d.params, L, open_x);
            assert_true(fabs(dem->dt_bound - want) <= 1e-12 * want);
        }
        expect_same_list_untrimmed(dem, &t->p);
        expect_same_build_plain(dem, &t->p);
        /* and the default, which trims the cells with long columns only */
        dem->trim = 1;
        assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
        assert_int_equal(dem->n_pairs, cnt);
        expect_same_list_untrimmed(dem, &t->p);
        ibm_dem_destroy(dem);
        tpool_free(t);
    }
}

static void brute_forces(const ibm_pool *p, const ibm_dem_params *q, double L, bool substratum, double top,
                         double *fx, double *fy, double *fz, size_t *pairs_in_range)
{
    size_t i, j, n = p->count, cnt = 0;
    for (i = 0; i < n; i++) { fx[i] = fy[i] = fz[i] = 0; }
    for (i = 0; i < n; i++) for (j = i + 1; j < n; j++) {
        double dx = p->x[i] - p->x[j], dy = p->y[i] - p->y[j], dz = p->z[i] - p->z[j], dd, R, nx, ny, nz;
        double mi = p->mass[i] + p->eps_mass[i], mj = p->mass[j] + p->eps_mass[j], meff = mi * mj / (mi + mj);
        double ei = p->eps_mass[i], ej = p->eps_mass[j], F = 0, vr[3], vn, ft[3] = { 0, 0, 0 }, rng;
        dx -= L * floor(dx / L + 0.5); dy -= L * floor(dy / L + 0.5);
        dd = sqrt(dx * dx + dy * dy + dz * dz);
        R = p->outer_radius[i] + p->outer_radius[j];
        rng = (ei + ej > 0 && q->k_eps > 0 ? 2 * R : R * (1 + q->link_slack)) + q->skin;
        if (dd < rng) cnt++;
        nx = dx / dd; ny = dy / dd; nz = dz / dd;
        vr[0] = p->vx[i] - p->vx[j]; vr[1] = p->vy[i] - p->vy[j]; vr[2] = p->vz[i] - p->vz[j];
        vn = vr[0] * nx + vr[1] * ny + vr[2] * nz;
        if (dd < R) {
            double delta = R - dd, poly = q->hertz ? sqrt(delta * p->outer_radius[i] * p->outer_radius[j] / R) : 1;
            F = (q->kn * delta - meff * q->gamma_n * vn) * poly;
            if (q->limit_damping && F < 0) F = 0;
            ft[0] = -meff * q->gamma_t * poly * (vr[0] - vn * nx);
            ft[1] = -meff * q->gamma_t * poly * (vr[1] - vn * ny);
            ft[2] = -meff * q->gamma_t * poly * (vr[2] - vn * nz);
        } else if (dd < 2 * R && q->k_eps > 0) {
            F = -q->k_eps * (ei + ej) * (dd - R);
        }
        fx[i] += F * nx + ft[0]; fy[i] += F * ny + ft[1]; fz[i] += F * nz + ft[2];
        fx[j] -= F * nx + ft[0]; fy[j] -= F * ny + ft[1]; fz[j] -= F * nz + ft[2];
    }
    for (i = 0; i < n; i++) {
        double m = p->mass[i] + p->eps_mass[i], r = p->outer_radius[i];
        int w;
        for (w = 0; w < 2; w++) {
            double h = w == 0 ? p->z[i] : top - p->z[i], sg = w == 0 ? 1 : -1;
            if ((w == 0 && !substratum) || (w == 1 && top <= 0)) continue;
            if (h < r) {
                double poly = q->hertz ? sqrt((r - h) * r) : 1;
                double F = (q->kn * (r - h) - m * q->gamma_n * sg * p->vz[i]) * poly;
                if (q->wall_limit_damping && F < 0) F = 0;
                fz[i] += sg * F;
                fx[i] -= m * q->gamma_t * poly * p->vx[i];
                fy[i] -= m * q->gamma_t * poly * p->vy[i];
            } else if (w == 0 && q->wall_adhesion && q->k_eps > 0 && h < 2 * r && p->eps_mass[i] > 0) {
                fz[i] -= q->k_eps * p->eps_mass[i] * (h - r);
            }
        }
    }
    *pairs_in_range = cnt;
}

static void test_bruteforce_many_seeds(void **state)
{
    uint64_t seed;
    int dense_grids = 0, coarse_grids = 0, stripped_grids = 0;
    (void)state;
    /* seeds 61..90 are dense (400..800 agents, 8 or more per cell of the
       range): the grid of half cells with the +-2 stencil (cell_m 2) */
    for (seed = 1; seed <= 90; seed++) {
        uint64_t s = seed * 7919;
        size_t n = seed <= 60 ? 60 + (size_t)(sm64(&s) % 200) : 400 + (size_t)(sm64(&s) % 400), i;
        /* L >= 3 cells of 2 (2 r_max) + skin = 2.2 */
        double L = 6.8 + 4.0 * uni(&s), H = 3.0 + 3.0 * uni(&s);
        tpool *t = tpool_new(n);
        ibm_dem_desc d = reduced_desc(n, L, L);
        ibm_dem *dem = NULL;
        double *bx = (double *)malloc(3 * n * sizeof(double)), *by = bx + n, *bz = by + n, fscale = 0, err = 0;
        size_t cnt;
        d.top_wall = seed % 2 ? H : 0;
        d.params.hertz = seed % 3 == 0;
        d.params.limit_damping = seed % 4 < 2;
        d.params.wall_limit_damping = seed % 5 == 0;
        d.params.gamma_t = seed % 2 ? 0 : 20;
        d.params.k_eps = seed % 3 == 1 ? 1e3 : 0;
        d.params.wall_adhesion = true;
        d.params.link_slack = 0.02;
        d.params.sort_every = 0;
        d.max_neighbors = n * n / 2;   /* the build asks room for every candidate: all pairs at most */
        assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
        dem->trim = 2;   /* the trim in every dense cell (the default only where the columns are long) */
        /* the cell order in strips (sparse cells): of one column (every
           x neighbour across a strip's edge) or of about a third of the box */
        dem->strip_agents = seed % 4 == 1 ? 1 : seed % 4 == 2 ? n / 12 + 1 : IBM__DEM_STRIP_AGENTS;
        for (i = 0; i < n; i++) {
            double r = 0.25 + 0.25 * uni(&s);
            size_t k = add_sphere(&t->p, L * uni(&s), L * uni(&s), H * uni(&s), r, PI / 6 * 8 * r * r * r,
                                  uni(&s) < 0.3 ? 0.1 * uni(&s) : 0);
            t->p.vx[k] = 2 * uni(&s) - 1; t->p.vy[k] = 2 * uni(&s) - 1; t->p.vz[k] = 2 * uni(&s) - 1;
        }
        assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
        if (dem->cell_m == 2) dense_grids++; else coarse_grids++;
        if (dem->strip_w < dem->ncx) stripped_grids++;
        brute_forces(&t->p, &d.params, L, true, d.top_wall, bx, by, bz, &cnt);
        /* the list holds exactly the pairs within range + skin (the same
           criterion): the same number, and each listed pair is within it */
        assert_int_equal(dem->n_pairs, cnt);
        {
            size_t kk;
            for (kk = 0; kk < n; kk++) {
                uint32_t ii = dem->ord[kk], e;
                for (e = dem->nb_start[kk]; e < dem->nb_start[kk + 1]; e++) {
                    uint32_t j = dem->nb[e] & 0x0FFFFFFFu;
                    double dx = t->p.x[ii] - t->p.x[j], dy = t->p.y[ii] - t->p.y[j], dz = t->p.z[ii] - t->p.z[j], R;
                    bool eps = d.params.k_eps > 0 && t->p.eps_mass[ii] + t->p.eps_mass[j] > 0;
                    dx -= L * floor(dx / L + 0.5); dy -= L * floor(dy / L + 0.5);
                    R = t->p.outer_radius[ii] + t->p.outer_radius[j];
                    assert_true(j != ii);
                    /* range (EPS bond 2 R, contact R (1 + link_slack)) plus
                       the skin; 1e-12 absorbs the rounding of a distance ~ 2
                       computed another way (a few ulps: 4.4e-16 each) */
                    assert_true(sqrt(dx * dx + dy * dy + dz * dz)
                                < (eps ? 2 * R : R * (1 + d.params.link_slack)) + d.params.skin + 1e-12);
                }
            }
        }
        for (i = 0; i < n; i++) {
            fscale = fmax(fscale, fabs(bx[i]) + fabs(by[i]) + fabs(bz[i]));
            err = fmax(err, fabs(t->p.fx[i] - bx[i]) + fabs(t->p.fy[i] - by[i]) + fabs(t->p.fz[i] - bz[i]));
        }
        /* different formula order and summation order: each force is a sum
           of at most ~20 terms of size <= fscale, each rounded: 1e-12 fscale */
        assert_true(err <= 1e-12 * fscale);
        if (dem->cell_m == 2) expect_same_list_untrimmed(dem, &t->p);
        expect_same_build_plain(dem, &t->p);
        if (!d.params.hertz && d.params.gamma_t == 0 && dem->simd > 0) {
            /* the SIMD kernel and the scalar one give the same bits */
            double *sx = (double *)malloc(3 * n * sizeof(double));
            memcpy(sx, t->p.fx, n * sizeof(double));
            memcpy(sx + n, t->p.fy, n * sizeof(double));
            memcpy(sx + 2 * n, t->p.fz, n * sizeof(double));
            if (dem->simd > 1) {
                /* the AVX-encoded copy of the SSE2 kernel and the plain one: the same bits too */
                dem->simd = 1;
                expect_same_forces(dem, &t->p, sx);
            }
            dem->simd = 0;
            expect_same_forces(dem, &t->p, sx);
            /* the kernels' prefetch is a hint: off, the same bits */
            dem->prefetch = 0;
            expect_same_forces(dem, &t->p, sx);
            dem->prefetch = 1;
            free(sx);
        }
        free(bx);
        ibm_dem_destroy(dem);
        tpool_free(t);
    }
    /* both grids, and the strips, were checked against the brute force */
    assert_true(dense_grids >= 10 && coarse_grids >= 10 && stripped_grids >= 10);
}

/* ---- the LAMMPS scene ---------------------------------------------------------- */

/* The LAMMPS scene's kinetic energy per particle at step 100, with the cell
   order's strips of ibm__dem_strip_width at strip_agents agents a y-row;
   *w, *ncx and *ncy: the strips' width and the cells in x and y of the last
   build, *zreach its prefetch distance */
static double lammps_scene_10k_ke(size_t strip_agents, int *w, int *ncx, int *ncy, size_t *zreach)
{
    /* ../shared/bench-lammps/README.md: 40 x 25 x 10 sites, A = 0.85, jitter
       0.05 from splitmix64(12345), confined between z = 0 and z = 8.65,
       gran/hooke 2000 0 50 0 0 0 limit_damping, dt 7e-4, skin 0.2. */
    const int NX = 40, NY = 25, NZ = 10;
    const double A = 0.85, J = 0.05;
    size_t N = (size_t)NX * NY * NZ;
    tpool *t = tpool_new(N);
    ibm_dem_desc d = reduced_desc(N, NX * A, NY * A);
    ibm_dem *dem = NULL;
    uint64_t s = 12345;
    int ix, iy, iz;
    double ke;
    for (iz = 0; iz < NZ; iz++) for (iy = 0; iy < NY; iy++) for (ix = 0; ix < NX; ix++) {
        double jx = J * (2.0 * uni(&s) - 1.0), jy = J * (2.0 * uni(&s) - 1.0), jz = J * (2.0 * uni(&s) - 1.0);
        add_sphere(&t->p, (ix + 0.5) * A + jx, (iy + 0.5) * A + jy, 0.5 + iz * A + jz, 0.5,
                   4.0 * PI / 3.0 * 0.125, 0);
    }
    d.top_wall = 8.65;
    d.params.limit_damping = true;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    dem->strip_agents = strip_agents;
    assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
    /* LAMMPS: 58000 contacts at step 0 (5.8 per particle). 2 contacts / N is
       one correctly rounded division of exact integers, as is the literal
       5.8 = 58000 / 10000: equal exactly, and one contact more or less
       changes it by 2e-4 */
    assert_true(ibm_dem_contacts_per_agent(dem) == 5.8);
    assert_int_equal(ibm_dem_steps(dem, &t->p, 100, NULL), IBM_OK);
    ke = ibm_dem_kinetic_energy(&t->p) / (double)N;
    {   /* the pool was re-sorted by cell (ibm_pool_permute): the ids are
           still 1..N, each once, and no longer in lattice order */
        unsigned char *seen = (unsigned char *)calloc(N + 1, 1);
        size_t i, moved = 0;
        for (i = 0; i < N; i++) {
            assert_true(t->p.id[i] >= 1 && t->p.id[i] <= N && !seen[t->p.id[i]]);
            seen[t->p.id[i]] = 1;
            moved += t->p.id[i] != i + 1;
        }
        assert_true(moved > N / 2);
        free(seen);
    }
    *w = dem->strip_w;
    *ncx = dem->ncx;
    *ncy = dem->ncy;
    *zreach = dem->zreach;
    ibm_dem_destroy(dem);
    tpool_free(t);
    return ke;
}

static void test_lammps_scene_10k(void **state)
{
    /* The cells (ibm__dem_grid): periodic x and y, cell = range + skin =
       2 r (1 + link_slack 0) + 0.2 = 1.2 (total 28 x 17 x 7 = 3332 cells is
       below max_cells = 2 N + 4096, N = 10,000 agents below 8 per cell: sparse,
       cell_m 1), so ncx = floor(40 x 0.85 / 1.2) = floor(28.3) = 28 and
       ncy = floor(25 x 0.85 / 1.2) = floor(17.7) = 17. The strips
       (ibm__dem_strip_width): w = ceil(ncx / max(1, ceil((N / ncy) /
       strip_agents))), N / ncy = 588.2 agents a y-row:
         strip_agents 1536: ceil(588.2 / 1536) = 1 strip, w = 28 (one strip);
         200: ceil(2.94) = 3 strips, w = ceil(28 / 3) = 10 (10, 10 and 8 cells);
         40: ceil(14.7) = 15 strips, w = ceil(28 / 15) = 2 (every column at a
         strip's edge). */
    const size_t strip_agents[3] = { IBM__DEM_STRIP_AGENTS, 200, 40 };
    const int want_w[3] = { 28, 10, 2 };
    int k;
    (void)state;
    for (k = 0; k < 3; k++) {
        int w = 0, ncx = 0, ncy = 0;
        size_t zreach = 0;
        const double ke = lammps_scene_10k_ke(strip_agents[k], &w, &ncx, &ncy, &zreach);
        assert_int_equal(ncx, 28);
        assert_int_equal(ncy, 17);
        assert_int_equal(w, want_w[k]);
        /* the prefetch distance: the furthest candidate in the row's own
           strip, about one of the strip's y-rows (10,000 w / (28 ncy)
           agents, 588 w / 28 here; 2x for the density's spread), not the
           next strip's cells at its edge (a whole strip ahead) */
        assert_true((double)zreach < 2.0 * 10000.0 * w / (28.0 * ncy));
        /* LAMMPS prints 6.3120604 (8 digits, so +-5e-8 relative of printing);
           the two codes sum forces in different orders (and the strips
           change ours), and 100 steps of this dense packing do not amplify
           rounding to anywhere near 1e-6. */
        assert_true(fabs(ke / 6.3120604 - 1) < 1e-6);
    }
}

/* ---- relaxation ------------------------------------------------------------------ */

static void test_relax_overlapped_packing(void **state)
{
    const size_t n = 150;
    const double L = 6.0;
    tpool *t = tpool_new(n);
    ibm_dem_desc d = reduced_desc(n, L, L);
    ibm_dem *dem = NULL;
    ibm_dem_report rep;
    uint64_t s = 99;
    size_t i;
    double P0;
    (void)state;
    for (i = 0; i < n; i++) add_sphere(&t->p, L * uni(&s), L * uni(&s), 0.5 + 3.0 * uni(&s), 0.5, PI / 6, 0);
    d.params.viscous = 5.0;          /* over-damped relaxation */
    d.params.max_steps = 200000;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
    P0 = ibm_dem_pressure(dem);
    assert_true(P0 > 0);
    /* the cap: an unreachable tolerance stops at max_steps */
    d.params.pressure_tol = 1e-30 * P0;
    d.params.max_steps = 50;
    assert_int_equal(ibm_dem_set_params(dem, &d.params), IBM_OK);
    assert_int_equal(ibm_dem_relax(dem, &t->p, &rep), IBM_OK);
    assert_int_equal(rep.stop, IBM_DEM_STEP_CAP);
    assert_int_equal(rep.steps, 50);
    /* a reachable one: 1e-3 of the initial pressure */
    d.params.pressure_tol = 1e-3 * P0;
    d.params.max_steps = 200000;
    assert_int_equal(ibm_dem_set_params(dem, &d.params), IBM_OK);
    assert_int_equal(ibm_dem_relax(dem, &t->p, &rep), IBM_OK);
    assert_int_equal(rep.stop, IBM_DEM_CONVERGED);
    assert_true(rep.steps > 0 && rep.steps < 200000);
    assert_true(fabs(rep.pressure) < 1e-3 * P0);
    /* an independent evaluation of the final state agrees */
    assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
    assert_true(fabs(ibm_dem_pressure(dem)) < 1e-3 * P0);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

static double contact_energy(const ibm_pool *p, double kn, double L);

/* test_relax_overlapped_packing's packing (150 unit spheres dropped at
   random into a 6 x 6 box, seed 99) in t, and an overdamped desc for it
   (viscous 5, no dashpot, the step capped at 1: the bound decides). */
static ibm_dem_desc overlapped_overdamped(tpool *t, size_t n, double L, bool adaptive)
{
    ibm_dem_desc d = reduced_desc(n, L, L);
    uint64_t s = 99;
    size_t i;
    for (i = 0; i < n; i++) add_sphere(&t->p, L * uni(&s), L * uni(&s), 0.5 + 3.0 * uni(&s), 0.5, PI / 6, 0);
    d.params.overdamped = true;
    d.params.viscous = 5.0;
    d.params.gamma_n = 0;
    d.params.dt = 1.0;
    d.params.od_adaptive = adaptive;
    return d;
}

/* od_adaptive keeps the list while every pair within range was listed at
   the build, however much it has closed since (its step bound comes from
   each step's own links, walls included, so it needs no skin), and while
   movers cross the periodic box's edges (the image codes still hold; the
   call's end wraps the pool). A random overlapped packing like
   test_relax_overlapped_packing's, 600 unit spheres in a 12 x 12 box, EPS
   carriers (pairs reach 2 R), periodic in x and y, overdamped with
   od_adaptive: its deep overlaps push agents by up to a few skins a step.
   Runs of 1 to 24 steps from the same start end at every stage; each run's
   last forces (from whatever list the call held) must be those of a fresh
   list on the final positions (ibm_dem_forces), to the rounding of the
   sums' order: an agent's force sums fewer than 100 terms (its partners
   within 2 R + skin: 43-45 on average, at most 73, in these runs) of at most kn = 2000
   each (an overlap below R), so another order differs by less than 100 x
   2^-52 x 100 x 2000 = 4.4e-9, under the tolerance 1e-8 (measured: below
   3e-12). A pair the list missed shows far above it: an EPS bond that has
   just come within 2 R pulls with k_eps (m_eps_i + m_eps_j) R = 10. Every
   run leaves the pool's positions in the box [0, L). Measured from the
   last build's positions (dem->x0), some runs must end on a list kept past
   a closure beyond the skin of a pair within range (what the skin rule
   would rebuild for) and some past a mover's crossing of the box's edge,
   and some must have built again (a pair that was not listed came within
   range). A copy that keeps every pair, or lists with twice the skin,
   fails the forces; the skin rule's closure test, or a build at every
   mover's edge crossing, fails the counts; no wrap at the end fails the box. */
static void test_adaptive_kept_list_gives_fresh_forces(void **state)
{
    enum { N = 600 };
    const double L = 12.0, tol = 1e-8;
    int run, kept_closed = 0, kept_crossed = 0, rebuilt = 0;
    (void)state;
    for (run = 1; run <= 24; run++) {
        tpool *t = tpool_new(N);
        ibm_dem_desc d = overlapped_overdamped(t, N, L, true);
        ibm_dem *dem = NULL, *fresh = NULL;
        ibm_dem_report rep;
        static double fx[N], fy[N], fz[N];
        double closed = 0;
        bool crossed = false;
        size_t i, j, n;
        uint64_t id0;
        d.bx = d.by = IBM_DEM_PERIODIC;
        d.params.k_eps = 100;
        id0 = t->p.id[0];   /* the ids run on from it in the order of the adds: fx[id - id0] */
        for (i = 0; i < N; i++) { assert_true(t->p.id[i] == id0 + i); t->p.eps_mass[i] = 0.05; }
        assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
        assert_int_equal(ibm_dem_steps(dem, &t->p, (uint64_t)run, &rep), IBM_OK);
        n = t->p.count;
        assert_int_equal(n, N);
        for (i = 0; i < n; i++) {
            const uint64_t id = t->p.id[i] - id0;
            assert_true(t->p.x[i] >= 0 && t->p.x[i] < L && t->p.y[i] >= 0 && t->p.y[i] < L);
            fx[id] = t->p.fx[i]; fy[id] = t->p.fy[i]; fz[id] = t->p.fz[i];
        }
        /* the largest closure of a pair within range now since the last
           build (dem->x0: its positions, in pool order after the call), by
           brute force over images, and whether an agent beyond skin / 2
           crossed the box's edge since (its wrapped position half a box
           from the build's) */
        for (i = 0; i < n; i++) for (j = i + 1; j < n; j++) {
            double dx = t->p.x[i] - t->p.x[j], dy = t->p.y[i] - t->p.y[j], dz = t->p.z[i] - t->p.z[j];
            double bx = dem->x0[i] - dem->x0[j], by = dem->y0[i] - dem->y0[j], bz = dem->z0[i] - dem->z0[j], dn, db;
            dx -= L * floor(dx / L + 0.5); dy -= L * floor(dy / L + 0.5);
            bx -= L * floor(bx / L + 0.5); by -= L * floor(by / L + 0.5);
            dn = sqrt(dx * dx + dy * dy + dz * dz); db = sqrt(bx * bx + by * by + bz * bz);
            if (dn < 2 * 1.0 && db - dn > closed) closed = db - dn;   /* range 2 R, R = 1 */
        }
        for (i = 0; i < n; i++) {
            /* beyond skin / 2 (where the skin rule checks a mover) and across the edge */
            double mx = t->p.x[i] - dem->x0[i], my = t->p.y[i] - dem->y0[i], mz = t->p.z[i] - dem->z0[i];
            const bool across = fabs(mx) > 0.5 * L || fabs(my) > 0.5 * L;
            mx -= L * floor(mx / L + 0.5); my -= L * floor(my / L + 0.5);
            if (across && mx * mx + my * my + mz * mz > 0.25 * d.params.skin * d.params.skin) crossed = true;
        }
        if (closed > d.params.skin) kept_closed++;
        if (crossed) kept_crossed++;
        if (rep.list_builds > 1) rebuilt++;
        assert_int_equal(ibm_dem_create(&d, &fresh), IBM_OK);
        assert_int_equal(ibm_dem_forces(fresh, &t->p), IBM_OK);
        {
            double worst = 0;
            for (i = 0; i < n; i++) {
                const uint64_t id = t->p.id[i] - id0;
                worst = fmax(worst, fmax(fabs(t->p.fx[i] - fx[id]), fmax(fabs(t->p.fy[i] - fy[id]), fabs(t->p.fz[i] - fz[id]))));
            }
            assert_true(worst <= tol);
        }
        ibm_dem_destroy(fresh);
        ibm_dem_destroy(dem);
        tpool_free(t);
    }
    print_message("od_adaptive: of 24 runs, %d ended on a list kept past a closure beyond the skin, %d past an edge crossing; %d built again\n",
                  kept_closed, kept_crossed, rebuilt);
    assert_true(kept_closed > 0);
    assert_true(kept_crossed > 0);
    assert_true(rebuilt > 0);
}

/* od_adaptive relaxes the same overlapped packing as the list's bound
   does: to 1e-3 of the initial pressure (checked again by a fresh
   evaluation), in fewer steps (its step is never shorter: see
   test_step_bound_holds_the_spectrum), and the contact energy falls below
   1 % of its start; the step in use at the end is the final state's bound
   by the brute force's formula with no skin (sums in another order:
   1e-12). With the descent it changes nothing (the same positions, bit for
   bit: the descent's steps come from the list's bound). Runge-Kutta-
   Chebyshev steps (od_stages 4 and 8) relax it likewise, with either bound,
   in fewer force evaluations than Euler with the same bound. Cases: 0, 1
   the relaxation without and with od_adaptive; 2, 3 the descent likewise;
   4, 5 with 4 stages, 6, 7 with 8. */
static void test_adaptive_step_relaxes(void **state)
{
    enum { N = 150 };
    static const uint32_t stages[8] = { 1, 1, 1, 1, 4, 4, 8, 8 };
    const double L = 6.0;
    uint64_t steps[8];
    double P0 = 0, e0 = 0, xd[3 * N];
    int c;
    (void)state;
    for (c = 0; c < 8; c++) {
        const bool adaptive = c % 2 == 1, descent = c == 2 || c == 3;
        tpool *t = tpool_new(N);
        ibm_dem_desc d = overlapped_overdamped(t, N, L, adaptive);
        ibm_dem *dem = NULL;
        ibm_dem_report rep;
        size_t i;
        d.params.relax_descent = descent;
        d.params.od_stages = stages[c];
        d.params.max_steps = descent ? 40 : 200000;
        assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
        if (descent) {
            d.params.pressure_tol = 1e-30;   /* 40 steps */
        } else {
            assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
            if (c == 0) { P0 = ibm_dem_pressure(dem); e0 = contact_energy(&t->p, d.params.kn, L); }
            assert_true(P0 > 0);
            d.params.pressure_tol = 1e-3 * P0;
        }
        assert_int_equal(ibm_dem_set_params(dem, &d.params), IBM_OK);
        assert_int_equal(ibm_dem_relax(dem, &t->p, &rep), IBM_OK);
        if (descent) {
            for (i = 0; i < N; i++) {
                const double xyz[3] = { t->p.x[i], t->p.y[i], t->p.z[i] };
                if (c == 2) memcpy(xd + 3 * i, xyz, sizeof xyz);
                else assert_memory_equal(xd + 3 * i, xyz, sizeof xyz);
            }
        } else {
            assert_int_equal(rep.stop, IBM_DEM_CONVERGED);
            steps[c] = rep.steps;
            if (adaptive) {
                ibm_dem_params q = d.params;
                double want, moved = 0;
                for (i = 0; i < N; i++) moved = fmax(moved, fabs(dem->x0[i] - t->p.x[i]) + fabs(dem->z0[i] - t->p.z[i]));
                assert_true(moved > 0);   /* the last build was at another state */
                q.skin = 0;
                want = brute_od_dt_bound(&t->p, &q, L, false);
                assert_true(fabs(dem->dt_bound - want) <= 1e-12 * want);
            }
            assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
            assert_true(fabs(ibm_dem_pressure(dem)) < 1e-3 * P0);
            assert_true(contact_energy(&t->p, d.params.kn, L) < 1e-2 * e0);
            if (stages[c] > 1) assert_true(steps[c] < steps[c % 2]);
        }
        ibm_dem_destroy(dem);
        tpool_free(t);
    }
    print_message("relaxed to 1e-3 of the pressure in %llu steps (list bound) and %llu (od_adaptive); "
                  "4 stages %llu and %llu, 8 stages %llu and %llu evaluations\n",
                  (unsigned long long)steps[0], (unsigned long long)steps[1], (unsigned long long)steps[4],
                  (unsigned long long)steps[5], (unsigned long long)steps[6], (unsigned long long)steps[7]);
    assert_true(steps[1] < steps[0]);
    {
        /* the bound after every step, which the end state above cannot show
           (its K_i are multiples of kn, and its largest seldom changes): a
           deep overlap (d = 0.3 < R - d, so its term kn (R - d) / d changes
           as the pair opens) stepped once, its list kept (the pair opens):
           the step in use is the new state's bound, kn (d < R - d no more),
           not the build's 2.33 kn (a copy that did not recompute it fails) */
        int simd;
        for (simd = 0; simd < 2; simd++) {   /* the kernel that sums the bound, and the scalar one (the separate pass) */
            tpool *t = tpool_new(2);
            ibm_dem_desc d = overdamped_open_desc(2, true);   /* no EPS carriers here: k_eps acts on none */
            ibm_dem *dem = NULL;
            ibm_dem_params q;
            double want;
            add_sphere(&t->p, 5, 5, 5, 0.5, PI / 6, 0);
            add_sphere(&t->p, 5.3, 5, 5, 0.5, PI / 6, 0);
            assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
            if (simd == 1) dem->simd = 0;
            q = d.params; q.skin = 0;
            want = d.params.od_safety * brute_od_dt_bound(&t->p, &q, 1e300, true);   /* the start's step: od_safety x its bound */
            assert_int_equal(ibm_dem_steps(dem, &t->p, 1, NULL), IBM_OK);
            assert_true(dem->x0[0] != t->p.x[0]);   /* no build at the final state */
            /* the clock moved by the step taken, not by the next step's bound
               (which the evaluation after the step has already set) */
            assert_true(fabs(dem->time - want) <= 1e-12 * want);
            want = brute_od_dt_bound(&t->p, &q, 1e300, true);   /* no periodic images (L = 1e300) */
            assert_true(t->p.x[1] - t->p.x[0] > 0.5 && t->p.x[1] - t->p.x[0] < 1);   /* still overlapped, now by less than d */
            assert_true(fabs(dem->dt_bound - want) <= 1e-12 * want);
            ibm_dem_destroy(dem);
            tpool_free(t);
        }
    }
}

/* ---- Runge-Kutta-Chebyshev relaxation (od_stages) ------------------------------------- */

/* The Chebyshev polynomial T_j and its derivative at x >= 1, and T_j at
   |x| <= 1, in closed form (cosh / cos of j theta): the expectations below
   do not use the header's recurrences. */
static double cheb_t(int j, double x)
{
    return x >= 1 ? cosh(j * acosh(x)) : x <= -1 ? ((j % 2) ? -1.0 : 1.0) * cosh(j * acosh(-x)) : cos(j * acos(x));
}
static double cheb_dt(int j, double x) { return j * sinh(j * acosh(x)) / sinh(acosh(x)); }   /* x > 1 */

/* One Runge-Kutta-Chebyshev step on y' = lambda y is the damped Chebyshev
   polynomial: stage j gives b_j T_j(w0 + w1 z) y0 with z = h lambda, w0 =
   1 + 0.05 / s^2, w1 = T_s(w0) / T_s'(w0), b_j = 1 / T_j(w0), and the step
   is h = beta / 2 Euler steps, beta = (1 + w0) / w1; stage j's clock is at
   c_j h, c_j = w1 T_j'(w0) / T_j(w0). A linear system: two EPS carriers
   whose bond stiffness k_eps (m_i + m_j) equals kn, so the pair's force is
   -kn (d - R) on both sides of contact (a bond stretched to 1.3 R, a
   contact at 0.7 R), along x, far from the substratum, equal mobilities
   1 / zeta: d - R decays at lambda = -2 kn / zeta. Every stage j of s (a
   relax call of max_steps j is the first j stages of a step) against the
   closed form: at the Gershgorin step (z = -0.9 beta: the stages swing to
   both signs, |b_j T_j| <= b_j keeps d in (0, 2 R)) and at a capped step
   a third as long. Tolerance 1e-12: the positions (about 5) round at 9e-16
   per operation, a few operations per stage. */
static void test_rkc_pair_is_the_chebyshev_polynomial(void **state)
{
    static const int stages[4] = { 2, 4, 7, 16 };
    static const double sep[2] = { 1.3, 0.7 };
    int c;
    (void)state;
    for (c = 0; c < 16; c++) {
        const int s = stages[c % 4];
        const double e0 = sep[(c / 4) % 2] - 1, w0 = 1 + 0.05 / ((double)s * s);
        const double w1 = cheb_t(s, w0) / cheb_dt(s, w0), beta = (1 + w0) / w1;
        const bool capped = c >= 8;
        int j;
        for (j = 1; j <= s; j++) {
            tpool *t = tpool_new(2);
            ibm_dem_desc d = overdamped_open_desc(2, false);
            ibm_dem *dem = NULL;
            ibm_dem_report rep;
            double dt_e, z, want, cj;
            d.params.od_stages = (uint32_t)s;
            d.params.pressure_tol = 1e-300;
            d.params.max_steps = (uint64_t)j;
            d.params.kn = d.params.k_eps * 2;   /* k_eps (m_i + m_j) with m_eps 1 each */
            dt_e = 0.9 * d.params.viscous / d.params.kn;   /* od_safety / (K_i / zeta), K_i = kn */
            if (capped) { d.params.dt = dt_e / 3; dt_e = d.params.dt; }
            add_sphere(&t->p, 5, 5, 5, 0.5, PI / 6, 1);
            add_sphere(&t->p, 5 + 1 + e0, 5, 5, 0.5, PI / 6, 1);
            assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
            assert_int_equal(ibm_dem_relax(dem, &t->p, &rep), IBM_OK);
            assert_int_equal(rep.steps, j);
            z = -(0.5 * beta * dt_e) * 2 * d.params.kn / d.params.viscous;
            want = e0 * cheb_t(j, w0 + w1 * z) / cheb_t(j, w0);
            assert_true(fabs((t->p.x[1] - t->p.x[0] - 1) - want) <= 1e-12);
            assert_true(fabs(t->p.y[1] - t->p.y[0]) <= 1e-12 && fabs(t->p.z[1] - t->p.z[0]) <= 1e-12);
            cj = w1 * cheb_dt(j, w0) / cheb_t(j, w0);
            assert_true(fabs(dem->time - cj * 0.5 * beta * dt_e) <= 1e-12 * dem->time);
            if (j == s) {
                /* the step: within the damped interval, |R(z)| <= 1 / T_s(w0) */
                assert_true(fabs(want) <= fabs(e0) / cheb_t(s, w0) * (1 + 1e-12));
                if (c < 4) print_message("s = %d: one step spans %.2f Euler steps, the pair's gap %.3g -> %.3g\n",
                                         s, 0.5 * beta, e0, want);
            }
            ibm_dem_destroy(dem);
            tpool_free(t);
        }
    }
}

/* Six EPS carriers of radius 0.5 (bond stiffness k_eps (m_i + m_j) = kn:
   one linear spring of rest length R = 1 for each pair, so the forces are
   smooth while every pair stays within 2 R) in a ball of radius 0.8, far
   from the substratum: the positions at t = T after relax calls of
   Runge-Kutta-Chebyshev steps (od_stages s) of length h, the Euler step
   capped at dt so that every stage uses it. */
static void rkc_cluster_run(int s, double dt, uint64_t evaluations, double out[6][3], double *t_end)
{
    tpool *t = tpool_new(6);
    ibm_dem_desc d = overdamped_open_desc(6, false);
    ibm_dem *dem = NULL;
    ibm_dem_report rep;
    uint64_t st = 4242;
    int i;
    d.params.kn = d.params.k_eps * 2;
    d.params.dt = dt;
    d.params.od_stages = (uint32_t)s;
    d.params.pressure_tol = 1e-300;
    d.params.max_steps = evaluations;
    for (i = 0; i < 6; i++) {
        double u[3], len;
        do { u[0] = 2 * uni(&st) - 1; u[1] = 2 * uni(&st) - 1; u[2] = 2 * uni(&st) - 1; len = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]; } while (len > 1);
        add_sphere(&t->p, 5 + 0.8 * u[0], 5 + 0.8 * u[1], 5 + 0.8 * u[2], 0.5, PI / 6, 1);
    }
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    if (s == 1) assert_int_equal(ibm_dem_steps(dem, &t->p, evaluations, &rep), IBM_OK);
    else assert_int_equal(ibm_dem_relax(dem, &t->p, &rep), IBM_OK);
    assert_int_equal(rep.steps, evaluations);
    for (i = 0; i < 6; i++) {
        size_t k = ibm_pool_find(&t->p, (uint64_t)(i + 1));
        out[i][0] = t->p.x[k]; out[i][1] = t->p.y[k]; out[i][2] = t->p.z[k];
    }
    *t_end = dem->time;
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* The steps follow the overdamped dynamics, to first order: the cluster at
   T = 2 zeta / kn (its slowest pair modes halfway relaxed) after RKC steps of
   h = T / 4 and T / 8 (4 and 8 stages), against explicit Euler at T / 20000
   (its own error 4e-4 of the coarser RKC's: negligible). Halving h halves
   the error (first order: the ratio within 0.4-0.6, the O(h^2) term moving it
   by a few per cent), the error is at least 100 times the reference's
   rounding, and the clocks end at T. */
static void test_rkc_converges_first_order(void **state)
{
    const double zeta = 5, kn = 2000, T = 2 * zeta / kn;
    double ref[6][3], a[6][3], b[6][3], ea = 0, eb = 0, t_ref, t_a, t_b, moved = 0;
    int s, i, k;
    (void)state;
    rkc_cluster_run(1, T / 20000, 20000, ref, &t_ref);
    for (s = 4; s <= 8; s += 4) {
        const double w0 = 1 + 0.05 / ((double)s * s), w1 = cheb_t(s, w0) / cheb_dt(s, w0), beta = (1 + w0) / w1;
        const int nsteps = s == 4 ? 4 : 8;
        const double h = T / nsteps;
        rkc_cluster_run(s, h / (0.5 * beta), (uint64_t)(s * nsteps), s == 4 ? a : b, s == 4 ? &t_a : &t_b);
    }
    for (i = 0; i < 6; i++)
        for (k = 0; k < 3; k++) {
            ea = fmax(ea, fabs(a[i][k] - ref[i][k]));
            eb = fmax(eb, fabs(b[i][k] - ref[i][k]));
        }
    {
        double x0[6][3], t0;
        rkc_cluster_run(1, T / 20000, 1, x0, &t0);   /* one tiny step: the start, to measure how far the cluster moved */
        for (i = 0; i < 6; i++) for (k = 0; k < 3; k++) moved = fmax(moved, fabs(ref[i][k] - x0[i][k]));
    }
    print_message("RKC cluster to t = %g (agents moved up to %.3f): error %.3e at h = T/4 (4 stages), %.3e at T/8 (8 stages), ratio %.3f\n",
                  T, moved, ea, eb, eb / ea);
    assert_true(moved > 0.05);
    assert_true(eb > 1e-10);
    assert_true(eb / ea > 0.4 && eb / ea < 0.6);
    assert_true(fabs(t_ref - T) <= 1e-12 * T && fabs(t_a - T) <= 1e-12 * T && fabs(t_b - T) <= 1e-12 * T);
}

/* The overlapped packing of test_adaptive_step_relaxes stepped one
   Runge-Kutta-Chebyshev step of 8 stages per relax call (max_steps 8),
   with od_adaptive: the contact energy after each step never rises above
   the step before's, over 40 steps, and ends below half its start (a
   linear system's |R(z)| < 1 on the interval; here contacts open and
   close, so 1e-12 relative is for the rounding of a sum of a few hundred
   terms only). */
static void test_rkc_energy_falls_each_step(void **state)
{
    enum { N = 150 };
    const double L = 6.0;
    tpool *t = tpool_new(N);
    ibm_dem_desc d = overlapped_overdamped(t, N, L, true);
    ibm_dem *dem = NULL;
    double E, e0;
    int k;
    (void)state;
    d.params.od_stages = 8;
    d.params.max_steps = 8;
    d.params.pressure_tol = 1e-300;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    E = e0 = contact_energy(&t->p, d.params.kn, L);
    for (k = 0; k < 40; k++) {
        double En;
        assert_int_equal(ibm_dem_relax(dem, &t->p, NULL), IBM_OK);
        En = contact_energy(&t->p, d.params.kn, L);
        assert_true(En <= E * (1 + 1e-12));
        E = En;
    }
    assert_true(E < 0.5 * e0);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* A contact that forms within a step ends it. B is squeezed by four
   agents about it in the y-z plane (overlaps 0.1 R, no net force) and
   pushed along x by A (overlap 0.4 R); C waits 0.005 R beyond B. With
   od_adaptive the first stage's step is that state's, dt_e = od_safety zeta
   / (5 kn) (B sets it: five contacts), and one step of s = 8 stages would
   move the clock by h = beta / 2 dt_e. The first stage moves B by about
   0.07 R into C while every other contact stays closed: K_B = 6 kn and the
   bound falls, so the step ends at that stage (its clock at c_1 h) and the
   next starts with the new bound: after 8 evaluations the clock reads less
   than h (c_j + c_(8-j) 5 / 6 < 1 for every j). A copy that kept going
   with the first step reads h exactly. */
static void test_rkc_step_ends_when_a_contact_forms(void **state)
{
    const double s = 8, w0 = 1 + 0.05 / (s * s), w1 = cheb_t(8, w0) / cheb_dt(8, w0), beta = (1 + w0) / w1;
    tpool *t = tpool_new(7);
    ibm_dem_desc d = overdamped_open_desc(7, true);
    ibm_dem *dem = NULL;
    ibm_dem_report rep;
    double h;
    (void)state;
    d.params.od_stages = 8;
    d.params.k_eps = 0;
    d.params.pressure_tol = 1e-300;
    d.params.max_steps = 8;
    add_sphere(&t->p, 5, 5, 5, 0.5, PI / 6, 0);        /* B */
    add_sphere(&t->p, 4.4, 5, 5, 0.5, PI / 6, 0);      /* A */
    add_sphere(&t->p, 6.005, 5, 5, 0.5, PI / 6, 0);    /* C */
    add_sphere(&t->p, 5, 5.9, 5, 0.5, PI / 6, 0);
    add_sphere(&t->p, 5, 4.1, 5, 0.5, PI / 6, 0);
    add_sphere(&t->p, 5, 5, 5.9, 0.5, PI / 6, 0);
    add_sphere(&t->p, 5, 5, 4.1, 0.5, PI / 6, 0);
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
    h = 0.5 * beta * dem->dt_step;
    assert_true(fabs(dem->dt_step - d.params.od_safety * d.params.viscous / (5 * d.params.kn)) <= 1e-15 * dem->dt_step);
    assert_int_equal(ibm_dem_relax(dem, &t->p, &rep), IBM_OK);
    assert_int_equal(rep.steps, 8);
    assert_true(t->p.x[ibm_pool_find(&t->p, 3)] > 6.005);   /* C (id 3) was pushed: the contact formed */
    print_message("8 stages, a contact formed in the first: the clock at %.4f of the whole step's h\n", dem->time / h);
    assert_true(dem->time < h * (1 - 1e-3));
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* The pressure after one ibm_dem_steps call of k steps of desc d from the
   packing xyz (n unit spheres of mass pi / 6), on a fresh pool and dem. */
static double pressure_after_steps(const ibm_dem_desc *d, const double *xyz, size_t n, uint64_t k)
{
    tpool *t = tpool_new(n);
    ibm_dem *dem = NULL;
    size_t i;
    double P;
    for (i = 0; i < n; i++) add_sphere(&t->p, xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2], 0.5, PI / 6, 0);
    assert_int_equal(ibm_dem_create(d, &dem), IBM_OK);
    assert_int_equal(ibm_dem_steps(dem, &t->p, k, NULL), IBM_OK);
    P = fabs(ibm_dem_pressure(dem));
    ibm_dem_destroy(dem);
    tpool_free(t);
    return P;
}

/* The stopping rule: with check_every = 1 ibm_dem_relax ends after the
   first step whose pressure is below the tolerance, as NUFEB's run_style
   nufeb does; with check_every = 10 (the default) at the first multiple of
   10 at or after it. The independent expectation is the same packing
   advanced by ONE ibm_dem_steps call of k steps (no stopping rule), for
   each k, reading the pressure at its end. Not k calls of one step: a
   call's first force evaluation takes the dashpot (gamma_n = 50 here)
   through the velocities of the step's end, where within a call it takes
   the half-step ones, so one-step calls follow another trajectory
   (measured: 5e-4 relative after 2 steps, up to 1 % by step 50; bit for bit
   the same with gamma_n = 0). The tolerance is searched, not picked: the
   first step after the checks at 10, 20 and 30 whose pressure drops at
   least 1 % below every earlier one and which is not itself a multiple of
   10 (so the two rules stop at different steps), the tolerance halfway
   (geometrically) between that pressure and the lowest before it, i.e.
   >= 0.5 % from both: the first step below it is that step by
   construction, and rounding differences could not move it. */
static void test_relax_stops_at_first_step_below(void **state)
{
    enum { K = 60 };   /* reference pressures after 1..K steps */
    const size_t n = 150;
    const double L = 6.0;
    tpool *t[2];
    ibm_dem_desc d = reduced_desc(n, L, L);
    ibm_dem *dem[2];
    ibm_dem_report rep;
    uint64_t s = 99;
    size_t i, k, first = 0, found = 0;
    double xyz[3 * 150], P[K], tol = 0, lowest;
    (void)state;
    for (k = 0; k < 2; k++) t[k] = tpool_new(n);
    for (i = 0; i < n; i++) {
        xyz[3 * i] = L * uni(&s); xyz[3 * i + 1] = L * uni(&s); xyz[3 * i + 2] = 0.5 + 3.0 * uni(&s);
        for (k = 0; k < 2; k++) add_sphere(&t[k]->p, xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2], 0.5, PI / 6, 0);
    }
    d.params.viscous = 5.0;
    d.params.max_steps = 400;
    assert_int_equal(d.params.check_every, 10);   /* the default */
    for (k = 0; k < K; k++) P[k] = pressure_after_steps(&d, xyz, n, k + 1);   /* P[k]: after step k + 1 */
    lowest = P[0];
    for (k = 1; k < K; k++) {
        if (k >= 30 && (k + 1) % 10 != 0 && P[k] <= 0.99 * lowest) { found = k + 1; tol = sqrt(P[k] * lowest); break; }
        if (P[k] < lowest) lowest = P[k];
    }
    assert_true(found > 30);   /* such a drop exists: the pressure falls by up to 4 % a step here */
    for (k = 0; k < K; k++) if (P[k] < tol) { first = k + 1; break; }   /* steps counted from 1; found, by tol's choice */
    d.params.check_every = 1;
    d.params.pressure_tol = tol;
    for (k = 0; k < 2; k++) assert_int_equal(ibm_dem_create(&d, &dem[k]), IBM_OK);
    assert_int_equal(ibm_dem_relax(dem[0], &t[0]->p, &rep), IBM_OK);
    assert_int_equal(rep.stop, IBM_DEM_CONVERGED);
    assert_int_equal(rep.steps, first);
    assert_true(fabs(rep.pressure) == P[first - 1]);   /* the same trajectory: the same bits */
    d.params.check_every = 10;
    assert_int_equal(ibm_dem_set_params(dem[1], &d.params), IBM_OK);
    assert_int_equal(ibm_dem_relax(dem[1], &t[1]->p, &rep), IBM_OK);
    assert_int_equal(rep.stop, IBM_DEM_CONVERGED);
    for (k = first; k < K && (k % 10 != 0 || P[k - 1] >= tol); k++) {}
    assert_true(k < K);
    assert_int_equal(rep.steps, k);
    assert_true(fabs(rep.pressure) == P[k - 1]);
    for (k = 0; k < 2; k++) { ibm_dem_destroy(dem[k]); tpool_free(t[k]); }
}


/* ---- overdamped (first-order) dynamics ----------------------------------------------- */

/* Two agents at one point: the step bound has no finite value (the
   separate pass gives such a pair kn 1e300). The SSE2 kernel's fused sums
   see d = 0 and hand the bound to that pass, so the bound is the one the
   scalar kernel's path (simd 0) computes, bit for bit. */
static void test_step_bound_coincident_pair(void **state)
{
    tpool *t = tpool_new(4);
    ibm_dem_desc d = reduced_desc(4, 10, 10);
    ibm_dem *dem = NULL;
    double dt1, k1;
    (void)state;
    d.params.overdamped = true;
    d.params.viscous = 5.0;
    add_sphere(&t->p, 3, 3, 2, 0.5, PI / 6, 0);
    add_sphere(&t->p, 3, 3, 2, 0.5, PI / 6, 0);
    add_sphere(&t->p, 3.8, 3, 2, 0.5, PI / 6, 0);
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    if (dem->simd == 0) { ibm_dem_destroy(dem); tpool_free(t); return; }   /* no SSE2: one path only */
    assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
    dt1 = dem->dt_bound; k1 = dem->k_bound;
    assert_true(k1 >= 2000 * 1e300);   /* the coincident pair's marker */
    dem->simd = 0;
    assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
    assert_memory_equal(&dt1, &dem->dt_bound, sizeof dt1);
    assert_memory_equal(&k1, &dem->k_bound, sizeof k1);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* A sphere pressed into the substratum, then two spheres pressed together,
   in zeta dx/dt = F: explicit Euler gives delta_n = delta_0 (1 - c dt)^n
   exactly (c = kn / zeta for the wall, 2 kn / zeta for the pair: the
   relative coordinate has twice the mobility), and at small dt the
   continuous solution delta_0 exp(-c t). */
static void test_overdamped_wall_pair_and_flow(void **state)
{
    const double zeta = 5.0, kn = 2000, r = 0.5, d0 = 0.1;
    tpool *t = tpool_new(4);
    ibm_dem_desc d = reduced_desc(4, 10, 10);
    ibm_dem *dem = NULL;
    logbuf lb;
    int k;
    (void)state;
    memset(&lb, 0, sizeof lb);
    d.logger.fn = log_keep; d.logger.user = &lb;
    d.params.overdamped = true;
    d.params.viscous = zeta;
    d.params.dt = 1.0;               /* the cap: the bound decides */
    d.params.od_safety = 0.5;
    /* the dashpot acts through the last velocity, a delayed gain
       m gamma_n / zeta = (pi/6) 50 / 5 = 5.2 > 1/2: refused, the pool unchanged */
    add_sphere(&t->p, 5, 5, r - d0, r, PI / 6, 0);
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    assert_int_equal(ibm_dem_steps(dem, &t->p, 1, NULL), IBM_ERR_UNSTABLE);
    assert_non_null(strstr(lb.last, "inertia"));
    assert_true(t->p.z[0] == r - d0);
    d.params.gamma_n = 0;
    assert_int_equal(ibm_dem_set_params(dem, &d.params), IBM_OK);
    /* the wall alone: K = kn, so dt = 0.5 zeta / kn and delta halves each step */
    for (k = 1; k <= 12; k++) {
        assert_int_equal(ibm_dem_steps(dem, &t->p, 1, NULL), IBM_OK);
        /* od_safety / (K (1 / zeta)), K = kn, zeta = viscous (mu = 0): three
           roundings, the expectation one: <= 4 u = 4.4e-16 relative apart */
        assert_true(fabs(dem->dt_step - 0.5 * zeta / kn) <= 1e-15 * zeta / kn);
        /* rounding: z ~ 0.5 carries 1e-16 absolute per step, delta_0 = 0.1 */
        assert_true(fabs((r - t->p.z[0]) - d0 * pow(0.5, k)) <= 1e-14);
    }
    /* the pair (no substratum), at a dt cap 1000x below the bound */
    while (t->p.count) ibm_pool_remove(&t->p, 0);
    d.no_substratum = true;
    d.params.dt = zeta / (2 * kn) * 1e-3;
    ibm_dem_destroy(dem);
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 5 - r + 0.5 * d0, 5, 5, r, PI / 6, 0);
    add_sphere(&t->p, 5 + r - 0.5 * d0, 5, 5, r, PI / 6, 0);
    {
        const double c = 2 * kn / zeta, dt = d.params.dt;
        const int n = 3000;             /* c t = 3 */
        double gap;
        assert_int_equal(ibm_dem_steps(dem, &t->p, (uint64_t)n, NULL), IBM_OK);
        assert_true(dem->dt_step == dt);
        gap = 2 * r - fabs(t->p.x[1] - t->p.x[0]);
        /* the exact discrete solution: roundings only (3000 steps of 1e-16 on x ~ 5) */
        assert_true(fabs(gap - d0 * pow(1 - c * dt, n)) <= 1e-11 * d0);
        /* Euler's error against exp(-c t): n (c dt)^2 / 2 = 1.5e-3 relative */
        assert_true(fabs(gap / (d0 * exp(-3.0)) - 1) < 2e-3);
        /* the centre stays: the pair force is applied +- once, so the two
           displacements are exactly opposite, and both centres stay in
           [4, 8), whose grid (ulp 8.9e-16) is symmetric about 5, so
           round(x0 + dx) + round(x1 - dx) = x0 + x1 (ties to even alike):
           the sum keeps its start 4.55 + 5.45 to the last bit. Asserted to 4
           ulps of 10 rather than exactly, so that a reordering of the
           update's terms does not fail it; a real drift (3000 steps) would
           be far larger. */
        assert_true(fabs(t->p.x[0] + t->p.x[1] - 10) <= 4 * DBL_EPSILON * 10);
    }
    /* a free sphere in shear (Stokes drag only, so it takes the flow's
       velocity): v = shear_rate (z - shear_z0), x moves dt v per step */
    while (t->p.count) ibm_pool_remove(&t->p, 0);
    d.params.mu = 1;
    d.params.viscous = 0;
    d.params.shear_rate = 0.3;
    d.params.shear_z0 = 1.0;
    d.params.dt = 1e-3;
    assert_int_equal(ibm_dem_set_params(dem, &d.params), IBM_OK);
    add_sphere(&t->p, 2, 5, 4, r, PI / 6, 0);
    assert_int_equal(ibm_dem_steps(dem, &t->p, 100, NULL), IBM_OK);
    /* v = u(z) + F / zeta with F = 0: shear (z - z0), the expectation's two
       roundings (exact here), 1e-15 = 9 ulps of 0.9 for another order */
    assert_true(fabs(t->p.vx[0] - 0.3 * 3.0) <= 1e-15);
    /* 100 additions of dt v to x ~ 2, each rounded by <= ulp(2) / 2 =
       2.2e-16: <= 2.2e-14, the product dt v and the expectation adding 1e-18
       and 2.2e-16 (measured 1.2e-14) */
    assert_true(fabs(t->p.x[0] - (2 + 100 * 1e-3 * 0.9)) <= 3e-14);
    assert_true(t->p.z[0] == 4 && t->p.vz[0] == 0);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* The potential energy of contacts and walls (Hooke), brute force over all
   pairs with periodic images in x and y. */
static double contact_energy(const ibm_pool *p, double kn, double L)
{
    double E = 0;
    size_t i, j;
    for (i = 0; i < p->count; i++) {
        double h = p->z[i], r = p->outer_radius[i];
        if (h < r) E += 0.5 * kn * (r - h) * (r - h);
        for (j = i + 1; j < p->count; j++) {
            double dx = p->x[i] - p->x[j], dy = p->y[i] - p->y[j], dz = p->z[i] - p->z[j], dd, R = r + p->outer_radius[j];
            dx -= L * floor(dx / L + 0.5);
            dy -= L * floor(dy / L + 0.5);
            dd = sqrt(dx * dx + dy * dy + dz * dz);
            if (dd < R) E += 0.5 * kn * (R - dd) * (R - dd);
        }
    }
    return E;
}

/* n spheres of radius 0.3 to 0.6 (a stiffness bound that varies), uniform in
   the L x L periodic box and 2 above their radius: about twice what one
   layer holds without overlap. Returns their volume. */
static double add_polydisperse(ibm_pool *p, size_t n, double L, uint64_t seed)
{
    uint64_t s = seed;
    double V = 0;
    size_t i;
    for (i = 0; i < n; i++) {
        double r = 0.3 + 0.3 * uni(&s);
        add_sphere(p, L * uni(&s), L * uni(&s), r + 2.0 * uni(&s), r, PI / 6 * 8 * r * r * r, 0);
        V += 4.0 / 3.0 * PI * r * r * r;
    }
    return V;
}

/* The overdamped settings of the polydisperse-packing tests: no dashpot,
   a viscous friction of 5, no cap on the step from the stability bound. */
static ibm_dem_desc packing_desc(size_t n, double L, double od_safety)
{
    ibm_dem_desc d = reduced_desc(n, L, L);
    d.params.overdamped = true;
    d.params.od_safety = od_safety;
    d.params.gamma_n = 0;
    d.params.viscous = 5.0;
    d.params.dt = 1.0;
    return d;
}

static uint64_t pool_hash(const ibm_pool *p);

/* 300 steps of the overdamped dynamics (descent = 0: ibm_dem_steps) or of
   the preconditioned descent (descent = 1: relax calls of max_steps 1) on
   the dense polydisperse packing; asserts that the contact energy never
   rises and ends below half its start, and returns it. The overdamped run
   then relaxes to 1e-3 of its pressure (the target must be reached); the
   descent's clock must not move (its path is fictitious). */
static double energy_descends(double od_safety, int descent)
{
    const size_t n = 200;
    const double L = 6.0, kn = 2000;
    tpool *t = tpool_new(n);
    ibm_dem_desc d = packing_desc(n, L, od_safety);
    ibm_dem *dem = NULL;
    ibm_dem_report rep;
    int k;
    double E, E0, P0;
    add_polydisperse(&t->p, n, L, 7);
    d.params.relax_descent = descent != 0;
    d.params.max_steps = 1;        /* descent: one relax call is one step */
    d.params.pressure_tol = 1e-30;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    E0 = E = contact_energy(&t->p, kn, L);
    assert_true(E0 > 0);
    for (k = 0; k < 300; k++) {
        double En;
        if (descent) {
            assert_int_equal(ibm_dem_relax(dem, &t->p, &rep), IBM_OK);
            assert_true(rep.steps == 1 && !rep.fire);
        } else {
            assert_int_equal(ibm_dem_steps(dem, &t->p, 1, NULL), IBM_OK);
        }
        En = contact_energy(&t->p, kn, L);
        /* 1e-12 relative: the rounding of a sum of a few hundred terms */
        assert_true(En <= E * (1 + 1e-12));
        E = En;
    }
    assert_true(E < 0.5 * E0);
    if (descent) {
        assert_true(dem->time == 0);
    } else {
        assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
        P0 = ibm_dem_pressure(dem);
        d.params.pressure_tol = 1e-3 * fabs(P0);
        d.params.max_steps = 200000;
        assert_int_equal(ibm_dem_set_params(dem, &d.params), IBM_OK);
        assert_int_equal(ibm_dem_relax(dem, &t->p, &rep), IBM_OK);
        assert_int_equal(rep.stop, IBM_DEM_CONVERGED);
        assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
        assert_true(fabs(ibm_dem_pressure(dem)) < 1e-3 * fabs(P0));
    }
    ibm_dem_destroy(dem);
    tpool_free(t);
    return E;
}

/* Gradient descent in the mobility metric, x -= dt M grad E, lowers E at
   every step when dt lambda_max(M H) < 2 (E(x - dt M g) <= E - dt g'Mg
   (1 - dt lambda_max / 2)). The step from the Gershgorin bound gives
   dt lambda_max <= 2 od_safety, so E must never rise, even at od_safety = 1
   on a dense polydisperse packing; and relax must reach the pressure target.
   The preconditioned descent (relax_descent), x_i += (s / K_i) F_i: with D =
   diag(K_i) and K_i the Gershgorin row sum of agent i's blocks of the
   stiffness H (its diagonal block's norm plus its links', each at most K_i),
   the rows of D^-1 H sum to at most 2, so lambda_max(D^-1 H) <= 2 and E never
   rises for s <= 1 either (each agent at its own bound instead of the worst
   agent's). From the same start it must end lower than the overdamped steps
   (the point of the method). With flow the option changes nothing (the path
   is physical): the same bits as without it. */
static void test_overdamped_energy_descends(void **state)
{
    const double safety[2] = { 0.5, 1.0 };
    int c;
    (void)state;
    for (c = 0; c < 2; c++) {
        const double E_od = energy_descends(safety[c], 0), E_desc = energy_descends(safety[c], 1);
        print_message("energy after 300 steps at od_safety %.1f: overdamped %.3g, descent %.3g\n", safety[c], E_od, E_desc);
        assert_true(E_desc < E_od);
    }
    {
        const size_t n = 200;
        const double L = 6.0;
        uint64_t h[2];
        int m;
        for (m = 0; m < 2; m++) {
            tpool *t = tpool_new(n);
            ibm_dem_desc d = reduced_desc(n, L, L);
            ibm_dem *dem = NULL;
            add_polydisperse(&t->p, n, L, 7);
            d.params.overdamped = true;
            d.params.gamma_n = 0;
            d.params.mu = 1.0;
            d.params.dt = 1.0;
            d.params.shear_rate = 0.2;
            d.params.relax_descent = m == 1;
            d.params.max_steps = 500;
            assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
            assert_int_equal(ibm_dem_relax(dem, &t->p, NULL), IBM_OK);
            h[m] = pool_hash(&t->p);
            ibm_dem_destroy(dem);
            tpool_free(t);
        }
        assert_true(h[0] == h[1]);
    }
}

/* ---- FIRE minimisation (relax without flow) ------------------------------------------ */

/* Brute-force forces (Hooke contacts and the substratum, periodic x, y):
   the largest |F_i|, and the smallest centre distance of a touching pair. */
static double max_force(const ibm_pool *p, double kn, double L, double *dmin)
{
    size_t i, j, n = p->count;
    double worst = 0, *f = (double *)calloc(3 * n, sizeof(double));
    assert_non_null(f);
    *dmin = 1e300;
    for (i = 0; i < n; i++) {
        double r = p->outer_radius[i];
        if (p->z[i] < r) f[3 * i + 2] += kn * (r - p->z[i]);
        for (j = i + 1; j < n; j++) {
            double dx = p->x[i] - p->x[j], dy = p->y[i] - p->y[j], dz = p->z[i] - p->z[j], dd, R = r + p->outer_radius[j];
            dx -= L * floor(dx / L + 0.5);
            dy -= L * floor(dy / L + 0.5);
            dd = sqrt(dx * dx + dy * dy + dz * dz);
            if (dd < R) {
                double c = kn * (R - dd) / dd;
                f[3 * i] += c * dx; f[3 * i + 1] += c * dy; f[3 * i + 2] += c * dz;
                f[3 * j] -= c * dx; f[3 * j + 1] -= c * dy; f[3 * j + 2] -= c * dz;
                if (dd < *dmin) *dmin = dd;
            }
        }
    }
    for (i = 0; i < n; i++) {
        double a = sqrt(f[3 * i] * f[3 * i] + f[3 * i + 1] * f[3 * i + 1] + f[3 * i + 2] * f[3 * i + 2]);
        if (a > worst) worst = a;
    }
    free(f);
    return worst;
}

/* The polydisperse packing of test_overdamped_energy_descends (200
   spheres of radius 0.3 to 0.6 dropped into 6 x 6 x 2, about twice the
   volume the layer can hold without overlap), relaxed from the same start
   by the overdamped dynamics, by FIRE and by the preconditioned descent to
   the same pressure tolerance.
   Independent checks of the end state: with only repulsive terms the
   virial W = sum d kn delta (contacts) + z kn delta (wall) is a sum of
   positive terms and 3 V |P| = W, so every overlap term is below W: the
   largest force on an agent is at most W / d_min (d_min the smallest
   contact distance), and the energy E = sum kn delta^2 / 2 <=
   W^2 / (2 kn d_min^2) (sum a_i^2 <= (sum a_i)^2 for a_i >= 0). All three
   methods end at E = 0 up to that bound, so their minima agree within it. */
static void test_fire_packing(void **state)
{
    const size_t n = 200;
    const double L = 6.0, kn = 2000;
    uint64_t steps[3];
    double E[3];
    int c;
    (void)state;
    for (c = 0; c < 3; c++) {   /* overdamped dynamics, FIRE, preconditioned descent */
        tpool *t = tpool_new(n);
        ibm_dem_desc d = packing_desc(n, L, 0.9);   /* overdamped: the integrator the FIRE run would fall back to */
        ibm_dem *dem = NULL;
        ibm_dem_report rep;
        size_t i;
        double P0, W, V = add_polydisperse(&t->p, n, L, 7), fmax, dmin;
        d.params.relax_fire = c == 1;
        d.params.relax_descent = c == 2;
        d.params.max_steps = 1000000;
        assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
        assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
        P0 = ibm_dem_pressure(dem);
        assert_true(P0 > 0);
        d.params.pressure_tol = 1e-4 * P0;
        assert_int_equal(ibm_dem_set_params(dem, &d.params), IBM_OK);
        assert_int_equal(ibm_dem_relax(dem, &t->p, &rep), IBM_OK);
        assert_int_equal(rep.stop, IBM_DEM_CONVERGED);
        assert_true(rep.fire == (c == 1));
        steps[c] = rep.steps;
        E[c] = contact_energy(&t->p, kn, L);
        W = 3 * V * d.params.pressure_tol;
        fmax = max_force(&t->p, kn, L, &dmin);
        if (dmin > 1e299) dmin = 0.6;   /* no contact left: the smallest possible distance */
        /* the bounds above, with 1e-9 relative for the rounding of sums of a few hundred terms */
        assert_true(fmax <= W / dmin * (1 + 1e-9));
        assert_true(E[c] <= W * W / (2 * kn * dmin * dmin) * (1 + 1e-9));
        /* the velocities at rest: overdamped u + F / zeta, which the same bound makes small */
        for (i = 0; i < n; i++) assert_true(fabs(t->p.vz[i]) <= W / dmin / 5.0 * (1 + 1e-9));
        ibm_dem_destroy(dem);
        tpool_free(t);
    }
    print_message("FIRE packing (200 agents): overdamped %llu steps, FIRE %llu steps (%.1fx fewer), descent %llu steps (%.1fx fewer); "
                  "energies %.3g, %.3g, %.3g\n", (unsigned long long)steps[0], (unsigned long long)steps[1], (double)steps[0] / (double)steps[1],
                  (unsigned long long)steps[2], (double)steps[0] / (double)steps[2], E[0], E[1], E[2]);
    /* FIRE's gain on a jammed start: steepest descent needs of order
       (the condition number) steps, FIRE of order its square root. Here
       the measured ratio is printed; 3x fewer is the floor asserted (a
       loss of FIRE's acceleration, e.g. a step stuck at its start value,
       falls below it). */
    assert_true(3 * steps[1] < steps[0]);
}

/* Two spheres overlapping by delta0 (no walls): at rest they touch. FIRE's
   inertia carries them past contact, where no force acts; there P = F . v
   = 0 stops them (v = 0, half of the last drift taken back) or the
   pressure check ends the call, so on the open side they end within one
   drift of touching. That drift: the relative coordinate starts at rest,
   omega^2 = 2 kn / m (equal masses); here K = kn (1 + delta+ / d) = 4/3 kn
   at the start (delta+ = 0.3, d = 0.9), so dt_max omega = 0.9 sqrt(3) =
   1.56 and the first step 0.156; the contact opens after about a quarter
   period, pi / 2 / 0.156 = 10 steps, when dt has grown by at most 1.1^5
   (from step 6 on): dt omega <= 0.25, and the speed is omega delta0 (to
   1 %: symplectic Euler's energy at dt omega = 0.25), so the gap is at most
   0.26 delta0 (0.3 asserted). On the compressed side the pressure
   tolerance bounds the overlap: 3 V tol = d kn delta. Overdamped
   relaxation ends touching from the inside (test_overdamped_*). */
static void test_fire_pair_touches(void **state)
{
    const double r = 0.5, kn = 2000, d0 = 0.1;
    const double V = 2 * 4.0 / 3.0 * PI * r * r * r;
    tpool *t = tpool_new(4);
    ibm_dem_desc d = reduced_desc(4, 0, 0);
    ibm_dem *dem = NULL;
    ibm_dem_report rep;
    double gap;
    (void)state;
    d.bx = d.by = IBM_DEM_UNBOUNDED;
    d.no_substratum = true;
    d.params.relax_fire = true;
    d.params.pressure_tol = 1e-9 * kn * d0 / (V / r);   /* about 1e-9 of the start's pressure */
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 5 - r + 0.5 * d0, 5, 5, r, PI / 6, 0);
    add_sphere(&t->p, 5 + r - 0.5 * d0, 5, 5, r, PI / 6, 0);
    assert_int_equal(ibm_dem_relax(dem, &t->p, &rep), IBM_OK);
    assert_int_equal(rep.stop, IBM_DEM_CONVERGED);
    assert_true(rep.fire);
    gap = fabs(t->p.x[1] - t->p.x[0]) - 2 * r;
    print_message("FIRE pair: %llu steps, gap %.3g delta0 at the end\n", (unsigned long long)rep.steps, gap / d0);
    assert_true(gap >= -3 * V * d.params.pressure_tol / (kn * 2 * r) * 1.01);   /* 1 %: d < 2 r by at most that */
    assert_true(gap <= 0.3 * d0);
    /* the centre stays: the pair's forces are equal and opposite, and so are the kicks (rounding on x ~ 5) */
    assert_true(fabs(t->p.x[0] + t->p.x[1] - 10) < 1e-12);
    assert_true(t->p.vx[0] == 0 && t->p.vx[1] == 0);   /* Verlet integrator: at rest at the end */
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* A minimum with stored energy: A - B - C in a row, touching, with a
   smaller B (r_B < r_A = r_C, so that d_AC = 2 (r_A + r_B) is inside the
   bond range 2 d0, d0 = 2 r_A); A and C carry EPS, and their stretched
   bond pulls them into B. Force balance on A: kn delta = 2 k_eps m_e
   (d_AC - d0) = 2 k m (2 r_B - 2 delta), so delta* = 4 k m r_B / (kn +
   4 k m). The virial vanishes there (2 d_AB kn delta = d_AC F_bond, d_AC =
   2 d_AB), and near it W(delta) = 2 d_AB (kn delta - 2 k m (2 r_B -
   2 delta)) has the slope 2 d_AB (kn + 4 k m): the pressure tolerance
   bounds |delta - delta*| by 3 V tol / slope. */
static void test_fire_eps_chain(void **state)
{
    const double ra = 0.5, rb = 0.3, kn = 2000, ke = 100, me = 0.5556;
    const double km = ke * me, dstar = 4 * km * rb / (kn + 4 * km);
    const double V = 4.0 / 3.0 * PI * (2 * ra * ra * ra + rb * rb * rb);
    tpool *t = tpool_new(4);
    ibm_dem_desc d = reduced_desc(4, 0, 0);
    ibm_dem *dem = NULL;
    ibm_dem_report rep;
    size_t a, b, c;
    double dab, dcb, slope, bound, E, Estar;
    (void)state;
    d.bx = d.by = IBM_DEM_UNBOUNDED;
    d.no_substratum = true;
    d.params.relax_fire = true;
    d.params.k_eps = ke;
    d.params.max_steps = 100000;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 5 - ra - rb, 5, 5, ra, PI / 6, me);
    add_sphere(&t->p, 5, 5, 5, rb, PI / 6 * 8 * rb * rb * rb, 0);
    add_sphere(&t->p, 5 + ra + rb, 5, 5, ra, PI / 6, me);
    assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
    assert_true(ibm_dem_pressure(dem) < 0);   /* the bond pulls */
    d.params.pressure_tol = 1e-8 * fabs(ibm_dem_pressure(dem));
    assert_int_equal(ibm_dem_set_params(dem, &d.params), IBM_OK);
    assert_int_equal(ibm_dem_relax(dem, &t->p, &rep), IBM_OK);
    assert_int_equal(rep.stop, IBM_DEM_CONVERGED);
    a = ibm_pool_find(&t->p, 1); b = ibm_pool_find(&t->p, 2); c = ibm_pool_find(&t->p, 3);
    dab = t->p.x[b] - t->p.x[a];
    dcb = t->p.x[c] - t->p.x[b];
    slope = 2 * (ra + rb - dstar) * (kn + 4 * km);
    bound = 3 * V * d.params.pressure_tol / slope;
    print_message("FIRE EPS chain: %llu steps, overlaps %.9g %.9g, expected %.9g (bound %.2g)\n", (unsigned long long)rep.steps,
                  ra + rb - dab, ra + rb - dcb, dstar, bound);
    /* 10 % over the linear bound for the curvature of W (its relative change over the bound is ~1e-8) and the asymmetry */
    assert_true(fabs((ra + rb - dab) - dstar) <= 1.1 * bound);
    assert_true(fabs((ra + rb - dcb) - dstar) <= 1.1 * bound);
    /* the energy of the minimum: two contacts and the bond; E is stationary there, so the offset enters squared */
    E = 0.5 * kn * ((ra + rb - dab) * (ra + rb - dab) + (ra + rb - dcb) * (ra + rb - dcb)) +
        km * (dab + dcb - 2 * ra) * (dab + dcb - 2 * ra);
    Estar = kn * dstar * dstar + km * (2 * rb - 2 * dstar) * (2 * rb - 2 * dstar);
    assert_true(fabs(E / Estar - 1) < 1e-9);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

static uint64_t pool_hash(const ibm_pool *p)
{
    uint64_t h = 1469598103934665603ull;
    size_t i, k;
    for (i = 0; i < p->count; i++) {
        double v[6];
        unsigned char b[sizeof v];
        v[0] = p->x[i]; v[1] = p->y[i]; v[2] = p->z[i]; v[3] = p->vx[i]; v[4] = p->vy[i]; v[5] = p->vz[i];
        memcpy(b, v, sizeof v);
        for (k = 0; k < sizeof b; k++) { h ^= b[k]; h *= 1099511628211ull; }
        h ^= p->id[i]; h *= 1099511628211ull;
    }
    return h;
}

/* One packing relaxed with FIRE (pressure tolerance 1e-3 of the start's);
   returns the hash of the pool's state and ids. flow: shear_rate 0.2 1/s
   with mu = 1 (FIRE asked for, the integrator runs); simd: the pair kernel. */
static uint64_t fire_run(int fire, double shear, int simd, ibm_dem_report *rep)
{
    const size_t n = 120;
    const double L = 5.0;
    tpool *t = tpool_new(n);
    ibm_dem_desc d = reduced_desc(n, L, L);
    ibm_dem *dem = NULL;
    uint64_t h;
    add_polydisperse(&t->p, n, L, 31);
    d.params.overdamped = true;
    d.params.gamma_n = 0;
    d.params.mu = 1.0;
    d.params.dt = 1.0;
    d.params.shear_rate = shear;
    d.params.relax_fire = fire != 0;
    d.params.max_steps = 3000;
    d.params.pressure_tol = 1.0;   /* about 1e-3 of the start's */
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    if (simd >= 0) dem->simd = simd;
    assert_int_equal(ibm_dem_relax(dem, &t->p, rep), IBM_OK);
    h = pool_hash(&t->p);
    ibm_dem_destroy(dem);
    tpool_free(t);
    return h;
}

/* A gas between the substratum and a top wall (both touched: the centres
   fill 0..H), 133 agents (eight-agent passes and a tail of 5), stepped 300
   times (several list builds) with the dem's simd level or the one given.
   variant 0: velocity Verlet; 1: the same with the walls' limit_damping and
   EPS (every third agent a carrier, wall adhesion on); 2: overdamped with
   EPS, wall adhesion and shear flow; 3: overdamped with the displacement
   cap; 4: variant 0 until a list build fails (the step undone); 5:
   variant 0 with x open (the leavers removed, the stencil cut). Returns
   the hash of the state, the forces and the last virial's sums. */
static uint64_t vec_run(int variant, int simd)
{
    const size_t n = 133;
    const double L = 7.0, H = 5.0;   /* L: three cells of the EPS range (2.2) */
    tpool *t = random_gas(11, n, L, H, 2.0);
    ibm_dem_desc d = reduced_desc(n, L, L);
    ibm_dem *dem = NULL;
    uint64_t h;
    size_t i;
    d.bx = d.by = IBM_DEM_PERIODIC;
    if (variant == 5) d.bx = IBM_DEM_OPEN;   /* agents leave through x and are removed */
    d.top_wall = H;
    d.max_neighbors = n * n;
    d.params.limit_damping = variant == 0;   /* the pair kernels' CLAMP variant, and the other */
    if (variant >= 1 && variant <= 3) {
        d.params.wall_limit_damping = variant == 1;
        d.params.wall_adhesion = true;
        d.params.k_eps = 500;
        for (i = 0; i < n; i += 3) t->p.eps_mass[i] = 0.2;
    }
    if (variant == 2 || variant == 3) {
        d.params.overdamped = true;
        d.params.gamma_n = 0;
        d.params.mu = 1.0;
        d.params.dt = 1.0;   /* the cap: the step comes from the bound */
        d.params.shear_rate = variant == 2 ? 0.2 : 0;
        d.params.max_disp = variant == 3 ? 1e-3 : 0;
    }
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    if (simd >= 0) dem->simd = simd;
    /* the cell order in strips of one column (3 cells in x and y, 44 agents
       a y-row: three strips), with EPS and with the open x */
    if (variant == 1 || variant == 5) dem->strip_agents = 20;
    if (variant == 4) {
        /* a list that outgrows max_neighbors at a build after some step's
           advance: the step is undone from the velocities and F, walls
           included (which the eight-agent pass wrote into F) */
        size_t lo = 0, hi = n * n;
        while (hi - lo > 1) {   /* the smallest max_neighbors the start's build fits */
            const size_t mid = (lo + hi) / 2;
            dem->max_neighbors = mid;
            if (ibm_dem_forces(dem, &t->p) == IBM_OK) hi = mid; else lo = mid;
        }
        dem->max_neighbors = hi;
        assert_int_equal(ibm_dem_steps(dem, &t->p, 300, NULL), IBM_ERR_CAPACITY);
        assert_true(dem->steps_total > 0);   /* it failed after some steps, not at the start */
    } else {
        assert_int_equal(ibm_dem_steps(dem, &t->p, 300, NULL), IBM_OK);
    }
    if (variant == 5) assert_true(t->p.count < n);   /* some left */
    h = pool_hash(&t->p);
    for (i = 0; i < t->p.count; i++) {
        double f[3];
        size_t k;
        unsigned char b[sizeof f];
        f[0] = t->p.fx[i]; f[1] = t->p.fy[i]; f[2] = t->p.fz[i];
        memcpy(b, f, sizeof f);
        for (k = 0; k < sizeof b; k++) { h ^= b[k]; h *= 1099511628211ull; }
    }
    {
        /* the last step's virial sums: the pressure and the contacts */
        double v[2];
        unsigned char b[sizeof v];
        size_t k;
        v[0] = ibm_dem_pressure(dem); v[1] = ibm_dem_contacts_per_agent(dem);
        memcpy(b, v, sizeof v);
        for (k = 0; k < sizeof b; k++) { h ^= b[k]; h *= 1099511628211ull; }
    }
    ibm_dem_destroy(dem);
    tpool_free(t);
    return h;
}

/* Where the CPU has AVX-512 (simd 3), the velocity-Verlet pass runs eight
   agents at a time and sparse cells' list scans eight candidates at a
   time: the same bits as the two-lane and scalar code (simd 2), in each
   variant of vec_run (the overdamped ones check the scans). On a CPU
   without AVX-512 both runs take the same path, and this compares nothing. */
static void test_eight_agent_passes_same_bits(void **state)
{
    int v;
    (void)state;
    for (v = 0; v < 6; v++) {
        const uint64_t h3 = vec_run(v, -1), h2 = vec_run(v, 2);
        assert_true(h3 == h2);
    }
}

/* Determinism: the same input gives the same bits (twice, and with the
   scalar pair kernel instead of SSE2/AVX, which are bit-identical by
   design); with flow FIRE is not used and the result is the bits of the
   run without the option. */
static void test_fire_determinism_and_flow_fallback(void **state)
{
    ibm_dem_report r1, r2, r3;
    uint64_t h1, h2, h3;
    (void)state;
    h1 = fire_run(1, 0, -1, &r1);
    h2 = fire_run(1, 0, -1, &r2);
    h3 = fire_run(1, 0, 0, &r3);
    assert_true(r1.fire && r1.stop == IBM_DEM_CONVERGED);
    assert_true(h1 == h2 && r1.steps == r2.steps && r1.pressure == r2.pressure);
    assert_true(h1 == h3 && r1.steps == r3.steps);
    h1 = fire_run(1, 0.2, -1, &r1);
    h2 = fire_run(0, 0.2, -1, &r2);
    assert_false(r1.fire);
    assert_true(h1 == h2 && r1.steps == r2.steps && r1.pressure == r2.pressure);
}

/* FIRE's constants and the quasi-static settings out of range are refused and named; nothing changes. */
static void test_fire_bad_params(void **state)
{
    ibm_dem_desc d = reduced_desc(4, 10, 10);
    ibm_dem *dem = NULL;
    ibm_dem_params p;
    logbuf lb;
    (void)state;
    memset(&lb, 0, sizeof lb);
    d.logger.fn = log_keep; d.logger.user = &lb;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    p = d.params;
    p.relax_fire = true;
    p.fire_f_dec = 1.0;
    assert_int_equal(ibm_dem_set_params(dem, &p), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "f_dec 1"));
    p.fire_f_dec = 0.5;
    p.fire_dt_max = 1.5;
    assert_int_equal(ibm_dem_set_params(dem, &p), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "fire_dt_max 1.5"));
    assert_false(dem->p.relax_fire);
    /* the quasi-static settings likewise */
    p = d.params;
    p.quasi_static = true;
    p.qs_force_tol = 0;
    assert_int_equal(ibm_dem_set_params(dem, &p), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "qs_force_tol 0"));
    p.qs_force_tol = 0.01;
    p.anchor_height = -1;
    assert_int_equal(ibm_dem_set_params(dem, &p), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "anchor_height -1"));
    p.anchor_height = 0;
    p.shear_rate = 1;
    p.mu = 0;
    assert_int_equal(ibm_dem_set_params(dem, &p), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "mu > 0"));
    assert_false(dem->p.quasi_static);
    /* the descent needs the overdamped model, and is one relaxation, not two */
    p = d.params;
    p.relax_descent = true;
    assert_int_equal(ibm_dem_set_params(dem, &p), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "relax_descent (preconditioned steepest descent) needs overdamped = true (it is false)"));
    p.overdamped = true; p.gamma_n = 0; p.viscous = 5; p.relax_fire = true;
    assert_int_equal(ibm_dem_set_params(dem, &p), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "relax_fire = false (it is true)"));
    p.relax_fire = false;   /* valid now, but this dem was created Verlet: no room for the per-agent steps */
    assert_int_equal(ibm_dem_set_params(dem, &p), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "relax_descent set after create on a dem created with overdamped = false"));
    assert_false(dem->p.relax_descent);
    /* Runge-Kutta-Chebyshev steps: 1 to IBM_DEM_MAX_STAGES, and only for the overdamped relaxation without a cap */
    p = d.params;
    p.od_stages = 0;
    assert_int_equal(ibm_dem_set_params(dem, &p), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "od_stages 0 must be in [1, 32]"));
    p.od_stages = IBM_DEM_MAX_STAGES + 1;
    assert_int_equal(ibm_dem_set_params(dem, &p), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "od_stages 33 must be in [1, 32]"));
    p.od_stages = 4;
    assert_int_equal(ibm_dem_set_params(dem, &p), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "od_stages 4 (Runge-Kutta-Chebyshev steps of the overdamped relaxation) needs overdamped = true (it is false)"));
    p.overdamped = true; p.gamma_n = 0; p.viscous = 5; p.max_disp = 0.01;
    assert_int_equal(ibm_dem_set_params(dem, &p), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "no displacement cap (max_disp 0.01 m"));
    assert_int_equal(dem->p.od_stages, 1);
    ibm_dem_destroy(dem);
}

/* ---- quasi-static shear --------------------------------------------------------------- */

/* A held bed agent A at height h and an EPS carrier B bonded to it
   (k = k_eps m_eps = 100, d0 = 1) in the flow u_x = shear z. The load on B
   at rest is L = 6 pi mu r shear z. An equilibrium needs the bond along the
   load: B at the height of A, downstream, k (d - d0) = L(h). The bond holds
   up to k d0 (at d = 2 d0, its range): below, that equilibrium; above, none,
   and B detaches (one event, removed at once). */
static void qs_pair(double load_over_kd0, tpool **out, events *ev, ibm_dem_report *rep)
{
    const double h = 5, r = 0.5, k = 100;
    const double shear = load_over_kd0 * k * 1.0 / (6 * PI * 1.0 * r * h);
    tpool *t = tpool_new(4);
    ibm_dem_desc d = reduced_desc(4, 20, 20);
    ibm_dem *dem = NULL;
    memset(ev, 0, sizeof *ev);
    d.params.k_eps = k;          /* B carries m_eps = 1 */
    d.params.mu = 1.0;
    d.params.shear_rate = shear;
    d.params.quasi_static = true;
    d.params.qs_force_tol = 1e-9;
    d.params.anchor_height = h + 0.25;
    d.params.max_steps = 200000;
    d.params.cluster_every = 1;  /* the link that broke is found in the step it broke */
    d.on_detach = on_detach;
    d.user = ev;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 5, 5, h, r, PI / 6, 0);              /* A, held: its centre is below anchor_height */
    add_sphere(&t->p, 6.2, 5.3, h + 0.6, r, PI / 6, 1.0);  /* B, bonded (d = 1.37 < 2 d0), above the bed */
    assert_int_equal(ibm_dem_relax(dem, &t->p, rep), IBM_OK);
    assert_true(rep->fire);
    ibm_dem_destroy(dem);
    *out = t;
}

static void test_quasi_static_pair_equilibrium(void **state)
{
    tpool *t;
    events ev;
    ibm_dem_report rep;
    size_t a, b;
    (void)state;
    qs_pair(0.6, &t, &ev, &rep);
    assert_int_equal(rep.stop, IBM_DEM_CONVERGED);
    assert_int_equal(ev.n, 0);
    assert_int_equal(t->p.count, 2);
    a = ibm_pool_find(&t->p, 1); b = ibm_pool_find(&t->p, 2);
    print_message("quasi-static pair: %llu FIRE steps, B at (%.9f, %.9f, %.9f), expected (6.6, 5, 5)\n",
                  (unsigned long long)rep.steps, t->p.x[b], t->p.y[b], t->p.z[b]);
    /* A is held: not a bit moved */
    assert_true(t->p.x[a] == 5 && t->p.y[a] == 5 && t->p.z[a] == 5);
    /* the residual is below 1e-9 L = 6e-8; the softest direction is the
       transverse one, stiffness T / d = 60 / 1.6 - 6 pi mu r shear (the load's
       own gradient, 12), so positions are within 6e-8 / 25 = 2.4e-9 */
    assert_true(fabs(t->p.x[b] - 6.6) < 1e-8);
    assert_true(fabs(t->p.y[b] - 5) < 1e-8);
    assert_true(fabs(t->p.z[b] - 5) < 1e-8);
    tpool_free(t);
}

static void test_quasi_static_pair_breaks(void **state)
{
    tpool *t;
    events ev;
    ibm_dem_report rep;
    (void)state;
    /* 10 % above the strength of the bond: no equilibrium, B detaches */
    qs_pair(1.1, &t, &ev, &rep);
    assert_int_equal(ev.n, 1);
    assert_int_equal(ev.last.agents, 1);
    assert_int_equal(ev.last.id, 2);
    assert_true(ev.last.removed);
    assert_int_equal(ev.last.last_link, IBM_DEM_LINK_EPS);
    assert_int_equal(rep.removed_detached, 1);
    assert_int_equal(t->p.count, 1);
    assert_int_equal(t->p.id[0], 1);
    assert_int_equal(rep.stop, IBM_DEM_CONVERGED);   /* only the held bed is left */
    tpool_free(t);
    /* at 0.7 of the strength it holds, at d = 1.7. (From this start FIRE's
       inertia swings B past d = 2 d0 for loads of 0.8 k d0 and more, where
       the overdamped path would hold: the minimiser breaks bonds loaded
       near their strength; see RELAXATION in ibm_dem.h.) */
    qs_pair(0.7, &t, &ev, &rep);
    assert_int_equal(ev.n, 0);
    assert_int_equal(rep.stop, IBM_DEM_CONVERGED);
    assert_true(fabs(t->p.x[ibm_pool_find(&t->p, 2)] - 6.7) < 1e-8);
    tpool_free(t);
}

/* Contacts, bonds and walls are central or normal forces, so nothing can
   balance the total drag along x of a film on the substratum: without a
   held bed a bonded pair on the wall slides out of the open box; with A
   held, B settles downstream of it on the wall. */
static void test_quasi_static_needs_a_bed(void **state)
{
    int bed;
    (void)state;
    for (bed = 0; bed < 2; bed++) {
        tpool *t = tpool_new(4);
        ibm_dem_desc d = reduced_desc(4, 20, 20);
        ibm_dem *dem = NULL;
        ibm_dem_report rep;
        events ev;
        memset(&ev, 0, sizeof ev);
        d.bx = IBM_DEM_OPEN;
        d.params.k_eps = 100;
        d.params.mu = 1.0;
        d.params.shear_rate = 20.0 / (6 * PI * 0.5 * 0.5);   /* the load at z = r: 20 = 0.2 k d0 */
        d.params.quasi_static = true;
        d.params.qs_force_tol = 1e-6;
        d.params.anchor_height = bed ? 0.5 + 1e-9 : 0;   /* A (z = 0.5) is held, B (1e-9 higher) is not */
        /* A alone on the wall (z = r, once B has left) is linked to it: with reduced_desc's slack 0 it
           would count as detached if a cluster check came between B's leaving and its own */
        d.params.link_slack = 0.01;
        d.params.max_steps = 200000;
        d.on_detach = on_detach;
        d.on_leave = on_leave;
        d.user = &ev;
        assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
        add_sphere(&t->p, 10, 5, 0.5, 0.5, PI / 6, 0);            /* A: the bond's stiffness is k_eps (0 + 1) = 100 */
        add_sphere(&t->p, 11.1, 5, 0.5 + 2e-9, 0.5, PI / 6, 1.0);
        assert_int_equal(ibm_dem_relax(dem, &t->p, &rep), IBM_OK);
        print_message("quasi-static pair on the wall, bed %d: %llu steps, %zu left, %zu agents\n", bed,
                      (unsigned long long)rep.steps, rep.left, t->p.count);
        if (!bed) {
            assert_int_equal(rep.left, 2);   /* both carried out, still attached to the wall: no event */
            assert_int_equal(ev.n, 0);
            assert_int_equal(t->p.count, 0);
        } else {
            size_t b = ibm_pool_find(&t->p, 2);
            assert_int_equal(rep.stop, IBM_DEM_CONVERGED);
            assert_int_equal(t->p.count, 2);
            /* B rests on the wall at z = r, where the wall spring and the wall adhesion both vanish, so the bond is
               horizontal and alone balances the load there: k (d - 1) = 20, d = 1.2, within the residual 1e-6 x 20 / k */
            assert_true(fabs(t->p.x[b] - t->p.x[ibm_pool_find(&t->p, 1)] - 1.2) < 1e-6);
        }
        ibm_dem_destroy(dem);
        tpool_free(t);
    }
}

/* The held-bed pair's desc (test_overdamped_bed and the tests after it):
   overdamped, Stokes drag mu = 1, no dashpot, the step from the stability
   bound, shear flow shear, EPS stiffness k, the bed below h + 0.25 held. */
static ibm_dem_desc held_pair_desc(double shear, double h, double k)
{
    ibm_dem_desc d = reduced_desc(4, 20, 20);
    d.params.k_eps = k;
    d.params.mu = 1.0;
    d.params.shear_rate = shear;
    d.params.overdamped = true;
    d.params.dt = 1.0;
    d.params.gamma_n = 0;
    d.params.anchor_height = h + 0.25;
    return d;
}

/* The held bed in the overdamped integrator: the pair of qs_pair under the
   flow, stepped in time. v = u + F / zeta vanishes where the bond balances
   the drag on B at rest, the quasi-static equilibrium: B level with A at
   d = 1 + 0.6 k d0 / k = 1.6, A held (not a bit moved). The slowest mode
   is the swing, rate (T / d - 6 pi mu r shear) / zeta = 25 / 9.42 = 2.7
   per unit time; 20000 steps of the stability bound (0.042) run 850 units,
   far past the 8 it takes to reach 1e-9. */
static void test_overdamped_bed(void **state)
{
    const double h = 5, r = 0.5, k = 100, shear = 0.6 * k / (6 * PI * r * h);
    tpool *t = tpool_new(4);
    ibm_dem_desc d = held_pair_desc(shear, h, k);
    ibm_dem *dem = NULL;
    ibm_dem_params p;
    size_t a, b;
    (void)state;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 5, 5, h, r, PI / 6, 0);
    add_sphere(&t->p, 6.2, 5.3, h + 0.6, r, PI / 6, 1.0);
    assert_int_equal(ibm_dem_steps(dem, &t->p, 20000, NULL), IBM_OK);
    a = ibm_pool_find(&t->p, 1); b = ibm_pool_find(&t->p, 2);
    print_message("overdamped with a bed: B at (%.9f, %.9f, %.9f), dt %g, t %g\n", t->p.x[b], t->p.y[b], t->p.z[b], dem->dt_step, dem->time);
    assert_true(t->p.x[a] == 5 && t->p.y[a] == 5 && t->p.z[a] == 5);
    assert_true(t->p.vx[a] == 0 && t->p.vy[a] == 0 && t->p.vz[a] == 0);
    assert_true(fabs(t->p.x[b] - 6.6) < 1e-8 && fabs(t->p.y[b] - 5) < 1e-8 && fabs(t->p.z[b] - 5) < 1e-8);
    /* Verlet does not hold agents: refused, named */
    p = d.params;
    p.overdamped = false;
    assert_int_equal(ibm_dem_set_params(dem, &p), IBM_ERR_INVALID);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* Runge-Kutta-Chebyshev steps under flow, with a held bed: the bed pair
   of test_overdamped_bed (A held, B bonded downstream) relaxed by
   ibm_dem_relax in steps of 4 stages. A stays where it is, to the bit, and
   B reaches the same equilibrium (6.6, 5, 5) (the steps' fixed points are
   Euler's: F + drag = 0). C, far from both and touching nothing, moves
   with the flow: a step's stages give Y_s = Y_0 + h u for a constant
   velocity (the method is consistent: c_s = 1), so x_C = x_0 + u(z_C) t on
   the dem clock, wrapped into the periodic box (rounding: 1e-12). */
static void test_rkc_flow_and_bed(void **state)
{
    const double h = 5, r = 0.5, k = 100, shear = 0.6 * k / (6 * PI * r * h), L = 20;
    tpool *t = tpool_new(4);
    ibm_dem_desc d = held_pair_desc(shear, h, k);   /* periodic, L = 20 */
    ibm_dem *dem = NULL;
    ibm_dem_report rep;
    size_t a, b, c;
    double want;
    (void)state;
    d.params.od_stages = 4;
    d.params.pressure_tol = 1e-300;
    d.params.max_steps = 4 * 400;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 5, 5, h, r, PI / 6, 0);                 /* A, held */
    add_sphere(&t->p, 6.2, 5.3, h + 0.6, r, PI / 6, 1.0);     /* B */
    add_sphere(&t->p, 15, 15, 8, r, PI / 6, 0);               /* C, free */
    assert_int_equal(ibm_dem_relax(dem, &t->p, &rep), IBM_OK);
    assert_int_equal(rep.steps, 4 * 400);
    a = ibm_pool_find(&t->p, 1); b = ibm_pool_find(&t->p, 2); c = ibm_pool_find(&t->p, 3);
    assert_true(t->p.x[a] == 5 && t->p.y[a] == 5 && t->p.z[a] == 5);
    assert_true(fabs(t->p.x[b] - 6.6) < 1e-8 && fabs(t->p.y[b] - 5) < 1e-8 && fabs(t->p.z[b] - 5) < 1e-8);
    want = fmod(15 + shear * 8 * dem->time, L);
    print_message("4 stages under flow: t = %g, C at x %.12f (want %.12f), B at (%.9f, %.9f, %.9f)\n", dem->time, t->p.x[c], want,
                  t->p.x[b], t->p.y[b], t->p.z[b]);
    assert_true(fabs(t->p.x[c] - want) <= 1e-12 * (15 + shear * 8 * dem->time));
    assert_true(t->p.y[c] == 15 && t->p.z[c] == 8);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* NUFEB's integration (od_fixed_step): overdamped steps of exactly dt with
   each displacement cut to max_disp c.
   - A free sphere in shear moves u dt per step while u dt <= c, and exactly
     c along x per step once u dt > c (its velocity is u, along x).
   - The held-bed pair of test_overdamped_bed (A held, B bonded downstream,
     k = k_eps m_eps = 100, d0 = 1): at steps of dt = 10, where u dt is a
     thousand times c, B moves c per step towards its equilibrium (6.6, 5, 5)
     (k (d - d0) = 0.6 k d0) and then jitters about it: within c of it, no
     event. Loaded to 1.05 k d0 (no equilibrium within 2 d0) the bond breaks:
     one event, B alone, the link EPS.
   - Without a cap the fixed step would diverge: refused, named. */
static void test_overdamped_fixed_capped_steps(void **state)
{
    const double h = 5, r = 0.5, k = 100, zeta = 6 * PI * 1.0 * r, c = 0.01;
    int load;
    (void)state;
    {   /* the free sphere: u = 0.2 h = 1 */
        tpool *t = tpool_new(2);
        ibm_dem_desc d = reduced_desc(2, 20, 20);
        ibm_dem *dem = NULL;
        int n;
        d.params.mu = 1.0;
        d.params.shear_rate = 0.2;
        d.params.overdamped = true;
        d.params.gamma_n = 0;
        d.params.od_fixed_step = true;
        d.params.dt = 1.0;
        d.params.max_disp = 2.0;              /* u dt = 1 < c: uncut */
        assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
        add_sphere(&t->p, 2, 5, h, r, PI / 6, 0);
        assert_int_equal(ibm_dem_steps(dem, &t->p, 5, NULL), IBM_OK);
        assert_true(fabs(t->p.x[0] - 7) < 1e-12 && t->p.y[0] == 5 && t->p.z[0] == h);
        d.params.dt = 10;
        d.params.max_disp = c;                /* u dt = 10 = 1000 c: cut to c */
        assert_int_equal(ibm_dem_set_params(dem, &d.params), IBM_OK);
        for (n = 0; n < 50; n++) assert_int_equal(ibm_dem_steps(dem, &t->p, 1, NULL), IBM_OK);
        assert_true(fabs(t->p.x[0] - (7 + 50 * c)) < 1e-12 && t->p.y[0] == 5 && t->p.z[0] == h);
        /* the clock adds 5 steps of 1 and 50 of 10: integers, exact in doubles */
        assert_true(dem->time == 5 + 500);
        /* without a cap: refused, named, nothing changed */
        d.params.max_disp = 0;
        assert_int_equal(ibm_dem_set_params(dem, &d.params), IBM_ERR_INVALID);
        assert_true(dem->p.max_disp == c);
        ibm_dem_destroy(dem);
        tpool_free(t);
    }
    for (load = 0; load < 2; load++) {
        const double f = load ? 1.05 : 0.6, shear = f * k / (zeta * h);
        tpool *t = tpool_new(4);
        ibm_dem_desc d = reduced_desc(4, 20, 20);
        ibm_dem *dem = NULL;
        events ev;
        size_t b;
        double dist;
        memset(&ev, 0, sizeof ev);
        d.params.k_eps = k;
        d.params.mu = 1.0;
        d.params.shear_rate = shear;
        d.params.overdamped = true;
        d.params.gamma_n = 0;
        d.params.anchor_height = h + 0.25;
        d.params.od_fixed_step = true;
        d.params.dt = 10;
        d.params.max_disp = c;
        d.params.cluster_every = 1;
        d.bx = IBM_DEM_OPEN;
        d.on_detach = on_detach;
        d.user = &ev;
        assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
        add_sphere(&t->p, 5, 5, h, r, PI / 6, 0);
        add_sphere(&t->p, 6.2, 5.3, h + 0.6, r, PI / 6, 1.0);
        assert_int_equal(ibm_dem_steps(dem, &t->p, 400, NULL), IBM_OK);   /* 0.72 to go at c per step: 72 steps, then jitter */
        b = ibm_pool_find(&t->p, 2);
        if (!load) {
            dist = sqrt((t->p.x[b] - 6.6) * (t->p.x[b] - 6.6) + (t->p.y[b] - 5) * (t->p.y[b] - 5) + (t->p.z[b] - 5) * (t->p.z[b] - 5));
            print_message("capped steps, load 0.6 k d0: B at (%.6f, %.6f, %.6f), %.3g c from the equilibrium, %d events\n",
                          t->p.x[b], t->p.y[b], t->p.z[b], dist / c, ev.n);
            assert_int_equal(ev.n, 0);
            assert_true(dist <= c * (1 + 1e-9));
        } else {
            print_message("capped steps, load 1.05 k d0: %d events, B at x = %.6f\n", ev.n, b < t->p.count ? t->p.x[b] : -1.0);
            assert_int_equal(ev.n, 1);
            assert_int_equal(ev.last.agents, 1);
            assert_int_equal(ev.last.id, 2);
            assert_int_equal(ev.last.last_link, IBM_DEM_LINK_EPS);
        }
        ibm_dem_destroy(dem);
        tpool_free(t);
    }
}

/* ---- implicit (backward-Euler) overdamped steps --------------------------------------- */

/* A bonded pair level in shear (B carries m_eps = 1: k = k_eps m_eps): both
   move with the flow at u, and the bond relaxes, zeta de/dt = -2 k e with
   e = d - d0. Backward Euler gives the exact recursion
   e_{n+1} = e_n / (1 + 2 k dt / zeta) and x_A + x_B = 11.2 + 2 n u dt; at
   dt = zeta / (2 k) the error halves each step. */
static void test_implicit_pair_recursion(void **state)
{
    const double h = 5, r = 0.5, k = 100, zeta = 6 * PI * 1.0 * r, shear = 0.2, u = shear * h;
    tpool *t = tpool_new(4);
    ibm_dem_desc d = reduced_desc(4, 20, 20);
    ibm_dem *dem = NULL;
    ibm_dem_report rep;
    double e = 0.2;
    size_t a, b;
    int n;
    (void)state;
    d.params.k_eps = k;
    d.params.mu = 1.0;
    d.params.shear_rate = shear;
    d.params.overdamped = true;
    d.params.dt = 1.0;
    d.params.gamma_n = 0;
    d.params.implicit_dt = zeta / (2 * k);
    d.params.qs_force_tol = 1e-10;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 5, 5, h, r, PI / 6, 0);        /* A */
    add_sphere(&t->p, 6.2, 5, h, r, PI / 6, 1.0);    /* B, bonded (d = 1.2), level with A: both stay on the line */
    for (n = 1; n <= 8; n++) {
        assert_int_equal(ibm_dem_implicit_steps(dem, &t->p, 1, &rep), IBM_OK);
        assert_int_equal(rep.stop, IBM_DEM_CONVERGED);
        e /= 1 + 2 * k * d.params.implicit_dt / zeta;
        a = ibm_pool_find(&t->p, 1); b = ibm_pool_find(&t->p, 2);
        if (n == 8) print_message("implicit pair: step 8 after %llu FIRE iterations, d - d0 = %.6e, the recursion %.6e\n",
                                  (unsigned long long)rep.steps, t->p.x[b] - t->p.x[a] - 1, e);
        /* each step's residual is below 1e-10 x 20 (the bond's force at the
           start), which moves an agent by at most 2e-9 / (zeta / dt) = 1e-11;
           the errors of earlier steps halve, so they sum to under 4e-11 */
        assert_true(fabs(t->p.x[b] - t->p.x[a] - 1 - e) < 1e-9);
        assert_true(fabs(t->p.x[a] + t->p.x[b] - 11.2 - 2 * n * u * d.params.implicit_dt) < 1e-9);
        /* nothing acts across the line: not a bit moved */
        assert_true(t->p.y[a] == 5 && t->p.z[a] == h && t->p.y[b] == 5 && t->p.z[b] == h);
    }
    /* the clock moved 8 steps */
    /* 8 additions of implicit_dt = 0.047 to the clock, each rounded by <=
       ulp(0.38) / 2 = 2.8e-17 (8 implicit_dt is exact): <= 2.2e-16 */
    assert_true(fabs(dem->time - 8 * d.params.implicit_dt) <= 3e-16);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* The desc of the held pairs below: open in x, A held (centre below h +
   0.25), overdamped with implicit steps of dt, residuals to 1e-10. */
static ibm_dem_desc implicit_held_pair_desc(double shear, double h, double k, double dt)
{
    ibm_dem_desc d = held_pair_desc(shear, h, k);
    d.bx = IBM_DEM_OPEN;
    d.params.implicit_dt = dt;
    d.params.qs_force_tol = 1e-10;
    return d;
}

/* Creates the dem of desc d and puts the held pair in t: A held at (5, 5,
   h), B bonded to it at (6.2, 5.3, h + 0.6), radius r, mass pi / 6, EPS
   mass 0 (A) and 1 (B), as in qs_pair. */
static ibm_dem *implicit_held_pair_start(const ibm_dem_desc *d, tpool *t, double h, double r)
{
    ibm_dem *dem = NULL;
    assert_int_equal(ibm_dem_create(d, &dem), IBM_OK);
    add_sphere(&t->p, 5, 5, h, r, PI / 6, 0);
    add_sphere(&t->p, 6.2, 5.3, h + 0.6, r, PI / 6, 1.0);
    return dem;
}

/* Backward Euler is L-stable: one step of 1e4 bond times lands on the
   equilibrium (the error is divided by 1 + k dt / zeta = 1e4 + 1). The held
   pair of quasi_static_pair_equilibrium (load 0.6 k d0): B at d = 1.6,
   level with A, in one step. */
static void test_implicit_huge_step(void **state)
{
    const double h = 5, r = 0.5, k = 100, zeta = 6 * PI * 1.0 * r, shear = 0.6 * k / (6 * PI * r * h);
    tpool *t = tpool_new(4);
    ibm_dem_desc d;
    ibm_dem *dem = NULL;
    ibm_dem_report rep;
    size_t b;
    (void)state;
    d = implicit_held_pair_desc(shear, h, k, 1e4 * zeta / k);   /* open in x: no periodic image to keep the step within */
    dem = implicit_held_pair_start(&d, t, h, r);
    assert_int_equal(ibm_dem_implicit_steps(dem, &t->p, 1, &rep), IBM_OK);
    assert_int_equal(rep.stop, IBM_DEM_CONVERGED);
    b = ibm_pool_find(&t->p, 2);
    print_message("implicit step of 1e4 bond times: B at (%.9f, %.9f, %.9f), %llu FIRE iterations\n", t->p.x[b], t->p.y[b], t->p.z[b],
                  (unsigned long long)rep.steps);
    /* what one step leaves of the start's offset is the anchors' stiffness
       zeta / dt = k / 1e4 = 0.01 over it plus the restoring one: along the
       bond 0.01 / 100 of about 0.4, across it 0.01 / (60 / 1.6 - 12) =
       3.9e-4 of 0.3 (y) and 0.6 (z), so 2.4e-4 at most (linearised; the
       residual bound adds 6e-9 / 25) */
    assert_true(fabs(t->p.x[b] - 6.6) < 1e-4 && fabs(t->p.y[b] - 5) < 3e-4 && fabs(t->p.z[b] - 5) < 3e-4);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* A bond loaded to 0.9 of its strength k d0 (A held, B downstream of it as
   in qs_pair) holds on the implicit path at steps of one bond time zeta / k:
   B settles at the equilibrium d = 1.9 with no event. (At steps of 10 bond
   times the iterates of one step can cross 2 d0 on the way and lose the
   bond: it held in a periodic box and broke in this open one. See IMPLICIT
   STEPS in ibm_dem.h.) */
static void test_implicit_bond_holds(void **state)
{
    const double h = 5, r = 0.5, k = 100, zeta = 6 * PI * 1.0 * r, shear = 0.9 * k / (6 * PI * r * h);
    tpool *t = tpool_new(4);
    ibm_dem_desc d;
    ibm_dem *dem = NULL;
    ibm_dem_report rep;
    events ev;
    size_t b;
    (void)state;
    memset(&ev, 0, sizeof ev);
    d = implicit_held_pair_desc(shear, h, k, zeta / k);
    d.on_detach = on_detach;
    d.user = &ev;
    dem = implicit_held_pair_start(&d, t, h, r);
    assert_int_equal(ibm_dem_implicit_steps(dem, &t->p, 400, &rep), IBM_OK);
    assert_int_equal(rep.stop, IBM_DEM_CONVERGED);
    b = ibm_pool_find(&t->p, 2);
    print_message("implicit bond at 0.9 k d0, dt = zeta / k: %d events, B at (%.9f, %.9f, %.9f), %llu FIRE iterations\n",
                  ev.n, t->p.x[b], t->p.y[b], t->p.z[b], (unsigned long long)rep.steps);
    assert_int_equal(ev.n, 0);
    assert_int_equal(t->p.count, 2);
    /* 400 bond times: the transient, slowest in the transverse direction
       (stiffness T / d = 90 / 1.9 - 6 pi mu r shear, 47 - 18), has decayed
       below 1e-8 */
    assert_true(fabs(t->p.x[b] - 6.9) < 1e-8 && fabs(t->p.y[b] - 5) < 1e-8 && fabs(t->p.z[b] - 5) < 1e-8);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* A free sphere in shear moves with the flow: x_{n+1} = x_n + u dt exactly,
   across the periodic x boundary (the anchor is compared by minimum image). */
static void test_implicit_free_sphere_wraps(void **state)
{
    const double z = 3, shear = 0.1, dt = 1.0;   /* u dt = 0.3 */
    tpool *t = tpool_new(4);
    ibm_dem_desc d = reduced_desc(4, 20, 20);
    ibm_dem *dem = NULL;
    ibm_dem_report rep;
    (void)state;
    d.params.mu = 1.0;
    d.params.shear_rate = shear;
    d.params.overdamped = true;
    d.params.dt = 1.0;
    d.params.implicit_dt = dt;
    d.params.qs_force_tol = 1e-10;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 19.9, 5, z, 0.5, PI / 6, 0);
    assert_int_equal(ibm_dem_implicit_steps(dem, &t->p, 3, &rep), IBM_OK);
    assert_int_equal(rep.stop, IBM_DEM_CONVERGED);
    print_message("implicit free sphere: x %.12f (expected 0.8), vx %.12f (expected 0.3)\n", t->p.x[0], t->p.vx[0]);
    /* the residual is below 1e-10 zeta u, so each step is within 1e-10 u dt */
    assert_true(fabs(t->p.x[0] - 0.8) < 1e-9);
    assert_true(t->p.y[0] == 5 && t->p.z[0] == z);
    assert_true(fabs(t->p.vx[0] - shear * z) < 1e-9);   /* the final state's velocity: u + F / zeta, F = 0 */
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* A bonded cluster (EPS bonds, no contacts at the start) held at one agent
   and sheared: backward Euler converges to the overdamped path at first
   order. Reference: explicit overdamped steps at their stability bound,
   over 100 times smaller than the implicit steps. */
static double implicit_cluster_run(double implicit_dt, double T, double out[][3], int nag)
{
    const double r = 0.5, shear = 0.2;   /* the chain's drag, 240 x shear, stays under half the anchor bond's strength k d0 = 100 */
    tpool *t = tpool_new(16);
    ibm_dem_desc d = reduced_desc(16, 20, 20);
    ibm_dem *dem = NULL;
    unsigned long long state = 12345;
    double iters = 0;
    int i;
    d.params.k_eps = 100;
    d.params.mu = 1.0;
    d.params.shear_rate = shear;
    d.params.overdamped = true;
    d.params.dt = 1.0;
    d.params.gamma_n = 0;
    d.params.anchor_height = 2.0;   /* the first agent (z = 1.5) is held */
    d.params.implicit_dt = implicit_dt > 0 ? implicit_dt : 0;
    d.params.qs_force_tol = 1e-9;
    d.params.od_safety = 0.01;      /* the explicit reference: steps of 1/100 of the stability bound */
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 5, 5, 1.5, r, PI / 6, 0.5);
    for (i = 1; i < nag; i++) {
        /* a chain up and downstream, 1.25 apart, jittered by up to 0.05 */
        double jx, jy;
        state = state * 6364136223846793005ULL + 1442695040888963407ULL; jx = (double)(state >> 11) / 9007199254740992.0 - 0.5;
        state = state * 6364136223846793005ULL + 1442695040888963407ULL; jy = (double)(state >> 11) / 9007199254740992.0 - 0.5;
        add_sphere(&t->p, 5 + 0.6 * i + 0.1 * jx, 5 + 0.1 * jy, 1.5 + 1.1 * i, r, PI / 6, 0.5);
    }
    if (implicit_dt > 0) {
        ibm_dem_report rep;
        assert_int_equal(ibm_dem_implicit_steps(dem, &t->p, (uint64_t)llround(T / implicit_dt), &rep), IBM_OK);
        assert_int_equal(rep.stop, IBM_DEM_CONVERGED);
        iters = (double)rep.steps;
    } else {
        while (dem->time < T - 1e-12) {
            uint64_t nstep = (uint64_t)ceil((T - dem->time) / dem->dt_step - 1e-9);
            if (nstep > 64) nstep = nstep / 2;
            assert_int_equal(ibm_dem_steps(dem, &t->p, nstep ? nstep : 1, NULL), IBM_OK);
        }
        iters = (double)dem->steps_total;
    }
    for (i = 0; i < nag; i++) {
        size_t k = ibm_pool_find(&t->p, (uint64_t)(i + 1));
        out[i][0] = t->p.x[k]; out[i][1] = t->p.y[k]; out[i][2] = t->p.z[k];
    }
    ibm_dem_destroy(dem);
    tpool_free(t);
    return iters;
}

static void test_implicit_converges_first_order(void **state)
{
    enum { NAG = 6 };
    const double T = 0.8;
    double ref[NAG][3], a[NAG][3], b[NAG][3], ea = 0, eb = 0, its_a, its_b, its_ref;
    int i, c;
    (void)state;
    its_ref = implicit_cluster_run(0, T, ref, NAG);
    its_a = implicit_cluster_run(0.04, T, a, NAG);
    its_b = implicit_cluster_run(0.02, T, b, NAG);
    for (i = 0; i < NAG; i++)
        for (c = 0; c < 3; c++) {
            if (fabs(a[i][c] - ref[i][c]) > ea) ea = fabs(a[i][c] - ref[i][c]);
            if (fabs(b[i][c] - ref[i][c]) > eb) eb = fabs(b[i][c] - ref[i][c]);
        }
    print_message("implicit cluster to t = %g: max error %.3e at dt 0.04 (%g FIRE iterations), %.3e at 0.02 (%g); "
                  "explicit reference %g steps; top agent moved %.3f\n", T, ea, its_a, eb, its_b, its_ref, ref[NAG - 1][0] - 5 - 0.6 * (NAG - 1));
    /* first order: halving dt halves the error; the O(dt^2) term and the
       explicit reference's own O(dt_explicit) error (dt_explicit < dt / 100)
       move the ratio by a few per cent, not to 0.4 or 0.6 */
    assert_true(eb < ea);
    assert_true(eb / ea > 0.4 && eb / ea < 0.6);
}

static void test_implicit_bad_params(void **state)
{
    ibm_dem_desc d = reduced_desc(4, 20, 20);
    ibm_dem *dem = NULL;
    ibm_dem_params p;
    tpool *t = tpool_new(4);
    (void)state;
    d.params.mu = 1.0;
    d.params.implicit_dt = -1;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_ERR_INVALID);
    d.params.implicit_dt = 0.1;   /* without the overdamped integrator */
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_ERR_INVALID);
    d.params.overdamped = true;
    d.params.mu = 0;              /* without drag */
    d.params.viscous = 1;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_ERR_INVALID);
    /* a dem created without implicit steps has no anchors: refused, the state kept */
    d.params.implicit_dt = 0;
    d.params.mu = 1.0;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 5, 5, 3, 0.5, PI / 6, 0);
    assert_int_equal(ibm_dem_implicit_steps(dem, &t->p, 1, NULL), IBM_ERR_INVALID);
    assert_true(t->p.x[0] == 5 && dem->time == 0);
    p = dem->p;
    p.implicit_dt = 0.1;
    assert_int_equal(ibm_dem_set_params(dem, &p), IBM_ERR_INVALID);
    assert_true(dem->p.implicit_dt == 0);
    ibm_dem_destroy(dem);
    /* a step that carries an agent more than lx / 4 (u dt = 0.3 x 3 x 10 =
       9 > 20 / 4) in the periodic box: refused, nothing moved */
    d.params.implicit_dt = 10;
    d.params.shear_rate = 0.3;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    assert_int_equal(ibm_dem_implicit_steps(dem, &t->p, 1, NULL), IBM_ERR_INVALID);
    assert_true(t->p.x[0] == 5 && t->p.z[0] == 3 && dem->time == 0);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* ---- clusters and detachment -------------------------------------------------------- */

static void test_clusters_constructed(void **state)
{
    tpool *t = tpool_new(16);
    ibm_dem_desc d = reduced_desc(16, 20, 20);
    ibm_dem *dem = NULL;
    uint32_t comp[16];
    unsigned char att[16];
    size_t nc = 0, i;
    (void)state;
    d.params.link_slack = 0.01;
    d.params.sort_every = 0;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    /* a column of 3 touching spheres on the wall */
    add_sphere(&t->p, 5, 5, 0.5, 0.5, 1, 0);
    add_sphere(&t->p, 5, 5, 1.49, 0.5, 1, 0);
    add_sphere(&t->p, 5, 5, 2.48, 0.5, 1, 0);
    /* a floating pair */
    add_sphere(&t->p, 10, 10, 5, 0.5, 1, 0);
    add_sphere(&t->p, 10.99, 10, 5, 0.5, 1, 0);
    /* a floating single, and a pair across the periodic boundary in x */
    add_sphere(&t->p, 15, 15, 8, 0.5, 1, 0);
    add_sphere(&t->p, 0.2, 2, 4, 0.5, 1, 0);
    add_sphere(&t->p, 19.4, 2, 4, 0.5, 1, 0);
    assert_int_equal(ibm_dem_clusters(dem, &t->p, comp, att, &nc), IBM_OK);
    assert_int_equal(nc, 4);
    assert_true(comp[0] == comp[1] && comp[1] == comp[2]);
    assert_true(comp[3] == comp[4] && comp[3] != comp[0]);
    assert_true(comp[5] != comp[3] && comp[5] != comp[0]);
    assert_true(comp[6] == comp[7] && comp[6] != comp[5]);
    for (i = 0; i < 3; i++) assert_true(att[i]);
    for (i = 3; i < 8; i++) assert_false(att[i]);
    /* an EPS bridge: carriers 1.5 d0 apart are linked when k_eps > 0 */
    t->p.eps_mass[3] = t->p.eps_mass[4] = 0.01;
    t->p.x[4] = 11.5;
    d.params.k_eps = 1.0;
    assert_int_equal(ibm_dem_set_params(dem, &d.params), IBM_OK);
    assert_int_equal(ibm_dem_clusters(dem, &t->p, comp, att, &nc), IBM_OK);
    assert_int_equal(nc, 4);
    assert_true(comp[3] == comp[4]);
    t->p.x[4] = 12.1;   /* beyond 2 d0 */
    assert_int_equal(ibm_dem_clusters(dem, &t->p, comp, att, &nc), IBM_OK);
    assert_int_equal(nc, 5);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* The components a call computes at its end from the packed state (slots,
   ibm__dem_components_packed) against those of the pool's arrays
   (ibm__dem_components, the code of ibm_dem_clusters), on sparse random
   packings: contacts, EPS bonds (2 d0), periodic images, the substratum with
   and without wall adhesion. Both must give every agent the same root (its
   component's smallest pool index) and the wall node the same root. */
static void test_components_packed(void **state)
{
    const size_t n = 400;
    int seed;
    (void)state;
    /* seeds 12..23 repeat 0..11 with the link test one entry at a time
       (simd 2) where the CPU would take the eight-lane one (simd 3) */
    for (seed = 0; seed < 24; seed++) {
        tpool *t = tpool_new(n);
        ibm_dem_desc d = reduced_desc(n, 16, 16);
        ibm_dem *dem = NULL;
        events ev;
        uint64_t s = 4242 + (uint64_t)(seed % 12);
        uint32_t *packed = (uint32_t *)malloc((n + 1) * sizeof(uint32_t));
        size_t i, roots = 0, attached = 0;
        memset(&ev, 0, sizeof ev);
        d.params.kn = 0;   /* nothing moves: both see the same state */
        d.params.gamma_n = 0;
        d.params.k_eps = 1.0;
        d.params.link_slack = 0.01;
        d.params.wall_adhesion = seed % 2 == 0;
        d.on_detach = on_detach;   /* detecting: the call computes components */
        d.user = &ev;
        assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
        if (seed >= 12 && dem->simd > 2) dem->simd = 2;
        for (i = 0; i < n; i++) {
            /* about one agent per 10 um^3 at radii 0.3-0.5: many small clusters */
            const double r = 0.3 + 0.2 * uni(&s);
            double x = 16 * uni(&s), y = 16 * uni(&s), z = r + 15 * uni(&s) * uni(&s);
            if (i % 40 == 0) x = 16 * (1 - 1e-12);   /* on the periodic face */
            add_sphere(&t->p, x, y, z, r, PI / 6 * 8 * r * r * r, uni(&s) < 0.5 ? 0.05 : 0);
        }
        assert_int_equal(ibm_dem_steps(dem, &t->p, 1, NULL), IBM_OK);
        memcpy(packed, dem->uf, (n + 1) * sizeof(uint32_t));
        /* the EPS bonds move the agents a little: one on the periodic face
           that crossed it was wrapped at the call's end, which drops the
           list (its image codes were for the unwrapped position), so a
           fresh one here for the pool's arrays */
        assert_int_equal(ibm__dem_fresh_list(dem, &t->p), IBM_OK);
        ibm__dem_components(dem, &t->p);   /* the pool's arrays and the list in pool indices */
        for (i = 0; i <= n; i++) {
            const uint32_t want = ibm__dem_find(dem->uf, (uint32_t)i);
            assert_int_equal(ibm__dem_find(packed, (uint32_t)i), want);
            roots += i < n && want == i;
            attached += i < n && want == ibm__dem_find(dem->uf, (uint32_t)n);
        }
        /* the comparison saw many components and an attached set */
        assert_true(roots > 20 && attached > 10 && attached < n);
        free(packed);
        ibm_dem_destroy(dem);
        tpool_free(t);
    }
}

/* A call that takes no step still records which agents are detached. A
   sits on the substratum; F and G float well above it (never attached):
   a relax call with nothing to relax (no overlap) takes no step, and F
   and G must be recorded as detached then, as a call with steps would
   record them. F is then put just above A, within the link's slack (d =
   1.005 R: linked, no force), and G 0.4 R into F's side: the next call
   pushes F off A sideways (beyond 1.01 R), and since both were detached
   before the call, their leaving is no new event. A copy that skipped the
   record in the call without steps reports it as a detachment of 2. */
static void test_detached_record_without_steps(void **state)
{
    tpool *t = tpool_new(4);
    ibm_dem_desc d = reduced_desc(4, 10, 10);
    ibm_dem *dem = NULL;
    ibm_dem_report rep;
    events ev;
    size_t a, f, g;
    (void)state;
    memset(&ev, 0, sizeof ev);
    d.params.overdamped = true;
    d.params.viscous = 5;
    d.params.gamma_n = 0;
    d.params.dt = 1.0;
    d.params.k_eps = 0;
    d.params.link_slack = 0.01;
    d.on_detach = on_detach;
    d.user = &ev;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 5, 5, 0.5, 0.5, PI / 6, 0);   /* A, on the substratum */
    add_sphere(&t->p, 5, 5, 3.5, 0.5, PI / 6, 0);   /* F */
    add_sphere(&t->p, 7, 5, 3.5, 0.5, PI / 6, 0);   /* G */
    assert_int_equal(ibm_dem_relax(dem, &t->p, &rep), IBM_OK);
    assert_int_equal(rep.steps, 0);
    assert_int_equal(ev.n, 0);
    f = ibm_pool_find(&t->p, 2); g = ibm_pool_find(&t->p, 3);
    t->p.z[f] = 1.505; t->p.x[f] = 5;
    t->p.z[g] = 1.505; t->p.x[g] = 5.6;
    assert_int_equal(ibm_dem_relax(dem, &t->p, &rep), IBM_OK);
    assert_true(rep.steps > 0);
    a = ibm_pool_find(&t->p, 1); f = ibm_pool_find(&t->p, 2);
    {
        const double dx = t->p.x[f] - t->p.x[a], dz = t->p.z[f] - t->p.z[a];
        assert_true(dx * dx + dz * dz > 1.01 * 1.01);   /* F is no longer linked to A */
    }
    assert_int_equal(ev.n, 0);
    assert_int_equal(dem->n_detached_ids, 2);   /* F and G; A stays attached */
    ibm_dem_destroy(dem);
    tpool_free(t);
}

static void test_detachment_and_open_boundary(void **state)
{
    /* A on the wall, B on A, C on B. B and C fly off upwards together: one
       event of 2 agents whose last link is the contact B-A. Then the pair
       drifts out through the open x boundary and is removed. */
    tpool *t = tpool_new(8);
    ibm_dem_desc d = reduced_desc(8, 10, 10);
    ibm_dem *dem = NULL;
    events ev;
    int k;
    (void)state;
    memset(&ev, 0, sizeof ev);
    d.bx = IBM_DEM_OPEN;
    d.params.kn = 0;             /* kinematics only */
    d.params.link_slack = 0.01;
    d.params.cluster_every = 1;
    d.on_detach = on_detach;
    d.on_leave = on_leave;
    d.user = &ev;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 5, 5, 0.5, 0.5, PI / 6, 0);
    add_sphere(&t->p, 5, 5, 1.5, 0.5, PI / 6, 0);
    add_sphere(&t->p, 5, 5, 2.5, 0.5, PI / 6, 0);
    t->p.vz[1] = t->p.vz[2] = 1.0;
    assert_int_equal(ibm_dem_steps(dem, &t->p, 20, NULL), IBM_OK);
    assert_int_equal(ev.n, 1);
    assert_int_equal(ev.last.agents, 2);
    assert_int_equal(ev.last.id, 2);
    assert_int_equal(ev.last.last_link, IBM_DEM_LINK_CONTACT);
    assert_true(ev.last.link_a == 2 && ev.last.link_b == 1);
    /* the volume: 4/3 pi r r r per agent, r = 0.5 (its products exact): 2
       roundings, the same as the expectation's (scaled by 2, exact), so equal
       bits; 4 eps relative allows another order of the factors (<= 8 u) */
    assert_true(fabs(ev.last.volume - 2 * 4.0 / 3.0 * PI * 0.125) <= 4 * DBL_EPSILON * (2 * 4.0 / 3.0 * PI * 0.125));
    /* the biomass: PI / 6 + PI / 6 (eps_mass 0) = 2 (PI / 6), and doubling is
       exact, as is 2 PI: equal to (2 PI) / 6 to the bit */
    assert_true(ev.last.biomass == 2 * PI / 6);
    /* the event is at the first step after which B-A is beyond 1.01 d0:
       B moves up 7e-4 per step relative to A, so step ceil(0.01 / 7e-4) = 15 */
    /* 15 additions of dt to the clock, each rounded by <= ulp(0.0105) / 2 =
       8.7e-19, the expectation once more: <= 1.4e-17 */
    assert_true(fabs(ev.last.time - 15 * 7e-4) <= 2e-17);
    /* now push the pair along x: 5 + 50 * 7e-4 per step leaves [0, 10) after 143 steps */
    t->p.vx[ibm_pool_find(&t->p, 2)] = t->p.vx[ibm_pool_find(&t->p, 3)] = 50.0;
    for (k = 0; k < 20 && t->p.count > 1; k++) assert_int_equal(ibm_dem_steps(dem, &t->p, 10, NULL), IBM_OK);
    assert_int_equal(t->p.count, 1);
    assert_int_equal(ev.left, 2);
    assert_int_equal(t->p.id[0], 1);
    assert_int_equal(ev.n, 1);   /* leaving is not another detachment */
    ibm_dem_destroy(dem);
    /* removal at once */
    memset(&ev, 0, sizeof ev);
    d.params.remove_detached = true;
    d.bx = IBM_DEM_PERIODIC;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 5, 5, 1.5, 0.5, PI / 6, 0);
    add_sphere(&t->p, 5, 5, 2.5, 0.5, PI / 6, 0);
    t->p.vz[1] = t->p.vz[2] = 1.0;
    assert_int_equal(ibm_dem_steps(dem, &t->p, 20, NULL), IBM_OK);
    assert_int_equal(ev.n, 1);
    assert_true(ev.last.removed);
    assert_int_equal(t->p.count, 1);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* ---- guards and errors ----------------------------------------------------------------- */

static void test_dt_guard_and_bad_params(void **state)
{
    tpool *t = tpool_new(4);
    ibm_dem_desc d = reduced_desc(4, 10, 10);
    ibm_dem *dem = NULL;
    ibm_dem_params q;
    logbuf lb;
    double tc = ibm_dem_contact_time(2000, 50, PI / 12), x0;
    char want[64];
    int k;
    (void)state;
    memset(&lb, 0, sizeof lb);
    d.logger.fn = log_keep;
    d.logger.user = &lb;
    /* tc of the LAMMPS scene (gran/hooke kn 2000, gamma_n 50, two spheres
       of mass pi / 6: m_eff = pi / 12): the damped oscillator
       m_eff delta'' = -kn delta - m_eff gamma_n delta' is in contact for half
       a period, tc = pi / sqrt(kn / m_eff - gamma_n^2 / 4) = 0.03751055.
       Round-off: each side is 6 roundings (u = 1.1e-16) with the
       subtraction's condition 7639 / 7014 = 1.09, so under 8 u each and
       1.8e-15 apart; asserted at 4e-15 relative. The value printed for the
       bench (../shared/bench-lammps/README.md, 0.0375106) agrees to its 6
       digits (half a unit of the last: 5e-8). */
    {
        const double tc_formula = PI / sqrt(2000 / (PI / 12) - 50.0 * 50.0 / 4);
        assert_true(fabs(tc - tc_formula) <= 4e-15 * tc_formula);
        assert_true(fabs(tc - 0.0375106) <= 5e-8);
    }
    d.params.dt = 0.11 * tc;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 5, 5, 0.45, 0.5, PI / 6, 0);
    add_sphere(&t->p, 5, 5, 1.4, 0.5, PI / 6, 0);
    x0 = t->p.z[1];
    assert_int_equal(ibm_dem_steps(dem, &t->p, 10, NULL), IBM_ERR_UNSTABLE);
    assert_true(t->p.z[1] == x0 && t->p.vz[1] == 0);
    ibm_format(want, sizeof want, "%g", tc / 10);
    assert_non_null(strstr(lb.last, want));
    ibm_format(want, sizeof want, "%g", d.params.dt);
    assert_non_null(strstr(lb.last, want));
    /* damping (or a displacement cap) lifts the guard */
    q = dem->p;
    q.viscous = 1.0;
    assert_int_equal(ibm_dem_set_params(dem, &q), IBM_OK);
    assert_int_equal(ibm_dem_steps(dem, &t->p, 10, NULL), IBM_OK);
    /* bad parameters: refused, named, nothing changed */
    q = dem->p;
    q.kn = -1;
    assert_int_equal(ibm_dem_set_params(dem, &q), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "kn"));
    assert_true(dem->p.kn == 2000);
    q = dem->p;
    q.skin = 0;
    assert_int_equal(ibm_dem_set_params(dem, &q), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "skin"));
    q = dem->p;
    q.link_slack = 2;
    assert_int_equal(ibm_dem_set_params(dem, &q), IBM_ERR_INVALID);
    ibm_dem_destroy(dem);
    /* a dt far above the hard limit of velocity Verlet with a whisper of
       damping (which lifts the tc / 10 guard): refused before any step,
       naming the limit 2 sqrt(m_eff / kn) = 2 sqrt((pi / 12) / 2000) =
       0.0228823 s (the sphere's mass is pi / 6); nothing moved */
    {
        ibm_dem_desc d2 = reduced_desc(4, 10, 10);
        ibm_dem *dem2 = NULL;
        size_t i;
        ibm_result r = IBM_OK;
        d2.top_wall = 1.0;
        d2.params.viscous = 1e-12;
        d2.params.dt = 20 * tc;
        d2.logger = d.logger;
        assert_int_equal(ibm_dem_create(&d2, &dem2), IBM_OK);
        t->p.count = 0;
        i = add_sphere(&t->p, 5, 5, 0.3, 0.5, PI / 6, 0);
        t->p.vz[i] = 1.0;
        assert_int_equal(ibm_dem_steps(dem2, &t->p, 100, NULL), IBM_ERR_UNSTABLE);
        assert_true(t->p.z[i] == 0.3 && t->p.vz[i] == 1.0);
        assert_non_null(strstr(lb.last, "2 sqrt(m_eff / kn) = 0.0228823 s"));
        assert_non_null(strstr(lb.last, "whatever the drag"));
        /* an EPS bond: two EPS particles (m_eps / m = 1) at k_eps 1e4 1/s^2
           have omega = 2 sqrt(k_eps) = 200 1/s: limit 1 / sqrt(1e4) = 0.01 s,
           refused at dt 0.015 s (the contacts' limit 0.0229 s is above it) */
        q = dem2->p;
        q.dt = 0.015;
        q.k_eps = 1e4;
        assert_int_equal(ibm_dem_set_params(dem2, &q), IBM_OK);
        t->p.group[i] = dem2->eps_group;
        assert_int_equal(ibm_dem_steps(dem2, &t->p, 1, NULL), IBM_ERR_UNSTABLE);
        assert_non_null(strstr(lb.last, "1 / sqrt(k_eps m_eps / m) = 0.01 s"));
        t->p.group[i] = 0;
        q.k_eps = 0;
        q.dt = 20 * tc;
        /* the guard is for Hookean contacts; a Hertzian one (stiffness kn
           sqrt(delta R_eff), 447 N/m here) at the same dt blows up: the run
           stops with IBM_ERR_NOT_FINITE instead of running on with NaN */
        q.hertz = true;
        assert_int_equal(ibm_dem_set_params(dem2, &q), IBM_OK);
        for (k = 0; k < 100 && r == IBM_OK; k++) r = ibm_dem_steps(dem2, &t->p, 100, NULL);
        assert_int_equal(r, IBM_ERR_NOT_FINITE);
        assert_non_null(strstr(lb.last, "NaN"));
        ibm_dem_destroy(dem2);
        t->p.count = 0;
        add_sphere(&t->p, 5, 5, 0.45, 0.5, PI / 6, 0);
        add_sphere(&t->p, 5, 5, 1.4, 0.5, PI / 6, 0);
    }
    /* a periodic box shorter than 3 cells */
    d.lx = 2.0;
    d.params.viscous = 1.0;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    assert_int_equal(ibm_dem_steps(dem, &t->p, 1, NULL), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "3 cells"));
    ibm_dem_destroy(dem);
    /* a bad desc */
    d.lx = -1;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "lx"));
    tpool_free(t);
}

/* NaN or Inf in the pool a call is given: refused before any step, naming
   the agent and the quantity; nothing moved. */
static void test_not_finite_input_named(void **state)
{
    static const char *const name[9] = { "x", "y", "z", "vx", "vy", "vz", "outer_radius", "mass", "eps_mass" };
    static const double bad[2] = { NAN, INFINITY };
    tpool *t = tpool_new(4);
    ibm_dem_desc d = reduced_desc(4, 10, 10);
    ibm_dem *dem = NULL;
    logbuf lb;
    int q, b;
    (void)state;
    memset(&lb, 0, sizeof lb);
    d.logger.fn = log_keep;
    d.logger.user = &lb;
    d.params.viscous = 1.0;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    add_sphere(&t->p, 5, 5, 0.45, 0.5, PI / 6, 0);
    add_sphere(&t->p, 5, 5, 1.4, 0.5, PI / 6, 0);
    for (q = 0; q < 9; q++)
        for (b = 0; b < 2; b++) {
            ibm_real *arr[9];
            ibm_real keep, z0 = t->p.z[0];
            char want[96];
            arr[0] = t->p.x; arr[1] = t->p.y; arr[2] = t->p.z; arr[3] = t->p.vx; arr[4] = t->p.vy; arr[5] = t->p.vz;
            arr[6] = t->p.outer_radius; arr[7] = t->p.mass; arr[8] = t->p.eps_mass;
            keep = arr[q][1];
            arr[q][1] = bad[b];
            assert_int_equal(ibm_dem_steps(dem, &t->p, 5, NULL), IBM_ERR_NOT_FINITE);
            ibm_format(want, sizeof want, "dem: agent %llu has %s = %s, not finite", (unsigned long long)t->p.id[1], name[q],
                       b ? "inf" : "nan");
            if (!strstr(lb.last, want)) fail_msg("want \"%s\" in \"%s\"", want, lb.last);
            assert_true(t->p.z[0] == z0);   /* nothing moved */
            arr[q][1] = keep;
        }
    assert_int_equal(ibm_dem_steps(dem, &t->p, 5, NULL), IBM_OK);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* ---- the scheduler phase with the paper's parameters ------------------------------- */

static void test_phase_in_world(void **state)
{
    ibm_world_desc wd = ibm_world_default_desc();
    ibm_world *w = NULL;
    ibm_dem *dem = NULL;
    ibm_dem_desc dd;
    ibm_dem_params q = ibm_dem_default_params();
    size_t i;
    (void)state;
    /* Table 1 values in the defaults */
    assert_true(q.kn == 1e-4 && q.gamma_n == 1e-5 && q.k_eps == 5e9 && q.mu == 1e-3);
    wd.capacity = 64;
    assert_int_equal(ibm_world_create(&wd, &w), IBM_OK);
    /* four 1 um cells squeezed into a row 0.7 um apart on the substratum */
    for (i = 0; i < 4; i++) assert_int_equal(ibm_world_add_agent(w, IBM_HET, (40 + 0.7 * (double)i) * 1e-6, 20e-6, 0.5e-6, 0, NULL), IBM_OK);
    dd = ibm_dem_desc_for_world(w);
    assert_int_equal(ibm_dem_create(&dd, &dem), IBM_OK);
    assert_int_equal(ibm_world_add_phase(w, "mechanics", ibm_dem_phase, dem, 1, 20), IBM_OK);
    assert_int_equal(ibm_world_step(w), IBM_OK);
    /* relaxed: every contact adds kn delta d > 0 to the virial 3 V P, so
       each overlap is below 3 V P_tol / (kn d) (about 20 nm for 1 Pa) */
    {
        double V = 0, dmax;
        for (i = 0; i < 4; i++) V += 4.0 / 3.0 * PI * pow(w->pool.outer_radius[i], 3);
        dmax = 3 * V * q.pressure_tol / (q.kn * 1e-6);
        for (i = 0; i + 1 < 4; i++) {
            size_t a = ibm_pool_find(&w->pool, (uint64_t)(i + 1)), b = ibm_pool_find(&w->pool, (uint64_t)(i + 2));
            assert_true(fabs(w->pool.x[b] - w->pool.x[a]) > 1e-6 - dmax);
        }
        /* and they did move: from 0.7 um apart */
        assert_true(fabs(w->pool.x[ibm_pool_find(&w->pool, 2)] - w->pool.x[ibm_pool_find(&w->pool, 1)]) > 0.9e-6);
    }
    assert_true(fabs(ibm_dem_pressure(dem)) < q.pressure_tol);
    ibm_dem_destroy(dem);
    ibm_world_destroy(w);
}

/* ---- snapshots --------------------------------------------------------------------- */

/* world + dem saved together, loaded into a fresh pair */
static unsigned char *save_pair(ibm_world *w, ibm_dem *dem, size_t *n)
{
    ibm_snap_fn fns[2] = { ibm_world_snapshot, ibm_dem_snapshot };
    void *objs[2];
    unsigned char *buf;
    objs[0] = w; objs[1] = dem;
    *n = ibm_snapshot_size(fns, objs, 2);
    buf = (unsigned char *)malloc(*n);
    assert_non_null(buf);
    assert_int_equal(ibm_snapshot_save(fns, objs, 2, buf, *n, n, NULL), IBM_OK);
    return buf;
}

static ibm_result load_pair(ibm_world *w, ibm_dem *dem, const unsigned char *buf, size_t n, const ibm_logger *log)
{
    ibm_snap_fn fns[2] = { ibm_world_snapshot, ibm_dem_snapshot };
    void *objs[2];
    objs[0] = w; objs[1] = dem;
    return ibm_snapshot_load(fns, objs, 2, buf, n, log);
}

static void assert_same_dem(const ibm_dem *a, const ibm_dem *b)
{
    assert_true(a->time == b->time);
    assert_true(a->steps_total == b->steps_total);
    assert_true(a->list_builds_total == b->list_builds_total);
    assert_true(a->detachments_total == b->detachments_total);
    assert_true(a->n_detached_ids == b->n_detached_ids);
    {
        size_t k;
        for (k = 0; k < a->n_detached_ids; k++) assert_true(a->detached_ids[k] == b->detached_ids[k]);
    }
    assert_true(ibm_dem_pressure(a) == ibm_dem_pressure(b));
    assert_true(ibm_dem_contacts_per_agent(a) == ibm_dem_contacts_per_agent(b));
}

static void assert_same_pool(const ibm_pool *a, const ibm_pool *b)
{
    size_t n = a->count * sizeof(double);
    assert_int_equal(a->count, b->count);
    assert_memory_equal(a->id, b->id, a->count * sizeof(uint64_t));
    assert_memory_equal(a->x, b->x, n); assert_memory_equal(a->y, b->y, n); assert_memory_equal(a->z, b->z, n);
    assert_memory_equal(a->vx, b->vx, n); assert_memory_equal(a->vy, b->vy, n); assert_memory_equal(a->vz, b->vz, n);
    assert_memory_equal(a->fx, b->fx, n); assert_memory_equal(a->fy, b->fy, n); assert_memory_equal(a->fz, b->fz, n);
    assert_memory_equal(a->mass, b->mass, n); assert_memory_equal(a->eps_mass, b->eps_mass, n);
    assert_memory_equal(a->outer_radius, b->outer_radius, n);
}

/* The paper's colony, biology then mechanics under shear with detection:
   2N steps in one go against N steps, save, load into a fresh world and dem,
   N steps: the same bits (pool, dem counters, the events). */
typedef struct colony { ibm_world *w; ibm_dem *dem; events ev; } colony;

static void colony_make(colony *c, int seeded, bool overdamped)
{
    ibm_world_desc wd = ibm_world_default_desc();
    ibm_dem_desc dd;
    size_t i;
    ibm_real S[1] = { 1e-4 };
    memset(c, 0, sizeof *c);
    wd.capacity = 4096;
    wd.seed = 5;
    assert_int_equal(ibm_world_create(&wd, &c->w), IBM_OK);
    if (seeded)
        for (i = 0; i < 12; i++)
            assert_int_equal(ibm_world_add_agent(c->w, IBM_HET, (20 + 5.0 * (double)i) * 1e-6, 20e-6, 0.5e-6, 0, NULL), IBM_OK);
    ibm_pool_fill_conc(&c->w->pool, S);
    dd = ibm_dem_desc_for_world(c->w);
    dd.params.shear_rate = 0.5;
    dd.params.cluster_every = 50;
    dd.params.sort_every = 3;
    dd.params.overdamped = overdamped;
    /* overdamped steps are short (the stability bound of stiff EPS bonds):
       a cap keeps the test quick; relaxations that stop at it are as
       deterministic as converged ones */
    if (overdamped) dd.params.max_steps = 500;
    dd.on_detach = on_detach;
    dd.user = &c->ev;
    assert_int_equal(ibm_dem_create(&dd, &c->dem), IBM_OK);
    assert_int_equal(ibm_world_add_phase(c->w, "biology", ibm_bio_phase, NULL, 1, 0), IBM_OK);
    assert_int_equal(ibm_world_add_phase(c->w, "mechanics", ibm_dem_phase, c->dem, 1, 20), IBM_OK);
}

static void colony_steps(colony *c, int n)
{
    int k;
    for (k = 0; k < n; k++) assert_int_equal(ibm_world_step(c->w), IBM_OK);
}

static void colony_free(colony *c)
{
    ibm_dem_destroy(c->dem);
    ibm_world_destroy(c->w);
}

static void snapshot_round_trip(bool overdamped)
{
    colony a, b, fresh;
    unsigned char *buf;
    size_t n;
    colony_make(&a, 1, overdamped);
    colony_make(&b, 1, overdamped);
    colony_steps(&a, 24);
    colony_steps(&b, 12);
    buf = save_pair(b.w, b.dem, &n);
    colony_make(&fresh, 0, overdamped);
    assert_int_equal(load_pair(fresh.w, fresh.dem, buf, n, NULL), IBM_OK);
    assert_same_dem(b.dem, fresh.dem);
    fresh.ev = b.ev;                       /* the events so far were b's */
    colony_steps(&fresh, 12);
    assert_true(a.dem->steps_total > 24);  /* the mechanics did relax */
    assert_true(a.w->total.divisions > 0); /* and the pool changed under it */
    assert_same_pool(&a.w->pool, &fresh.w->pool);
    assert_same_dem(a.dem, fresh.dem);
    assert_true(a.dem->dt_step == fresh.dem->dt_step); /* the overdamped step of the last list build */
    assert_true(a.dem->dt_bound == fresh.dem->dt_bound);
    assert_int_equal(a.ev.n, fresh.ev.n);
    free(buf);
    colony_free(&a); colony_free(&b); colony_free(&fresh);
}

static void test_snapshot_round_trip_world_and_dem(void **state)
{
    (void)state;
    snapshot_round_trip(false);
}

/* The same with the overdamped integrator (the runner's default): its step is
   recomputed from the stability bound at each list build, and every call
   starts with a build, so nothing of it needs to be in the snapshot - this
   checks that claim bit for bit. */
static void test_snapshot_round_trip_overdamped(void **state)
{
    (void)state;
    snapshot_round_trip(true);
}

/* The detached-id set carries over: B and C leave A (one event); then, as
   growth would, they are put back on A, moving away again. The dem knows them
   as detached (the attachment baseline of the next call), so that is no new
   event, in the dem that never stopped and in the one loaded from a
   snapshot; a dem that lost the set reports a second. */
static void detach_scene(ibm_world **w, ibm_dem **dem, events *ev)
{
    ibm_world_desc wd = ibm_world_default_desc();
    ibm_dem_desc d = reduced_desc(8, 10, 10);
    wd.capacity = 8;
    assert_int_equal(ibm_world_create(&wd, w), IBM_OK);
    d.params.kn = 0;             /* kinematics only, as test_detachment_and_open_boundary */
    d.params.link_slack = 0.01;
    d.params.cluster_every = 0;  /* checks at the end of each call: the baseline decides */
    d.on_detach = on_detach;
    d.user = ev;
    assert_int_equal(ibm_dem_create(&d, dem), IBM_OK);
}

static void put_back(ibm_pool *p)
{
    size_t b = ibm_pool_find(p, 2), c = ibm_pool_find(p, 3);
    p->z[b] = 1.5; p->z[c] = 2.5;
    p->x[b] = p->x[c] = 5;
    p->vz[b] = p->vz[c] = 1.0;
}

static void test_snapshot_keeps_detached_set(void **state)
{
    ibm_world *w1, *w2, *w3;
    ibm_dem *d1, *d2, *d3;
    events e1, e2, e3;
    unsigned char *buf;
    size_t n;
    ibm_snap_fn world_only[1] = { ibm_world_snapshot };
    (void)state;
    {
        memset(&e1, 0, sizeof e1); memset(&e2, 0, sizeof e2); memset(&e3, 0, sizeof e3);
        detach_scene(&w1, &d1, &e1);
        add_sphere(&w1->pool, 5, 5, 0.5, 0.5, PI / 6, 0);
        add_sphere(&w1->pool, 5, 5, 1.5, 0.5, PI / 6, 0);
        add_sphere(&w1->pool, 5, 5, 2.5, 0.5, PI / 6, 0);
        w1->pool.vz[1] = w1->pool.vz[2] = 1.0;
        assert_int_equal(ibm_dem_steps(d1, &w1->pool, 20, NULL), IBM_OK);
        assert_int_equal(e1.n, 1);
        assert_int_equal(d1->n_detached_ids, 2);
        buf = save_pair(w1, d1, &n);
        detach_scene(&w2, &d2, &e2);
        assert_int_equal(load_pair(w2, d2, buf, n, NULL), IBM_OK);
        detach_scene(&w3, &d3, &e3);
        {
            void *objs[1];
            objs[0] = w3;
            assert_int_equal(ibm_snapshot_load(world_only, objs, 1, buf, n, NULL), IBM_ERR_FORMAT); /* leftover DEM section */
        }
        /* the world alone, from a snapshot of the world alone */
        {
            void *objs[1];
            size_t m;
            unsigned char *wb;
            objs[0] = w1;
            m = ibm_snapshot_size(world_only, objs, 1);
            wb = (unsigned char *)malloc(m);
            assert_int_equal(ibm_snapshot_save(world_only, objs, 1, wb, m, &m, NULL), IBM_OK);
            objs[0] = w3;
            assert_int_equal(ibm_snapshot_load(world_only, objs, 1, wb, m, NULL), IBM_OK);
            free(wb);
        }
        put_back(&w1->pool); put_back(&w2->pool); put_back(&w3->pool);
        assert_int_equal(ibm_dem_steps(d1, &w1->pool, 20, NULL), IBM_OK);
        assert_int_equal(ibm_dem_steps(d2, &w2->pool, 20, NULL), IBM_OK);
        assert_int_equal(ibm_dem_steps(d3, &w3->pool, 20, NULL), IBM_OK);
        assert_int_equal(e1.n, 1);
        assert_int_equal(e2.n, 0);           /* the event of the first call was before the snapshot */
        assert_int_equal(e3.n, 1);           /* without the set: a second event */
        assert_same_pool(&w1->pool, &w2->pool);
        assert_same_dem(d1, d2);
        free(buf);
        ibm_dem_destroy(d1); ibm_dem_destroy(d2); ibm_dem_destroy(d3);
        ibm_world_destroy(w1); ibm_world_destroy(w2); ibm_world_destroy(w3);
    }
}

/* A dem too small for the snapshot: refused with the numbers, nothing changed. */
static void test_snapshot_dem_too_small(void **state)
{
    ibm_world *w1, *w2;
    ibm_dem *d1, *d2;
    ibm_dem_desc small = reduced_desc(1, 10, 10);
    events e1, e2;
    unsigned char *buf;
    size_t n;
    logbuf lb;
    double x;
    (void)state;
    memset(&e1, 0, sizeof e1); memset(&e2, 0, sizeof e2); memset(&lb, 0, sizeof lb);
    detach_scene(&w1, &d1, &e1);
    add_sphere(&w1->pool, 5, 5, 0.5, 0.5, PI / 6, 0);
    add_sphere(&w1->pool, 5, 5, 1.5, 0.5, PI / 6, 0);
    add_sphere(&w1->pool, 5, 5, 2.5, 0.5, PI / 6, 0);
    w1->pool.vz[1] = w1->pool.vz[2] = 1.0;
    assert_int_equal(ibm_dem_steps(d1, &w1->pool, 20, NULL), IBM_OK);
    buf = save_pair(w1, d1, &n);
    detach_scene(&w2, &d2, &e2);
    ibm_dem_destroy(d2);
    small.logger.fn = log_keep;
    small.logger.user = &lb;
    assert_int_equal(ibm_dem_create(&small, &d2), IBM_OK);
    add_sphere(&w2->pool, 1, 1, 0.5, 0.5, PI / 6, 0);
    x = w2->pool.x[0];
    assert_int_equal(load_pair(w2, d2, buf, n, &small.logger), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "2 detached ids"));
    assert_non_null(strstr(lb.last, "capacity 1"));
    assert_int_equal(w2->pool.count, 1);   /* checked before anything is applied */
    assert_true(w2->pool.x[0] == x);
    assert_true(d2->steps_total == 0);
    free(buf);
    ibm_dem_destroy(d1); ibm_dem_destroy(d2);
    ibm_world_destroy(w1); ibm_world_destroy(w2);
}


/* ---- refusals that change nothing ------------------------------------------------ */

/* Every array of the pool's agents, in order, as bytes: a refused call must
   change none of them (the order included: ids at the same indices). */
static unsigned char *pool_state(const ibm_pool *p, size_t *len)
{
    const ibm_real *r[13];
    const size_t n = p->count, ns = (size_t)p->n_solutes;
    unsigned char *b;
    size_t k, o = 0;
    r[0] = p->x; r[1] = p->y; r[2] = p->z; r[3] = p->vx; r[4] = p->vy; r[5] = p->vz;
    r[6] = p->fx; r[7] = p->fy; r[8] = p->fz; r[9] = p->mass; r[10] = p->radius; r[11] = p->outer_radius; r[12] = p->eps_mass;
    *len = sizeof n + n * (13 * sizeof(ibm_real) + 2 * sizeof(uint64_t) + sizeof(int32_t) + ns * sizeof(ibm_real));
    b = (unsigned char *)malloc(*len);
    assert_non_null(b);
    memcpy(b, &n, sizeof n); o += sizeof n;
    for (k = 0; k < 13; k++) { memcpy(b + o, r[k], n * sizeof(ibm_real)); o += n * sizeof(ibm_real); }
    memcpy(b + o, p->id, n * sizeof(uint64_t)); o += n * sizeof(uint64_t);
    memcpy(b + o, p->parent, n * sizeof(uint64_t)); o += n * sizeof(uint64_t);
    memcpy(b + o, p->group, n * sizeof(int32_t)); o += n * sizeof(int32_t);
    if (ns) memcpy(b + o, p->conc, n * ns * sizeof(ibm_real));
    return b;
}

static void assert_pool_state(const ibm_pool *p, unsigned char *before, size_t len)
{
    size_t l2;
    unsigned char *now = pool_state(p, &l2);
    assert_int_equal(len, l2);
    assert_memory_equal(before, now, len);
    free(now);
    free(before);
}

static bool pool_all_finite(const ibm_pool *p)
{
    return ibm_all_finite(p->x, p->count) && ibm_all_finite(p->y, p->count) && ibm_all_finite(p->z, p->count) &&
           ibm_all_finite(p->vx, p->count) && ibm_all_finite(p->vy, p->count) && ibm_all_finite(p->vz, p->count) &&
           ibm_all_finite(p->fx, p->count) && ibm_all_finite(p->fy, p->count) && ibm_all_finite(p->fz, p->count);
}

/* The time-step guard checks every agent's dynamic mass: a NaN, infinite,
   zero or negative one is refused and named wherever it is in the pool
   (a NaN passed the minimum's comparisons unless it came first), for
   Verlet and for overdamped dynamics (whose gain test let it through as
   IBM_ERR_UNSTABLE). NULL trips IBM_ASSERT. */
static void check_dt_bad_mass(bool overdamped)
{
    const double bad[4] = { NAN, INFINITY, 0.0, -1.0 };
    tpool *t = tpool_new(8);
    ibm_dem_desc d = reduced_desc(8, 10, 10);
    ibm_dem *dem = NULL;
    logbuf lb;
    size_t at[2] = { 0, 2 }, a;
    int b;
    memset(&lb, 0, sizeof lb);
    d.logger.fn = log_keep; d.logger.user = &lb;
    d.params.overdamped = overdamped;
    d.params.viscous = 100;     /* overdamped: m gamma_n / zeta = (pi / 6) 50 / 100 = 0.26 < 0.5 */
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    for (a = 0; a < 4; a++) add_sphere(&t->p, 2 + 1.5 * (double)a, 5, 2, 0.5, PI / 6, 0);
    assert_int_equal(ibm_dem_check_dt(dem, &t->p), IBM_OK);
    for (a = 0; a < 2; a++)
        for (b = 0; b < 4; b++) {
            const double keep = t->p.mass[at[a]];
            char want[64];
            t->p.mass[at[a]] = bad[b];
            lb.last[0] = 0;
            assert_int_equal(ibm_dem_check_dt(dem, &t->p), IBM_ERR_INVALID);
            ibm_format(want, sizeof want, "agent %llu (index %zu) has mass", (unsigned long long)t->p.id[at[a]], at[a]);
            if (!strstr(lb.last, want)) fail_msg("want \"%s\" in \"%s\"", want, lb.last);
            if (b >= 2) {
                /* a finite mass not above 0: the calls that step refuse it
                   with the same message (their pool check), and change nothing */
                const double x0 = t->p.x[0];
                ibm_dem_report rep;
                lb.last[0] = 0;
                assert_int_equal(ibm_dem_steps(dem, &t->p, 1, &rep), IBM_ERR_INVALID);
                if (!strstr(lb.last, want) || !strstr(lb.last, "the dynamic mass must be > 0")) fail_msg("want \"%s\" in \"%s\"", want, lb.last);
                lb.last[0] = 0;
                assert_int_equal(ibm_dem_relax(dem, &t->p, &rep), IBM_ERR_INVALID);
                if (!strstr(lb.last, want)) fail_msg("want \"%s\" in \"%s\"", want, lb.last);
                assert_true(t->p.x[0] == x0);
            }
            t->p.mass[at[a]] = keep;
        }
    {
        /* an outer radius not above 0: named with the agent's id and index */
        const double keep = t->p.outer_radius[2];
        char want[80];
        t->p.outer_radius[2] = 0;
        lb.last[0] = 0;
        assert_int_equal(ibm_dem_steps(dem, &t->p, 1, NULL), IBM_ERR_INVALID);
        ibm_format(want, sizeof want, "agent %llu (index 2) has outer radius 0 m; it must be > 0", (unsigned long long)t->p.id[2]);
        if (!strstr(lb.last, want)) fail_msg("want \"%s\" in \"%s\"", want, lb.last);
        t->p.outer_radius[2] = keep;
    }
    assert_int_equal(ibm_dem_check_dt(dem, &t->p), IBM_OK);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

static void test_check_dt_refuses_bad_mass(void **state)
{
    tpool *t = tpool_new(4);
    ibm_dem_desc d = reduced_desc(4, 10, 10);
    ibm_dem *dem = NULL;
    (void)state;
    check_dt_bad_mass(false);
    check_dt_bad_mass(true);
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    expect_assert_failure(ibm_dem_check_dt(NULL, &t->p));
    expect_assert_failure(ibm_dem_check_dt(dem, NULL));
    expect_assert_failure(ibm_dem_set_params(NULL, &d.params));
    ibm_dem_destroy(dem);
    tpool_free(t);
}

/* Capacity: a list entry holds the agent's slot in its low 28 bits
   (IBM__DEM_JMASK), so slots 0 .. 2^28 - 1 fit and a capacity of 2^28, as
   the docs say, is valid (it was refused): the desc passes and only the
   memory is missing; 2^28 + 1 is refused, naming the limit. */
static void test_capacity_up_to_2_28(void **state)
{
    ibm_dem_desc d = ibm_dem_default_desc();
    ibm_dem dem;
    logbuf lb;
    (void)state;
    assert_true((size_t)IBM__DEM_JMASK + 1 == (size_t)1 << 28);
    memset(&lb, 0, sizeof lb);
    d.logger.fn = log_keep; d.logger.user = &lb;
    d.lx = d.ly = 1e-4;
    d.capacity = (size_t)1 << 28;
    d.max_neighbors = 0xFFFFFFF0u;     /* the default, 32 per agent, is above the list's own limit here */
    assert_true(ibm_dem_mem_size(&d) > d.capacity);
    assert_int_equal(ibm_dem_init(&d, NULL, 0, &dem), IBM_ERR_NO_MEMORY);
    d.capacity++;
    assert_int_equal(ibm_dem_init(&d, NULL, 0, &dem), IBM_ERR_INVALID);
    assert_non_null(strstr(lb.last, "capacity 268435457 must be in 1..268435456"));
}

/* Two agents at one centre, a third touching both: their force has no
   direction (every kernel computed it as 0 / 0 and returned NaN forces
   with IBM_OK; the steps then left NaN positions in the pool).
   ibm_dem_forces: IBM_OK with the pair named and left out, so the forces
   are exactly those of a pool without the twin (an agent's force is a sum
   over its pairs): the twins' forces are the single one's, the third's is
   twice its force from the single one (x + x = 2 x exactly). ibm_dem_steps
   and ibm_dem_relax (Verlet and overdamped): IBM_ERR_INVALID naming both,
   before any step, with every byte of the pool as it was, although the
   call's first build sorts the pool (the refusal undoes it: a later call
   without the twin shows that the sort does move these agents), and the
   dem clock as it was. */
static void test_coincident_pair(void **state)
{
    int od;
    (void)state;
    for (od = 0; od < 2; od++) {
        tpool *t = tpool_new(16), *one = tpool_new(16);
        ibm_dem_desc d = reduced_desc(16, 10, 10);
        ibm_dem *dem = NULL;
        logbuf lb;
        unsigned char *before;
        size_t len, i, moved = 0, a, b, c;
        uint64_t ids[16];
        char want[2][64];
        double t0;
        uint64_t s0;
        memset(&lb, 0, sizeof lb);
        d.logger.fn = log_keep; d.logger.user = &lb;
        d.no_substratum = true;
        d.params.overdamped = od != 0;
        d.params.viscous = 100;
        assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
        /* a row in falling x, so that sorting by cell reverses it, then the three */
        for (i = 0; i < 6; i++) add_sphere(&t->p, 9.0 - 1.2 * (double)i, 7, 2, 0.5, PI / 6, 0);
        a = add_sphere(&t->p, 3, 3, 2, 0.5, PI / 6, 0);
        b = add_sphere(&t->p, 3, 3, 2, 0.5, PI / 6, 0);
        c = add_sphere(&t->p, 3.8, 3, 2, 0.5, PI / 6, 0);
        for (i = 0; i < 6; i++) add_sphere(&one->p, 9.0 - 1.2 * (double)i, 7, 2, 0.5, PI / 6, 0);
        add_sphere(&one->p, 3, 3, 2, 0.5, PI / 6, 0);
        add_sphere(&one->p, 3.8, 3, 2, 0.5, PI / 6, 0);
        ibm_format(want[0], sizeof want[0], "agents %llu and %llu have the same centre", (unsigned long long)t->p.id[a], (unsigned long long)t->p.id[b]);
        ibm_format(want[1], sizeof want[1], "agents %llu and %llu have the same centre", (unsigned long long)t->p.id[b], (unsigned long long)t->p.id[a]);
        /* forces: the twin's pair left out */
        assert_int_equal(ibm_dem_forces(dem, &one->p), IBM_OK);
        assert_int_equal(ibm_dem_forces(dem, &t->p), IBM_OK);
        if (!strstr(lb.last, want[0]) && !strstr(lb.last, want[1])) fail_msg("want \"%s\" in \"%s\"", want[0], lb.last);
        assert_true(pool_all_finite(&t->p));
        assert_true(t->p.fx[a] == one->p.fx[6] && t->p.fy[a] == one->p.fy[6] && t->p.fz[a] == one->p.fz[6]);
        assert_true(t->p.fx[b] == one->p.fx[6] && t->p.fz[b] == one->p.fz[6]);
        assert_true(t->p.fx[c] == 2 * one->p.fx[7] && t->p.fy[c] == 2 * one->p.fy[7] && t->p.fz[c] == 2 * one->p.fz[7]);
        assert_true(one->p.fx[7] > 0);     /* they do push */
        /* steps and relax: refused, nothing changed */
        for (i = 0; i < 2; i++) {
            before = pool_state(&t->p, &len);
            t0 = dem->time; s0 = dem->steps_total;
            lb.last[0] = 0;
            if (i == 0) assert_int_equal(ibm_dem_steps(dem, &t->p, 5, NULL), IBM_ERR_INVALID);
            else assert_int_equal(ibm_dem_relax(dem, &t->p, NULL), IBM_ERR_INVALID);
            if (!strstr(lb.last, want[0]) && !strstr(lb.last, want[1])) fail_msg("want \"%s\" in \"%s\"", want[0], lb.last);
            assert_pool_state(&t->p, before, len);
            assert_true(dem->time == t0 && dem->steps_total == s0);
        }
        /* the twin moved away: the call runs, and its sort moves the agents */
        for (i = 0; i < t->p.count; i++) ids[i] = t->p.id[i];
        t->p.x[b] = 1.0; t->p.y[b] = 7.0;
        assert_int_equal(ibm_dem_steps(dem, &t->p, 5, NULL), IBM_OK);
        for (i = 0; i < t->p.count; i++) moved += t->p.id[i] != ids[i];
        assert_true(moved > 0);
        ibm_dem_destroy(dem);
        tpool_free(t);
        tpool_free(one);
    }
}

/* A run that blows up (Hertzian contacts at 20 tc between two walls, as in
   test_dt_guard_and_bad_params) must not leave NaN/Inf in the pool (it was
   written back). Without sorts or cluster checks nothing writes the pool
   during a call, so the failing call restores it exactly: every byte as
   before that call, the dem clock and step count too. With a sort at every
   build the pool is written during the call: it then keeps its last write-
   back, finite. */
static void test_not_finite_during_call_restores(void **state)
{
    const double tc = ibm_dem_contact_time(2000, 50, PI / 12);
    int sorting;
    (void)state;
    for (sorting = 0; sorting < 2; sorting++) {
        tpool *t = tpool_new(4);
        ibm_dem_desc d = reduced_desc(4, 10, 10);
        ibm_dem *dem = NULL;
        logbuf lb;
        ibm_result r = IBM_OK;
        size_t i, len = 0;
        unsigned char *before = NULL;
        double t0 = 0;
        uint64_t s0 = 0;
        int k;
        memset(&lb, 0, sizeof lb);
        d.logger.fn = log_keep; d.logger.user = &lb;
        d.top_wall = 1.0;
        d.params.viscous = 1e-12;
        d.params.dt = 20 * tc;
        d.params.hertz = true;
        d.params.sort_every = sorting ? 1 : 0;
        assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
        i = add_sphere(&t->p, 5, 5, 0.3, 0.5, PI / 6, 0);
        t->p.vz[i] = 1.0;
        for (k = 0; k < 100 && r == IBM_OK; k++) {
            free(before);
            before = pool_state(&t->p, &len);
            t0 = dem->time; s0 = dem->steps_total;
            r = ibm_dem_steps(dem, &t->p, 10, NULL);
        }
        assert_int_equal(r, IBM_ERR_NOT_FINITE);
        assert_non_null(strstr(lb.last, "NaN"));
        assert_true(pool_all_finite(&t->p));
        if (!sorting) {
            assert_non_null(strstr(lb.last, "the pool is as before the call"));
            assert_pool_state(&t->p, before, len);
            assert_true(dem->time == t0 && dem->steps_total == s0);
        } else {
            assert_non_null(strstr(lb.last, "keeps its last write-back"));
            free(before);
        }
        ibm_dem_destroy(dem);
        tpool_free(t);
    }
}

/* 150 agents listed in reverse cell order and a neighbour list of 20
   entries: the first build fails (IBM_ERR_CAPACITY). It used to sort the
   pool first, so the failed call left all 150 agents at new indices; now
   the pool is sorted only once the list is built, and every byte of it is
   as before, for steps and for relax. With room in the list the same pool
   is sorted (the refusal is not vacuous). */
static void test_capacity_failure_keeps_pool_order(void **state)
{
    tpool *t = tpool_new(200);
    ibm_dem_desc d = reduced_desc(200, 10, 10);
    ibm_dem *dem = NULL, *roomy = NULL;
    logbuf lb;
    unsigned char *before;
    uint64_t ids[150];
    size_t len, i, moved = 0;
    int k;
    (void)state;
    memset(&lb, 0, sizeof lb);
    d.logger.fn = log_keep; d.logger.user = &lb;
    d.params.viscous = 1.0;
    for (i = 0; i < 150; i++) {
        const size_t q = 149 - i;
        add_sphere(&t->p, 1 + 0.9 * (double)(q % 6), 1 + 0.9 * (double)((q / 6) % 6), 0.6 + 0.9 * (double)(q / 36), 0.5, PI / 6, 0);
    }
    d.max_neighbors = 20;
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    for (k = 0; k < 2; k++) {
        before = pool_state(&t->p, &len);
        lb.last[0] = 0;
        if (k == 0) assert_int_equal(ibm_dem_steps(dem, &t->p, 3, NULL), IBM_ERR_CAPACITY);
        else assert_int_equal(ibm_dem_relax(dem, &t->p, NULL), IBM_ERR_CAPACITY);
        assert_non_null(strstr(lb.last, "max_neighbors = 20"));
        assert_pool_state(&t->p, before, len);
        assert_true(dem->time == 0 && dem->steps_total == 0);
    }
    d.max_neighbors = 0;
    assert_int_equal(ibm_dem_create(&d, &roomy), IBM_OK);
    for (i = 0; i < 150; i++) ids[i] = t->p.id[i];
    assert_int_equal(ibm_dem_steps(roomy, &t->p, 3, NULL), IBM_OK);
    for (i = 0; i < 150; i++) moved += t->p.id[i] != ids[i];
    assert_true(moved > 100);
    ibm_dem_destroy(dem);
    ibm_dem_destroy(roomy);
    tpool_free(t);
}

/* The mechanics phase moves the dem clock to the world's time before it
   relaxes; a relaxation that fails (here: the neighbour list's capacity)
   leaves the clock where it was. One that succeeds moves it. */
static void test_phase_failure_keeps_clock(void **state)
{
    ibm_world_desc wd = ibm_world_default_desc();
    ibm_world *w = NULL;
    ibm_dem *dem = NULL;
    ibm_dem_desc dd;
    size_t i;
    (void)state;
    wd.capacity = 64;
    assert_int_equal(ibm_world_create(&wd, &w), IBM_OK);
    for (i = 0; i < 20; i++)
        assert_int_equal(ibm_world_add_agent(w, IBM_HET, (40 + 0.7 * (double)(i % 5)) * 1e-6, (20 + 0.7 * (double)(i / 5)) * 1e-6, 0.5e-6, 0, NULL), IBM_OK);
    dd = ibm_dem_desc_for_world(w);
    dd.logger.fn = NULL;
    dd.max_neighbors = 5;
    assert_int_equal(ibm_dem_create(&dd, &dem), IBM_OK);
    w->time = 5000;
    assert_int_equal(ibm_dem_phase(w, dem), IBM_ERR_CAPACITY);
    assert_true(dem->time == 0);
    ibm_dem_destroy(dem);
    dd.max_neighbors = 0;
    assert_int_equal(ibm_dem_create(&dd, &dem), IBM_OK);
    assert_int_equal(ibm_dem_phase(w, dem), IBM_OK);
    assert_true(dem->time >= 5000);
    ibm_dem_destroy(dem);
    ibm_world_destroy(w);
    /* A relaxation that fails mid-way keeps the steps it wrote back (here:
       20 overlapping cells, max_neighbors just enough for the first build, a
       later build needs more, after 48 steps): the clock keeps their time,
       the bump to the world's 5000 s plus the steps' nanoseconds, not the
       time before the phase, which the phase used to put back. */
    {
        ibm_rng r = ibm_rng_make(7, 1, 0, IBM_RNG_USER);
        size_t lo = 0, hi = 100000, moved = 0;
        uint64_t s0;
        double x0[20];
        w = NULL;
        wd.capacity = 1000;   /* the dem's capacity sets its cell grid, and so when a build outgrows the list */
        assert_int_equal(ibm_world_create(&wd, &w), IBM_OK);
        for (i = 0; i < 20; i++) {
            const double x = 40e-6 + 6e-6 * ibm_rng_uniform(&r), y = 18e-6 + 4e-6 * ibm_rng_uniform(&r);
            const double z = 0.5e-6 + 2e-6 * ibm_rng_uniform(&r);
            assert_int_equal(ibm_world_add_agent(w, IBM_HET, x, y, z, 0, NULL), IBM_OK);
            x0[i] = w->pool.x[i];
        }
        dd = ibm_dem_desc_for_world(w);
        dd.logger.fn = NULL;
        dd.max_neighbors = hi;
        dd.params.keep_list = false;   /* the later build must come (kept lists would never outgrow the first) */
        assert_int_equal(ibm_dem_create(&dd, &dem), IBM_OK);
        while (hi - lo > 1) {   /* the smallest max_neighbors the first build fits */
            dem->max_neighbors = (lo + hi) / 2;
            if (ibm_dem_forces(dem, &w->pool) == IBM_OK) hi = dem->max_neighbors; else lo = dem->max_neighbors;
        }
        dem->max_neighbors = hi;
        dem->time = 0;
        w->time = 5000;
        s0 = dem->steps_total;
        assert_int_equal(ibm_dem_phase(w, dem), IBM_ERR_CAPACITY);
        for (i = 0; i < 20; i++) moved += w->pool.x[i] != x0[i];
        assert_true(dem->steps_total > s0 && moved > 0);   /* steps kept in the pool */
        assert_true(dem->time > 5000 && dem->time < 5000 + 1e-3);
        ibm_dem_destroy(dem);
        ibm_world_destroy(w);
    }
}

/* The kernels are chosen by cpuid and xgetbv in the header (no libgcc; make
   check links a program with -nodefaultlibs -lc -lm): the level must be
   the one GCC's and clang's __builtin_cpu_supports give, which test the
   same features and the OS's saving of their state (this machine: 3). */
static void test_simd_level_from_cpuid(void **state)
{
    tpool *t = tpool_new(4);
    ibm_dem_desc d = reduced_desc(4, 10, 10);
    ibm_dem *dem = NULL;
    int want = 0;
    (void)state;
#if defined(__SSE2__) || defined(_M_X64)
    want = 1;
#endif
#if defined(IBM__DEM_HAVE_AVX) || defined(IBM__DEM_HAVE_AVX512)
    __builtin_cpu_init();
    if (__builtin_cpu_supports("avx")) want = 2;
#endif
#ifdef IBM__DEM_HAVE_AVX512
    if (want == 2 && __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") && __builtin_cpu_supports("popcnt")) want = 3;
#endif
    assert_int_equal(ibm_dem_create(&d, &dem), IBM_OK);
    print_message("dem->simd %d (__builtin_cpu_supports: %d)\n", dem->simd, want);
    assert_int_equal(dem->simd, want);
    ibm_dem_destroy(dem);
    tpool_free(t);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_collision_pair_and_wall),
        cmocka_unit_test(test_momentum_and_energy),
        cmocka_unit_test(test_kept_list_gives_fresh_forces),
        cmocka_unit_test(test_adaptive_kept_list_gives_fresh_forces),
        cmocka_unit_test(test_eps_force_and_break),
        cmocka_unit_test(test_eps_bond_breaks),
        cmocka_unit_test(test_shear_drag),
        cmocka_unit_test(test_overdamped_wall_pair_and_flow),
        cmocka_unit_test(test_overdamped_energy_descends),
        cmocka_unit_test(test_fire_packing),
        cmocka_unit_test(test_fire_pair_touches),
        cmocka_unit_test(test_fire_eps_chain),
        cmocka_unit_test(test_fire_determinism_and_flow_fallback),
        cmocka_unit_test(test_eight_agent_passes_same_bits),
        cmocka_unit_test(test_fire_bad_params),
        cmocka_unit_test(test_quasi_static_pair_equilibrium),
        cmocka_unit_test(test_quasi_static_pair_breaks),
        cmocka_unit_test(test_quasi_static_needs_a_bed),
        cmocka_unit_test(test_overdamped_bed),
        cmocka_unit_test(test_overdamped_fixed_capped_steps),
        cmocka_unit_test(test_implicit_pair_recursion),
        cmocka_unit_test(test_implicit_bond_holds),
        cmocka_unit_test(test_implicit_huge_step),
        cmocka_unit_test(test_implicit_free_sphere_wraps),
        cmocka_unit_test(test_implicit_converges_first_order),
        cmocka_unit_test(test_implicit_bad_params),
        cmocka_unit_test(test_viscous_and_displacement_cap),
        cmocka_unit_test(test_bruteforce_many_seeds),
        cmocka_unit_test(test_trimmed_columns_film),
        cmocka_unit_test(test_trimmed_columns_faces),
        cmocka_unit_test(test_step_bound_holds_the_spectrum),
        cmocka_unit_test(test_lammps_scene_10k),
        cmocka_unit_test(test_relax_overlapped_packing),
        cmocka_unit_test(test_adaptive_step_relaxes),
        cmocka_unit_test(test_rkc_pair_is_the_chebyshev_polynomial),
        cmocka_unit_test(test_rkc_converges_first_order),
        cmocka_unit_test(test_rkc_energy_falls_each_step),
        cmocka_unit_test(test_rkc_step_ends_when_a_contact_forms),
        cmocka_unit_test(test_rkc_flow_and_bed),
        cmocka_unit_test(test_relax_stops_at_first_step_below),
        cmocka_unit_test(test_step_bound_coincident_pair),
        cmocka_unit_test(test_clusters_constructed),
        cmocka_unit_test(test_components_packed),
        cmocka_unit_test(test_detached_record_without_steps),
        cmocka_unit_test(test_detachment_and_open_boundary),
        cmocka_unit_test(test_dt_guard_and_bad_params),
        cmocka_unit_test(test_not_finite_input_named),
        cmocka_unit_test(test_phase_in_world),
        cmocka_unit_test(test_snapshot_round_trip_world_and_dem),
        cmocka_unit_test(test_snapshot_round_trip_overdamped),
        cmocka_unit_test(test_snapshot_keeps_detached_set),
        cmocka_unit_test(test_snapshot_dem_too_small),
        cmocka_unit_test(test_check_dt_refuses_bad_mass),
        cmocka_unit_test(test_capacity_up_to_2_28),
        cmocka_unit_test(test_coincident_pair),
        cmocka_unit_test(test_not_finite_during_call_restores),
        cmocka_unit_test(test_capacity_failure_keeps_pool_order),
        cmocka_unit_test(test_phase_failure_keeps_clock),
        cmocka_unit_test(test_simd_level_from_cpuid),
    };
    /* IBM_TEST_SKIP=pattern skips the matching tests (make valgrind skips
       the largest scenes, too slow under memcheck); IBM_TEST_FILTER runs only those */
    if (getenv("IBM_TEST_SKIP")) cmocka_set_skip_filter(getenv("IBM_TEST_SKIP"));
    if (getenv("IBM_TEST_FILTER")) cmocka_set_test_filter(getenv("IBM_TEST_FILTER"));
    return cmocka_run_group_tests_name("ibm_dem", tests, NULL, NULL);
}
