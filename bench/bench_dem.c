/* bench_dem: ibm_dem.h on the shared LAMMPS granular scene (confined), the
   cost per particle-step against size. Prints a table; asserts nothing.

   usage: bench_dem                 10k (5 runs) and 100k (3 runs)
          bench_dem 1M              adds 1M (1 run, about 1 minute)
          bench_dem 10k 100k 1M     any subset; -r N sets the runs per size
          bench_dem --loop-time 10k prints "ibm loop time: S s" (best run),
                                    for bench/vs_lammps.sh
          bench_dem --cpu ...       times with the process's CPU clock instead
                                    of the wall clock (a loaded shared machine)
          bench_dem --film          the list build of a dense EPS film (Fig.
                                    4(b)'s) in ibm_dem.trim's three modes

   The scene (../shared/bench-lammps/README.md): NX x NY x 10 spheres of
   diameter 1 on a simple cubic lattice of spacing 0.85 with splitmix64
   jitter (seed 12345), periodic x and y, walls at z = 0 and z = 8.65,
   gran/hooke kn 2000, gamma_n 50, limit_damping, dt 7e-4, skin 0.2, 1000
   timed steps. The pool is re-sorted by cell at the first list build and
   every 20 builds after (LAMMPS keeps the lattice order: it sorts every 1000
   steps). Timed: the 1000 steps (ibm_dem_steps), as LAMMPS's "Loop time". */
#define _POSIX_C_SOURCE 199309L
#define IBM_IMPLEMENTATION
#include "ibm.h"
#include "ibm_dem.h"
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

/* wall time, or with --cpu the process's CPU time: on a shared machine the
   scheduler's time slices then do not count (cache and SMT sharing still do) */
static int use_cpu_time = 0;

static double now(void)
{
    struct timespec t;
    clock_gettime(use_cpu_time ? CLOCK_PROCESS_CPUTIME_ID : CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static uint64_t sm64(uint64_t *s)
{
    uint64_t z = (*s += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static double uni(uint64_t *s) { return (double)(sm64(s) >> 11) * (1.0 / 9007199254740992.0); }

typedef struct run {
    double seconds, ke100, ke1000, cpp, neigh;
    uint64_t builds;
    double bytes_dem, bytes_pool;
    int simd;                 /* 0 scalar pair kernel, 1 SSE2, 2 SSE2 in AVX encoding, 3 and the dense cells' list scan in AVX-512 */
    uint64_t hash;            /* FNV-1a of the final state (ids, x, v, f in pool order) */
} run;

/* FNV-1a over bytes: the final state's hash, to check that a change to the
   kernels keeps the same bits (same hash) and not only the printed digits */
static uint64_t fnv(uint64_t h, const void *p, size_t bytes)
{
    const unsigned char *c = (const unsigned char *)p;
    size_t i;
    for (i = 0; i < bytes; i++) { h ^= c[i]; h *= 0x100000001B3ull; }
    return h;
}

static uint64_t state_hash(const ibm_pool *pool)
{
    uint64_t h = 0xCBF29CE484222325ull;
    size_t n = pool->count;
    h = fnv(h, pool->id, n * sizeof pool->id[0]);
    h = fnv(h, pool->x, n * sizeof(ibm_real)); h = fnv(h, pool->y, n * sizeof(ibm_real)); h = fnv(h, pool->z, n * sizeof(ibm_real));
    h = fnv(h, pool->vx, n * sizeof(ibm_real)); h = fnv(h, pool->vy, n * sizeof(ibm_real)); h = fnv(h, pool->vz, n * sizeof(ibm_real));
    h = fnv(h, pool->fx, n * sizeof(ibm_real)); h = fnv(h, pool->fy, n * sizeof(ibm_real)); h = fnv(h, pool->fz, n * sizeof(ibm_real));
    return h;
}

static void print_log(void *user, ibm_log_level level, const char *msg)
{
    (void)user; (void)level;
    fprintf(stderr, "bench_dem: %s\n", msg);
}

static int scene(int nx, int ny, int prefetch, run *out)
{
    const int nz = 10;
    const double A = 0.85, J = 0.05;
    size_t n = (size_t)nx * (size_t)ny * (size_t)nz, bytes = ibm_pool_mem_size(n, 0);
    void *mem = malloc(bytes);
    ibm_pool pool;
    ibm_dem_desc d = ibm_dem_default_desc();
    ibm_dem *dem = NULL;
    ibm_dem_report r1, r2;
    uint64_t s = 12345;
    int ix, iy, iz;
    double t0, t1;
    if (!mem || ibm_pool_init(&pool, n, 0, mem, bytes) != IBM_OK) { free(mem); return 1; }
    for (iz = 0; iz < nz; iz++) for (iy = 0; iy < ny; iy++) for (ix = 0; ix < nx; ix++) {
        ibm_agent a;
        double jx = J * (2.0 * uni(&s) - 1.0), jy = J * (2.0 * uni(&s) - 1.0), jz = J * (2.0 * uni(&s) - 1.0);
        memset(&a, 0, sizeof a);
        a.x = (ix + 0.5) * A + jx; a.y = (iy + 0.5) * A + jy; a.z = 0.5 + iz * A + jz;
        a.radius = a.outer_radius = 0.5;
        a.mass = 4.0 * 3.14159265358979323846 / 3.0 * 0.125;
        ibm_pool_add(&pool, &a, NULL);
    }
    d.capacity = n;
    d.lx = nx * A; d.ly = ny * A;
    d.top_wall = 1 + (nz - 1) * A;
    d.logger.fn = print_log;
    d.params.dt = 7e-4; d.params.kn = 2000; d.params.gamma_n = 50; d.params.limit_damping = true;
    d.params.k_eps = 0; d.params.mu = 0; d.params.skin = 0.2; d.params.link_slack = 0;
    d.params.keep_list = false;   /* LAMMPS's rule (neigh_modify check yes): the same builds, so the same sums and bits */
    d.max_neighbors = 8 * n;
    if (ibm_dem_create(&d, &dem) != IBM_OK) { free(mem); return 1; }
    dem->prefetch = prefetch;
    /* 100 + 900 steps: the split is the KE check at step 100 (LAMMPS
       6.3120604 at 10k); it costs one extra force evaluation and list build */
    t0 = now();
    if (ibm_dem_steps(dem, &pool, 100, &r1) != IBM_OK) return 1;
    t1 = now();
    out->ke100 = ibm_dem_kinetic_energy(&pool) / (double)n;
    {
        double t2 = now();
        if (ibm_dem_steps(dem, &pool, 900, &r2) != IBM_OK) return 1;
        out->seconds = (t1 - t0) + (now() - t2);
    }
    out->ke1000 = ibm_dem_kinetic_energy(&pool) / (double)n;
    out->hash = state_hash(&pool);
    out->cpp = ibm_dem_contacts_per_agent(dem);
    out->neigh = (double)dem->n_pairs / (double)n;
    out->builds = r1.list_builds + r2.list_builds;
    out->bytes_dem = ibm_dem_bytes_per_agent(&d);
    out->bytes_pool = (double)bytes / (double)n;
    out->simd = dem->simd;
    ibm_dem_destroy(dem);
    free(mem);
    return 0;
}

/* --film: the list build of a dense EPS film like Fig. 4(b)'s at 9 days
   (scenes/fig4_delta_low_kappa_low.ini: 82k agents, of which 84 % EPS
   particles of radius 0.29-0.58 um, 13 % bacteria of 0.40-0.85 um with an
   EPS shell, 3 % inert of 0.4 um; one agent per um^3). Here n agents at
   random in a periodic 100 x 40 um box, 1 per um^3 (splitmix64, seed 777).
   Timed: ibm_dem_forces (a list build, its overdamped step bound, and one
   force evaluation), best of reps, with each of ibm_dem.trim's modes. */
typedef struct film_run { double seconds, pairs; int cell_m; uint64_t hash; } film_run;

static int film(size_t n, int reps, int trim, film_run *out)
{
    const double lx = 100e-6, ly = 40e-6, h = (double)n / (lx * ly * 1e12) * 1e-6, rho = 1000;
    size_t bytes = ibm_pool_mem_size(n, 0), i;
    void *mem = malloc(bytes);
    ibm_pool pool;
    ibm_dem_desc d = ibm_dem_default_desc();
    ibm_dem *dem = NULL;
    uint64_t s = 777;
    int k;
    if (!mem || ibm_pool_init(&pool, n, 0, mem, bytes) != IBM_OK) { free(mem); return 1; }
    for (i = 0; i < n; i++) {
        ibm_agent a;
        double u = uni(&s), r;
        memset(&a, 0, sizeof a);
        a.group = u < 0.84 ? IBM_EPS : u < 0.97 ? IBM_HET : IBM_INERT;
        r = a.group == IBM_EPS ? 0.29e-6 + 0.29e-6 * uni(&s) : a.group == IBM_HET ? 0.40e-6 + 0.45e-6 * uni(&s) : 0.4e-6;
        a.x = lx * uni(&s); a.y = ly * uni(&s); a.z = r + h * uni(&s);
        a.radius = a.outer_radius = r;
        a.mass = rho * 4.0 / 3.0 * 3.14159265358979323846 * r * r * r;
        a.eps_mass = a.group == IBM_HET ? 0.2 * a.mass : 0;
        ibm_pool_add(&pool, &a, NULL);
    }
    d.capacity = n;
    d.lx = lx; d.ly = ly;
    d.logger.fn = print_log;
    d.params.overdamped = true;
    d.params.sort_every = 0;
    d.max_neighbors = 200 * n;
    if (ibm_dem_create(&d, &dem) != IBM_OK) { free(mem); return 1; }
    dem->trim = trim;
    out->seconds = 1e30;
    for (k = 0; k < reps; k++) {
        double t0 = now(), t;
        if (ibm_dem_forces(dem, &pool) != IBM_OK) return 1;
        t = now() - t0;
        if (t < out->seconds) out->seconds = t;
    }
    out->pairs = (double)dem->n_pairs / (double)n;
    out->cell_m = dem->cell_m;
    out->hash = state_hash(&pool);
    ibm_dem_destroy(dem);
    free(mem);
    return 0;
}

static int film_table(int reps)
{
    static const size_t sizes[2] = { 20000, 82000 };
    static const int modes[3] = { 1, 2, 0 };   /* ibm_dem.trim: the default, every dense cell, none */
    int k, i, m;
    printf("ibm_dem %s: list build + force evaluation (ibm_dem_forces) of a dense EPS film, 1 core, %s time;\n"
           "columns trimmed where long (the default, A), in every dense cell (B) and nowhere (C), alternating,\n"
           "best of %d calls each, 3 rounds\n", ibm_dem_version(), use_cpu_time ? "CPU" : "wall", reps);
    printf("| N | cell_m | half-list neighbours/agent | A default: ns/agent | B trim everywhere | C no trim | C / A | C / B | forces |\n|---|---|---|---|---|---|---|---|---|\n");
    for (k = 0; k < 2; k++) {
        film_run r[3][3];
        double best[3] = { 1e30, 1e30, 1e30 };
        int same = 1;
        for (i = 0; i < 3; i++)
            for (m = 0; m < 3; m++) {
                if (film(sizes[k], reps, modes[m], &r[m][i])) { fprintf(stderr, "bench_dem: film failed\n"); return 1; }
                if (r[m][i].seconds < best[m]) best[m] = r[m][i].seconds;
                same &= r[m][i].hash == r[0][0].hash;
            }
        printf("| %zu | %d | %.2f | %.0f | %.0f | %.0f | %.2f | %.2f | %s |\n", sizes[k], r[0][0].cell_m, r[0][0].pairs,
               best[0] / (double)sizes[k] * 1e9, best[1] / (double)sizes[k] * 1e9, best[2] / (double)sizes[k] * 1e9,
               best[2] / best[0], best[2] / best[1], same ? "same bits" : "DIFFER");
        fflush(stdout);
    }
    return 0;
}

/* the run's time per particle and step of its 1000 steps, in ns */
static double ns_per_particle_step(const run *r, size_t n)
{
    return r->seconds / (double)n / 1000 * 1e9;
}

static int cmp_run(const void *a, const void *b)
{
    double x = ((const run *)a)->seconds, y = ((const run *)b)->seconds;
    return x < y ? -1 : x > y;
}

int main(int argc, char **argv)
{
    const char *names[3] = { "10k", "100k", "1M" };
    const int dims[3][2] = { { 40, 25 }, { 100, 100 }, { 400, 250 } };
    const double lammps_ns[3] = { 159.9, 180.2, 262.6 };   /* the shared README's medians */
    int want[3] = { 0, 0, 0 }, reps_set = 0, loop_time = 0, any = 0, a, k, simd = -1, ab = 0, prefetch = 1, film_only = 0;
    for (a = 1; a < argc; a++) {
        int matched = 0;
        if (!strcmp(argv[a], "-r") && a + 1 < argc) { reps_set = atoi(argv[++a]); continue; }
        if (!strcmp(argv[a], "--loop-time")) { loop_time = 1; continue; }
        if (!strcmp(argv[a], "--cpu")) { use_cpu_time = 1; continue; }
        if (!strcmp(argv[a], "--no-prefetch")) { prefetch = 0; continue; }
        if (!strcmp(argv[a], "--ab")) { ab = 1; continue; }
        if (!strcmp(argv[a], "--film")) { film_only = 1; continue; }
        for (k = 0; k < 3; k++) if (!strcmp(argv[a], names[k])) { want[k] = 1; any = 1; matched = 1; }
        if (!matched) { fprintf(stderr, "usage: bench_dem [10k] [100k] [1M] [-r RUNS] [--loop-time] [--cpu] [--no-prefetch] [--ab] [--film]\n"); return 2; }
    }
    if (film_only) return film_table(reps_set > 0 ? reps_set : 3);
    /* nothing: 10k and 100k; "1M" alone: all three */
    if (!any || (argc == 2 && want[2])) { want[0] = want[1] = 1; }
    if (!loop_time) {
        printf("ibm_dem %s on the LAMMPS granular scene (confined, 1000 steps, 1 core; %s time)\n", ibm_dem_version(),
               use_cpu_time ? "CPU" : "wall");
        printf("compiler %s, -ffp-contract=off%s%s%s; SSE2 pair kernel %s\n",
#ifdef __VERSION__
               __VERSION__,
#else
               "?",
#endif
#ifdef __OPTIMIZE__
               ", optimized (make's CFLAGS, default -O2 -g)",
#else
               ", NOT optimized",
#endif
#ifdef __AVX2__
               ", AVX2",
#else
               ", baseline x86-64 (no -march)",
#endif
#ifdef __FMA__
               ", FMA",
#else
               "",
#endif
#ifdef IBM__DEM_HAVE_SSE2
               "on"
#else
               "off"
#endif
               );
        printf("| N | runs | ns/particle-step best | median | LAMMPS README ns | contacts/particle end | half-list neighbours/particle | list builds | bytes/agent (pool + dem) | KE/particle step 100 | step 1000 | state hash step 1000 |\n");
        printf("|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    }
    for (k = 0; k < 3; k++) {
        run runs[16];
        int reps = reps_set > 0 ? reps_set : k == 0 ? 5 : k == 1 ? 3 : 1, i;
        size_t n = (size_t)dims[k][0] * (size_t)dims[k][1] * 10;
        if (!want[k]) continue;
        if (reps > 16) reps = 16;
        if (ab) {
            /* the kernel's software prefetch on (A) and off (B), alternating
               in one run (the host's load drifts): best and median of each,
               the ratio of the medians, and the state hashes, which must be
               equal (a prefetch is a hint) */
            run f[16], t[16];
            for (i = 0; i < reps; i++)
                if (scene(dims[k][0], dims[k][1], 1, &f[i]) || scene(dims[k][0], dims[k][1], 0, &t[i])) { fprintf(stderr, "bench_dem: %s failed\n", names[k]); return 1; }
            qsort(f, (size_t)reps, sizeof f[0], cmp_run);
            qsort(t, (size_t)reps, sizeof t[0], cmp_run);
            printf("| %s | %d | A prefetch: best %.1f median %.1f | B no prefetch: best %.1f median %.1f | B / A (medians) %.3f | hashes %s |\n",
                   names[k], reps, ns_per_particle_step(&f[0], n), ns_per_particle_step(&f[reps / 2], n),
                   ns_per_particle_step(&t[0], n), ns_per_particle_step(&t[reps / 2], n),
                   t[reps / 2].seconds / f[reps / 2].seconds, f[0].hash == t[0].hash ? "equal" : "DIFFER");
            fflush(stdout);
            continue;
        }
        for (i = 0; i < reps; i++) if (scene(dims[k][0], dims[k][1], prefetch, &runs[i])) { fprintf(stderr, "bench_dem: %s failed\n", names[k]); return 1; }
        qsort(runs, (size_t)reps, sizeof runs[0], cmp_run);
        if (loop_time) { printf("ibm loop time: %.6f s (N %zu, best of %d)\n", runs[0].seconds, n, reps); continue; }
        simd = runs[0].simd;
        printf("| %s | %d | %.1f | %.1f | %.1f | %.4f | %.2f | %llu | %.0f + %.0f | %.8g | %.8g | %016llx |\n",
               names[k], reps, ns_per_particle_step(&runs[0], n), ns_per_particle_step(&runs[reps / 2], n),
               lammps_ns[k], runs[0].cpp, runs[0].neigh, (unsigned long long)runs[0].builds,
               runs[0].bytes_pool, runs[0].bytes_dem, runs[0].ke100, runs[0].ke1000, (unsigned long long)runs[0].hash);
        fflush(stdout);
    }
    if (!loop_time && simd >= 0)
        printf("pair kernel used: %s\n", simd == 3 ? "eight-lane AVX-512, with the Verlet pass and the list scans eight at a time (chosen at run time, same bits)"
                                          : simd == 2 ? "SSE2 in AVX encoding (chosen at run time, same bits)" : simd == 1 ? "SSE2" : "scalar");
    if (!loop_time)
        printf("LAMMPS (README): KE/particle at step 100 6.3120604 / 6.3083303 / 6.3218116, at 1000 0.15498901 / 0.14597778 / 0.15035145;\n"
               "contacts/particle 9.43; 48 / 60 / 68 list builds. Builds here include one extra at step 100 (the KE check).\n");
    return 0;
}
