/* bench_grid: time against error for every solver of ibm_grid.h.
   Prints tables, asserts nothing. Built by `make bench` with the Makefile's
   flags (-O2 -g -ffp-contract=off); the flags are printed with the table.
   Timings are wall-clock, best of N repeats where N > 1 (shared machine).
   The explicit baseline runs at its Gershgorin stability limit (cfl = 1:
   dt = h^2 / (6 D) on these grids) and, like every solver, stops on the
   true residual. */
#define _POSIX_C_SOURCE 199309L
#define IBM_IMPLEMENTATION
#include "ibm.h"
#include "ibm_grid.h"
#include <stdio.h>
#include <time.h>
#include <math.h>
#include <string.h>

#ifndef BENCH_FLAGS
#define BENCH_FLAGS "-O2 -g -ffp-contract=off (the Makefile's)"
#endif

#define NT 9                          /* targets 1e-2 .. 1e-10 */
#define PI 3.14159265358979323846

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

typedef struct crossing {
    double t0;
    int hit[NT];
    double sweeps[NT], work[NT], time[NT], res[NT];
    int last_sweeps;
    double last_work, last_res, half_res, last_time;
    int half_sweeps;
    int have1;
    double work1, res1;               /* after the first iteration (multigrid: the full-multigrid start) */
} crossing;

static void trace(void *user, int solute, int sweeps, double work, double residual)
{
    crossing *c = (crossing *)user;
    double t = now() - c->t0;
    int i;
    (void)solute;
    for (i = 0; i < NT; i++) {
        double target = pow(10.0, -2 - i);
        if (!c->hit[i] && residual <= target) {
            c->hit[i] = 1; c->sweeps[i] = sweeps; c->work[i] = work; c->time[i] = t; c->res[i] = residual;
        }
    }
    if (sweeps >= 2 * c->half_sweeps + 2 || c->half_sweeps == 0) { c->half_sweeps = sweeps; c->half_res = residual; }
    if (sweeps == 1 && !c->have1) { c->have1 = 1; c->work1 = work; c->res1 = residual; }
    c->last_sweeps = sweeps; c->last_work = work; c->last_res = residual; c->last_time = t;
}

/* A biofilm-like biomass: HET at 20 kg/m^3 in every voxel below a rough
   surface 6..14 voxels high (a sine pattern), which also sets the biofilm
   diffusivity (0.8 D) there. */
static void biofilm(ibm_grid *g)
{
    ibm_real *rho = ibm_grid_density(g, IBM_HET);
    int i, j, k;
    for (k = 0; k < g->nz; k++)
        for (j = 0; j < g->ny; j++)
            for (i = 0; i < g->nx; i++) {
                double top = 10 + 4 * sin(2 * PI * i / 30.0 * 3) * cos(2 * PI * j / 12.0);
                if (k < top) rho[ibm_grid_index(g, i, j, k)] = 20.0;
            }
    ibm_grid_biomass_changed(g);
}

static ibm_grid *make(int nx, int ny, int nz, int with_biomass)
{
    ibm_grid_desc d = ibm_grid_default_desc();  /* Table 1, paper BCs, h = 100/30 um */
    ibm_grid *g = NULL;
    d.nx = nx; d.ny = ny; d.nz = nz;
    memset(&d.box, 0, sizeof d.box);
    if (ibm_grid_create(&d, &g) != IBM_OK) return NULL;
    if (with_biomass) biofilm(g);
    return g;
}

static double explicit_tol = 1e-10;   /* `bench_grid large`: 1e-6 */

/* One cold solve (S = 0) to 1e-10 with solver s, capped at cap sweeps. */
static void run(ibm_grid *g, ibm_grid_solver s, int cap, crossing *c)
{
    ibm_grid_params p = g->p;
    ibm_grid_report rep;
    p.solver = s;
    p.tol = s == IBM_SOLVER_EXPLICIT ? explicit_tol : 1e-10;
    p.max_sweeps = cap;
    ibm_grid_set_params(g, &p);
    memset(c, 0, sizeof *c);
    ibm_grid_fill(g, 0, 0);
    g->trace = trace;
    g->trace_user = c;
    c->t0 = now();
    ibm_grid_solve(g, 0, &rep);
    g->trace = NULL;
}

static const char *names[4] = { "multigrid", "SOR (red-black)", "Jacobi", "explicit (NUFEB)" };

static void table(const char *title, int nx, int ny, int nz, const int cap[4], const int reps[4])
{
    ibm_grid *g = make(nx, ny, nz, 1);
    double n = (double)nx * ny * nz;
    int s, i, r;
    double mg6 = 0, ex6 = 0;
    crossing keep[4];
    if (!g) { printf("cannot allocate %d x %d x %d\n", nx, ny, nz); return; }
    printf("\n%s: %d x %d x %d voxels (h = %.3g um), periodic x y, no-flux z=0, Dirichlet top S_b = %g kg/m^3,\n",
           title, nx, ny, nz, g->h * 1e6, g->p.bulk[0]);
    printf("Table 1 Monod (mu_m 1/h, Ks 3.5e-5, Y 0.61), HET 20 kg/m^3 below a rough surface 6..14 voxels high. Cold start S = 0.\n");
    printf("residual = ||r||_2 / (||diag||_2 S_b), the true residual. 'eq' = fine-sweep equivalents (MG work units).\n");
    printf("%-17s %7s %12s %11s %11s %9s  %s\n", "solver", "target", "sweeps(eq)", "time (ms)", "residual", "ns/vx-sw", "note");
    for (s = 0; s < 4; s++) {
        crossing best, c;
        int have = 0;
        memset(&best, 0, sizeof best);
        for (r = 0; r < reps[s]; r++) {
            run(g, (ibm_grid_solver)s, cap[s], &c);
            if (!have) { best = c; have = 1; }
            else for (i = 0; i < NT; i++) if (c.hit[i] && c.time[i] < best.time[i]) best.time[i] = c.time[i];
        }
        keep[s] = best;
        for (i = 0; i < NT; i++) {
            double target = pow(10.0, -2 - i);
            if (best.hit[i]) {
                printf("%-17s %7.0e %12.1f %11.3f %11.2e %9.2f\n", i == 0 ? names[s] : "", target, best.work[i],
                       1e3 * best.time[i], best.res[i], best.work[i] > 0 ? 1e9 * best.time[i] / (best.work[i] * n) : 0);
                if (i == 4) { if (s == 0) mg6 = best.work[i]; if (s == 3) ex6 = best.work[i]; }
            } else {
                /* capped: extrapolate at the asymptotic rate of the last half of the run */
                double rate = log(best.last_res / best.half_res) / (best.last_sweeps - best.half_sweeps);
                double extra = rate < 0 ? log(target / best.last_res) / rate : 1e300;
                double sw = best.last_sweeps + extra;
                double per = best.last_time / (best.last_work > 0 ? best.last_work : 1);
                printf("%-17s %7.0e %11.3g+ %10.4g+ %11s %9.2f  lower bound: run stopped at %d sweeps (residual %.2e), extrapolated\n",
                       i == 0 ? names[s] : "", target, sw, 1e3 * per * sw, "-", 1e9 * per / n, best.last_sweeps, best.last_res);
                if (i == 4 && s == 3) ex6 = sw;
            }
        }
    }
    {
        /* a model for the explicit baseline's slow mode with this biofilm: the
           diffusion layer between the biofilm (absorbing, ~10 voxels high) and
           the Dirichlet top, rate 1 - (2/6)(1 - cos(pi / (nz - 10))) per sweep
           at dt = 1 / (6 D) */
        double rate = 1 - 2.0 / 6.0 * (1 - cos(PI / (nz - 10.0)));
        printf("   explicit by the diffusion-layer model (%d voxels between biofilm and top): %.3g sweeps from 1e-3 to 1e-6\n",
               nz - 10, log(1e3) / -log(rate));
    }
    if (mg6 > 0 && ex6 > 0) {
        const crossing *m = &keep[0], *e = &keep[3];
        printf("=> to 1e-6 from cold: multigrid %.1f sweep-eq, explicit %.3g%s sweeps: %.0fx%s fewer\n", mg6, ex6,
               ex6 > cap[3] ? "+" : "", ex6 / mg6, ex6 > cap[3] ? "+" : "");
        /* why the ratio is what it is: cost per decimal digit of residual
           (1e-6 -> 1e-10, the asymptotic regime) and the fixed costs */
        if (m->hit[8] && e->hit[8])
            printf("   per digit (1e-6 -> 1e-10): explicit %.0f sweeps, multigrid %.1f eq (%.1f Newton cycles): %.0fx per digit\n",
                   (e->work[8] - e->work[4]) / 4, (m->work[8] - m->work[4]) / 4, (m->sweeps[8] - m->sweeps[4]) / 4,
                   (e->work[8] - e->work[4]) / (m->work[8] - m->work[4]));
        if (m->have1)
            printf("   1000x would need multigrid <= %.2f eq to 1e-6; fixed costs: the cold start's residual check 1 eq, the\n"
                   "   final check 1 eq; the full-multigrid start (all coarse work + interpolation) ends at residual %.2e\n"
                   "   after %.2f eq (its check included), still %.1f digits above 1e-6\n",
                   ex6 / 1000, m->res1, m->work1, log10(m->res1 / 1e-6));
    }
    printf("   ('+': lower bound. A capped run is extrapolated at the per-sweep rate of its last half; for these\n"
           "   symmetric iterations that rate only slows as the run goes on, so the true count is larger.)\n");
    ibm_grid_destroy(g);
}

/* Multigrid to 1e-6 from cold, best of 50; and a warm re-solve after the
   biomass grew by 5 % (what happens after each biological step). */
static void mg_cold_and_warm(void)
{
    ibm_grid *g = make(30, 12, 30, 1);
    ibm_grid_params p;
    ibm_grid_report rep;
    double best = 1e300, bestw = 1e300, t;
    int r, cycles = 0, wcycles = 0;
    size_t v;
    if (!g) return;
    p = g->p; p.tol = 1e-6; p.solver = IBM_SOLVER_MULTIGRID;
    ibm_grid_set_params(g, &p);
    for (r = 0; r < 50; r++) {
        ibm_grid_fill(g, 0, 0);
        t = now();
        ibm_grid_solve(g, 0, &rep);
        t = now() - t;
        if (t < best) best = t;
        cycles = rep.sweeps;
    }
    printf("\nmultigrid, 30 x 12 x 30, Monod, to 1e-6 from S = 0: full-multigrid start + %d Newton V(2,1) cycles, %.1f eq,\n"
           "   %.3f ms (best of 50; target < 2 ms)\n", cycles - 1, rep.work, 1e3 * best);
    for (r = 0; r < 20; r++) {
        ibm_real *rho = ibm_grid_density(g, IBM_HET);
        ibm_grid_fill(g, 0, 0);
        ibm_grid_solve(g, 0, &rep);
        for (v = 0; v < g->n; v++) rho[v] *= 1.05;
        t = now();
        ibm_grid_solve(g, 0, &rep);
        t = now() - t;
        for (v = 0; v < g->n; v++) rho[v] /= 1.05;
        if (t < bestw) bestw = t;
        wcycles = rep.sweeps;
    }
    printf("multigrid warm start after the biomass grew 5 %%, to 1e-6: %d cycles, %.3f ms (best of 20)\n", wcycles, 1e3 * bestw);
    ibm_grid_destroy(g);
}

/* The stencil alone (no biomass: no kinetics calls), ns per voxel-sweep
   against the ~0.6 ns/voxel-sweep memory-bandwidth floor. */
static void kernel_cost(int nx, int ny, int nz)
{
    ibm_grid *g = make(nx, ny, nz, 0);
    ibm_grid *gb = make(nx, ny, nz, 1);
    int s;
    double n = (double)nx * ny * nz;
    if (!g || !gb) return;
    printf("%4d x %4d x %4d ", nx, ny, nz);
    for (s = 1; s < 4; s++) {
        ibm_grid *G = s == 3 ? gb : g;   /* explicit on the biofilm: kinetics per active voxel */
        ibm_grid_params p = G->p;
        ibm_grid_report rep;
        double best = 1e300, t;
        int r, sweeps = (int)(4e7 / n) + 2;
        p.solver = (ibm_grid_solver)s; p.tol = 1e-300; p.max_sweeps = sweeps; p.check_period = 1000000;
        ibm_grid_set_params(G, &p);
        for (r = 0; r < 3; r++) {
            ibm_grid_fill(G, 0, 0);
            t = now();
            ibm_grid_solve(G, 0, &rep);
            t = now() - t;
            if (t < best) best = t;
        }
        printf("  %-9s %6.2f", s == 1 ? "SOR" : s == 2 ? "Jacobi" : "expl+bio", 1e9 * best / (rep.work * n));
    }
    printf("   ns per voxel-sweep\n");
    ibm_grid_destroy(g);
    ibm_grid_destroy(gb);
}

/* Multigrid against the explicit baseline to 1e-6 from cold when the sink
   is weak: no biomass, and the paper's inoculum (40 cells of 1 um on the
   substratum, deposited into their voxels). Then the slowest diffusive mode
   spans the whole height and the explicit iteration needs ~(2 nz / pi)^2
   sweeps per e-fold. */
static void weak_sink(int nx, int ny, int nz, int cap)
{
    int pass;
    for (pass = 0; pass < 2; pass++) {
        ibm_grid *g = make(nx, ny, nz, 0);
        crossing c;
        double mg = 0, ex = 0, mgt = 0, ext = 0;
        int s;
        const char *note = "";
        if (!g) return;
        if (pass == 1) {
            ibm_real *rho = ibm_grid_density(g, IBM_HET);
            double m = 150.0 * PI / 6 * 1e-18;   /* 1 um cell at 150 kg/m^3 */
            int a;
            for (a = 0; a < 40; a++) {
                int i = (int)((a % 10) * nx / 10.0 + 0.5 * nx / 10.0), j = (int)((a / 10) * ny / 4.0 + 0.5 * ny / 4.0);
                rho[ibm_grid_index(g, i, j, 0)] += m / (g->h * g->h * g->h);
            }
            ibm_grid_biomass_changed(g);
        }
        for (s = 0; s < 4; s += 3) {
            run(g, (ibm_grid_solver)s, s == 0 ? 200 : cap, &c);
            if (c.hit[4]) { if (s == 0) { mg = c.work[4]; mgt = c.time[4]; } else { ex = c.work[4]; ext = c.time[4]; } }
            else if (s == 3) {
                double rate = log(c.last_res / c.half_res) / (c.last_sweeps - c.half_sweeps);
                ex = c.last_sweeps + log(1e-6 / c.last_res) / rate;
                ext = c.last_time / c.last_sweeps * ex;
                note = " (explicit: lower bound, extrapolated from a capped run)";
            }
        }
        printf("%4d x %4d x %4d %-17s multigrid %5.1f eq %8.3f ms | explicit %9.3g sweeps %10.4g ms | %6.0fx fewer%s\n",
               nx, ny, nz, pass == 0 ? "no biomass" : "40-cell inoculum", mg, 1e3 * mgt, ex, 1e3 * ext, ex / mg, note);
        if (pass == 0) {
            /* theory for the explicit iteration without biomass. dt = 2 / max
               (diag + off-diagonal sum) = 2 / (12 D). The cold-start error is -S_b everywhere;
               its slowest component is phi_0(j) = cos(theta (j + 1/2)), theta =
               pi / (2 nz) (an exact eigenvector of the cell-centred no-flux /
               Dirichlet operator, eigenvalue 2 D (1 - cos theta)), decaying by
               1 - (2/6)(1 - cos theta) per sweep. Its share of the relative
               residual starts at |lambda c0| ||phi_0|| / (||d|| S_b). */
            double th = PI / (2.0 * nz), lam = 2 * (1 - cos(th)), rate = 1 - lam / 6.0;
            double pp = 0, p1 = 0, dd = 0, amp, sweeps;
            int jz;
            for (jz = 0; jz < nz; jz++) {
                double ph = cos(th * (jz + 0.5)), dj = jz == 0 ? 5 : jz == nz - 1 ? 7 : 6;
                pp += ph * ph; p1 += ph; dd += dj * dj;
            }
            amp = lam * (p1 / pp) * sqrt(pp) / sqrt(dd);   /* D, S_b and nx ny cancel */
            sweeps = log(amp / 1e-6) / -log(rate);
            printf("%17s explicit, no biomass, by theory: %.3g sweeps (slowest mode: residual share %.2e, rate 1 - %.2e): %.0fx\n",
                   "", sweeps, amp, lam / 6.0, sweeps / mg);
        }
        ibm_grid_destroy(g);
    }
}

/* The explicit baseline at NUFEB's own pseudo-time step (1e-4 s, the
   diffusion step of the paper's parameters) rather than at the largest stable step
   the table uses, to 1e-6 from S = 0, against multigrid. */
static void nufeb_step(int with_biomass)
{
    ibm_grid *g = make(30, 12, 30, with_biomass);
    ibm_grid_params p = g->p;
    double h = g->h, dt_stable = h * h / (6 * p.diffusivity[0]);
    crossing c, m;
    p.cfl = 1e-4 / dt_stable;
    ibm_grid_set_params(g, &p);
    run(g, IBM_SOLVER_EXPLICIT, 400000, &c);
    p.cfl = 1;
    ibm_grid_set_params(g, &p);
    run(g, IBM_SOLVER_MULTIGRID, 200, &m);
    printf("  30 x 12 x 30 %-14s explicit at dt = 1e-4 s (cfl %.4f): %s%.0f sweeps to 1e-6; multigrid %.1f eq: %.0fx fewer\n",
           with_biomass ? "Monod biofilm" : "no biomass", 1e-4 / dt_stable, c.hit[4] ? "" : "more than ",
           c.hit[4] ? c.sweeps[4] : (double)c.last_sweeps, m.work[4], (c.hit[4] ? c.sweeps[4] : (double)c.last_sweeps) / m.work[4]);
    ibm_grid_destroy(g);
}

/* `bench_grid quick`: only the multigrid timing and the kernel costs (for a
   re-run when the machine is quieter); `bench_grid large`: only the
   128 x 128 x 64 table, with the explicit baseline run to 1e-6 instead of
   capped at 400 sweeps (~9400 sweeps, minutes of CPU); no argument:
   everything. */
int main(int argc, char **argv)
{
    int quick = argc > 1 && strcmp(argv[1], "quick") == 0;
    int large = argc > 1 && strcmp(argv[1], "large") == 0;
    static const int cap_small[4] = { 200, 20000, 200000, 200000 };
    static const int rep_small[4] = { 10, 3, 1, 1 };
    static const int cap_big[4] = { 200, 1500, 400, 400 };
    static const int rep_big[4] = { 2, 1, 1, 1 };
    printf("ibm_grid %s benchmark. Compiler: %s, flags %s.\n", ibm_grid_version(),
#ifdef __VERSION__
           __VERSION__,
#else
           "unknown",
#endif
           BENCH_FLAGS);
    printf("Wall time includes the residual checks (every sweep for explicit/Jacobi, where they are free; every 4 for SOR; every cycle for MG).\n");
    if (large) {
        static const int cap_large[4] = { 200, 1500, 400, 20000 };
        explicit_tol = 1e-6;
        table("large grid", 128, 128, 64, cap_large, rep_big);
        return 0;
    }
    if (quick) {
        mg_cold_and_warm();
        printf("\nkernel cost (SOR and Jacobi without biomass; explicit with the biofilm, i.e. with kinetics calls):\n");
        kernel_cost(30, 12, 30);
        kernel_cost(128, 128, 64);
        return 0;
    }
    table("paper grid", 30, 12, 30, cap_small, rep_small);
    mg_cold_and_warm();
    printf("\nweak sinks, to 1e-6 from S = 0 (the case of a young biofilm):\n");
    weak_sink(30, 12, 30, 60000);
    weak_sink(128, 128, 64, 300);
    printf("   (no biomass the solution is S = S_b everywhere, which the full-multigrid start finds on its coarsest\n"
           "   level, and the 40 cells barely change it: these rows measure the explicit baseline's slowest diffusive\n"
           "   mode, not multigrid; the biofilm tables are the test of multigrid)\n");
    printf("\nthe explicit baseline at NUFEB's pseudo-time step (1e-4 s) instead of the largest stable one (%.3g s):\n",
           (100e-6 / 30) * (100e-6 / 30) / (6 * 1.6e-9));
    nufeb_step(1);
    nufeb_step(0);
    table("large grid", 128, 128, 64, cap_big, rep_big);
    printf("\nkernel cost (SOR and Jacobi without biomass; explicit with the biofilm, i.e. with kinetics calls):\n");
    kernel_cost(30, 12, 30);
    kernel_cost(128, 128, 64);
    printf("memory-bandwidth floor: about 0.6 ns per voxel-sweep (one field read and written, 16 B at ~25 GB/s).\n");
    return 0;
}
