/* stress: the mechanics (ibm_dem.h) at 1e6 agents and at extreme but legal
   parameters. Each case either runs stably or is refused with a message;
   the program fails (exit 1) on anything else. Times are printed, never
   asserted. `make stress` runs it; `build/stress N` sets the size of the
   large case (default 1000000), `build/stress --small` only the extremes.

   The packing: a biofilm slab on the substratum, NX x NY x 8 cells on a
   simple cubic lattice of spacing 0.85 um (splitmix64 jitter of 0.05 um,
   seed 2024), cell diameters 0.8 to 1.2 um (so neighbours overlap by up to
   0.35 um), biomass density 150 kg/m^3 (Table 1's X), periodic x and y, every
   fifth cell an EPS particle. Parameters otherwise the paper's (Table 1:
   kn 1e-4 N/m, gamma_n 1e-5 1/s, k_eps 5e9 1/s^2, mu 1e-3 Pa s, dt 1e-7 s).

   Stable means, checked against expectations independent of the kernel:
   - every position and velocity finite, the call returned IBM_OK;
   - with shear, no agent moved more than MAX_MOVE (below);
   - without shear the overdamped step cannot raise the potential
     energy (DESIGN.md, the Gershgorin bound of ibm_dem.h's overdamped
     dynamics) and the Verlet run is damped (drag and dashpots only take
     energy out): the potential of the contacts, EPS bonds and wall
     adhesion (energy() below), computed here by a separate cell hash, must
     not rise (plus the kinetic energy for Verlet, which starts at rest);
   - with shear, Stokes drag cannot carry an agent faster than the flow at
     its height: the mean x velocity of the agents is in (0, shear z_max]. */
#define _POSIX_C_SOURCE 199309L
#define IBM_IMPLEMENTATION
#include "ibm.h"
#include "ibm_dem.h"
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include <time.h>

#define SPACING 0.85e-6
#define NZ 8
#define RHO 150.0
/* the largest overlap is 0.35 um; relaxing it moves a cell by about that
   much, the shear (100 1/s at the top, 8 um, for the 300 steps of a few us
   each) by less than 1 um; an unstable step throws cells by far more */
#define MAX_MOVE 2e-6

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}


static char g_last[1024];
static void keep_log(void *user, ibm_log_level level, const char *msg)
{
    (void)user;
    if (level <= IBM_LOG_WARN) snprintf(g_last, sizeof g_last, "%s", msg);
}

typedef struct slab {
    int nx, ny;
    size_t n;
    double lx, ly;
    void *mem;
    ibm_pool pool;
    double *x0, *y0, *z0;     /* positions at the start, by id */
} slab;

static int slab_make(slab *s, int nx, int ny)
{
    ibm_rng rng = ibm_rng_make(2024, 0, 0, 0);   /* the core's counter-based generator */
    size_t bytes;
    int ix, iy, iz;
    memset(s, 0, sizeof *s);
    s->nx = nx; s->ny = ny;
    s->n = (size_t)nx * (size_t)ny * NZ;
    s->lx = nx * SPACING; s->ly = ny * SPACING;
    bytes = ibm_pool_mem_size(s->n, 0);
    s->mem = malloc(bytes);
    s->x0 = (double *)malloc(3 * s->n * sizeof(double));
    if (!s->mem || !s->x0 || ibm_pool_init(&s->pool, s->n, 0, s->mem, bytes) != IBM_OK) return -1;
    s->y0 = s->x0 + s->n; s->z0 = s->y0 + s->n;
    for (iz = 0; iz < NZ; iz++) for (iy = 0; iy < ny; iy++) for (ix = 0; ix < nx; ix++) {
        ibm_agent a;
        const double J = 0.05e-6;
        double r = 0.5e-6 * (0.8 + 0.4 * ibm_rng_uniform(&rng));
        size_t k;
        memset(&a, 0, sizeof a);
        a.x = (ix + 0.5) * SPACING + J * (2 * ibm_rng_uniform(&rng) - 1);
        a.y = (iy + 0.5) * SPACING + J * (2 * ibm_rng_uniform(&rng) - 1);
        a.z = 0.5e-6 + iz * SPACING + J * (2 * ibm_rng_uniform(&rng) - 1);
        a.radius = a.outer_radius = r;
        a.mass = RHO * 4.0 / 3.0 * 3.14159265358979323846 * r * r * r;
        a.group = (ibm_rng_u32(&rng) % 5 == 0) ? IBM_EPS : IBM_HET;
        if (ibm_pool_add(&s->pool, &a, &k) != IBM_OK) return -1;
    }
    return 0;
}

static void slab_mark(slab *s)
{
    size_t i;
    for (i = 0; i < s->pool.count; i++) {
        size_t id = (size_t)s->pool.id[i] - 1;
        s->x0[id] = s->pool.x[i]; s->y0[id] = s->pool.y[i]; s->z0[id] = s->pool.z[i];
    }
}

static void slab_free(slab *s)
{
    free(s->mem);
    free(s->x0);
}

/* The potential energy whose gradient the kernel's forces are (ibm_dem.h,
   FORCES), by a cell hash of cells >= the largest range, periodic x and y:
   contacts 1/2 kn (R - d)^2 for d < R, the substratum 1/2 kn (r - z)^2;
   EPS bonds (k_eps > 0), M = m_eps_i + m_eps_j, -1/2 k_eps M R^2 for d <= R,
   1/2 k_eps M ((d - R)^2 - R^2) for R < d < 2 R, 0 beyond (continuous; the
   force -k_eps M (d - R) in between, 0 elsewhere); wall adhesion likewise
   with m_eps_i, r and z. m_eps is eps_mass, plus the mass of EPS agents. */
static double eps_u(double k, double M, double R, double d)
{
    double e = d <= R ? 0 : d - R;
    if (d >= 2 * R || !(M > 0)) return 0;
    return 0.5 * k * M * (e * e - R * R);
}

static double energy(const slab *s, const ibm_dem_params *prm)
{
    const ibm_pool *p = &s->pool;
    const double kn = prm->kn, ke = prm->k_eps;
    const double cell = ke > 0 ? 2.5e-6 : 1.25e-6;
    const int cx = (int)(s->lx / cell), cy = (int)(s->ly / cell), cz = 24;
    const double hx = s->lx / cx, hy = s->ly / cy, hz = cell;
    size_t ncell = (size_t)cx * (size_t)cy * (size_t)cz, i;
    size_t *head = (size_t *)malloc(ncell * sizeof(size_t)), *next = (size_t *)malloc(p->count * sizeof(size_t));
    int *ci = (int *)malloc(3 * p->count * sizeof(int));
    double *me = (double *)malloc(p->count * sizeof(double));
    double E = 0;
    if (!head || !next || !ci || !me) { fprintf(stderr, "stress: out of memory\n"); exit(1); }
    for (i = 0; i < ncell; i++) head[i] = (size_t)-1;
    for (i = 0; i < p->count; i++) {
        double x = p->x[i] - floor(p->x[i] / s->lx) * s->lx, y = p->y[i] - floor(p->y[i] / s->ly) * s->ly;
        double r = p->outer_radius[i], z = p->z[i];
        int a = (int)(x / hx), b = (int)(y / hy), c = (int)(z / hz);
        size_t k;
        if (a >= cx) a = cx - 1;
        if (b >= cy) b = cy - 1;
        if (c < 0) c = 0;
        if (c >= cz) c = cz - 1;
        ci[3 * i] = a; ci[3 * i + 1] = b; ci[3 * i + 2] = c;
        k = (size_t)a + (size_t)cx * ((size_t)b + (size_t)cy * (size_t)c);
        next[i] = head[k];
        head[k] = i;
        me[i] = p->eps_mass[i] + (p->group[i] == IBM_EPS ? p->mass[i] : 0);
        if (z < r) E += 0.5 * kn * (r - z) * (r - z);
        if (ke > 0 && prm->wall_adhesion) E += eps_u(ke, me[i], r, z);
    }
    for (i = 0; i < p->count; i++) {
        int da, db, dc;
        for (dc = -1; dc <= 1; dc++) for (db = -1; db <= 1; db++) for (da = -1; da <= 1; da++) {
            int a = (ci[3 * i] + da + cx) % cx, b = (ci[3 * i + 1] + db + cy) % cy, c = ci[3 * i + 2] + dc;
            size_t j;
            if (c < 0 || c >= cz) continue;
            for (j = head[(size_t)a + (size_t)cx * ((size_t)b + (size_t)cy * (size_t)c)]; j != (size_t)-1; j = next[j]) {
                double dx, dy, dz, d, R;
                if (j <= i) continue;
                dx = p->x[i] - p->x[j]; dy = p->y[i] - p->y[j]; dz = p->z[i] - p->z[j];
                dx -= s->lx * floor(dx / s->lx + 0.5);
                dy -= s->ly * floor(dy / s->ly + 0.5);
                d = sqrt(dx * dx + dy * dy + dz * dz);
                R = p->outer_radius[i] + p->outer_radius[j];
                if (d < R) E += 0.5 * kn * (R - d) * (R - d);
                if (ke > 0) E += eps_u(ke, me[i] + me[j], R, d);
            }
        }
    }
    free(head); free(next); free(ci); free(me);
    return E;
}

typedef struct outcome {
    ibm_result r;
    double seconds, e0, e1, ke, max_move, mean_vx, zmax, dt_step;
    uint64_t steps, builds;
} outcome;

static int g_fail;

/* Steps `steps` on the slab with params p; checks; one table row. */
static void run_case(const char *name, int nx, int ny, const ibm_dem_params *p, uint64_t steps, int energy_check)
{
    slab s;
    ibm_dem_desc d = ibm_dem_default_desc();
    ibm_dem *dem = NULL;
    ibm_dem_report rep;
    outcome o;
    size_t i;
    int ok = 1;
    char why[200] = "";
    memset(&o, 0, sizeof o);
    if (slab_make(&s, nx, ny) != 0) { fprintf(stderr, "stress: out of memory for %s\n", name); exit(1); }
    slab_mark(&s);
    d.capacity = s.n;
    d.lx = s.lx; d.ly = s.ly;
    d.params = *p;
    /* EPS bonds reach 2 R (2.4 um): about 60 half-list neighbours per agent at
       this density; contacts alone about 10 */
    d.max_neighbors = (p->k_eps > 0 ? 80 : 24) * s.n;
    d.logger.fn = keep_log;
    g_last[0] = 0;
    o.r = ibm_dem_create(&d, &dem);
    if (o.r != IBM_OK) {
        /* a refusal is an outcome: it must say why */
        printf("| %s | %zu | refused at create: %s | %s |\n", name, s.n, ibm_result_string(o.r), g_last);
        if (!g_last[0]) { g_fail = 1; printf("  FAIL: refused without a message\n"); }
        slab_free(&s);
        return;
    }
    if (energy_check) o.e0 = energy(&s, p);
    o.seconds = now();
    o.r = ibm_dem_steps(dem, &s.pool, steps, &rep);
    o.seconds = now() - o.seconds;
    o.steps = rep.steps; o.builds = rep.list_builds; o.dt_step = dem->dt_step;
    if (o.r == IBM_ERR_UNSTABLE || o.r == IBM_ERR_INVALID) {
        printf("| %s | %zu | refused: %s | %s |\n", name, s.n, ibm_result_string(o.r), g_last);
        for (i = 0; i < s.pool.count; i++) {
            size_t id = (size_t)s.pool.id[i] - 1;
            if (s.pool.x[i] != s.x0[id] || s.pool.y[i] != s.y0[id] || s.pool.z[i] != s.z0[id]) break;
        }
        if (!g_last[0] || i < s.pool.count) { g_fail = 1; printf("  FAIL: a refusal must leave the pool as it was, with a message\n"); }
        ibm_dem_destroy(dem);
        slab_free(&s);
        return;
    }
    if (o.r != IBM_OK) { ok = 0; snprintf(why, sizeof why, "returned %s: %s", ibm_result_string(o.r), g_last); }
    for (i = 0; i < s.pool.count && ok; i++) {
        const ibm_pool *q = &s.pool;
        size_t id = (size_t)q->id[i] - 1;
        double dx = q->x[i] - s.x0[id], dy = q->y[i] - s.y0[id], dz = q->z[i] - s.z0[id], m;
        if (!isfinite(q->x[i] + q->y[i] + q->z[i] + q->vx[i] + q->vy[i] + q->vz[i])) {
            ok = 0; snprintf(why, sizeof why, "agent %llu not finite", (unsigned long long)q->id[i]);
            break;
        }
        dx -= s.lx * floor(dx / s.lx + 0.5);   /* the pool may wrap periodic positions */
        dy -= s.ly * floor(dy / s.ly + 0.5);
        m = sqrt(dx * dx + dy * dy + dz * dz);
        if (m > o.max_move) o.max_move = m;
        o.mean_vx += q->vx[i];
        if (q->z[i] > o.zmax) o.zmax = q->z[i];
    }
    o.mean_vx /= (double)s.pool.count;
    o.ke = ibm_dem_kinetic_energy(&s.pool);
    /* the move bound is for the shear cases (no energy to check: the flow
       does work); elsewhere the energy is the criterion (strong EPS
       adhesion rearranges the slab by micrometres, physically; an undamped
       overlapped packing springs apart ballistically) */
    if (ok && !energy_check && o.max_move > MAX_MOVE) { ok = 0; snprintf(why, sizeof why, "an agent moved %g m > %g m", o.max_move, MAX_MOVE); }
    if (ok && energy_check) {
        o.e1 = energy(&s, p);
        /* 1e-12 relative: the sums' round-off */
        if (o.e1 + (p->overdamped ? 0 : o.ke) > o.e0 + 1e-12 * fabs(o.e0)) {
            ok = 0;
            snprintf(why, sizeof why, "the energy rose from %.6g J to %.6g J", o.e0, o.e1 + (p->overdamped ? 0 : o.ke));
        }
    }
    if (ok && p->shear_rate > 0 && !(o.mean_vx > 0 && o.mean_vx <= p->shear_rate * o.zmax)) {
        ok = 0;
        snprintf(why, sizeof why, "mean vx %g m/s is not in (0, %g]", o.mean_vx, p->shear_rate * o.zmax);
    }
    printf("| %s | %zu | %s: %llu steps, %llu builds, step %.3g s, %.1f s (%.0f ns/agent-step) | max move %.3g m, E %.4g -> %.4g J, KE %.3g J, mean vx %.3g m/s |\n",
           name, s.n, ok ? "ran stably" : "FAILED", (unsigned long long)o.steps, (unsigned long long)o.builds, o.dt_step, o.seconds,
           o.seconds / (double)s.n / (double)(o.steps ? o.steps : 1) * 1e9, o.max_move, o.e0, o.e1, o.ke, o.mean_vx);
    if (!ok) { printf("  FAIL: %s\n", why); g_fail = 1; }
    fflush(stdout);
    ibm_dem_destroy(dem);
    slab_free(&s);
}

static ibm_dem_params paper(bool overdamped)
{
    ibm_dem_params p = ibm_dem_default_params();
    p.overdamped = overdamped;
    return p;
}

int main(int argc, char **argv)
{
    long big = 1000000;
    int small_only = 0, k, side;
    double t0 = now();
    if (argc > 1 && !strcmp(argv[1], "--small")) small_only = 1;
    else if (argc > 1) big = atol(argv[1]);
    if (big < NZ) { fprintf(stderr, "usage: stress [N >= 8 | --small]\n"); return 2; }
    printf("stress: ibm_dem %s, compiler %s, -ffp-contract=off%s\n", ibm_dem_version(),
#ifdef __VERSION__
           __VERSION__,
#else
           "?",
#endif
#ifdef __OPTIMIZE__
           ", optimized"
#else
           ", NOT optimized"
#endif
           );
    printf("| case | agents | outcome | checks |\n|---|---|---|---|\n");
    if (!small_only) {
        side = (int)floor(sqrt((double)big / NZ) + 0.5);
        for (k = 0; k < 2; k++) {
            ibm_dem_params p = paper(k == 0);
            p.k_eps = 0;                     /* the energy check needs contacts only */
            run_case(k == 0 ? "paper, overdamped, no EPS" : "paper, verlet, no EPS", side, side, &p, k == 0 ? 100 : 50, 1);
        }
        {
            ibm_dem_params p = paper(true);
            run_case("paper, overdamped, EPS", side, side, &p, 30, 1);
        }
    }
    /* extremes at the limits of the runner's keys ([mechanics] kn (0, 1],
       k_eps [0, 1e15], gamma_n [0, 1], [flow] viscosity (0, 10], shear_rate
       [0, 100]), each with both integrators, 40 x 40 x 8 = 12800 agents */
    for (k = 0; k < 2; k++) {
        const bool od = k == 0;
        const char *tag = od ? "overdamped" : "verlet";
        char name[96];
        ibm_dem_params p;
        p = paper(od); p.k_eps = 0; p.kn = 1;
        snprintf(name, sizeof name, "%s, very stiff kn = 1 N/m", tag); run_case(name, 40, 40, &p, 300, 1);
        p = paper(od); p.k_eps = 0; p.kn = 1e-12;
        snprintf(name, sizeof name, "%s, very soft kn = 1e-12 N/m", tag); run_case(name, 40, 40, &p, 300, 1);
        p = paper(od); p.k_eps = 1e15;
        snprintf(name, sizeof name, "%s, very stiff EPS k_eps = 1e15", tag); run_case(name, 40, 40, &p, 300, 1);
        p = paper(od); p.shear_rate = 100;
        snprintf(name, sizeof name, "%s, very high shear 100 1/s", tag); run_case(name, 40, 40, &p, 300, 0);
        p = paper(od); p.k_eps = 0; p.mu = 10;
        snprintf(name, sizeof name, "%s, viscosity 10 Pa s", tag); run_case(name, 40, 40, &p, 300, 1);
        p = paper(od); p.k_eps = 0; p.mu = 1e-9;
        snprintf(name, sizeof name, "%s, viscosity 1e-9 Pa s", tag); run_case(name, 40, 40, &p, 300, 1);
        p = paper(od); p.k_eps = 0; p.gamma_n = 1;
        snprintf(name, sizeof name, "%s, gamma_n = 1 1/s", tag); run_case(name, 40, 40, &p, 300, 1);
    }
    printf("stress: %s in %.0f s\n", g_fail ? "FAILED" : "all cases ran stably or were refused with a message", now() - t0);
    return g_fail;
}

