/* Tests of ibm_grid.h: every number is checked against an independent
   expectation (an exact discrete solution, an analytic solution, a
   conservation law, or the theory of the iteration), with the tolerance
   justified where it is asserted. */
#include <stdarg.h>
#include <stddef.h>
#include <setjmp.h>
#include <stdint.h>
#include <cmocka.h>

/* cmocka's assert, so that a NULL the API must refuse can be tested
   (expect_assert_failure); an assertion that fails unexpectedly still fails
   its test */
#define IBM_ASSERT(c) mock_assert(!!(c), #c, __FILE__, __LINE__)
/* zeroed blocks, so that the refusal tests' byte-for-byte comparisons of a
   whole grid read no uninitialised scratch (valgrind would flag the memcmp;
   the library initialises everything it reads) */
#include <stdlib.h>
#define IBM_MALLOC(sz, ctx) ((void)(ctx), calloc(1, (sz)))
#define IBM_FREE(p, ctx) ((void)(ctx), free(p))
#define IBM_IMPLEMENTATION
#include "ibm.h"
#include "ibm_grid.h"

#include <float.h>
#include <math.h>
#include <string.h>
#include <stdio.h>
#include <stdlib.h>

#define PI 3.14159265358979323846

/* ---- helpers ------------------------------------------------------------ */

static const ibm_grid_solver all_solvers[4] = {
    IBM_SOLVER_MULTIGRID, IBM_SOLVER_SOR, IBM_SOLVER_JACOBI, IBM_SOLVER_EXPLICIT
};

/* R = -k rho0 S (first order) through the reaction hook. */
static double first_k;
static void first_order(void *u, const ibm_real *c, const ibm_real *rho, ibm_real *R, ibm_real *dR)
{
    (void)u;
    R[0] = -first_k * rho[0] * c[0];
    dR[0] = -first_k * rho[0];
}

/* R = -rho0 (a point sink of strength rho0 h^3 per voxel, S-independent). */
static void constant_sink(void *u, const ibm_real *c, const ibm_real *rho, ibm_real *R, ibm_real *dR)
{
    (void)u; (void)c;
    R[0] = -rho[0];
    dR[0] = 0;
}

/* A grid of nx x ny x nz voxels of h = 1 um, one solute of diffusivity D
   and ratio 1, bulk Sb, paper BCs, given solver; reaction hook optional. */
static ibm_grid *make_grid(int nx, int ny, int nz, double D, double Sb, ibm_grid_solver solver,
                           ibm_grid_reaction_fn fn)
{
    ibm_grid_desc d = ibm_grid_default_desc();
    ibm_grid *g = NULL;
    d.nx = nx; d.ny = ny; d.nz = nz; d.h = 1e-6;
    memset(&d.box, 0, sizeof d.box);
    d.reaction = fn;
    d.params.diffusivity[0] = D;
    d.params.biofilm_ratio[0] = 1;
    d.params.bulk[0] = Sb;
    d.params.solver = solver;
    assert_int_equal(ibm_grid_create(&d, &g), IBM_OK);
    return g;
}

static void fill_density(ibm_grid *g, int group, double value)
{
    size_t v;
    ibm_real *rho = ibm_grid_density(g, group);
    for (v = 0; v < g->n; v++) rho[v] = value;
    ibm_grid_biomass_changed(g);
}

/* Exact discrete solution of the first-order problem on a column of N voxels
   with no flux at z = 0 and S_s at the top face (the formula). */
static double exact_first_order(double k, double D, double h, double Ss, int N, int j)
{
    double th = acosh(1 + k * h * h / (2 * D));
    return Ss * cosh(th * (j + 0.5)) / (cosh(th * N) * cosh(th / 2));
}

/* One HET growth process, Monod in solute 0 with half-saturation K,
   specific rate mu and stoichiometry -1/Y: a sink of mu/Y * X * S/(K+S). */
static void monod_kinetics(ibm_kinetics *k, double mu, double K, double Y)
{
    ibm_process pr;
    ibm_kinetics_preset_table1(k);
    k->n_processes = 0;
    memset(&pr, 0, sizeof pr);
    strcpy(pr.name, "growth");
    pr.group = IBM_HET;
    pr.kind = IBM_GROWTH;
    pr.rate_max = mu;
    pr.n_factors = 1;
    pr.factor[0].solute = 0;
    pr.factor[0].kind = IBM_MONOD;
    pr.factor[0].K = K;
    pr.stoich[0] = -1.0 / Y;
    assert_int_equal(ibm_kinetics_add_process(k, &pr), IBM_OK);
}

static char last_msg[512];
static void keep_msg(void *user, ibm_log_level level, const char *msg)
{
    (void)user; (void)level;
    strncpy(last_msg, msg, sizeof last_msg - 1);
    last_msg[sizeof last_msg - 1] = '\0';
}

/* ---- exact discrete solutions --------------------------------------------- */

/* The first-order problem with k h^2 / (2 D) = 0.005: the exact discrete
   solution to 1e-10 relative at every voxel, for every solver, in a column
   and in 3D with periodic x, y. Tolerance: the error is A^-1 r; the smallest
   eigenvalue of the operator over its diagonal is ~(k h^2 + D (pi/(2N))^2 h^0)
   / (6 D) ~ 2e-3, and S varies by cosh(theta N) ~ 10 over the column, so a
   relative residual of 1e-14 bounds the pointwise relative error by about
   1e-14 * 10 / 2e-3 = 5e-11 < 1e-10. */
static void check_first_order(int nx, int ny)
{
    const int N = 30;
    const double D = 1e-9, h = 1e-6, Ss = 2e-3;
    int s;
    first_k = 0.005 * 2 * D / (h * h);
    for (s = 0; s < 4; s++) {
        ibm_grid *g = make_grid(nx, ny, N, D, Ss, all_solvers[s], first_order);
        ibm_grid_params p = g->p;
        ibm_grid_report rep;
        double worst = 0;
        size_t v;
        int k;
        p.tol = 1e-14;
        /* explicit: at cfl = 1 (the Gershgorin limit 2 / (4 D + k h^2)) the
           column's highest mode, eigenvalue 2 D (1 + cos(pi / 2N)) + k h^2,
           decays by only 1 - 1.4e-3 per sweep and the iteration reaches its
           rounding floor (4e-14, measured) before 1e-14; at 0.95 that mode
           decays by 0.90 per sweep */
        if (all_solvers[s] == IBM_SOLVER_EXPLICIT) p.cfl = 0.95;
        assert_int_equal(ibm_grid_set_params(g, &p), IBM_OK);
        fill_density(g, 0, 1);
        assert_int_equal(ibm_grid_solve(g, 0, &rep), IBM_OK);
        assert_int_equal(rep.stop, IBM_GRID_CONVERGED);
        for (k = 0; k < N; k++) {
            double ex = exact_first_order(first_k, D, h, Ss, N, k);
            for (v = 0; v < (size_t)nx * ny; v++) {
                double e = fabs(g->conc[v + (size_t)nx * ny * k] - ex) / ex;
                if (e > worst) worst = e;
            }
        }
        assert_true(worst < 1e-10);
        ibm_grid_destroy(g);
    }
}

static void test_first_order_column(void **state) { (void)state; check_first_order(1, 1); }
static void test_first_order_3d(void **state) { (void)state; check_first_order(6, 5); }

/* Supply from the substratum (Fig. 7 setting) is the mirror image: the same
   exact solution with j counted from the top. Also with Dirichlet at both
   ends the solution is the symmetric cosh profile, by the same argument
   (each half is the no-flux problem of N/2 voxels). Tolerance as above. */
static void test_substratum_supply_and_two_sided(void **state)
{
    const int N = 30;
    const double D = 1e-9, h = 1e-6, Ss = 1.0;
    ibm_grid *g;
    ibm_grid_params p;
    int k, pass;
    (void)state;
    first_k = 0.005 * 2 * D / (h * h);
    for (pass = 0; pass < 2; pass++) {
        g = make_grid(3, 4, N, D, Ss, IBM_SOLVER_MULTIGRID, first_order);
        p = g->p;
        ibm_grid_params_bc(&p, IBM_GRID_BC_SUBSTRATUM);
        if (pass == 1) p.bc[IBM_FACE_ZHI] = IBM_BC_DIRICHLET;
        p.tol = 1e-14;
        assert_int_equal(ibm_grid_set_params(g, &p), IBM_OK);
        fill_density(g, 0, 1);
        assert_int_equal(ibm_grid_solve(g, 0, NULL), IBM_OK);
        for (k = 0; k < N; k++) {
            double ex = pass == 0 ? exact_first_order(first_k, D, h, Ss, N, N - 1 - k)
                                  : exact_first_order(first_k, D, h, Ss, N / 2, k < N / 2 ? N / 2 - 1 - k : k - N / 2);
            double got = g->conc[ibm_grid_index(g, 1, 2, k)];
            assert_true(fabs(got - ex) / ex < 1e-10);
        }
        ibm_grid_destroy(g);
    }
}

/* Second order: against the continuous profile S_s cosh(z / lambda) /
   cosh(L / lambda) the max error falls by ~4 per halving of h. The
   leading error is C h^2 with corrections O(h^4), so by N = 16 the ratio of
   successive errors is within 10 % of 4. */
static void test_grid_convergence(void **state)
{
    const double D = 1e-9, L = 40e-6, Ss = 1.0, lambda = 10e-6;
    double err[4];
    int m;
    (void)state;
    for (m = 0; m < 4; m++) {
        int N = 16 << m, k;
        double h = L / N, worst = 0;
        ibm_grid_desc d = ibm_grid_default_desc();
        ibm_grid *g = NULL;
        d.nx = 1; d.ny = 1; d.nz = N; d.h = h;
        memset(&d.box, 0, sizeof d.box);
        d.reaction = first_order;
        d.params.diffusivity[0] = D; d.params.biofilm_ratio[0] = 1; d.params.bulk[0] = Ss;
        d.params.tol = 1e-13;
        first_k = D / (lambda * lambda);
        assert_int_equal(ibm_grid_create(&d, &g), IBM_OK);
        fill_density(g, 0, 1);
        assert_int_equal(ibm_grid_solve(g, 0, NULL), IBM_OK);
        for (k = 0; k < N; k++) {
            double z = (k + 0.5) * h, ex = Ss * cosh(z / lambda) / cosh(L / lambda);
            double e = fabs(g->conc[k] - ex);
            if (e > worst) worst = e;
        }
        err[m] = worst;
        ibm_grid_destroy(g);
    }
    for (m = 0; m < 3; m++) {
        double ratio = err[m] / err[m + 1];
        assert_true(ratio > 3.6 && ratio < 4.4);
    }
}

/* ---- zero-order sinks, through the core's kinetics -------------------- */

/* A Monod sink with K = 1e-4 S_s is zero order to 2e-4 wherever S >= S_s/2.
   Fully penetrated (S(0) = S_s / 2): the continuous solution is
   S_s - c (L^2 - z^2), c = k0 / (2 D); the cell-centred scheme reproduces a
   quadratic exactly in the interior and at the no-flux face, and the
   Dirichlet face shifts it by exactly -c h^2 / 4 (checked by hand: the top
   row's defect is D c / 2 and a uniform shift delta changes that row by
   -2 D delta / h^2). So the discrete solution is known in closed form; the
   remaining difference is the Monod factor, a relative rate error below
   K / (S_s / 2) = 2e-4 on a drop of S_s / 2: at most 1e-4 S_s. */
static void test_zero_order_full_penetration(void **state)
{
    const int N = 40;
    const double h = 1e-6, L = N * h, Ss = 1e-3, X = 10.0, Y = 0.5;
    ibm_grid_desc d = ibm_grid_default_desc();
    ibm_grid *g = NULL;
    double D, k0, c;
    int k, s;
    (void)state;
    for (s = 0; s < 2; s++) {
        d = ibm_grid_default_desc();
        d.nx = 2; d.ny = 2; d.nz = N; d.h = h;
        memset(&d.box, 0, sizeof d.box);
        monod_kinetics(&d.kinetics, 1e-4, 1e-4 * Ss, Y);
        k0 = 1e-4 / Y * X;                       /* kg/m^3/s */
        D = k0 * L * L / Ss;                     /* so that c L^2 = S_s / 2 */
        c = k0 / (2 * D);
        d.params.diffusivity[0] = D; d.params.biofilm_ratio[0] = 1; d.params.bulk[0] = Ss;
        d.params.tol = 1e-12;
        d.params.solver = s == 0 ? IBM_SOLVER_MULTIGRID : IBM_SOLVER_SOR;
        assert_int_equal(ibm_grid_create(&d, &g), IBM_OK);
        fill_density(g, IBM_HET, X);
        ibm_grid_fill(g, 0, Ss);
        assert_int_equal(ibm_grid_solve(g, 0, NULL), IBM_OK);
        for (k = 0; k < N; k++) {
            double z = (k + 0.5) * h, ex = Ss - c * (L * L - z * z) - c * h * h / 4;
            assert_true(fabs(g->conc[ibm_grid_index(g, 1, 1, k)] - ex) < 1e-4 * Ss);
        }
        ibm_grid_destroy(g);
    }
}

/* Partially penetrated: penetration depth l = sqrt(2 D S_s / k0) = 0.4 L;
   S = c (z - z0)^2 above z0 = L - l and 0 below. Both solvers, from a cold
   start (S = 0) and from a hot one (S = S_s): the field stays >= 0 (the
   positivity limiter), converges, and matches the free-boundary solution
   to 1e-2 S_s. Tolerance: the discrete free boundary sits within a voxel of
   z0, which changes S near it by c h^2 ~ S_s (h / l)^2 = 6e-4 S_s here, and
   the Monod tail (K = 1e-5 S_s) adds a layer of width ~ sqrt(D K / k0)
   ~ 2e-3 l; 1e-2 S_s is well above both and well below the 0.05 S_s an
   error of one voxel in the depth would cause at z = z0 + 5 h. */
static void test_zero_order_partial_penetration(void **state)
{
    const int N = 100;
    const double h = 1e-6, L = N * h, Ss = 1e-3, X = 10.0, Y = 0.5, mu = 1e-4;
    double k0 = mu / Y * X, l = 0.4 * L, D = k0 * l * l / (2 * Ss), c = k0 / (2 * D), z0 = L - l;
    int s, start;
    (void)state;
    for (s = 0; s < 2; s++)
        for (start = 0; start < 2; start++) {
            ibm_grid_desc d = ibm_grid_default_desc();
            ibm_grid *g = NULL;
            ibm_grid_report rep;
            int k;
            d.nx = 1; d.ny = 1; d.nz = N; d.h = h;
            memset(&d.box, 0, sizeof d.box);
            monod_kinetics(&d.kinetics, mu, 1e-5 * Ss, Y);
            d.params.diffusivity[0] = D; d.params.biofilm_ratio[0] = 1; d.params.bulk[0] = Ss;
            d.params.tol = 1e-10;
            d.params.solver = s == 0 ? IBM_SOLVER_MULTIGRID : IBM_SOLVER_SOR;
            assert_int_equal(ibm_grid_create(&d, &g), IBM_OK);
            fill_density(g, IBM_HET, X);
            ibm_grid_fill(g, 0, start ? Ss : 0);
            assert_int_equal(ibm_grid_solve(g, 0, &rep), IBM_OK);
            assert_int_equal(rep.stop, IBM_GRID_CONVERGED);
            for (k = 0; k < N; k++) {
                double z = (k + 0.5) * h, ex = z > z0 ? c * (z - z0) * (z - z0) : 0;
                assert_true(g->conc[k] >= 0);
                assert_true(fabs(g->conc[k] - ex) < 1e-2 * Ss);
            }
            ibm_grid_destroy(g);
        }
}

/* ---- conservation ------------------------------------------------------- */

/* At steady state the flux through the Dirichlet faces equals minus the
   integral of R. The interior face fluxes cancel exactly in the finite-
   volume sum (symmetric conductances, conservative upwind), so
   h * sum_v r_v = flux + integral R, and |sum r| <= sqrt(n) ||r||_2 =
   sqrt(n) rel ||d||_2 S_ref <= n rel d_max S_ref, with d_max <= 7 D for
   these BCs (6 faces, one of them Dirichlet with 2 D, plus advection
   u h < D here). Asserted with that bound, on Table 1 Monod kinetics with a
   biofilm-like biomass, with and without shear, both supply settings. */
static void test_flux_equals_reaction(void **state)
{
    int pass;
    (void)state;
    for (pass = 0; pass < 4; pass++) {
        ibm_grid_desc d = ibm_grid_default_desc();   /* 30 x 12 x 30, paper BCs, Table 1 */
        ibm_grid *g = NULL;
        ibm_grid_report rep;
        ibm_real *rho;
        double flux, integral, bound, D = d.params.diffusivity[0];
        int i, j, k;
        if (pass & 1) ibm_grid_params_bc(&d.params, IBM_GRID_BC_SUBSTRATUM);
        if (pass & 2) d.params.shear_rate = 0.1;
        d.params.solver = pass == 3 ? IBM_SOLVER_SOR : IBM_SOLVER_MULTIGRID;
        d.params.tol = 1e-11;
        assert_int_equal(ibm_grid_create(&d, &g), IBM_OK);
        rho = ibm_grid_density(g, IBM_HET);
        for (k = 0; k < g->nz; k++)
            for (j = 0; j < g->ny; j++)
                for (i = 0; i < g->nx; i++) {
                    int top = 6 + (int)(4 * (1 + sin(2 * PI * i / g->nx) * cos(2 * PI * j / g->ny)));
                    if (k < top) rho[ibm_grid_index(g, i, j, k)] = 20.0;
                }
        ibm_grid_biomass_changed(g);
        assert_int_equal(ibm_grid_solve(g, 0, &rep), IBM_OK);
        assert_int_equal(rep.stop, IBM_GRID_CONVERGED);
        flux = ibm_grid_flux(g, 0);
        integral = ibm_grid_reaction_integral(g, 0);
        bound = g->h * (double)g->n * rep.residual * 7 * D * g->p.bulk[0];
        assert_true(flux > 0 && integral < 0);
        assert_true(fabs(flux + integral) <= bound);
        assert_true(bound < 1e-6 * flux);   /* so the check means something */
        ibm_grid_destroy(g);
    }
}

/* A point sink q in one voxel at the centre of a 41^3 box with Dirichlet
   faces: S(r1) - S(r2) = q / (4 pi D) (1 / r2 - 1 / r1). The 7-point
   lattice Green's function carries a cubic anisotropy
   (5 sum x^4 / r^4 - 3) / (32 pi r^3) whose spherical mean is zero, so S(r)
   is taken as the mean over the lattice shell |x| in [r - h/2, r + h/2)
   (and 1/r over the same voxels); the images of the Dirichlet cube (20 h
   away) are harmonic with no l < 4 part near the centre, O((r/R)^4) = 1e-2
   of 1/R. Within 2 % for r1 = 3 h, 4 h, 5 h against r2 = 2 r1. */
static void test_point_sink(void **state)
{
    const int n = 41, c = 20;
    const double D = 1e-9, h = 1e-6, q = 1e-16;
    ibm_grid *g = make_grid(n, n, n, D, 1.0, IBM_SOLVER_MULTIGRID, constant_sink);
    ibm_grid_params p = g->p;
    int f, r1;
    (void)state;
    for (f = 0; f < 6; f++) p.bc[f] = IBM_BC_DIRICHLET;
    p.tol = 1e-12;
    assert_int_equal(ibm_grid_set_params(g, &p), IBM_OK);
    ibm_grid_density(g, 0)[ibm_grid_index(g, c, c, c)] = q / (h * h * h);
    ibm_grid_biomass_changed(g);
    ibm_grid_fill(g, 0, 1.0);
    assert_int_equal(ibm_grid_solve(g, 0, NULL), IBM_OK);
    for (r1 = 3; r1 <= 5; r1++) {
        double S[2], inv[2];
        int m;
        for (m = 0; m < 2; m++) {
            double rr = (m == 0 ? r1 : 2 * r1), sum = 0, isum = 0;
            int i, j, k, cnt = 0;
            for (k = 0; k < n; k++)
                for (j = 0; j < n; j++)
                    for (i = 0; i < n; i++) {
                        double dist = sqrt((double)((i - c) * (i - c) + (j - c) * (j - c) + (k - c) * (k - c)));
                        if (dist < rr - 0.5 || dist >= rr + 0.5) continue;
                        sum += g->conc[ibm_grid_index(g, i, j, k)];
                        isum += 1.0 / (dist * h);
                        cnt++;
                    }
            S[m] = sum / cnt;
            inv[m] = isum / cnt;
        }
        {
            double expect = q / (4 * PI * D) * (inv[1] - inv[0]);
            assert_true(fabs((S[0] - S[1]) / expect - 1) < 0.02);
        }
    }
    ibm_grid_destroy(g);
}

/* ---- iteration theory --------------------------------------------------- */

static double trace_res[40001];
static int trace_last;
static void keep_trace(void *user, int solute, int sweeps, double work, double residual)
{
    (void)user; (void)solute; (void)work;
    if (sweeps >= 0 && sweeps <= 40000) trace_res[sweeps] = residual;
    trace_last = sweeps;
}

/* Jacobi and red-black SOR on 30 x 12 x 30, pure diffusion, periodic x, y,
   no-flux bottom, Dirichlet top, from S = 0.
   Jacobi: rho_J = (2 + cos(pi / (2 nz))) / 3 treats the Dirichlet ghost as
   a lagged neighbour; our top row takes it into the diagonal (7 D instead
   of 6 D), which changes 1 - rho by O(1/nz); the measured asymptotic
   -ln(rate) over sweeps 4000..8000 (the transient of the other modes has
   decayed by rho_2^4000 ~ 1e-7 by then) must be within 5 % of -ln(rho_J).
   SOR with omega_opt: theory gives a rate of omega - 1 per sweep, but at
   omega_opt the iteration matrix has a Jordan block, so the error decays
   like m (omega - 1)^m: over a reduction of 1e6 that costs about
   ln(m2/m1) / -ln(omega - 1) = ln(2) / 0.06 ~ 12 sweeps more than the
   228 of theory, i.e. 5 %. Asserted: sweeps from 1e-3 to 1e-9 within
   [0.95, 1.15] of ln(1e6) / -ln(omega - 1). */
static void test_jacobi_sor_rates(void **state)
{
    ibm_grid_desc d = ibm_grid_default_desc();
    ibm_grid *g = NULL;
    double rhoJ = (2 + cos(PI / (2 * 30))) / 3, omega = 2 / (1 + sqrt(1 - rhoJ * rhoJ));
    int m, m3 = -1, m9 = -1;
    (void)state;
    d.params.bulk[0] = 1;
    d.params.solver = IBM_SOLVER_JACOBI;
    d.params.max_sweeps = 8000;
    d.params.tol = 1e-14;
    assert_int_equal(ibm_grid_create(&d, &g), IBM_OK);
    /* rho_J ~ 0.9995: the same cos and mean of 3 terms in another order, a few
       ulps (1.1e-16 each) of 1; omega = 2 / (1 + sqrt(1 - rho^2)) amplifies an
       error in rho by |d omega / d rho| = 2 rho / (s (1 + s)^2) ~ 58
       (s = sqrt(1 - rho^2) = 0.032): ~6e-14 for 1e-15, inside 1e-12 */
    assert_true(fabs(ibm_grid_jacobi_rho(g) - rhoJ) < 1e-15);
    assert_true(fabs(ibm_grid_sor_omega(g) - omega) < 1e-12);
    g->trace = keep_trace;
    assert_int_equal(ibm_grid_solve(g, 0, NULL), IBM_OK);
    assert_int_equal(trace_last, 8000);
    {
        double rate = log(trace_res[8000] / trace_res[4000]) / 4000;
        assert_true(fabs(rate / log(rhoJ) - 1) < 0.05);
    }
    ibm_grid_destroy(g);

    d.params.solver = IBM_SOLVER_SOR;
    d.params.check_period = 1;
    d.params.max_sweeps = 2000;
    d.params.tol = 1e-9;
    assert_int_equal(ibm_grid_create(&d, &g), IBM_OK);
    g->trace = keep_trace;
    assert_int_equal(ibm_grid_solve(g, 0, NULL), IBM_OK);
    for (m = 1; m <= trace_last; m++) {
        if (m3 < 0 && trace_res[m] <= 1e-3) m3 = m;
        if (m9 < 0 && trace_res[m] <= 1e-9) m9 = m;
    }
    assert_true(m3 > 0 && m9 > m3);
    {
        double theory = log(1e6) / -log(omega - 1), ratio = (m9 - m3) / theory;
        assert_true(ratio > 0.95 && ratio < 1.15);
    }
    ibm_grid_destroy(g);
}

/* Multigrid: the V-cycle contracts the residual by a factor independent of
   the grid size (the point of multigrid), also for sizes that are not powers
   of two. Compared to the smoother alone it must need far fewer fine-sweep
   equivalents: to reach 1e-8 from S = 0 on 30 x 12 x 30, theory for Jacobi
   is ln(r0 / 1e-8) / -ln(rho_J) ~ 3.4e4 sweeps (1.35e4 on 45 x 7 x 33 with
   Dirichlet x); multigrid must be within 1/200 of that on the two large
   grids: a V(2,1) cycle with its Newton residual, transfers and pointwise
   passes counts ~7.5 fine-sweep equivalents, and at the two-grid bound of
   ~0.1 per cycle (red-black Gauss-Seidel, linear prolongation) 8 decades
   cost ~60, below 1.35e4 / 200 = 67. The factor 0.3 per cycle is the
   mesh-independence bound. V-cycles only (fmg_above < 0): the full-
   multigrid start would find this problem's solution S = S_b on its
   coarsest level (tested below). */
static void test_multigrid_mesh_independent(void **state)
{
    static const int sizes[5][3] = { { 30, 12, 30 }, { 17, 9, 13 }, { 64, 64, 32 }, { 1, 1, 100 }, { 45, 7, 33 } };
    int m;
    (void)state;
    for (m = 0; m < 5; m++) {
        ibm_grid *g = make_grid(sizes[m][0], sizes[m][1], sizes[m][2], 1e-9, 1.0, IBM_SOLVER_MULTIGRID, NULL);
        ibm_grid_report rep;
        ibm_grid_params p = g->p;
        double per_cycle, rhoJ = ibm_grid_jacobi_rho(g);
        p.tol = 1e-8;
        p.fmg_above = -1;   /* V-cycles only (see above) */
        if (m == 4) { p.bc[0] = p.bc[1] = IBM_BC_DIRICHLET; p.bc[2] = IBM_BC_NOFLUX; p.bc[3] = IBM_BC_NOFLUX; }
        assert_int_equal(ibm_grid_set_params(g, &p), IBM_OK);
        rhoJ = ibm_grid_jacobi_rho(g);
        assert_int_equal(ibm_grid_solve(g, 0, &rep), IBM_OK);
        assert_int_equal(rep.stop, IBM_GRID_CONVERGED);
        per_cycle = pow(rep.residual / rep.residual0, 1.0 / rep.sweeps);
        assert_true(per_cycle < 0.3);
        if (sizes[m][2] >= 30 && sizes[m][0] >= 30)
            assert_true(rep.work < log(rep.residual0 / 1e-8) / -log(rhoJ) / 200);
        ibm_grid_destroy(g);
    }
}

/* The full-multigrid start alone (max_sweeps = 1: the start, its check,
   then the cap) on the first-order problem of check_first_order in a
   6 x 5 x 32 box: it must land within the discretisation error of the grid
   below, not the algebraic error of a cold start (S = 0, error 100 %).
   Expected: the solution of the level below (2h, its discretisation error
   4 times the grid's, ~1e-3 here) interpolated linearly between centres 2h
   apart to points h/2 and 3h/2 from them: an error of (1/2)(h/2)(3h/2)
   |S''| = (3/8) h^2 S / lambda^2, lambda = sqrt(D / k) = 10 h, i.e.
   3.75e-3 relative; one Newton V-cycle per coarse level (contraction ~0.1)
   adds a tenth of the coarser level's error. Bound: 1e-2 of the exact
   discrete solution at every voxel (measured 1.9e-3). Without the start
   (fmg_above < 0) the one cycle from S = 0 must be worse than 5e-2
   (measured 0.35). No biomass: S = S_b everywhere, found by the start to
   rounding, one iteration. */
static void test_full_multigrid_start(void **state)
{
    const int N = 32;
    const double D = 1e-9, h = 1e-6, Ss = 2e-3;
    int pass, k;
    (void)state;
    first_k = 0.005 * 2 * D / (h * h);
    for (pass = 0; pass < 2; pass++) {
        ibm_grid *g = make_grid(6, 5, N, D, Ss, IBM_SOLVER_MULTIGRID, first_order);
        ibm_grid_params p = g->p;
        ibm_grid_report rep;
        double worst = 0;
        size_t v;
        p.max_sweeps = 1;
        p.fmg_above = pass == 0 ? 0 : -1;
        assert_int_equal(ibm_grid_set_params(g, &p), IBM_OK);
        fill_density(g, 0, 1);
        ibm_grid_fill(g, 0, 0);
        assert_int_equal(ibm_grid_solve(g, 0, &rep), IBM_OK);
        assert_int_equal(rep.sweeps, 1);
        for (k = 0; k < N; k++) {
            double ex = exact_first_order(first_k, D, h, Ss, N, k);
            for (v = 0; v < 30; v++) {
                double e = fabs(g->conc[v + 30 * (size_t)k] - ex) / ex;
                if (e > worst) worst = e;
            }
        }
        if (pass == 0) assert_true(worst < 1e-2);
        else assert_true(worst > 5e-2);
        ibm_grid_destroy(g);
    }
    {
        ibm_grid *g = make_grid(6, 5, N, D, Ss, IBM_SOLVER_MULTIGRID, NULL);
        ibm_grid_report rep;
        size_t v;
        ibm_grid_fill(g, 0, 0);
        assert_int_equal(ibm_grid_solve(g, 0, &rep), IBM_OK);
        assert_int_equal(rep.stop, IBM_GRID_CONVERGED);
        assert_int_equal(rep.sweeps, 1);
        /* rounding only (an estimate, not a strict bound): S = S_b leaves a
           residual of a few ulps of d S_b (a sum of 7 terms), and each
           pointwise update moves a value by r_v / d_v, a few ulps of S_b; the
           start and its cycles make a few dozen such updates per voxel over
           all levels, and the cycles contract what earlier ones injected
           (0.1 per cycle): ~ 100 x 8 u ~ 1e-13 S_b (measured 1.4e-14). The
           worst case ||A^-1|| ||r|| (N^2 / 2 = 512 for the 32 voxels to the
           Dirichlet face, times 7 D x 8 u S_b / D) would allow 3e-12. */
        for (v = 0; v < g->n; v++) assert_true(fabs(g->conc[v] - Ss) <= 1e-12 * Ss);
        ibm_grid_destroy(g);
    }
}

/* ---- boundary conditions, advection ---------------------------------------- */

/* Conductance of a boundary face of kind b for a voxel of diffusivity at
   most D (ibm_grid.h, THE DISCRETISATION): an upper bound. */
static double bc_face(ibm_grid_bc b, double D)
{
    return b == IBM_BC_DIRICHLET ? 2 * D : b == IBM_BC_PERIODIC ? D : 0;
}

/* Every combination of BCs per axis (periodic pair, or each end no-flux or
   Dirichlet, the all-no-flux case excluded when nothing fixes the level),
   on an odd-sized grid with Monod kinetics and a biofilm-like slab: the
   multigrid and SOR solutions agree to the accuracy implied by their
   residuals, the field is within [0, S_b] (a maximum principle: pure sinks),
   and the flux balance holds (bound as in test_flux_equals_reaction:
   |flux + integral R| <= h n rel d_max S_b, d_max the largest diagonal).
   d_max here: every axis has n >= 2, so a voxel has on each axis one
   interior face (conductance D, or the harmonic mean of D and 0.8 D <= D)
   and at most one end face: periodic D, Dirichlet 2 D, no-flux 0. So
   d_max <= sum over the axes of (D + the larger end face), at most
   3 (D + 2 D) = 9 D for a corner with three Dirichlet faces, plus the
   outflowing advection u h <= shear (nz - 1/2) h^2 on one x-face.
   The field error e (of either solver against the exact discrete
   solution) solves A e = r with A an M-matrix whose diagonal only grows
   with the sink's -dR/dS >= 0, so ||e||_inf <= ||A_diff^-1||_inf ||r||_inf,
   ||r||_inf <= ||r||_2 = rel ||d||_2 S_b <= rel sqrt(n) d_max S_b, and
   ||A_diff^-1||_inf <= N^2 / (2 D_min): the column problem of one Dirichlet
   end at the far end of the longest axis (N = 11) with unit sources (drop
   m / D across the m-th face, N / (2 D) across the Dirichlet half-face),
   more Dirichlet faces only lowering it; D_min = 0.8 D in the biomass.
   (That column solution is a supersolution in 3D: the other axes' faces
   add 0 or, Dirichlet, + 2 D phi >= 0; the x-advection flows toward the
   Dirichlet end and only lowers each drop: (m - u h phi) / c.) */
static void test_every_bc_combination(void **state)
{
    static const ibm_grid_bc kinds[5][2] = {
        { IBM_BC_PERIODIC, IBM_BC_PERIODIC }, { IBM_BC_NOFLUX, IBM_BC_DIRICHLET },
        { IBM_BC_DIRICHLET, IBM_BC_NOFLUX }, { IBM_BC_DIRICHLET, IBM_BC_DIRICHLET },
        { IBM_BC_NOFLUX, IBM_BC_NOFLUX } };
    int ax, ay, az, combos = 0;
    (void)state;
    for (ax = 0; ax < 5; ax++)
        for (ay = 0; ay < 5; ay += 2)
            for (az = 1; az < 5; az++) {
                ibm_grid_desc d = ibm_grid_default_desc();
                ibm_grid *g = NULL;
                ibm_real *rho, *ref;
                ibm_grid_report rep;
                double worst = 0, bound, Sb = 1e-4, D, dmax, amp, res_mg;
                size_t v;
                int i, j, k, any = 0, f, nmax;
                d.nx = 9; d.ny = 6; d.nz = 11;
                d.h = 100e-6 / 30; memset(&d.box, 0, sizeof d.box);
                d.params.bc[0] = kinds[ax][0]; d.params.bc[1] = kinds[ax][1];
                d.params.bc[2] = kinds[ay][0]; d.params.bc[3] = kinds[ay][1];
                d.params.bc[4] = kinds[az][0]; d.params.bc[5] = kinds[az][1];
                for (f = 0; f < 6; f++) any |= d.params.bc[f] == IBM_BC_DIRICHLET;
                if (!any) continue;
                d.params.shear_rate = (ax == 1) ? 0.05 : 0;
                d.params.tol = 1e-12;
                D = d.params.diffusivity[0];
                assert_int_equal(ibm_grid_create(&d, &g), IBM_OK);
                rho = ibm_grid_density(g, IBM_HET);
                for (k = 3; k < 8; k++)
                    for (j = 0; j < g->ny; j++)
                        for (i = 0; i < g->nx; i++) rho[ibm_grid_index(g, i, j, k)] = 5.0;
                ibm_grid_biomass_changed(g);
                assert_int_equal(ibm_grid_solve(g, 0, &rep), IBM_OK);
                assert_int_equal(rep.stop, IBM_GRID_CONVERGED);
                /* d_max and the amplification ||e||_inf / (rel S_b) (see above) */
                dmax = g->p.shear_rate * (g->nz - 0.5) * g->h * g->h;
                for (f = 0; f < 6; f += 2)
                    dmax += D + fmax(bc_face(g->p.bc[f], D), bc_face(g->p.bc[f + 1], D));
                nmax = g->nx > g->ny ? g->nx : g->ny;
                if (g->nz > nmax) nmax = g->nz;
                amp = (double)nmax * nmax / (2 * 0.8 * D) * sqrt((double)g->n) * dmax;
                bound = g->h * (double)g->n * rep.residual * dmax * Sb;
                assert_true(fabs(ibm_grid_flux(g, 0) + ibm_grid_reaction_integral(g, 0)) <= bound);
                res_mg = rep.residual;
                ref = (ibm_real *)malloc(g->n * sizeof(ibm_real));
                memcpy(ref, g->conc, g->n * sizeof(ibm_real));
                g->p.solver = IBM_SOLVER_SOR;
                g->p.check_period = 1;
                g->p.max_sweeps = 100000;
                ibm_grid_fill(g, 0, Sb);
                assert_int_equal(ibm_grid_solve(g, 0, &rep), IBM_OK);
                assert_int_equal(rep.stop, IBM_GRID_CONVERGED);
                for (v = 0; v < g->n; v++) {
                    double e = fabs(g->conc[v] - ref[v]);
                    if (e > worst) worst = e;
                    /* the exact discrete solution is in [0, S_b]; this one is
                       within amp rel S_b of it (see above), and >= 0 (the
                       solvers' limiter never takes a value below 0) */
                    assert_true(g->conc[v] >= 0 && g->conc[v] <= Sb * (1 + amp * rep.residual));
                }
                /* both within amp rel S_b of the exact discrete solution
                   (amp ~ 1.7e4 at d_max = 9 D), each rel <= 1e-12 */
                assert_true(worst <= amp * (res_mg + rep.residual) * Sb);
                free(ref);
                ibm_grid_destroy(g);
                combos++;
            }
    /* 5 x-kinds x 3 y-kinds x 4 z-kinds = 60, less the 4 with no Dirichlet
       face (x and y each periodic or no-flux/no-flux: 2 x 2; z no-flux/no-flux) */
    assert_int_equal(combos, 5 * 3 * 4 - 2 * 2 * 1);
}

/* Advection u_x = shear z by first-order upwind: in a single layer the
   discrete interior equations (D + u h) S_{i-1} - (2 D + u h) S_i + D S_{i+1}
   = 0 have the exact solution A + B r^i with r = 1 + u h / D, so successive
   differences grow by exactly r, whatever the boundary values. */
static void test_upwind_advection(void **state)
{
    const int nx = 20;
    const double D = 1e-9, h = 1e-6, shear = 400.0, u = shear * 0.5 * h, r = 1 + u * h / D;
    ibm_grid *g = make_grid(nx, 1, 1, D, 1.0, IBM_SOLVER_SOR, NULL);
    ibm_grid_params p = g->p;
    int i;
    (void)state;
    p.bc[0] = IBM_BC_DIRICHLET; p.bc[1] = IBM_BC_NOFLUX;
    p.bc[2] = p.bc[3] = IBM_BC_PERIODIC;
    p.bc[4] = p.bc[5] = IBM_BC_NOFLUX;
    p.shear_rate = shear;
    p.tol = 1e-14;
    p.check_period = 1;
    assert_int_equal(ibm_grid_set_params(g, &p), IBM_OK);
    /* a sink at the far end makes the profile non-trivial */
    first_k = 1e-3;
    g->reaction = first_order;
    ibm_grid_density(g, 0)[nx - 1] = 1;
    ibm_grid_biomass_changed(g);
    assert_int_equal(ibm_grid_solve(g, 0, NULL), IBM_OK);
    for (i = 1; i < nx - 2; i++) {
        double d0 = g->conc[i] - g->conc[i - 1], d1 = g->conc[i + 1] - g->conc[i];
        /* relative 1e-6: the differences are ~1e-4 of S and the residual 1e-14 */
        assert_true(fabs(d1 / d0 - r) < 1e-6 * r);
    }
    ibm_grid_destroy(g);
}

/* ---- coupling to agents ----------------------------------------------- */

/* Deposit conserves each group's mass (nearest and cloud-in-cell), puts a
   centre's mass in its voxel, and sensing returns the voxel value, or for a
   linear field the exact linear value (trilinear interpolation is exact
   for linear functions) inside the grid. */
static void test_deposit_and_sense(void **state)
{
    ibm_world_desc wd = ibm_world_default_desc();
    ibm_world *w = NULL;
    ibm_grid_desc gd;
    ibm_grid *g = NULL;
    double mass[IBM_MAX_GROUPS] = { 0 }, got;
    size_t a, v;
    int gr, pass;
    (void)state;
    wd.capacity = 64;
    assert_int_equal(ibm_world_create(&wd, &w), IBM_OK);
    for (a = 0; a < 40; a++) {
        double x = 3e-6 + 2.3e-6 * (double)a, y = 1e-6 + 0.9e-6 * (double)a, z = 0.5e-6 + 0.61e-6 * (double)a;
        int grp = a % 3 == 0 ? IBM_HET : a % 3 == 1 ? IBM_EPS : IBM_INERT;
        assert_int_equal(ibm_world_add_agent(w, grp, x, fmod(y, 40e-6), z, 0, NULL), IBM_OK);
    }
    for (a = 0; a < w->pool.count; a++) mass[w->pool.group[a]] += w->pool.mass[a];
    gd = ibm_grid_desc_of_world(w);
    for (pass = 0; pass < 2; pass++) {
        gd.params.cic = pass == 1;
        assert_int_equal(ibm_grid_create(&gd, &g), IBM_OK);
        assert_int_equal(ibm_grid_deposit(g, &w->pool), IBM_OK);
        for (gr = 0; gr < g->n_groups; gr++) {
            double sum = 0;
            for (v = 0; v < g->n; v++) sum += g->density[(size_t)gr * g->n + v] * g->h * g->h * g->h;
            /* summation of ~1e-15 kg terms: 1e-12 relative is roundoff */
            assert_true(fabs(sum - mass[gr]) <= 1e-12 * (mass[gr] > 0 ? mass[gr] : 1e-30));
        }
        if (!gd.params.cic) {
            size_t v0 = ibm_grid_index(g, (int)(w->pool.x[0] / g->h), (int)(w->pool.y[0] / g->h), (int)(w->pool.z[0] / g->h));
            assert_true(g->density[(size_t)w->pool.group[0] * g->n + v0] > 0);
            assert_int_equal(g->filled[v0], 1);
        }
        /* a linear field S = 1 + x / Lx + 2 y / Ly + 3 z / Lz */
        {
            int i, j, k;
            ibm_real *S = ibm_grid_field(g, 0);
            for (k = 0; k < g->nz; k++)
                for (j = 0; j < g->ny; j++)
                    for (i = 0; i < g->nx; i++)
                        S[ibm_grid_index(g, i, j, k)] = 1 + (i + 0.5) * g->h / 100e-6 + 2 * (j + 0.5) * g->h / 40e-6
                                                        + 3 * (k + 0.5) * g->h / 100e-6;
        }
        assert_int_equal(ibm_grid_sense(g, &w->pool), IBM_OK);
        for (a = 0; a < w->pool.count; a++) {
            double x = w->pool.x[a], y = w->pool.y[a], z = w->pool.z[a];
            got = w->pool.conc[a];
            if (!gd.params.cic) {
                double ex = 1 + (floor(x / g->h) + 0.5) * g->h / 100e-6 + 2 * (floor(y / g->h) + 0.5) * g->h / 40e-6
                            + 3 * (floor(z / g->h) + 0.5) * g->h / 100e-6;
                /* the field's own expression: only rounding (values <= 7, ulp
                   8.9e-16) can differ; a wrong voxel is off by >= h / Lx = 1/30 */
                assert_true(fabs(got - ex) < 1e-12);
            } else if (x > g->h / 2 && x < 100e-6 - g->h / 2 && y > g->h / 2 && y < 40e-6 - g->h / 2 && z > g->h / 2) {
                double ex = 1 + x / 100e-6 + 2 * y / 40e-6 + 3 * z / 100e-6;
                /* trilinear weights of 8 values <= 7: ~30 roundings, each
                   <= 8.9e-16, i.e. < 3e-14; an interpolation error of the
                   scheme (not exact for linear) would be O(h / Lx) = 3e-2 */
                assert_true(fabs(got - ex) < 1e-12);
            }
        }
        ibm_grid_destroy(g);
    }
    ibm_world_destroy(w);
}

/* The scheduler phase: a world with a few cells, chemistry after biology.
   Each agent senses the value of its voxel, which lies in (0, S_b] (a pure
   sink), and the flux balance holds after the phase. */
static void test_phase_in_world(void **state)
{
    ibm_world_desc wd = ibm_world_default_desc();
    ibm_world *w = NULL;
    ibm_grid_desc gd;
    ibm_grid *g = NULL;
    size_t a;
    int i;
    (void)state;
    wd.capacity = 1000;
    assert_int_equal(ibm_world_create(&wd, &w), IBM_OK);
    for (i = 0; i < 8; i++) assert_int_equal(ibm_world_add_agent(w, IBM_HET, (6.0 + 12.5 * i) * 1e-6, 20e-6, 0.5e-6, 0, NULL), IBM_OK);
    gd = ibm_grid_desc_of_world(w);
    gd.params.tol = 1e-10;
    assert_int_equal(ibm_grid_create(&gd, &g), IBM_OK);
    ibm_grid_fill(g, 0, gd.params.bulk[0]);
    assert_int_equal(ibm_world_add_phase(w, "biology", ibm_bio_phase, NULL, 1, 0), IBM_OK);
    assert_int_equal(ibm_world_add_phase(w, "chemistry", ibm_grid_phase, g, 1, 10), IBM_OK);
    assert_int_equal(ibm_grid_phase(w, g), IBM_OK);
    for (i = 0; i < 3; i++) assert_int_equal(ibm_world_step(w), IBM_OK);
    assert_int_equal(g->last[0].stop, IBM_GRID_CONVERGED);
    for (a = 0; a < w->pool.count; a++) {
        size_t v = ibm_grid_index(g, (int)(w->pool.x[a] / g->h), (int)(w->pool.y[a] / g->h), (int)(w->pool.z[a] / g->h));
        assert_true(w->pool.conc[a] == g->conc[v]);
        assert_true(w->pool.conc[a] > 0 && w->pool.conc[a] < gd.params.bulk[0]);
    }
    {
        double flux = ibm_grid_flux(g, 0), integral = ibm_grid_reaction_integral(g, 0);
        /* the same bound as test_flux_equals_reaction */
        assert_true(fabs(flux + integral) <= g->h * (double)g->n * g->last[0].residual * 7 * gd.params.diffusivity[0] * gd.params.bulk[0]);
    }
    ibm_grid_destroy(g);
    ibm_world_destroy(w);
}

/* Skipping: a second solve-all without changes is skipped; a change of
   the densities beyond skip_tol triggers a solve; a change below it does
   not; a change of the bulk value does. */
static void test_skip_unchanged(void **state)
{
    ibm_grid_desc d = ibm_grid_default_desc();
    ibm_grid *g = NULL;
    ibm_grid_report rep[1];
    ibm_real *rho;
    (void)state;
    d.params.skip_tol = 1e-3;
    assert_int_equal(ibm_grid_create(&d, &g), IBM_OK);
    rho = ibm_grid_density(g, IBM_HET);
    rho[ibm_grid_index(g, 3, 3, 0)] = 10;
    ibm_grid_biomass_changed(g);
    assert_int_equal(ibm_grid_solve_all(g, false, rep), IBM_OK);
    assert_int_equal(rep[0].stop, IBM_GRID_CONVERGED);
    assert_int_equal(ibm_grid_solve_all(g, false, rep), IBM_OK);
    assert_int_equal(rep[0].stop, IBM_GRID_SKIPPED);
    rho[ibm_grid_index(g, 3, 3, 0)] = 10 * (1 + 1e-4);
    assert_int_equal(ibm_grid_solve_all(g, false, rep), IBM_OK);
    assert_int_equal(rep[0].stop, IBM_GRID_SKIPPED);
    rho[ibm_grid_index(g, 3, 3, 0)] = 10 * (1 + 1e-2);
    assert_int_equal(ibm_grid_solve_all(g, false, rep), IBM_OK);
    assert_int_equal(rep[0].stop, IBM_GRID_CONVERGED);
    g->p.bulk[0] *= 2;
    assert_int_equal(ibm_grid_solve_all(g, false, rep), IBM_OK);
    assert_int_equal(rep[0].stop, IBM_GRID_CONVERGED);
    ibm_grid_destroy(g);
}

/* Reactor balance. Without biomass J = 0 and one update is exactly
   S_b + dt Q/V (S_in - S_b). With biomass the update removes dt A/V J,
   J the flux per Dirichlet area; the flux is checked against minus the
   reaction integral (steady state), so the bulk drop is checked against
   an independent quantity. */
static void test_reactor_bulk(void **state)
{
    ibm_grid_desc d = ibm_grid_default_desc();
    ibm_grid *g = NULL;
    double Q = 1e-9, V = 1e-6, dt = 1000, Sb0 = 1e-4, Sin = 3e-4, area, expect;
    (void)state;
    d.params.reactor = true;
    d.params.reactor_flow = Q; d.params.reactor_volume = V; d.params.reactor_area = 1e-4;
    d.params.inflow[0] = Sin;
    d.params.tol = 1e-12;
    assert_int_equal(ibm_grid_create(&d, &g), IBM_OK);
    ibm_grid_fill(g, 0, Sb0);
    ibm_grid_update_bulk(g, dt);
    /* J = 0 exactly (S = S_b at every Dirichlet face); both sides round the
       same 4 operations in another order: each within 5 u of S (u = eps / 2,
       the increment 2e-4 < S = 3e-4), so 5 eps S apart at most */
    assert_true(fabs(g->p.bulk[0] - (Sb0 + dt * Q / V * (Sin - Sb0))) <= 5 * DBL_EPSILON * (Sb0 + dt * Q / V * (Sin - Sb0)));
    g->p.bulk[0] = Sb0;
    fill_density(g, IBM_HET, 0);
    ibm_grid_density(g, IBM_HET)[ibm_grid_index(g, 5, 5, 0)] = 50;
    ibm_grid_biomass_changed(g);
    assert_int_equal(ibm_grid_solve(g, 0, NULL), IBM_OK);
    area = 100e-6 * 40e-6;
    expect = Sb0 + dt * (Q / V * (Sin - Sb0) - 1e-4 / V * (-ibm_grid_reaction_integral(g, 0) / area));
    ibm_grid_update_bulk(g, dt);
    /* the flux equals -integral R to the solve's residual (1e-12): 1e-9 relative */
    assert_true(fabs(g->p.bulk[0] - expect) <= 1e-9 * fabs(expect - Sb0));
    ibm_grid_destroy(g);
}

/* Five solutes (the nitrifier preset: S, O2, NH4, NO2, NO3) with HET, AOB
   and NOB in a slab: each solute's solve converges (also NO2 and NO3, whose
   bulk is 0 and which only the biomass produces), every field stays >= 0,
   the produced ones become > 0 inside, and each satisfies its own flux
   balance right after its solve (bound as in test_flux_equals_reaction,
   with S_ref the bulk value, or max S for a zero bulk). */
static void test_five_solutes(void **state)
{
    ibm_grid_desc d = ibm_grid_default_desc();
    ibm_grid *g = NULL;
    int s, round, i, j, k;
    size_t v;
    (void)state;
    ibm_kinetics_preset_nitrifier(&d.kinetics);
    d.params.tol = 1e-10;
    assert_int_equal(ibm_grid_create(&d, &g), IBM_OK);
    for (s = 0; s < g->n_solutes; s++) ibm_grid_fill(g, s, d.params.bulk[s]);
    for (k = 0; k < 8; k++)
        for (j = 0; j < g->ny; j++)
            for (i = 0; i < g->nx; i++) {
                v = ibm_grid_index(g, i, j, k);
                ibm_grid_density(g, IBM_HET)[v] = 10;
                ibm_grid_density(g, IBM_AOB)[v] = 5;
                ibm_grid_density(g, IBM_NOB)[v] = 5;
            }
    ibm_grid_biomass_changed(g);
    for (round = 0; round < 2; round++)
        for (s = 0; s < g->n_solutes; s++) {
            ibm_grid_report rep;
            double smax = 0, sref, bound, flux, integral;
            const ibm_real *S = ibm_grid_field(g, s);
            assert_int_equal(ibm_grid_solve(g, s, &rep), IBM_OK);
            assert_int_equal(rep.stop, IBM_GRID_CONVERGED);
            for (v = 0; v < g->n; v++) {
                assert_true(S[v] >= 0);
                if (S[v] > smax) smax = S[v];
            }
            assert_true(smax > 0);
            sref = g->p.bulk[s] > 0 ? g->p.bulk[s] : smax;
            flux = ibm_grid_flux(g, s);
            integral = ibm_grid_reaction_integral(g, s);
            bound = g->h * (double)g->n * ibm_grid_residual(g, s) * 7 * g->p.diffusivity[s] * sref;
            assert_true(fabs(flux + integral) <= bound + 1e-300);
        }
    ibm_grid_destroy(g);
}

/* One solute costs one: the work arrays are shared, so every extra solute
   adds exactly its field (n doubles, plus at most 64 bytes of alignment). */
static void test_memory_per_solute(void **state)
{
    ibm_grid_desc d1 = ibm_grid_default_desc(), d5 = ibm_grid_default_desc();
    size_t n = 30 * 12 * 30, m1, m5;
    (void)state;
    ibm_kinetics_preset_nitrifier(&d5.kinetics);
    d1.kinetics.n_groups = d5.kinetics.n_groups;   /* same groups, 1 vs 5 solutes */
    m1 = ibm_grid_mem_size(&d1);
    m5 = ibm_grid_mem_size(&d5);
    assert_true(m5 >= m1 + 4 * n * sizeof(ibm_real));
    assert_true(m5 <= m1 + 4 * n * sizeof(ibm_real) + 64);
}

/* ---- errors ------------------------------------------------------------- */

static void test_bad_settings(void **state)
{
    ibm_grid_desc d;
    ibm_grid *g = NULL;
    ibm_grid_params p;
    (void)state;

    d = ibm_grid_default_desc(); d.logger.fn = keep_msg;
    d.h = 0;
    assert_int_equal(ibm_grid_create(&d, &g), IBM_ERR_INVALID);
    assert_null(g);
    assert_non_null(strstr(last_msg, "h = 0"));
    d.h = -1e-6;
    assert_int_equal(ibm_grid_create(&d, &g), IBM_ERR_INVALID);

    d = ibm_grid_default_desc(); d.logger.fn = keep_msg;
    d.nx = 31;       /* 31 voxels of 100/30 um do not tile 100 um */
    assert_int_equal(ibm_grid_create(&d, &g), IBM_ERR_INVALID);
    assert_non_null(strstr(last_msg, "tile the box"));
    assert_non_null(strstr(last_msg, "31"));

    d = ibm_grid_default_desc(); d.logger.fn = keep_msg;
    d.params.bc[IBM_FACE_YHI] = IBM_BC_NOFLUX;     /* y- periodic, y+ not */
    assert_int_equal(ibm_grid_create(&d, &g), IBM_ERR_INVALID);
    assert_non_null(strstr(last_msg, "periodic faces come in pairs"));

    d = ibm_grid_default_desc(); d.logger.fn = keep_msg;
    d.nx = 0; d.ny = 4; d.nz = 4;
    assert_int_equal(ibm_grid_create(&d, &g), IBM_ERR_INVALID);

    /* set_params: rejected values leave the grid as it was */
    d = ibm_grid_default_desc(); d.logger.fn = keep_msg;
    assert_int_equal(ibm_grid_create(&d, &g), IBM_OK);
    p = g->p;
    p.omega = 2.5;
    assert_int_equal(ibm_grid_set_params(g, &p), IBM_ERR_INVALID);
    assert_non_null(strstr(last_msg, "2.5"));
    assert_true(g->p.omega == 0);
    p = g->p; p.diffusivity[0] = 0;
    assert_int_equal(ibm_grid_set_params(g, &p), IBM_ERR_INVALID);
    assert_non_null(strstr(last_msg, "diffusivity"));
    assert_true(g->p.diffusivity[0] == d.params.diffusivity[0]);
    p = g->p; p.tol = 0;
    assert_int_equal(ibm_grid_set_params(g, &p), IBM_ERR_INVALID);
    p = g->p; p.cfl = 1.5;
    assert_int_equal(ibm_grid_set_params(g, &p), IBM_ERR_INVALID);
    p = g->p; p.bc[IBM_FACE_ZLO] = IBM_BC_PERIODIC;  /* z- periodic, z+ Dirichlet */
    assert_int_equal(ibm_grid_set_params(g, &p), IBM_ERR_INVALID);
    assert_int_equal(g->p.bc[IBM_FACE_ZLO], IBM_BC_NOFLUX);
    p = g->p; p.reactor = true; p.reactor_volume = 0;
    assert_int_equal(ibm_grid_set_params(g, &p), IBM_ERR_INVALID);
    assert_false(g->p.reactor);
    ibm_grid_destroy(g);

    /* a block too small for ibm_grid_init */
    {
        char small[64];
        ibm_grid gg;
        d = ibm_grid_default_desc(); d.logger.fn = keep_msg;
        assert_int_equal(ibm_grid_init(&d, small, sizeof small, &gg), IBM_ERR_NO_MEMORY);
        assert_non_null(strstr(last_msg, "needs"));
    }
}

/* A diverging solve (an unstable user reaction that grows with S faster
   than diffusion removes it) returns IBM_ERR_DIVERGED and restores the
   field exactly. */
static void explosive(void *u, const ibm_real *c, const ibm_real *rho, ibm_real *R, ibm_real *dR)
{
    (void)u;
    R[0] = 1e6 * rho[0] * c[0];
    dR[0] = 1e6 * rho[0];
}

static void test_divergence_restores(void **state)
{
    ibm_grid *g = make_grid(8, 8, 8, 1e-9, 1.0, IBM_SOLVER_SOR, explosive);
    ibm_real before[512];
    ibm_grid_report rep;
    size_t v;
    (void)state;
    fill_density(g, 0, 1);
    for (v = 0; v < g->n; v++) g->conc[v] = 0.5 + 1e-3 * (double)v;
    memcpy(before, g->conc, sizeof before);
    assert_int_equal(ibm_grid_solve(g, 0, &rep), IBM_ERR_DIVERGED);
    assert_int_equal(rep.stop, IBM_GRID_DIVERGING);
    assert_memory_equal(before, g->conc, sizeof before);
    ibm_grid_destroy(g);
}

/* NaN or Inf in a field stops the step: the chemistry phase reports the
   solute, the voxel and the value, the step is not counted and the agents do
   not sense the bad field. The solve after the poison is skipped (nothing
   changed), so only the guard can see it. A bulk value is named too. */
typedef struct { int n; char last[2048]; } nf_box;
static void nf_capture(void *user, ibm_log_level level, const char *msg)
{
    nf_box *b = (nf_box *)user;
    (void)level;
    b->n++;
    if (strlen(b->last) + strlen(msg) + 2 < sizeof b->last) { strcat(b->last, msg); strcat(b->last, "\n"); }
}

static void test_field_not_finite_stops_the_step(void **state)
{
    static const double bad[3] = { NAN, INFINITY, -INFINITY };
    static const char *const shown[3] = { "= nan", "= inf", "= -inf" };
    int b;
    (void)state;
    for (b = 0; b < 3; b++) {
        ibm_world_desc wd = ibm_world_default_desc();
        ibm_world *w = NULL;
        ibm_grid_desc gd;
        ibm_grid *g = NULL;
        nf_box box;
        ibm_real sensed[8];
        int i;
        memset(&box, 0, sizeof box);
        wd.capacity = 100;
        wd.logger.fn = nf_capture; wd.logger.user = &box;
        assert_int_equal(ibm_world_create(&wd, &w), IBM_OK);
        for (i = 0; i < 8; i++) assert_int_equal(ibm_world_add_agent(w, IBM_HET, (6.0 + 12.5 * i) * 1e-6, 20e-6, 0.5e-6, 0, NULL), IBM_OK);
        gd = ibm_grid_desc_of_world(w);
        assert_int_equal(ibm_grid_create(&gd, &g), IBM_OK);
        ibm_grid_fill(g, 0, gd.params.bulk[0]);
        assert_int_equal(ibm_world_add_phase(w, "chemistry", ibm_grid_phase, g, 1, 10), IBM_OK);
        assert_int_equal(ibm_world_step(w), IBM_OK);
        assert_int_equal(ibm_grid_check_finite(g), IBM_OK);
        memcpy(sensed, w->pool.conc, sizeof sensed);
        g->conc[ibm_grid_index(g, 3, 2, 1)] = bad[b];
        assert_int_equal(ibm_world_step(w), IBM_ERR_NOT_FINITE);
        assert_int_equal(w->step, 1);
        assert_memory_equal(sensed, w->pool.conc, sizeof sensed);
        assert_non_null(strstr(box.last, "grid: solute S at voxel (3, 2, 1)"));
        assert_non_null(strstr(box.last, shown[b]));
        assert_non_null(strstr(box.last, "phase chemistry failed"));
        /* a bulk value */
        g->conc[ibm_grid_index(g, 3, 2, 1)] = gd.params.bulk[0];
        g->p.bulk[0] = bad[b];
        box.last[0] = 0;
        assert_int_equal(ibm_grid_check_finite(g), IBM_ERR_NOT_FINITE);
        assert_non_null(strstr(box.last, "grid: the bulk value of solute S"));
        assert_non_null(strstr(box.last, shown[b]));
        ibm_grid_destroy(g);
        ibm_world_destroy(w);
    }
}

/* Checkpoint: 2N steps of biology + chemistry in one go against N steps,
   save (world and grid), load into a fresh world and grid, N steps: the
   agents and the fields must be the same bytes. A reactor bulk makes the
   bulk value part of the state. */
typedef struct { ibm_world *w; ibm_grid *g; } wg_pair;

static wg_pair wg_make(void)
{
    ibm_world_desc wd = ibm_world_default_desc();
    ibm_grid_desc gd;
    wg_pair r;
    int i;
    wd.capacity = 20000;
    wd.seed = 99;
    assert_int_equal(ibm_world_create(&wd, &r.w), IBM_OK);
    for (i = 0; i < 8; i++) assert_int_equal(ibm_world_add_agent(r.w, IBM_HET, (6.0 + 12.5 * i) * 1e-6, 20e-6, 0.5e-6, 0, NULL), IBM_OK);
    gd = ibm_grid_desc_of_world(r.w);
    gd.params.reactor = true;
    gd.params.reactor_volume = 1e-9;
    gd.params.reactor_flow = 1e-12;
    gd.params.inflow[0] = 1e-4;
    assert_int_equal(ibm_grid_create(&gd, &r.g), IBM_OK);
    ibm_grid_fill(r.g, 0, gd.params.bulk[0]);
    assert_int_equal(ibm_world_add_phase(r.w, "biology", ibm_bio_phase, NULL, 1, 0), IBM_OK);
    assert_int_equal(ibm_world_add_phase(r.w, "chemistry", ibm_grid_phase, r.g, 1, 10), IBM_OK);
    assert_int_equal(ibm_grid_phase(r.w, r.g), IBM_OK);
    return r;
}

static void test_snapshot_round_trip(void **state)
{
    wg_pair a = wg_make(), b = wg_make(), c;
    ibm_snap_fn fns[2];
    void *objs[2];
    size_t n;
    unsigned char *buf;
    int i;
    (void)state;
    fns[0] = ibm_world_snapshot; fns[1] = ibm_grid_snapshot;
    for (i = 0; i < 16; i++) assert_int_equal(ibm_world_step(a.w), IBM_OK);
    for (i = 0; i < 8; i++) assert_int_equal(ibm_world_step(b.w), IBM_OK);
    objs[0] = b.w; objs[1] = b.g;
    n = ibm_snapshot_size(fns, objs, 2);
    buf = (unsigned char *)malloc(n);
    assert_int_equal(ibm_snapshot_save(fns, objs, 2, buf, n, &n, NULL), IBM_OK);
    c = wg_make();
    objs[0] = c.w; objs[1] = c.g;
    assert_int_equal(ibm_snapshot_load(fns, objs, 2, buf, n, NULL), IBM_OK);
    for (i = 0; i < 8; i++) assert_int_equal(ibm_world_step(c.w), IBM_OK);
    assert_true(a.w->pool.count > 50);
    assert_int_equal(a.w->pool.count, c.w->pool.count);
    assert_memory_equal(a.w->pool.x, c.w->pool.x, a.w->pool.count * sizeof(ibm_real));
    assert_memory_equal(a.w->pool.mass, c.w->pool.mass, a.w->pool.count * sizeof(ibm_real));
    assert_memory_equal(a.w->pool.conc, c.w->pool.conc, a.w->pool.count * sizeof(ibm_real));
    assert_memory_equal(a.g->conc, c.g->conc, a.g->n * sizeof(ibm_real));
    assert_memory_equal(a.g->p.bulk, c.g->p.bulk, sizeof(ibm_real));
    assert_true(a.g->p.bulk[0] != 1e-4);         /* the reactor did move the bulk */
    /* a grid of another size refuses the snapshot and keeps its field */
    {
        ibm_grid_desc gd = ibm_grid_default_desc();
        ibm_grid *other = NULL;
        ibm_real before;
        gd.nx = 15; gd.box.lx = 50e-6;
        assert_int_equal(ibm_grid_create(&gd, &other), IBM_OK);
        ibm_grid_fill(other, 0, 3e-5);
        before = other->conc[7];
        objs[0] = b.w; objs[1] = other;
        assert_int_equal(ibm_snapshot_load(fns, objs, 2, buf, n, NULL), IBM_ERR_INVALID);
        assert_true(other->conc[7] == before);
        ibm_grid_destroy(other);
    }
    free(buf);
    ibm_grid_destroy(a.g); ibm_grid_destroy(b.g); ibm_grid_destroy(c.g);
    ibm_world_destroy(a.w); ibm_world_destroy(b.w); ibm_world_destroy(c.w);
}


/* ---- refusals: bad values change nothing ---------------------------------- */

/* The whole state of a grid made by ibm_grid_create (one block: the struct,
   then its arrays), copied, so that a refusal can be checked to change no
   byte of it. */
typedef struct { unsigned char *bytes; size_t n; } grid_copy;
static grid_copy grid_save(const ibm_grid *g, const ibm_grid_desc *d)
{
    grid_copy c;
    c.n = ((sizeof(ibm_grid) + 63u) & ~(size_t)63u) + ibm_grid_mem_size(d);
    c.bytes = (unsigned char *)malloc(c.n);
    assert_non_null(c.bytes);
    assert_ptr_equal(g->owned, (const void *)g);   /* the block starts at the struct */
    memcpy(c.bytes, g, c.n);
    return c;
}
static void grid_unchanged(const ibm_grid *g, grid_copy *c)
{
    assert_memory_equal(c->bytes, (const void *)g, c->n);
    free(c->bytes);
    c->bytes = NULL;
}

/* Reactor inflow, volume, flow and area and the skip tolerance that are
   not finite are refused at create and by set_params (which then changes
   nothing), each named with its value. */
static void test_params_refuse_infinite(void **state)
{
    static const char *const what[5] = { "reactor inflow", "reactor volume", "reactor flow", "reactor area", "skip tolerance" };
    const double bad[2] = { INFINITY, NAN };
    int k, b;
    (void)state;
    for (k = 0; k < 5; k++)
        for (b = 0; b < 2; b++) {
            ibm_grid_desc d = ibm_grid_default_desc(), ok;
            ibm_grid *g = NULL;
            grid_copy c;
            d.logger.fn = keep_msg;
            d.params.reactor = true;
            d.params.reactor_volume = 1e-6; d.params.reactor_flow = 1e-9; d.params.inflow[0] = 1e-4;
            ok = d;
            if (k == 0) d.params.inflow[0] = bad[b];
            if (k == 1) d.params.reactor_volume = bad[b];
            if (k == 2) d.params.reactor_flow = bad[b];
            if (k == 3) d.params.reactor_area = bad[b];
            if (k == 4) d.params.skip_tol = bad[b];
            last_msg[0] = 0;
            assert_int_equal(ibm_grid_create(&d, &g), IBM_ERR_INVALID);
            assert_null(g);
            assert_non_null(strstr(last_msg, what[k]));
            assert_non_null(strstr(last_msg, b == 0 ? "inf" : "nan"));
            assert_int_equal(ibm_grid_create(&ok, &g), IBM_OK);
            c = grid_save(g, &ok);
            assert_int_equal(ibm_grid_set_params(g, &d.params), IBM_ERR_INVALID);
            grid_unchanged(g, &c);
            ibm_grid_destroy(g);
        }
}

/* ibm_grid_fill with a NaN, infinite or negative value: IBM_ERR_INVALID,
   named, and the grid (field and its solved flag) unchanged; 0 and a
   positive value are accepted. */
static void test_fill_refuses_bad_values(void **state)
{
    const double bad[4] = { NAN, -1.0, INFINITY, -INFINITY };
    static const char *const shown[4] = { "nan", "-1", "inf", "-inf" };
    ibm_grid_desc d = ibm_grid_default_desc();
    ibm_grid *g = NULL;
    int b;
    (void)state;
    d.logger.fn = keep_msg;
    assert_int_equal(ibm_grid_create(&d, &g), IBM_OK);
    assert_int_equal(ibm_grid_fill(g, 0, 2e-5), IBM_OK);
    assert_int_equal(ibm_grid_solve(g, 0, NULL), IBM_OK);
    assert_true(g->solved[0]);
    for (b = 0; b < 4; b++) {
        grid_copy c = grid_save(g, &d);
        last_msg[0] = 0;
        assert_int_equal(ibm_grid_fill(g, 0, bad[b]), IBM_ERR_INVALID);
        grid_unchanged(g, &c);
        assert_non_null(strstr(last_msg, "fill of solute 0 (S)"));
        assert_non_null(strstr(last_msg, shown[b]));
    }
    assert_int_equal(ibm_grid_fill(g, 0, 0), IBM_OK);
    assert_true(g->conc[7] == 0 && !g->solved[0]);
    ibm_grid_destroy(g);
}

/* A world of a few agents and the grid over it. */
static void small_world_grid(ibm_world **w, ibm_grid **g, ibm_grid_desc *gd)
{
    ibm_world_desc wd = ibm_world_default_desc();
    int i;
    wd.capacity = 64;
    wd.logger.fn = keep_msg;
    assert_int_equal(ibm_world_create(&wd, w), IBM_OK);
    for (i = 0; i < 8; i++) assert_int_equal(ibm_world_add_agent(*w, IBM_HET, (6.0 + 12.5 * i) * 1e-6, 20e-6, 0.5e-6, 0, NULL), IBM_OK);
    *gd = ibm_grid_desc_of_world(*w);
    assert_int_equal(ibm_grid_create(gd, g), IBM_OK);
}

/* A NaN, infinite or negative agent mass is refused by the deposit before
   anything is written (it used to be deposited: the next solve diverged on
   the NaN density and check_finite saw nothing): IBM_ERR_INVALID, the agent
   named, every byte of the grid as after the last good deposit. A mass of 0
   is a valid (empty) agent. */
static void test_deposit_refuses_bad_mass(void **state)
{
    const double bad[4] = { NAN, -1e-15, INFINITY, 1e300 };   /* 1e300 kg / h^3 overflows */
    ibm_world *w = NULL;
    ibm_grid *g = NULL;
    ibm_grid_desc gd;
    double m;
    int b;
    (void)state;
    small_world_grid(&w, &g, &gd);
    assert_int_equal(ibm_grid_deposit(g, &w->pool), IBM_OK);
    m = w->pool.mass[5];
    for (b = 0; b < 4; b++) {
        grid_copy c = grid_save(g, &gd);
        char id[32];
        w->pool.mass[5] = bad[b];
        last_msg[0] = 0;
        assert_int_equal(ibm_grid_deposit(g, &w->pool), IBM_ERR_INVALID);
        grid_unchanged(g, &c);
        snprintf(id, sizeof id, "(id %llu)", (unsigned long long)w->pool.id[5]);
        assert_non_null(strstr(last_msg, id));
        assert_non_null(strstr(last_msg, "agent 5"));
        assert_non_null(strstr(last_msg, "the deposit needs masses >= 0"));
    }
    w->pool.mass[5] = 0;
    assert_int_equal(ibm_grid_deposit(g, &w->pool), IBM_OK);
    w->pool.mass[5] = m;
    ibm_grid_destroy(g);
    ibm_world_destroy(w);
}

/* ibm_grid_check_finite covers the densities where a NaN would go (written
   by hand; the deposit refuses it now), reported with the group and the
   voxel. A solve that diverges on it leaves the copy of the last full
   solve's densities as it was (it used to take the NaN, which hid every
   later change from the skipping): once the density is mended the grid is
   finite again and the next unforced solve_all solves (the densities differ
   from those last solved), not skips. */
static void test_check_finite_covers_densities(void **state)
{
    ibm_grid_desc d = ibm_grid_default_desc();
    ibm_grid *g = NULL;
    size_t v;
    (void)state;
    d.logger.fn = keep_msg;
    assert_int_equal(ibm_grid_create(&d, &g), IBM_OK);
    assert_int_equal(ibm_grid_fill(g, 0, 1e-4), IBM_OK);
    fill_density(g, IBM_HET, 1);
    assert_int_equal(ibm_grid_check_finite(g), IBM_OK);
    v = ibm_grid_index(g, 4, 3, 2);
    ibm_grid_density(g, IBM_HET)[v] = NAN;
    ibm_grid_biomass_changed(g);
    last_msg[0] = 0;
    assert_int_equal(ibm_grid_check_finite(g), IBM_ERR_NOT_FINITE);
    assert_non_null(strstr(last_msg, "the density of group HET at voxel (4, 3, 2) = nan"));
    /* the solve diverges on it (field restored), and the copy stays */
    assert_int_equal(ibm_grid_solve_all(g, true, NULL), IBM_ERR_DIVERGED);
    ibm_grid_density(g, IBM_HET)[v] = 1;
    assert_int_equal(ibm_grid_check_finite(g), IBM_OK);
    {
        ibm_grid_report rep[IBM_MAX_SOLUTES];   /* one per solute */
        assert_int_equal(ibm_grid_solve_all(g, false, rep), IBM_OK);
        assert_true(rep[0].stop != IBM_GRID_SKIPPED);
        /* and now the copy is taken: the same densities again skip */
        assert_int_equal(ibm_grid_solve_all(g, false, rep), IBM_OK);
        assert_int_equal(rep[0].stop, IBM_GRID_SKIPPED);
    }
    /* a NaN in the copy itself (the grid's memory written by hand) is still reported */
    g->snap[v] = NAN;
    last_msg[0] = 0;
    assert_int_equal(ibm_grid_check_finite(g), IBM_ERR_NOT_FINITE);
    assert_non_null(strstr(last_msg, "the density of the last full solve of group HET at voxel (4, 3, 2)"));
    ibm_grid_destroy(g);
}

/* The reactor bulk: a NaN, negative or infinite dt is refused (it set the
   bulk to 0, or to inf), and so is a balance that is not finite (a NaN
   field's flux, which the clamp >= 0 turned into a bulk of 0); the bulk and
   the whole grid unchanged. dt = 0 changes nothing and is accepted. */
static void test_update_bulk_refuses_bad_dt(void **state)
{
    const double bad[4] = { NAN, -1.0, INFINITY, -INFINITY };
    ibm_grid_desc d = ibm_grid_default_desc();
    ibm_grid *g = NULL;
    grid_copy c;
    int b;
    (void)state;
    d.logger.fn = keep_msg;
    d.params.reactor = true;
    d.params.reactor_flow = 1e-9; d.params.reactor_volume = 1e-6; d.params.inflow[0] = 3e-4;
    assert_int_equal(ibm_grid_create(&d, &g), IBM_OK);
    assert_int_equal(ibm_grid_fill(g, 0, 1e-4), IBM_OK);
    for (b = 0; b < 4; b++) {
        c = grid_save(g, &d);
        last_msg[0] = 0;
        assert_int_equal(ibm_grid_update_bulk(g, bad[b]), IBM_ERR_INVALID);
        grid_unchanged(g, &c);
        assert_non_null(strstr(last_msg, "dt must be >= 0 and finite"));
    }
    assert_int_equal(ibm_grid_update_bulk(g, 0), IBM_OK);
    assert_true(g->p.bulk[0] == d.params.bulk[0]);
    /* a NaN at a Dirichlet face (the top, z+) makes the flux NaN. The flux
       rebuilds the operator in the work arrays (a cache), so the params and
       the field are compared here rather than every byte */
    {
        ibm_grid_params p0;
        ibm_real *S0 = (ibm_real *)malloc(g->n * sizeof(ibm_real));
        assert_non_null(S0);
        g->conc[ibm_grid_index(g, 2, 2, g->nz - 1)] = NAN;
        p0 = g->p;
        memcpy(S0, g->conc, g->n * sizeof(ibm_real));
        last_msg[0] = 0;
        assert_int_equal(ibm_grid_update_bulk(g, 100), IBM_ERR_NOT_FINITE);
        assert_memory_equal(&p0, &g->p, sizeof p0);
        assert_memory_equal(S0, g->conc, g->n * sizeof(ibm_real));
        assert_non_null(strstr(last_msg, "reactor balance of solute S"));
        free(S0);
    }
    ibm_grid_destroy(g);
}

/* A phase whose deposit refuses the pool (a NaN mass) changes nothing in
   the grid: not its densities and not its kinetics, which the phase used
   to copy from the world first. */
static void test_phase_refusal_changes_nothing(void **state)
{
    ibm_world *w = NULL;
    ibm_grid *g = NULL;
    ibm_grid_desc gd;
    grid_copy c;
    (void)state;
    small_world_grid(&w, &g, &gd);
    w->kin.process[0].rate_max *= 2;            /* the world's kinetics differ from the grid's */
    assert_true(w->kin.process[0].rate_max != g->kin.process[0].rate_max);
    w->pool.mass[3] = NAN;
    c = grid_save(g, &gd);
    assert_int_equal(ibm_grid_phase(w, g), IBM_ERR_INVALID);
    grid_unchanged(g, &c);
    w->pool.mass[3] = w->pool.mass[2];
    assert_int_equal(ibm_grid_phase(w, g), IBM_OK);
    assert_true(w->kin.process[0].rate_max == g->kin.process[0].rate_max);   /* taken once the deposit succeeds */
    ibm_grid_destroy(g);
    ibm_world_destroy(w);
}

/* The phase's own reports (g->phase): a phase over the same biomass skips
   the solve (no density changed, skip_tol 1e-6) and says so, 0 sweeps,
   while g->last keeps the last real solve, which snapshots carry. */
static void test_phase_reports_a_skip(void **state)
{
    ibm_world *w = NULL;
    ibm_grid *g = NULL;
    ibm_grid_desc gd;
    ibm_grid_report solved;
    (void)state;
    small_world_grid(&w, &g, &gd);
    assert_int_equal(ibm_grid_phase(w, g), IBM_OK);
    assert_true(g->phase[IBM_SUB].stop != IBM_GRID_SKIPPED);
    assert_true(g->phase[IBM_SUB].sweeps > 0);
    solved = g->last[IBM_SUB];
    assert_int_equal(ibm_grid_phase(w, g), IBM_OK);   /* the same pool: nothing to solve */
    assert_int_equal(g->phase[IBM_SUB].stop, IBM_GRID_SKIPPED);
    assert_int_equal(g->phase[IBM_SUB].sweeps, 0);
    assert_memory_equal(&g->last[IBM_SUB], &solved, sizeof solved);
    ibm_grid_destroy(g);
    ibm_world_destroy(w);
}

/* NULL where a grid or a pool is needed trips IBM_ASSERT before any
   dereference (these read the grid in their declarations, or had no assert). */
static void test_null_trips_assert(void **state)
{
    ibm_world *w = NULL;
    ibm_grid *g = NULL;
    ibm_grid_desc gd;
    (void)state;
    small_world_grid(&w, &g, &gd);
    expect_assert_failure(ibm_grid_deposit(NULL, &w->pool));
    expect_assert_failure(ibm_grid_deposit(g, NULL));
    expect_assert_failure(ibm_grid_sense(NULL, &w->pool));
    expect_assert_failure(ibm_grid_sense(g, NULL));
    expect_assert_failure(ibm_grid_solve_all(NULL, false, NULL));
    expect_assert_failure(ibm_grid_update_bulk(NULL, 1));
    expect_assert_failure(ibm_grid_check_finite(NULL));
    expect_assert_failure(ibm_grid_fill(NULL, 0, 0));
    expect_assert_failure(ibm_grid_biomass_changed(NULL));
    expect_assert_failure(ibm_grid_jacobi_rho(NULL));
    ibm_grid_destroy(g);
    ibm_world_destroy(w);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_first_order_column),
        cmocka_unit_test(test_first_order_3d),
        cmocka_unit_test(test_substratum_supply_and_two_sided),
        cmocka_unit_test(test_grid_convergence),
        cmocka_unit_test(test_zero_order_full_penetration),
        cmocka_unit_test(test_zero_order_partial_penetration),
        cmocka_unit_test(test_flux_equals_reaction),
        cmocka_unit_test(test_point_sink),
        cmocka_unit_test(test_jacobi_sor_rates),
        cmocka_unit_test(test_multigrid_mesh_independent),
        cmocka_unit_test(test_full_multigrid_start),
        cmocka_unit_test(test_every_bc_combination),
        cmocka_unit_test(test_upwind_advection),
        cmocka_unit_test(test_deposit_and_sense),
        cmocka_unit_test(test_phase_in_world),
        cmocka_unit_test(test_snapshot_round_trip),
        cmocka_unit_test(test_skip_unchanged),
        cmocka_unit_test(test_reactor_bulk),
        cmocka_unit_test(test_five_solutes),
        cmocka_unit_test(test_memory_per_solute),
        cmocka_unit_test(test_bad_settings),
        cmocka_unit_test(test_divergence_restores),
        cmocka_unit_test(test_field_not_finite_stops_the_step),
        cmocka_unit_test(test_params_refuse_infinite),
        cmocka_unit_test(test_fill_refuses_bad_values),
        cmocka_unit_test(test_deposit_refuses_bad_mass),
        cmocka_unit_test(test_check_finite_covers_densities),
        cmocka_unit_test(test_update_bulk_refuses_bad_dt),
        cmocka_unit_test(test_phase_refusal_changes_nothing),
        cmocka_unit_test(test_phase_reports_a_skip),
        cmocka_unit_test(test_null_trips_assert),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
