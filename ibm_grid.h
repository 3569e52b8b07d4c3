/* ibm_grid.h - nutrient fields and steady-state solvers for ibm.h.   v0.2.0

   The advection-diffusion-reaction equation of the paper (Eq. 2) for every
   solute, on a uniform cell-centred grid of cubic voxels, solved to quasi-
   steady state after each biological step:

       0 = div(D_e grad S) - u . grad S + R(S, biomass),   u = (shear_rate z, 0, 0)

   with R from the core's kinetics (ibm_kinetics_reaction of ibm.h).

   USING IT
       Include ibm.h first. In *one* C or C++ file:
           #define IBM_IMPLEMENTATION      (or IBM_GRID_IMPL for this header only)
           #include "ibm.h"
           #include "ibm_grid.h"
       Link with -lm.

   A COMPLETE EXAMPLE (the paper's scene: biology, then chemistry, every
   step; make test compiles and runs it)

       #define IBM_IMPLEMENTATION
       #include "ibm.h"
       #include "ibm_grid.h"
       #include <stdio.h>
       int main(void) {
           ibm_world_desc d = ibm_world_default_desc();     // Table 1
           ibm_world *w = NULL;
           ibm_grid *g = NULL;
           ibm_grid_desc gd;
           ibm_stop stop = { 0 };
           ibm_result r;
           d.capacity = 100000;
           if (ibm_world_create(&d, &w) != IBM_OK) return 1;
           ibm_world_add_agent(w, IBM_HET, 50e-6, 20e-6, 0.5e-6, 0, NULL);
           gd = ibm_grid_desc_of_world(w);    // 30 x 12 x 30 over the box, paper BCs
           if (ibm_grid_create(&gd, &g) != IBM_OK) return 1;
           if (ibm_grid_fill(g, IBM_SUB, gd.params.bulk[IBM_SUB]) != IBM_OK ||
               ibm_world_add_phase(w, "biology", ibm_bio_phase, NULL, 1, 0) != IBM_OK ||
               ibm_world_add_phase(w, "chemistry", ibm_grid_phase, g, 1, 10) != IBM_OK ||
               ibm_grid_phase(w, g) != IBM_OK)   // fields and sensed values before step 0
               return 1;
           stop.time = 86400.0;               // one day: ends at the step after, 87000 s
           r = ibm_run(w, &stop, NULL);       // d.logger, if set, gets the details
           if (r != IBM_OK) fprintf(stderr, "ibm_run: %s\n", ibm_result_string(r));
           printf("%zu agents after %g s\n", w->pool.count, w->time);
           ibm_grid_destroy(g);
           ibm_world_destroy(w);
           return r == IBM_OK ? 0 : 1;
       }

   CONTENTS (the file follows this order)
       1. Types: boundary conditions, solvers, params, desc, the grid, reports
       2. Setup: defaults, validation, memory, create/destroy
       3. Coupling to agents: deposit and sense
       4. The discretisation (operator, residual, flux, reaction integral)
       5. Solvers: explicit, Jacobi, red-black SOR, multigrid
       6. Solve-all with skipping, the reactor bulk, the scheduler phase
       7. Snapshot (checkpoints through ibm.h's ibm_snapshot_save/_load)

   CONFIG MACROS
       Those of ibm.h (IBM_API, IBM_STATIC, IBM_ASSERT, IBM_MALLOC/IBM_FREE,
       IBM_MAX_SOLUTES, IBM_MAX_GROUPS). Also:
       IBM_GRID_MAX_LEVELS (16)   multigrid levels at most.

   THE DISCRETISATION (one for every solver)
       Voxel (i, j, k) has its centre at ((i + 1/2) h, (j + 1/2) h, (k + 1/2) h);
       the grid's corner is the origin and it must tile the box exactly.
       Finite volumes, 7-point: a face between voxels a and b conducts
       2 D_a D_b / (D_a + D_b) (harmonic mean; D_v = D, or ratio * D when an
       agent's centre lies in v). Boundary faces: periodic faces couple the
       opposite voxels (they come in pairs); a Dirichlet face conducts 2 D_v
       to the bulk value half a voxel away; a no-flux face conducts nothing.
       Advection u_x = shear_rate * z (z of the voxel centre) by first-order
       upwind: monotone, it keeps the matrix an M-matrix (so every smoother
       below converges and no negative values arise from it); its numerical
       diffusion |u| h / 2 is small here (cell Peclet number u h / D is
       0.02 for 0.1 1/s at the top of the paper's box). Flux is conservative:
       the flux through the Dirichlet faces equals minus the integral of R.

   THE RESIDUAL AND WHEN A SOLVE STOPS
       Every solver stops on the TRUE residual of the discrete equation,
       never on the change per sweep:
           rel = ||r||_2 / (||d||_2 * S_ref)
       r the residual per voxel (times h^2), d the diffusive+advective
       diagonal per voxel (so ||d|| S_ref is the size of one diffusion term),
       S_ref = the largest Dirichlet value of the solute (bulk), else the
       largest |S| at the start of the solve; when both are 0 (a produced
       solute, cold) rel is ||r||_2 over its value at the start. A solve stops as
       CONVERGED when rel <= params.tol, CAP at params.max_sweeps, and
       DIVERGING when rel exceeds 1e4 times its starting value or is not
       finite; then the field is restored and IBM_ERR_DIVERGED returned.
       Every solve warm-starts from the field as it is.

   SOLVERS (params.solver)
       IBM_SOLVER_EXPLICIT  NUFEB's pseudo-time iteration S += dt (D lap S + R)
                            with one global dt = 2 cfl / max_v(J_vv + sum_nb w_nb),
                            J_vv = diag + h^2 max|dR/dS| (at S = 0 and as it is):
                            the Gershgorin stability limit for cfl = 1 (every
                            eigenvalue of I - dt J in the unit disc); on the
                            paper grid h^2 / (6 D). The baseline.
       IBM_SOLVER_JACOBI    pointwise Newton-Jacobi (ping-pong buffers).
       IBM_SOLVER_SOR       red-black SOR with pointwise Newton; omega =
                            2 / (1 + sqrt(1 - rho_J^2)) with rho_J the theory
                            for the grid and its BCs (ibm_grid_jacobi_rho),
                            or params.omega when set.
       IBM_SOLVER_MULTIGRID Newton-linearised multigrid: each iteration
                            evaluates R and dR/dS once per voxel, then one
                            linear V(nu1, nu2) cycle (default V(2,1)) on the
                            Newton correction equation; the update is
                            Anderson-accelerated with depth 1 (the previous
                            iterate and correction; restarted when a step
                            raises the residual). Coarsening is cell-centred by
                            aggregation: voxel i of a level belongs to coarse
                            voxel i / 2 in every dimension longer than 1, so
                            an odd size leaves a last aggregate of one voxel
                            (30 -> 15 -> 8 -> 4 -> 2). Coarse operators are
                            re-discretised on these slabs of unequal width:
                            a coarse face conducts the sum of D A over its
                            fine faces divided by the coarse centre distance
                            (half the slab width at a Dirichlet wall); the
                            advective coefficients and the Newton term are
                            summed. A periodic dimension coarsened to one
                            slab drops its wrap faces. Restriction sums the
                            residual over the aggregate; prolongation is
                            tensor-product linear in the slab centres, with
                            the homogeneous BC at walls (0 at a Dirichlet
                            wall, constant at a no-flux wall; constant
                            in singleton aggregates). Smoother: red-black
                            Gauss-Seidel. The coarsest level (every dimension
                            <= 2) gets params.coarse_sweeps Gauss-Seidel
                            sweeps.
                            COLD STARTS: when the starting residual is above
                            params.fmg_above (1e-2), full multigrid (nested
                            iteration) replaces the field first: Newton on
                            the coarsest level from the bulk value, then on
                            each finer level the coarse solution
                            interpolated (the prolongation of S - S_b, so
                            S_b at Dirichlet walls) and one Newton V-cycle,
                            up to the grid. Coarse levels carry their own
                            nonlinear problem: the aggregate's mean
                            densities, the Dirichlet faces' inflow, the
                            other solutes from the aggregate's first voxel.
                            If the result has a larger residual than the
                            start, the start is restored. Every stop is
                            still decided by the grid's true residual.
                            Reported "sweeps" are Newton cycles (the
                            full-multigrid start counts as one); "work" is
                            fine-sweep equivalents: every smoothing sweep
                            and residual on level l counts n_l / n_0, the
                            residual with R 1, a one-colour residual 0.75,
                            a restriction 0.25 and a prolongation 0.75 of
                            their finer level, a pointwise pass 0.25 of its
                            level (the Newton diagonal with the correction's
                            zero start, zeroing a coarse correction, the
                            limited update, Anderson's dot products, full
                            multigrid's set-up passes): their measured costs,
                            rounded up. Not counted, for any solver: the
                            operator's assembly, the copy kept for restoring
                            a diverged field, the residual's scale.
       Newton uses max(-dR/dS, 0) as the reaction's diagonal (a product term
       that grows with S is lagged), so the diagonal never weakens.

   POSITIVITY
       Every update (a pointwise Newton step, or a multigrid correction) is
       limited so that a concentration never falls below 1/10 of its value
       before the update: S_new = max(S_update, S_old / 10). The limiter acts
       only while an update overshoots (far from the solution, e.g. a cold
       start into zero-order-like Monod); it does not move the fixed point,
       and since a Newton correction shrinks near the solution it becomes
       inactive, so convergence rates are those of the unlimited method.
       Concentrations start >= 0 and stay >= 0.

   SKIPPING AND COST
       ibm_grid_solve_all solves a solute again only when the biomass
       densities changed by more than params.skip_tol (max norm, relative to
       the largest density) since the last solve of all solutes, or its bulk value
       changed by more than skip_tol relative, or its last solve did not
       converge. Work arrays are shared by the solutes (one is solved at a
       time), so a scene with one solute pays for one. Solutes are coupled
       through R by solving them one after another (block Gauss-Seidel), once
       per call.

   THE BULK
       Fixed (the Dirichlet value params.bulk[s]), or with params.reactor a
       completely mixed reactor: ibm_grid_update_bulk(g, dt) does
       S_b += dt (Q/V (S_in - S_b) - A/V J), J the flux into the domain per
       Dirichlet-face area, A params.reactor_area (0: that face area);
       S_b is kept >= 0; a result that is not finite is refused
       (IBM_ERR_NOT_FINITE, the bulk unchanged). ibm_grid_phase calls it
       with the biological dt.

   COUPLING TO AGENTS
       ibm_grid_deposit adds each agent's cell biomass (pool.mass, not the
       EPS shell) per group into the voxel that holds its centre, as the
       paper, or (params.cic) spreads it over the 8 nearest voxel centres
       with cloud-in-cell weights (folded back at non-periodic walls, so mass
       is conserved). A voxel holding an agent's centre gets the biofilm
       diffusivity. ibm_grid_sense fills pool.conc from the voxel holding each
       centre, or trilinearly (params.cic; constant beyond the outermost
       centres at walls).

   MEMORY
       ibm_grid_mem_size(desc) then ibm_grid_init(desc, mem, bytes, grid), or
       ibm_grid_create/ibm_grid_destroy (one IBM_MALLOC). Nothing allocates in
       a solve. For n voxels, about (14 + 2 n_groups + n_solutes) n doubles
       plus (12 + n_groups) n / 7 for the coarse levels; a solute costs n.

   ERRORS
       Bad settings (h <= 0, a grid that does not tile the box, a periodic face
       without its partner, D <= 0, omega outside (0, 2), ...) return
       IBM_ERR_INVALID with a logged message naming the value and the limit,
       and change nothing. So do bad values at run time: a fill that is
       negative or not finite, an agent's mass that is negative or not
       finite (ibm_grid_deposit, and so ibm_grid_phase, which then keeps
       the grid's kinetics too), a reactor step dt that is negative or not
       finite. A diverging solve returns IBM_ERR_DIVERGED with
       the field as before the solve.

   THREADS AND DETERMINISM
       Serial; a grid must not be used by two threads at once (even
       ibm_grid_residual and ibm_grid_flux rebuild the operator in the work
       arrays); separate grids
       are independent. Loops run in index order: same inputs, same bits.

   LICENSE: MIT (see the end of ibm.h).
*/
#ifndef IBM_GRID_INCLUDED
#define IBM_GRID_INCLUDED
#ifndef IBM_INCLUDED
#error "include ibm.h before ibm_grid.h"
#endif

#include <stddef.h>
#include <stdint.h>
#include <stdbool.h>

#define IBM_GRID_VERSION_MAJOR 0
#define IBM_GRID_VERSION_MINOR 2
#define IBM_GRID_VERSION_PATCH 0

#ifndef IBM_GRID_MAX_LEVELS
#define IBM_GRID_MAX_LEVELS 16
#endif

#ifdef __cplusplus
extern "C" {
#endif

IBM_API const char *ibm_grid_version(void);

/* ---- 1. Types ----------------------------------------------------------- */

typedef enum ibm_grid_bc {
    IBM_BC_PERIODIC = 0,
    IBM_BC_NOFLUX = 1,
    IBM_BC_DIRICHLET = 2      /* the solute's bulk value params.bulk[s] */
} ibm_grid_bc;

enum { IBM_FACE_XLO = 0, IBM_FACE_XHI = 1, IBM_FACE_YLO = 2, IBM_FACE_YHI = 3,
       IBM_FACE_ZLO = 4, IBM_FACE_ZHI = 5 };

typedef enum ibm_grid_bc_preset {
    IBM_GRID_BC_PAPER = 0,     /* periodic x, y; no-flux z = 0; Dirichlet top */
    IBM_GRID_BC_SUBSTRATUM = 1 /* periodic x, y; Dirichlet z = 0; no-flux top (Fig. 7) */
} ibm_grid_bc_preset;

typedef enum ibm_grid_solver {
    IBM_SOLVER_MULTIGRID = 0, IBM_SOLVER_SOR = 1, IBM_SOLVER_JACOBI = 2, IBM_SOLVER_EXPLICIT = 3
} ibm_grid_solver;

typedef enum ibm_grid_stop {
    IBM_GRID_NOT_RUN = 0, IBM_GRID_CONVERGED = 1, IBM_GRID_CAP = 2,
    IBM_GRID_DIVERGING = 3, IBM_GRID_SKIPPED = 4
} ibm_grid_stop;

/* Physical and numerical settings; take them from ibm_grid_default_params().
   Counts that are 0 mean "the default". */
typedef struct ibm_grid_params {
    ibm_grid_bc bc[6];                        /* per face, IBM_FACE_* */
    ibm_real diffusivity[IBM_MAX_SOLUTES];    /* bulk D (m^2/s) */
    ibm_real biofilm_ratio[IBM_MAX_SOLUTES];  /* D in biomass voxels / D (0.8) */
    ibm_real bulk[IBM_MAX_SOLUTES];           /* Dirichlet value (kg/m^3) */
    ibm_real shear_rate;                      /* u_x = shear_rate * z (1/s) */
    ibm_grid_solver solver;
    ibm_real tol;                             /* relative true residual (1e-8) */
    int max_sweeps;                           /* cap; 0: 10^7 explicit/Jacobi, 10^6 SOR, 200 MG cycles */
    ibm_real omega;                           /* SOR; 0: computed */
    ibm_real cfl;                             /* explicit: fraction of the stable step (1) */
    int nu1, nu2;                             /* MG pre/post sweeps; 0: 2 and 1 */
    int coarse_sweeps;                        /* MG coarsest level; 0: 40 */
    int check_period;                         /* SOR: sweeps between residual checks; 0: 4 */
    ibm_real fmg_above;                       /* MG: full-multigrid start above this residual; 0: 1e-2, < 0: never */
    ibm_real skip_tol;                        /* see SKIPPING (1e-6); 0: skip only if identical */
    bool cic;                                 /* cloud-in-cell deposit, trilinear sense */
    bool reactor;                             /* bulk from the reactor balance */
    ibm_real reactor_flow;                    /* Q (m^3/s) */
    ibm_real reactor_volume;                  /* V (m^3) */
    ibm_real reactor_area;                    /* A (m^2); 0: the Dirichlet-face area */
    ibm_real inflow[IBM_MAX_SOLUTES];         /* S_in (kg/m^3) */
} ibm_grid_params;

/* An optional replacement of the reaction (tests, user kinetics): R[s] in
   kg/m^3/s and dR[s] = dR[s]/dS_s for the voxel's conc[n_solutes] and
   density[n_groups] (kg/m^3). Default: ibm_kinetics_reaction. */
typedef void (*ibm_grid_reaction_fn)(void *user, const ibm_real *conc, const ibm_real *density,
                                     ibm_real *R, ibm_real *dR);
/* Called at every residual check of a solve (benchmarks, logging). */
typedef void (*ibm_grid_trace_fn)(void *user, int solute, int sweeps, double work, double residual);

typedef struct ibm_grid_desc {
    int nx, ny, nz;                 /* voxels; all three 0: 30 x 12 x 30 */
    ibm_real h;                     /* voxel side (m), > 0 */
    ibm_box box;                    /* all 0: n h; otherwise must equal n h */
    ibm_kinetics kinetics;          /* copied; gives n_solutes and n_groups */
    ibm_grid_params params;
    ibm_grid_reaction_fn reaction;  /* NULL: the kinetics */
    void *reaction_user;
    ibm_logger logger;
    void *alloc_ctx;                /* for IBM_MALLOC / IBM_FREE */
} ibm_grid_desc;

typedef struct ibm_grid_report {
    ibm_grid_stop stop;
    int sweeps;                     /* smoothing sweeps; MG: Newton cycles (a full-multigrid start: one) */
    double work;                    /* fine-sweep equivalents (with residual checks) */
    double residual0, residual;     /* relative true residual, start and end */
} ibm_grid_report;

/* One multigrid level (level 0 is the grid). Face arrays: x-faces
   (nx+1) ny nz, y-faces nx (ny+1) nz, z-faces nx ny (nz+1). */
typedef struct ibm_grid_level {
    int nx, ny, nz, c[3];           /* c: coarsening factor to the next level */
    size_t n;
    ibm_real *kx, *ky, *kz;         /* diffusive conductances (times 1/h) */
    ibm_real *ax;                   /* advective coefficient of x-faces, signed */
    ibm_real *dbase, *diag, *rd;    /* diagonal without / with reaction; reaction part */
    ibm_real *f, *u, *r;            /* right-hand side, unknown, residual */
    int *pi[3];                     /* prolongation from level+1: 2 coarse indices per fine index */
    ibm_real *pw[3];                /* and their weights */
    ibm_real *wd[3], *xc[3];        /* width and centre of each slab (in h) */
    /* the nonlinear problem on this level, for full multigrid (level 0: the grid's own arrays) */
    ibm_real *b;                    /* right-hand side from Dirichlet faces */
    ibm_real *mass;                 /* per group: sum of the fine densities over the aggregate */
    ibm_real *s;                    /* the solute being solved, on this level */
    unsigned char *act;             /* some mass > 0: the reaction is evaluated */
} ibm_grid_level;

typedef struct ibm_grid {
    int nx, ny, nz, n_solutes, n_groups, n_levels;
    size_t n;
    ibm_real h;
    ibm_grid_params p;
    ibm_kinetics kin;
    ibm_grid_reaction_fn reaction;
    void *reaction_user;
    ibm_grid_trace_fn trace;        /* NULL; set freely */
    void *trace_user;
    ibm_logger log;
    ibm_real *conc;                 /* n_solutes x n, solute-major: conc[s*n + v] */
    ibm_real *density;              /* n_groups x n: biomass per volume (kg/m^3) */
    unsigned char *filled;          /* an agent's centre is in the voxel (biofilm D) */
    unsigned char *active;          /* some density > 0 (reaction evaluated) */
    bool present[IBM_MAX_GROUPS];   /* some density of the group > 0 */
    ibm_real *b;                    /* constant right-hand side from Dirichlet faces */
    ibm_real *save;                 /* the field before a solve (restored on divergence) */
    ibm_real *snap;                 /* densities at the last full solve (skipping) */
    ibm_real *row;                  /* nx: neighbour sums of one row */
    ibm_real *aa_x, *aa_f;          /* MG acceleration: the previous iterate and its correction */
    bool aa_have;                   /* they hold a step of this solve */
    ibm_real bulk_solved[IBM_MAX_SOLUTES];
    bool solved[IBM_MAX_SOLUTES];
    ibm_grid_report last[IBM_MAX_SOLUTES];    /* each solute's last solve (not a skip); in snapshots */
    ibm_grid_report phase[IBM_MAX_SOLUTES];   /* the last ibm_grid_phase's reports: IBM_GRID_SKIPPED where it
                                                 skipped the solve (not in snapshots) */
    ibm_grid_level lev[IBM_GRID_MAX_LEVELS];
    int built_solute;               /* solute whose operator is in lev[]; -1: none */
    void *owned;
    void *alloc_ctx;
} ibm_grid;

/* ---- 2. Setup ----------------------------------------------------------- */

/* Paper BCs, D of PARAMETERS.md (S 1.6e-9, O2 2.3e-9, NH4 1.97e-9, NO2 and
   NO3 1.85e-9), ratio 0.8, bulk (1e-4, 1e-2, 1e-2, 0, 0), no shear,
   multigrid, tol 1e-8, skip_tol 1e-6, nearest-voxel coupling, fixed bulk. */
IBM_API ibm_grid_params ibm_grid_default_params(void);
IBM_API void ibm_grid_params_bc(ibm_grid_params *p, ibm_grid_bc_preset preset);
/* 30 x 12 x 30, h = 100 um / 30, the paper's box, Table 1 kinetics. */
IBM_API ibm_grid_desc ibm_grid_default_desc(void);
/* The world's voxels, box, kinetics and logger, default params. */
IBM_API ibm_grid_desc ibm_grid_desc_of_world(const ibm_world *w);
IBM_API size_t ibm_grid_mem_size(const ibm_grid_desc *d);
IBM_API ibm_result ibm_grid_init(const ibm_grid_desc *d, void *mem, size_t bytes, ibm_grid *g);
IBM_API ibm_result ibm_grid_create(const ibm_grid_desc *d, ibm_grid **out);
IBM_API void ibm_grid_destroy(ibm_grid *g);
/* Validates and applies new params (BCs, D, solver, ...). IBM_ERR_INVALID:
   nothing changed. */
IBM_API ibm_result ibm_grid_set_params(ibm_grid *g, const ibm_grid_params *p);
IBM_API const char *ibm_grid_stop_string(ibm_grid_stop s);

/* ---- 3. Coupling to agents ---------------------------------------------- */

IBM_API size_t ibm_grid_index(const ibm_grid *g, int i, int j, int k);
IBM_API ibm_real *ibm_grid_field(ibm_grid *g, int solute);
IBM_API ibm_real *ibm_grid_density(ibm_grid *g, int group);
/* Every voxel of the field to value (kg/m^3, >= 0 and finite, else
   IBM_ERR_INVALID and the field unchanged). */
IBM_API ibm_result ibm_grid_fill(ibm_grid *g, int solute, ibm_real value);
/* Call after writing densities by hand: voxels with any density become
   active and get the biofilm diffusivity. */
IBM_API void ibm_grid_biomass_changed(ibm_grid *g);
/* Densities from the agents (replaces them). Groups >= n_groups: INVALID. */
IBM_API ibm_result ibm_grid_deposit(ibm_grid *g, const ibm_pool *p);
/* pool.conc from the fields. pool.n_solutes must equal the grid's. */
IBM_API ibm_result ibm_grid_sense(const ibm_grid *g, ibm_pool *p);

/* ---- 4. The discretisation ---------------------------------------------- */

/* Relative true residual of solute s now (see THE RESIDUAL). */
IBM_API double ibm_grid_residual(ibm_grid *g, int solute);
/* kg/s of solute entering the domain through its Dirichlet faces. */
IBM_API double ibm_grid_flux(ibm_grid *g, int solute);
/* Integral of R over the domain (kg/s). */
IBM_API double ibm_grid_reaction_integral(ibm_grid *g, int solute);
/* Theory for the Jacobi spectral radius of pure diffusion on this grid and
   BCs: the mean over dimensions longer than one voxel of 1 (periodic or
   no-flux at both ends), cos(pi / (2 n)) (one Dirichlet end), cos(pi / n)
   (both). And omega_opt = 2 / (1 + sqrt(1 - rho^2)). */
IBM_API double ibm_grid_jacobi_rho(const ibm_grid *g);
IBM_API double ibm_grid_sor_omega(const ibm_grid *g);

/* ---- 5. Solvers --------------------------------------------------------- */

/* Solves solute s to params.tol with params.solver, from the field as it is.
   IBM_OK when converged or capped (report->stop says which), IBM_ERR_DIVERGED
   with the field restored. report may be NULL. */
IBM_API ibm_result ibm_grid_solve(ibm_grid *g, int solute, ibm_grid_report *report);

/* ---- 6. Solve-all, bulk, phase ------------------------------------------ */

/* Every solute, skipping those whose sources did not change (see SKIPPING);
   reports[n_solutes] may be NULL. force: solve all. */
IBM_API ibm_result ibm_grid_solve_all(ibm_grid *g, bool force, ibm_grid_report *reports);
/* The reactor balance over dt (no-op unless params.reactor). dt must be
   >= 0 and finite (else IBM_ERR_INVALID); a balance that is not finite (a
   NaN field's flux): IBM_ERR_NOT_FINITE. Either way the bulk is unchanged. */
IBM_API ibm_result ibm_grid_update_bulk(ibm_grid *g, ibm_real dt);
/* NaN or Inf in a field, a bulk value or a density (the densities of the
   agents and those of the last full solve, which decide the skipping):
   IBM_ERR_NOT_FINITE, logged with the solute or group, the voxel (i, j, k)
   and the value. */
IBM_API ibm_result ibm_grid_check_finite(const ibm_grid *g);
/* Scheduler phase, user = the grid: deposits (a refused deposit changes
   nothing), takes the world's kinetics, solves every solute (skipping; the
   reports in g->phase), updates the reactor bulk by w->bio.dt, checks the
   fields are finite (ibm_grid_check_finite), senses. A failure after the
   deposit leaves the new densities and kinetics in the grid. */
IBM_API ibm_result ibm_grid_phase(ibm_world *w, void *user);

/* ---- 7. Snapshot -------------------------------------------------------- */

/* An ibm_snap_fn (see ibm.h section 9) for the grid's state: the fields, the
   densities of the last full solve (so that skipping decides as it would
   have), the bulk values (the reactor's), and the last reports. The grid must
   have the same dimensions, solutes and groups as the one saved. */
IBM_API ibm_result ibm_grid_snapshot(void *grid, ibm_snapshot *s);

#ifdef __cplusplus
}
#endif
#endif /* IBM_GRID_INCLUDED */

/* ======================================================================== */
/*                              IMPLEMENTATION                              */
/* ======================================================================== */
#if (defined(IBM_IMPLEMENTATION) || defined(IBM_GRID_IMPL)) && !defined(IBM__GRID_IMPL_DONE)
#define IBM__GRID_IMPL_DONE

#include <math.h>
#include <string.h>
#ifndef IBM_ASSERT
#include <assert.h>
#define IBM_ASSERT(c) assert(c)
#endif
#ifndef IBM_MALLOC
#include <stdlib.h>
#define IBM_MALLOC(sz, ctx) ((void)(ctx), malloc(sz))
#define IBM_FREE(p, ctx) ((void)(ctx), free(p))
#endif

#ifdef __cplusplus
extern "C" {
#endif

#define IBM__G_PI 3.14159265358979323846
#define IBM__G_FLOOR 0.1   /* positivity: an update keeps at least this fraction */
#define IBM__G_NU1 2       /* MG pre-smoothing sweeps (params.nu1 = 0) */
#define IBM__G_NU2 1       /* MG post-smoothing sweeps (params.nu2 = 0) */
/* Work counted for the passes that are not stencil sweeps, in smoothing
   sweeps of the finer level: their measured cost (restriction 0.11,
   prolongation 0.6, a pointwise update 0.05-0.1 of a red-black sweep on
   30 x 12 x 30 and 128 x 128 x 64), rounded up. */
#define IBM__G_W_RESTRICT 0.25
#define IBM__G_W_PROLONG 0.75
#define IBM__G_W_POINTWISE 0.25
#define IBM__G_W_HALF_RESIDUAL 0.75   /* the residual of one colour (measured 0.5-0.6) */
#define IBM__G_FMG_ABOVE 1e-2  /* full multigrid start when the start's residual is above (params.fmg_above = 0) */
#ifndef IBM__G_FMG_CYCLES
#define IBM__G_FMG_CYCLES 1
#endif
   /* Newton V-cycles per level in full multigrid */
#define IBM__G_FMG_COARSE_NEWTON 4 /* Newton steps on the coarsest level */

IBM_API const char *ibm_grid_version(void) { return "0.2.0"; }

/* ---- 2. Setup ----------------------------------------------------------- */

IBM_API void ibm_grid_params_bc(ibm_grid_params *p, ibm_grid_bc_preset preset)
{
    p->bc[IBM_FACE_XLO] = p->bc[IBM_FACE_XHI] = IBM_BC_PERIODIC;
    p->bc[IBM_FACE_YLO] = p->bc[IBM_FACE_YHI] = IBM_BC_PERIODIC;
    if (preset == IBM_GRID_BC_SUBSTRATUM) {
        p->bc[IBM_FACE_ZLO] = IBM_BC_DIRICHLET; p->bc[IBM_FACE_ZHI] = IBM_BC_NOFLUX;
    } else {
        p->bc[IBM_FACE_ZLO] = IBM_BC_NOFLUX; p->bc[IBM_FACE_ZHI] = IBM_BC_DIRICHLET;
    }
}

IBM_API ibm_grid_params ibm_grid_default_params(void)
{
    static const ibm_real D[5] = { 1.6e-9, 2.3e-9, 1.97e-9, 1.85e-9, 1.85e-9 };
    static const ibm_real Sb[5] = { 1e-4, 1e-2, 1e-2, 0, 0 };
    ibm_grid_params p;
    int s;
    memset(&p, 0, sizeof p);
    ibm_grid_params_bc(&p, IBM_GRID_BC_PAPER);
    for (s = 0; s < IBM_MAX_SOLUTES; s++) {
        p.diffusivity[s] = s < 5 ? D[s] : 1e-9;
        p.biofilm_ratio[s] = 0.8;
        p.bulk[s] = s < 5 ? Sb[s] : 0;
    }
    p.solver = IBM_SOLVER_MULTIGRID;
    p.tol = 1e-8;
    p.cfl = 1;
    p.skip_tol = 1e-6;
    return p;
}

IBM_API ibm_grid_desc ibm_grid_default_desc(void)
{
    ibm_grid_desc d;
    memset(&d, 0, sizeof d);
    d.nx = 30; d.ny = 12; d.nz = 30;
    d.h = 100e-6 / 30.0;
    d.box.lx = 100e-6; d.box.ly = 40e-6; d.box.lz = 100e-6;
    ibm_kinetics_preset_table1(&d.kinetics);
    d.params = ibm_grid_default_params();
    return d;
}

IBM_API ibm_grid_desc ibm_grid_desc_of_world(const ibm_world *w)
{
    ibm_grid_desc d = ibm_grid_default_desc();
    IBM_ASSERT(w);
    d.nx = w->voxels.nx; d.ny = w->voxels.ny; d.nz = w->voxels.nz; d.h = w->voxels.h;
    d.box = w->box;
    d.kinetics = w->kin;
    d.logger = w->log;
    d.alloc_ctx = w->alloc_ctx;
    return d;
}

IBM_API const char *ibm_grid_stop_string(ibm_grid_stop s)
{
    switch (s) {
    case IBM_GRID_NOT_RUN: return "not run";
    case IBM_GRID_CONVERGED: return "converged";
    case IBM_GRID_CAP: return "sweep cap";
    case IBM_GRID_DIVERGING: return "diverging";
    case IBM_GRID_SKIPPED: return "skipped";
    }
    return "unknown";
}

static void ibm__g_dims(const ibm_grid_desc *d, int *nx, int *ny, int *nz)
{
    if (d->nx == 0 && d->ny == 0 && d->nz == 0) { *nx = 30; *ny = 12; *nz = 30; }
    else { *nx = d->nx; *ny = d->ny; *nz = d->nz; }
}

static ibm_result ibm__g_check_params(const ibm_grid_params *p, int n_solutes, const ibm_logger *log)
{
    static const char *face[6] = { "x-", "x+", "y-", "y+", "z-", "z+" };
    int f, s;
    for (f = 0; f < 6; f++) {
        if ((int)p->bc[f] < 0 || (int)p->bc[f] > 2) {
            ibm_log(log, IBM_LOG_ERROR, "grid: bc of face %s is %d: must be 0 (periodic), 1 (no-flux) or 2 (Dirichlet)",
                    face[f], (int)p->bc[f]);
            return IBM_ERR_INVALID;
        }
    }
    for (f = 0; f < 6; f += 2) {
        if ((p->bc[f] == IBM_BC_PERIODIC) != (p->bc[f + 1] == IBM_BC_PERIODIC)) {
            ibm_log(log, IBM_LOG_ERROR, "grid: face %s is %s but face %s is not: periodic faces come in pairs",
                    p->bc[f] == IBM_BC_PERIODIC ? face[f] : face[f + 1], "periodic",
                    p->bc[f] == IBM_BC_PERIODIC ? face[f + 1] : face[f]);
            return IBM_ERR_INVALID;
        }
    }
    for (s = 0; s < n_solutes; s++) {
        if (!(p->diffusivity[s] > 0) || !(p->diffusivity[s] < 1e300)) {
            ibm_log(log, IBM_LOG_ERROR, "grid: diffusivity of solute %d is %g: must be > 0 and finite", s, p->diffusivity[s]);
            return IBM_ERR_INVALID;
        }
        if (!(p->biofilm_ratio[s] > 0) || !(p->biofilm_ratio[s] < 1e300)) {
            ibm_log(log, IBM_LOG_ERROR, "grid: biofilm diffusivity ratio of solute %d is %g: must be > 0", s, p->biofilm_ratio[s]);
            return IBM_ERR_INVALID;
        }
        if (!(p->bulk[s] >= 0) || !(p->bulk[s] < 1e300)) {
            ibm_log(log, IBM_LOG_ERROR, "grid: bulk value of solute %d is %g: must be >= 0 and finite", s, p->bulk[s]);
            return IBM_ERR_INVALID;
        }
        if (p->reactor && (!(p->inflow[s] >= 0) || !isfinite(p->inflow[s]))) {
            ibm_log(log, IBM_LOG_ERROR, "grid: reactor inflow of solute %d is %g: must be >= 0 and finite", s, p->inflow[s]);
            return IBM_ERR_INVALID;
        }
    }
    if (!(p->shear_rate == p->shear_rate) || fabs(p->shear_rate) > 1e300) {
        ibm_log(log, IBM_LOG_ERROR, "grid: shear rate %g is not finite", p->shear_rate);
        return IBM_ERR_INVALID;
    }
    if ((int)p->solver < 0 || (int)p->solver > 3) {
        ibm_log(log, IBM_LOG_ERROR, "grid: solver %d: must be 0..3", (int)p->solver);
        return IBM_ERR_INVALID;
    }
    if (!(p->tol > 0) || !(p->tol < 1)) {
        ibm_log(log, IBM_LOG_ERROR, "grid: tolerance %g: must be in (0, 1)", p->tol);
        return IBM_ERR_INVALID;
    }
    if (p->omega != 0 && !(p->omega > 0 && p->omega < 2)) {
        ibm_log(log, IBM_LOG_ERROR, "grid: SOR omega %g: must be in (0, 2), or 0 for the computed value", p->omega);
        return IBM_ERR_INVALID;
    }
    if (!(p->cfl > 0 && p->cfl <= 1)) {
        ibm_log(log, IBM_LOG_ERROR, "grid: explicit cfl %g: must be in (0, 1] (1 is the Gershgorin stability limit)", p->cfl);
        return IBM_ERR_INVALID;
    }
    if (p->max_sweeps < 0 || p->nu1 < 0 || p->nu2 < 0 || p->coarse_sweeps < 0 || p->check_period < 0) {
        ibm_log(log, IBM_LOG_ERROR, "grid: max_sweeps %d, nu1 %d, nu2 %d, coarse_sweeps %d, check_period %d: none may be < 0",
                p->max_sweeps, p->nu1, p->nu2, p->coarse_sweeps, p->check_period);
        return IBM_ERR_INVALID;
    }
    if (!(p->fmg_above == p->fmg_above) || fabs(p->fmg_above) > 1e300) {
        ibm_log(log, IBM_LOG_ERROR, "grid: fmg_above %g is not finite (0: the default 1e-2, < 0: never)", p->fmg_above);
        return IBM_ERR_INVALID;
    }
    /* infinite: a change of the sources would never be solved */
    if (!(p->skip_tol >= 0) || !isfinite(p->skip_tol)) {
        ibm_log(log, IBM_LOG_ERROR, "grid: skip tolerance %g: must be >= 0 and finite", p->skip_tol);
        return IBM_ERR_INVALID;
    }
    /* an infinite V, Q or A makes the balance's terms inf / inf (NaN) or pins the bulk */
    if (p->reactor && (!(p->reactor_volume > 0) || !isfinite(p->reactor_volume))) {
        ibm_log(log, IBM_LOG_ERROR, "grid: reactor volume %g m^3: must be > 0 and finite", p->reactor_volume);
        return IBM_ERR_INVALID;
    }
    if (p->reactor && (!(p->reactor_flow >= 0) || !isfinite(p->reactor_flow))) {
        ibm_log(log, IBM_LOG_ERROR, "grid: reactor flow %g m^3/s: must be >= 0 and finite", p->reactor_flow);
        return IBM_ERR_INVALID;
    }
    if (p->reactor && (!(p->reactor_area >= 0) || !isfinite(p->reactor_area))) {
        ibm_log(log, IBM_LOG_ERROR, "grid: reactor area %g m^2: must be >= 0 and finite (0: the Dirichlet faces' area)", p->reactor_area);
        return IBM_ERR_INVALID;
    }
    return IBM_OK;
}

static ibm_result ibm__g_check_desc(const ibm_grid_desc *d)
{
    const ibm_logger *log = &d->logger;
    int nx, ny, nz, a;
    ibm_real L[3], n[3];
    static const char *ax = "xyz";
    ibm__g_dims(d, &nx, &ny, &nz);
    if (nx < 1 || ny < 1 || nz < 1 || (double)nx * ny * nz > 4e9) {
        ibm_log(log, IBM_LOG_ERROR, "grid: %d x %d x %d voxels: each must be >= 1 (and at most 4e9 in all)", nx, ny, nz);
        return IBM_ERR_INVALID;
    }
    if (!(d->h > 0) || !(d->h < 1e300)) {
        ibm_log(log, IBM_LOG_ERROR, "grid: voxel size h = %g m: must be > 0", d->h);
        return IBM_ERR_INVALID;
    }
    if (d->box.lx != 0 || d->box.ly != 0 || d->box.lz != 0) {
        L[0] = d->box.lx; L[1] = d->box.ly; L[2] = d->box.lz;
        n[0] = nx; n[1] = ny; n[2] = nz;
        for (a = 0; a < 3; a++) {
            if (!(fabs(n[a] * d->h - L[a]) <= 1e-9 * L[a])) {
                ibm_log(log, IBM_LOG_ERROR, "grid: %d voxels of %g m along %c span %g m: the grid must tile the box (l%c = %g m) to 1e-9",
                        (int)n[a], d->h, ax[a], n[a] * d->h, ax[a], L[a]);
                return IBM_ERR_INVALID;
            }
        }
    }
    if (d->kinetics.n_solutes < 1 || d->kinetics.n_solutes > IBM_MAX_SOLUTES) {
        ibm_log(log, IBM_LOG_ERROR, "grid: %d solutes: must be 1..%d", d->kinetics.n_solutes, IBM_MAX_SOLUTES);
        return IBM_ERR_INVALID;
    }
    if (d->kinetics.n_groups < 0 || d->kinetics.n_groups > IBM_MAX_GROUPS) {
        ibm_log(log, IBM_LOG_ERROR, "grid: %d groups: must be 0..%d", d->kinetics.n_groups, IBM_MAX_GROUPS);
        return IBM_ERR_INVALID;
    }
    if (!d->reaction && ibm_kinetics_validate(&d->kinetics, log) != IBM_OK) return IBM_ERR_INVALID;
    return ibm__g_check_params(&d->params, d->kinetics.n_solutes, log);
}

/* Carves aligned arrays out of one block; with base NULL it only counts. */
typedef struct ibm__g_arena { char *base; size_t off; } ibm__g_arena;

static void *ibm__g_take(ibm__g_arena *a, size_t bytes)
{
    void *p;
    a->off = (a->off + 63u) & ~(size_t)63u;
    p = a->base ? (void *)(a->base + a->off) : NULL;
    a->off += bytes;
    return p;
}

static ibm_real *ibm__g_reals(ibm__g_arena *a, size_t n) { return (ibm_real *)ibm__g_take(a, n * sizeof(ibm_real)); }

/* Lays out (or counts) everything; fills the level geometry in g. */
static size_t ibm__g_layout(ibm_grid *g, int nx, int ny, int nz, int ns, int ngr, void *mem)
{
    ibm__g_arena a;
    size_t n = (size_t)nx * ny * nz;
    int l, d;
    a.base = (char *)mem; a.off = 0;
    g->conc = ibm__g_reals(&a, n * (size_t)ns);
    g->density = ibm__g_reals(&a, n * (size_t)(ngr > 0 ? ngr : 1));
    g->snap = ibm__g_reals(&a, n * (size_t)(ngr > 0 ? ngr : 1));
    g->b = ibm__g_reals(&a, n);
    g->save = ibm__g_reals(&a, n);
    g->aa_x = ibm__g_reals(&a, n);
    g->aa_f = ibm__g_reals(&a, n);
    g->row = ibm__g_reals(&a, (size_t)nx);
    g->filled = (unsigned char *)ibm__g_take(&a, n);
    g->active = (unsigned char *)ibm__g_take(&a, n);
    g->n_levels = 0;
    for (l = 0; l < IBM_GRID_MAX_LEVELS; l++) {
        ibm_grid_level *L = &g->lev[l];
        int dims[3], last;
        memset(L, 0, sizeof *L);
        L->nx = nx; L->ny = ny; L->nz = nz;
        L->n = (size_t)nx * ny * nz;
        L->kx = ibm__g_reals(&a, (size_t)(nx + 1) * ny * nz);
        L->ax = ibm__g_reals(&a, (size_t)(nx + 1) * ny * nz);
        L->ky = ibm__g_reals(&a, (size_t)nx * (ny + 1) * nz);
        L->kz = ibm__g_reals(&a, (size_t)nx * ny * (nz + 1));
        L->dbase = ibm__g_reals(&a, L->n);
        L->diag = ibm__g_reals(&a, L->n);
        L->rd = ibm__g_reals(&a, L->n);
        L->f = ibm__g_reals(&a, L->n);
        L->u = ibm__g_reals(&a, L->n);
        L->r = ibm__g_reals(&a, L->n);
        L->wd[0] = ibm__g_reals(&a, (size_t)nx); L->xc[0] = ibm__g_reals(&a, (size_t)nx);
        L->wd[1] = ibm__g_reals(&a, (size_t)ny); L->xc[1] = ibm__g_reals(&a, (size_t)ny);
        L->wd[2] = ibm__g_reals(&a, (size_t)nz); L->xc[2] = ibm__g_reals(&a, (size_t)nz);
        if (l == 0) {   /* the grid's arrays; L->s is pointed at the field by a solve */
            L->b = g->b; L->mass = g->density; L->act = g->active;
        } else {
            L->b = ibm__g_reals(&a, L->n);
            L->mass = ibm__g_reals(&a, L->n * (size_t)(ngr > 0 ? ngr : 1));
            L->s = ibm__g_reals(&a, L->n);
            L->act = (unsigned char *)ibm__g_take(&a, L->n);
        }
        g->n_levels = l + 1;
        last = (nx <= 2 && ny <= 2 && nz <= 2) || l == IBM_GRID_MAX_LEVELS - 1;
        if (last) break;
        dims[0] = nx; dims[1] = ny; dims[2] = nz;
        for (d = 0; d < 3; d++) {
            L->c[d] = dims[d] > 1 ? 2 : 1;
            L->pi[d] = (int *)ibm__g_take(&a, 2 * (size_t)dims[d] * sizeof(int));
            L->pw[d] = ibm__g_reals(&a, 2 * (size_t)dims[d]);
        }
        nx = (nx + L->c[0] - 1) / L->c[0];
        ny = (ny + L->c[1] - 1) / L->c[1];
        nz = (nz + L->c[2] - 1) / L->c[2];
    }
    return a.off + 64;
}

IBM_API size_t ibm_grid_mem_size(const ibm_grid_desc *d)
{
    ibm_grid tmp;
    int nx, ny, nz;
    IBM_ASSERT(d);
    ibm__g_dims(d, &nx, &ny, &nz);
    if (nx < 1 || ny < 1 || nz < 1) return 0;
    return ibm__g_layout(&tmp, nx, ny, nz, d->kinetics.n_solutes > 0 ? d->kinetics.n_solutes : 1,
                         d->kinetics.n_groups, NULL);
}

/* Prolongation weights of one dimension d of level L from the coarser C:
   linear in the slab centres, with the homogeneous BC at a wall (zero at a
   Dirichlet wall, constant at a no-flux wall), wrapped when periodic. */
static void ibm__g_prolong_weights(ibm_grid_level *L, const ibm_grid_level *C, int d, int n, int nc,
                                   ibm_grid_bc lo, ibm_grid_bc hi, ibm_real len)
{
    int i;
    for (i = 0; i < n; i++) {
        int I = L->c[d] == 2 ? i / 2 : i, o = I;
        ibm_real xf = L->xc[d][i], X = C->xc[d][I], w0 = 1, w1 = 0;
        if (L->c[d] == 2 && fabs(xf - X) > 1e-9) {
            bool up = xf > X;
            ibm_real Xo;
            o = up ? I + 1 : I - 1;
            if (o >= 0 && o < nc) Xo = C->xc[d][o];
            else if (lo == IBM_BC_PERIODIC && nc > 1) { o = (o + nc) % nc; Xo = C->xc[d][o] + (up ? len : -len); }
            else {
                ibm_grid_bc bc = up ? hi : lo;
                ibm_real wall = up ? len : 0;
                o = I;
                w0 = bc == IBM_BC_DIRICHLET ? (xf - wall) / (X - wall) : 1.0;
                Xo = X;
            }
            if (Xo != X) { w1 = (xf - X) / (Xo - X); w0 = 1 - w1; }
        }
        L->pi[d][2 * i] = I; L->pi[d][2 * i + 1] = o;
        L->pw[d][2 * i] = w0; L->pw[d][2 * i + 1] = w1;
    }
}

static void ibm__g_setup_prolong(ibm_grid *g)
{
    int l, d, i;
    ibm_real len[3];
    len[0] = g->nx; len[1] = g->ny; len[2] = g->nz;
    for (l = 0; l < g->n_levels; l++) {
        ibm_grid_level *L = &g->lev[l];
        int n[3];
        n[0] = L->nx; n[1] = L->ny; n[2] = L->nz;
        for (d = 0; d < 3; d++) {
            ibm_real x = 0;
            for (i = 0; i < n[d]; i++) {
                if (l == 0) L->wd[d][i] = 1;
                else {
                    const ibm_grid_level *F = &g->lev[l - 1];
                    int nf = d == 0 ? F->nx : d == 1 ? F->ny : F->nz, a;
                    L->wd[d][i] = 0;
                    for (a = 0; a < F->c[d]; a++) if (i * F->c[d] + a < nf) L->wd[d][i] += F->wd[d][i * F->c[d] + a];
                }
                L->xc[d][i] = x + 0.5 * L->wd[d][i];
                x += L->wd[d][i];
            }
        }
    }
    for (l = 0; l + 1 < g->n_levels; l++) {
        ibm_grid_level *L = &g->lev[l], *C = &g->lev[l + 1];
        ibm__g_prolong_weights(L, C, 0, L->nx, C->nx, g->p.bc[0], g->p.bc[1], len[0]);
        ibm__g_prolong_weights(L, C, 1, L->ny, C->ny, g->p.bc[2], g->p.bc[3], len[1]);
        ibm__g_prolong_weights(L, C, 2, L->nz, C->nz, g->p.bc[4], g->p.bc[5], len[2]);
    }
}

IBM_API ibm_result ibm_grid_init(const ibm_grid_desc *d, void *mem, size_t bytes, ibm_grid *g)
{
    int nx, ny, nz, s;
    size_t need;
    char *base;
    IBM_ASSERT(d && g);
    if (ibm__g_check_desc(d) != IBM_OK) return IBM_ERR_INVALID;
    need = ibm_grid_mem_size(d);
    if (!mem || bytes < need) {
        ibm_log(&d->logger, IBM_LOG_ERROR, "grid: memory block of %zu bytes: needs %zu (ibm_grid_mem_size)", bytes, need);
        return IBM_ERR_NO_MEMORY;
    }
    ibm__g_dims(d, &nx, &ny, &nz);
    memset(g, 0, sizeof *g);
    base = (char *)mem + ((64u - (size_t)((uintptr_t)mem & 63u)) & 63u);
    ibm__g_layout(g, nx, ny, nz, d->kinetics.n_solutes, d->kinetics.n_groups, base);
    g->nx = nx; g->ny = ny; g->nz = nz;
    g->n = (size_t)nx * ny * nz;
    g->h = d->h;
    g->n_solutes = d->kinetics.n_solutes;
    g->n_groups = d->kinetics.n_groups;
    g->p = d->params;
    g->kin = d->kinetics;
    g->reaction = d->reaction;
    g->reaction_user = d->reaction_user;
    g->log = d->logger;
    g->alloc_ctx = d->alloc_ctx;
    g->built_solute = -1;
    for (s = 0; s < g->n_solutes; s++) (void)ibm_grid_fill(g, s, 0);   /* 0 is always accepted */
    memset(g->density, 0, g->n * (size_t)(g->n_groups > 0 ? g->n_groups : 1) * sizeof(ibm_real));
    memset(g->snap, 0, g->n * (size_t)(g->n_groups > 0 ? g->n_groups : 1) * sizeof(ibm_real));
    memset(g->filled, 0, g->n);
    memset(g->active, 0, g->n);
    ibm__g_setup_prolong(g);
    return IBM_OK;
}

IBM_API ibm_result ibm_grid_create(const ibm_grid_desc *d, ibm_grid **out)
{
    size_t head = (sizeof(ibm_grid) + 63u) & ~(size_t)63u, bytes;
    char *mem;
    ibm_result r;
    IBM_ASSERT(d && out);
    *out = NULL;
    if (ibm__g_check_desc(d) != IBM_OK) return IBM_ERR_INVALID;
    bytes = head + ibm_grid_mem_size(d);
    mem = (char *)IBM_MALLOC(bytes, d->alloc_ctx);
    if (!mem) {
        ibm_log(&d->logger, IBM_LOG_ERROR, "grid: allocation of %zu bytes failed", bytes);
        return IBM_ERR_NO_MEMORY;
    }
    r = ibm_grid_init(d, mem + head, bytes - head, (ibm_grid *)(void *)mem);
    if (r != IBM_OK) { IBM_FREE(mem, d->alloc_ctx); return r; }
    ((ibm_grid *)(void *)mem)->owned = mem;
    *out = (ibm_grid *)(void *)mem;
    return IBM_OK;
}

IBM_API void ibm_grid_destroy(ibm_grid *g)
{
    if (g && g->owned) {
        void *ctx = g->alloc_ctx;
        IBM_FREE(g->owned, ctx);
    }
}

IBM_API ibm_result ibm_grid_set_params(ibm_grid *g, const ibm_grid_params *p)
{
    int s;
    IBM_ASSERT(g && p);
    if (ibm__g_check_params(p, g->n_solutes, &g->log) != IBM_OK) return IBM_ERR_INVALID;
    g->p = *p;
    g->built_solute = -1;
    for (s = 0; s < IBM_MAX_SOLUTES; s++) g->solved[s] = false;
    ibm__g_setup_prolong(g);
    return IBM_OK;
}

/* ---- 3. Coupling to agents ---------------------------------------------- */

IBM_API size_t ibm_grid_index(const ibm_grid *g, int i, int j, int k)
{
    IBM_ASSERT(g && i >= 0 && i < g->nx && j >= 0 && j < g->ny && k >= 0 && k < g->nz);
    return (size_t)i + (size_t)g->nx * ((size_t)j + (size_t)g->ny * (size_t)k);
}

IBM_API ibm_real *ibm_grid_field(ibm_grid *g, int solute)
{
    IBM_ASSERT(g && solute >= 0 && solute < g->n_solutes);
    return g->conc + (size_t)solute * g->n;
}

IBM_API ibm_real *ibm_grid_density(ibm_grid *g, int group)
{
    IBM_ASSERT(g && group >= 0 && group < g->n_groups);
    return g->density + (size_t)group * g->n;
}

IBM_API ibm_result ibm_grid_fill(ibm_grid *g, int solute, ibm_real value)
{
    ibm_real *S = ibm_grid_field(g, solute);
    size_t v;
    /* concentrations start >= 0 (POSITIVITY): a negative or NaN start
       would reach the solvers' limiter and the agents' kinetics */
    if (!(value >= 0) || !isfinite(value)) {
        ibm_log(&g->log, IBM_LOG_ERROR, "grid: fill of solute %d (%s) with %g kg/m^3: a concentration must be >= 0 and finite; field unchanged",
                solute, g->kin.solute[solute].name, value);
        return IBM_ERR_INVALID;
    }
    for (v = 0; v < g->n; v++) S[v] = value;
    g->solved[solute] = false;
    return IBM_OK;
}

IBM_API void ibm_grid_biomass_changed(ibm_grid *g)
{
    size_t v;
    int gr;
    IBM_ASSERT(g);
    for (gr = 0; gr < IBM_MAX_GROUPS; gr++) g->present[gr] = false;
    for (v = 0; v < g->n; v++) {
        unsigned char a = 0;
        for (gr = 0; gr < g->n_groups; gr++)
            if (g->density[(size_t)gr * g->n + v] != 0) { a = 1; g->present[gr] = true; }
        g->active[v] = a;
        g->filled[v] = a;
    }
    g->built_solute = -1;
}

/* Voxel index along one axis of a coordinate, wrapped (periodic) or clamped. */
static int ibm__g_cell(ibm_real x, ibm_real h, int n, bool periodic)
{
    ibm_real t = floor(x / h);
    int i;
    if (!(t == t)) t = 0;   /* a NaN position: voxel 0 rather than undefined behaviour */
    if (periodic) {
        t = fmod(t, (ibm_real)n);
        if (t < 0) t += n;
    }
    if (t < 0) t = 0;
    if (t > n - 1) t = n - 1;
    i = (int)t;
    return i;
}

/* Cloud-in-cell: the two voxel centres around x and the weight of the upper. */
static void ibm__g_cic(ibm_real x, ibm_real h, int n, bool periodic, int *i0, int *i1, ibm_real *t)
{
    ibm_real f = x / h - 0.5, fl;
    int a, b;
    if (!(f == f)) f = 0;
    if (periodic) { f = fmod(f, (ibm_real)n); if (f < 0) f += n; }
    else if (f < -1) f = -1;            /* outside a wall: clamp before the int conversion */
    else if (f > n) f = n;
    fl = floor(f);
    a = (int)fl; b = a + 1;
    *t = f - fl;
    if (periodic) { a = ((a % n) + n) % n; b = ((b % n) + n) % n; }
    else {
        if (a < 0) a = 0;
        if (a > n - 1) a = n - 1;
        if (b < 0) b = 0;
        if (b > n - 1) b = n - 1;
    }
    *i0 = a; *i1 = b;
}

IBM_API ibm_result ibm_grid_deposit(ibm_grid *g, const ibm_pool *p)
{
    size_t a, ng;
    ibm_real inv;
    bool px, py, pz;
    IBM_ASSERT(g && p);
    ng = (size_t)(g->n_groups > 0 ? g->n_groups : 1);
    inv = 1.0 / (g->h * g->h * g->h);
    px = g->p.bc[0] == IBM_BC_PERIODIC; py = g->p.bc[2] == IBM_BC_PERIODIC; pz = g->p.bc[4] == IBM_BC_PERIODIC;
    /* Everything checked before the densities are touched, so that a
       refusal leaves them as they were: a NaN or negative mass would make
       a density that the solve cannot recover from (it diverges) */
    for (a = 0; a < p->count; a++) {
        const ibm_real m = p->mass[a];
        if (p->group[a] < 0 || p->group[a] >= g->n_groups) {
            ibm_log(&g->log, IBM_LOG_ERROR, "grid: agent %zu has group %d: the grid knows groups 0..%d",
                    a, (int)p->group[a], g->n_groups - 1);
            return IBM_ERR_INVALID;
        }
        if (!(m >= 0 && m * inv < HUGE_VAL)) {
            ibm_log(&g->log, IBM_LOG_ERROR, "grid: agent %zu (id %llu) has mass %g kg: the deposit needs masses >= 0 "
                    "and finite (and mass / h^3 finite); densities unchanged", a, (unsigned long long)p->id[a], m);
            return IBM_ERR_INVALID;
        }
    }
    memset(g->density, 0, g->n * ng * sizeof(ibm_real));
    memset(g->filled, 0, g->n);
    for (a = 0; a < p->count; a++) {
        ibm_real *rho = g->density + (size_t)p->group[a] * g->n, m = p->mass[a] * inv;
        int i = ibm__g_cell(p->x[a], g->h, g->nx, px), j = ibm__g_cell(p->y[a], g->h, g->ny, py);
        int k = ibm__g_cell(p->z[a], g->h, g->nz, pz);
        size_t v = ibm_grid_index(g, i, j, k);
        g->filled[v] = 1;
        if (!g->p.cic) rho[v] += m;
        else {
            int i0, i1, j0, j1, k0, k1;
            ibm_real tx, ty, tz;
            ibm__g_cic(p->x[a], g->h, g->nx, px, &i0, &i1, &tx);
            ibm__g_cic(p->y[a], g->h, g->ny, py, &j0, &j1, &ty);
            ibm__g_cic(p->z[a], g->h, g->nz, pz, &k0, &k1, &tz);
            rho[ibm_grid_index(g, i0, j0, k0)] += m * (1 - tx) * (1 - ty) * (1 - tz);
            rho[ibm_grid_index(g, i1, j0, k0)] += m * tx * (1 - ty) * (1 - tz);
            rho[ibm_grid_index(g, i0, j1, k0)] += m * (1 - tx) * ty * (1 - tz);
            rho[ibm_grid_index(g, i1, j1, k0)] += m * tx * ty * (1 - tz);
            rho[ibm_grid_index(g, i0, j0, k1)] += m * (1 - tx) * (1 - ty) * tz;
            rho[ibm_grid_index(g, i1, j0, k1)] += m * tx * (1 - ty) * tz;
            rho[ibm_grid_index(g, i0, j1, k1)] += m * (1 - tx) * ty * tz;
            rho[ibm_grid_index(g, i1, j1, k1)] += m * tx * ty * tz;
        }
    }
    for (a = 0; a < IBM_MAX_GROUPS; a++) g->present[a] = false;
    for (a = 0; a < g->n; a++) {
        int gr;
        unsigned char act = 0;
        for (gr = 0; gr < g->n_groups; gr++)
            if (g->density[(size_t)gr * g->n + a] != 0) { act = 1; g->present[gr] = true; }
        g->active[a] = act;
    }
    g->built_solute = -1;
    return IBM_OK;
}

IBM_API ibm_result ibm_grid_sense(const ibm_grid *g, ibm_pool *p)
{
    size_t a;
    int s, ns;
    bool px, py, pz;
    IBM_ASSERT(g && p);
    ns = g->n_solutes;
    px = g->p.bc[0] == IBM_BC_PERIODIC; py = g->p.bc[2] == IBM_BC_PERIODIC; pz = g->p.bc[4] == IBM_BC_PERIODIC;
    if (p->n_solutes != ns) {
        ibm_log(&g->log, IBM_LOG_ERROR, "grid: the pool senses %d solutes, the grid holds %d: they must be equal", p->n_solutes, ns);
        return IBM_ERR_INVALID;
    }
    for (a = 0; a < p->count; a++) {
        ibm_real *out = p->conc + a * (size_t)ns;
        if (!g->p.cic) {
            size_t v = ibm_grid_index(g, ibm__g_cell(p->x[a], g->h, g->nx, px), ibm__g_cell(p->y[a], g->h, g->ny, py),
                                      ibm__g_cell(p->z[a], g->h, g->nz, pz));
            for (s = 0; s < ns; s++) out[s] = g->conc[(size_t)s * g->n + v];
        } else {
            int i0, i1, j0, j1, k0, k1;
            ibm_real tx, ty, tz;
            ibm__g_cic(p->x[a], g->h, g->nx, px, &i0, &i1, &tx);
            ibm__g_cic(p->y[a], g->h, g->ny, py, &j0, &j1, &ty);
            ibm__g_cic(p->z[a], g->h, g->nz, pz, &k0, &k1, &tz);
            for (s = 0; s < ns; s++) {
                const ibm_real *S = g->conc + (size_t)s * g->n;
                ibm_real c00 = S[ibm_grid_index(g, i0, j0, k0)] * (1 - tx) + S[ibm_grid_index(g, i1, j0, k0)] * tx;
                ibm_real c10 = S[ibm_grid_index(g, i0, j1, k0)] * (1 - tx) + S[ibm_grid_index(g, i1, j1, k0)] * tx;
                ibm_real c01 = S[ibm_grid_index(g, i0, j0, k1)] * (1 - tx) + S[ibm_grid_index(g, i1, j0, k1)] * tx;
                ibm_real c11 = S[ibm_grid_index(g, i0, j1, k1)] * (1 - tx) + S[ibm_grid_index(g, i1, j1, k1)] * tx;
                out[s] = (c00 * (1 - ty) + c10 * ty) * (1 - tz) + (c01 * (1 - ty) + c11 * ty) * tz;
            }
        }
    }
    return IBM_OK;
}

/* ---- 4. The discretisation ---------------------------------------------- */

/* Everything below works in the volume-integrated form divided by h: a face
   conducts D (D h^2 / h / h), a Dirichlet face 2 D, an x-face advects
   u h, and the reaction enters as h^2 R. The residual of voxel v is
       r_v = b_v + sum_nb w_nb S_nb - dbase_v S_v + h^2 R_v.            (Eq. 2) */

static ibm_real ibm__g_pos(ibm_real a) { return a > 0 ? a : 0; }

/* Sum over the neighbours of w_nb u_nb for the voxels i0, i0 + st, ... of
   row (j, k), into out[i]: the hot loop. Missing neighbours (non-periodic ends) get a zero factor. */
static void ibm__g_row_nb(const ibm_grid_level *L, const ibm_real *u, const bool per[3],
                          int j, int k, int i0, int st, ibm_real *out)
{
    int nx = L->nx, ny = L->ny, nz = L->nz, i;
    size_t sxy = (size_t)nx * ny, p0 = (size_t)nx * ((size_t)j + (size_t)ny * (size_t)k);
    const ibm_real *kxr = L->kx + (size_t)(nx + 1) * ((size_t)j + (size_t)ny * (size_t)k);
    const ibm_real *axr = L->ax + (size_t)(nx + 1) * ((size_t)j + (size_t)ny * (size_t)k);
    const ibm_real *kyS = L->ky + (size_t)nx * ((size_t)j + (size_t)(ny + 1) * (size_t)k), *kyN = kyS + nx;
    const ibm_real *kzB = L->kz + p0, *kzT = kzB + sxy, *u0 = u + p0;
    const ibm_real *uS, *uN, *uB, *uT;
    ibm_real mS = 1, mN = 1, mB = 1, mT = 1;
    if (j > 0) uS = u0 - nx; else if (per[1] && ny > 1) uS = u0 + (size_t)nx * (size_t)(ny - 1); else { uS = u0; mS = 0; }
    if (j < ny - 1) uN = u0 + nx; else if (per[1] && ny > 1) uN = u0 - (size_t)nx * (size_t)(ny - 1); else { uN = u0; mN = 0; }
    if (k > 0) uB = u0 - sxy; else if (per[2] && nz > 1) uB = u0 + sxy * (size_t)(nz - 1); else { uB = u0; mB = 0; }
    if (k < nz - 1) uT = u0 + sxy; else if (per[2] && nz > 1) uT = u0 - sxy * (size_t)(nz - 1); else { uT = u0; mT = 0; }
    for (i = i0; i < nx; i += st) {
        ibm_real s;
        if (i > 0 && i < nx - 1) {   /* the interior: no branches */
            int last = nx - 2;
            for (; i <= last; i += st)
                out[i] = mS * kyS[i] * uS[i] + mN * kyN[i] * uN[i] + mB * kzB[i] * uB[i] + mT * kzT[i] * uT[i]
                       + (kxr[i] + ibm__g_pos(axr[i])) * u0[i - 1] + (kxr[i + 1] + ibm__g_pos(-axr[i + 1])) * u0[i + 1];
            if (i >= nx) break;
        }
        s = mS * kyS[i] * uS[i] + mN * kyN[i] * uN[i] + mB * kzB[i] * uB[i] + mT * kzT[i] * uT[i];
        if (i > 0) s += (kxr[i] + ibm__g_pos(axr[i])) * u0[i - 1];
        else if (per[0] && nx > 1) s += (kxr[0] + ibm__g_pos(axr[0])) * u0[nx - 1];
        if (i < nx - 1) s += (kxr[i + 1] + ibm__g_pos(-axr[i + 1])) * u0[i + 1];
        else if (per[0] && nx > 1) s += (kxr[nx] + ibm__g_pos(-axr[nx])) * u0[0];
        out[i] = s;
    }
}

static void ibm__g_dbase(ibm_grid_level *L)
{
    int i, j, k, nx = L->nx, ny = L->ny, nz = L->nz;
    size_t sxy = (size_t)nx * ny;
    for (k = 0; k < nz; k++)
        for (j = 0; j < ny; j++)
            for (i = 0; i < nx; i++) {
                size_t p = (size_t)i + (size_t)nx * ((size_t)j + (size_t)ny * (size_t)k);
                size_t qx = (size_t)i + (size_t)(nx + 1) * ((size_t)j + (size_t)ny * (size_t)k);
                size_t qy = (size_t)i + (size_t)nx * ((size_t)j + (size_t)(ny + 1) * (size_t)k);
                L->dbase[p] = L->kx[qx] + L->kx[qx + 1] + L->ky[qy] + L->ky[qy + (size_t)nx]
                            + L->kz[p] + L->kz[p + sxy] + ibm__g_pos(-L->ax[qx]) + ibm__g_pos(L->ax[qx + 1]);
            }
}

static void ibm__g_per(const ibm_grid *g, bool per[3])
{
    per[0] = g->p.bc[0] == IBM_BC_PERIODIC;
    per[1] = g->p.bc[2] == IBM_BC_PERIODIC;
    per[2] = g->p.bc[4] == IBM_BC_PERIODIC;
}

static ibm_real ibm__g_hm(ibm_real a, ibm_real b) { return 2 * a * b / (a + b); }

/* Conductance of the boundary face of voxel v (1 / 0 / harmonic wrap). */
static ibm_real ibm__g_bface(ibm_grid_bc bc, int n, ibm_real Dv, ibm_real Dwrap)
{
    if (bc == IBM_BC_DIRICHLET) return 2 * Dv;
    if (bc == IBM_BC_PERIODIC && n > 1) return ibm__g_hm(Dv, Dwrap);
    return 0;
}

/* Centre distance across face f (0..n) of dimension d on level L, in h. */
static ibm_real ibm__g_fdist(const ibm_grid_level *L, int d, int f, bool periodic)
{
    int n = d == 0 ? L->nx : d == 1 ? L->ny : L->nz;
    const ibm_real *w = L->wd[d];
    if (f > 0 && f < n) return 0.5 * (w[f - 1] + w[f]);
    if (periodic) return 0.5 * (w[n - 1] + w[0]);
    return 0.5 * w[f == 0 ? 0 : n - 1];
}

/* L->b: what the Dirichlet faces of level L bring in from the bulk value Sb
   (the face's conductance, and its inflowing advection, times Sb). */
static void ibm__g_dirichlet_rhs(const ibm_grid *g, ibm_grid_level *L, ibm_real Sb)
{
    int nx = L->nx, ny = L->ny, nz = L->nz, i, j, k;
    size_t sxy = (size_t)nx * ny, p;
    ibm_real *b = L->b;
    memset(b, 0, L->n * sizeof(ibm_real));
    for (k = 0; k < nz; k++)
        for (j = 0; j < ny; j++) {
            size_t row = (size_t)nx * ((size_t)j + (size_t)ny * (size_t)k);
            size_t qx = (size_t)(nx + 1) * ((size_t)j + (size_t)ny * (size_t)k);
            if (g->p.bc[0] == IBM_BC_DIRICHLET) b[row] += (L->kx[qx] + ibm__g_pos(L->ax[qx])) * Sb;
            if (g->p.bc[1] == IBM_BC_DIRICHLET) b[row + (size_t)nx - 1] += (L->kx[qx + (size_t)nx] + ibm__g_pos(-L->ax[qx + (size_t)nx])) * Sb;
        }
    for (k = 0; k < nz; k++)
        for (i = 0; i < nx; i++) {
            size_t c0 = (size_t)i + sxy * (size_t)k, base = (size_t)i + (size_t)nx * (size_t)(ny + 1) * (size_t)k;
            if (g->p.bc[2] == IBM_BC_DIRICHLET) b[c0] += L->ky[base] * Sb;
            if (g->p.bc[3] == IBM_BC_DIRICHLET) b[c0 + (size_t)nx * (size_t)(ny - 1)] += L->ky[base + (size_t)nx * (size_t)ny] * Sb;
        }
    for (p = 0; p < sxy; p++) {
        if (g->p.bc[4] == IBM_BC_DIRICHLET) b[p] += L->kz[p] * Sb;
        if (g->p.bc[5] == IBM_BC_DIRICHLET) b[p + sxy * (size_t)(nz - 1)] += L->kz[p + sxy * (size_t)nz] * Sb;
    }
}

/* The fine operator of solute s (faces, dbase, b) and the coarse levels. */
static void ibm__g_build(ibm_grid *g, int s)
{
    ibm_grid_level *L = &g->lev[0];
    int nx = g->nx, ny = g->ny, nz = g->nz, i, j, k, l;
    ibm_real D = g->p.diffusivity[s], Db = D * g->p.biofilm_ratio[s], h = g->h, Sb = g->p.bulk[s];
    size_t sxy = (size_t)nx * ny, p;
    const unsigned char *fl = g->filled;
#define IBM__GD(v) (fl[(v)] ? Db : D)
    for (k = 0; k < nz; k++) {
        ibm_real adv = g->p.shear_rate * (k + 0.5) * h * h;   /* u h */
        for (j = 0; j < ny; j++) {
            size_t row = (size_t)nx * ((size_t)j + (size_t)ny * (size_t)k);
            size_t qx = (size_t)(nx + 1) * ((size_t)j + (size_t)ny * (size_t)k);
            for (i = 1; i < nx; i++) {
                L->kx[qx + (size_t)i] = ibm__g_hm(IBM__GD(row + (size_t)i - 1), IBM__GD(row + (size_t)i));
                L->ax[qx + (size_t)i] = adv;
            }
            L->kx[qx] = ibm__g_bface(g->p.bc[0], nx, IBM__GD(row), IBM__GD(row + (size_t)nx - 1));
            L->kx[qx + (size_t)nx] = ibm__g_bface(g->p.bc[1], nx, IBM__GD(row + (size_t)nx - 1), IBM__GD(row));
            L->ax[qx] = (g->p.bc[0] == IBM_BC_NOFLUX || nx == 1) && g->p.bc[0] != IBM_BC_DIRICHLET ? 0 : adv;
            L->ax[qx + (size_t)nx] = (g->p.bc[1] == IBM_BC_NOFLUX || nx == 1) && g->p.bc[1] != IBM_BC_DIRICHLET ? 0 : adv;
        }
    }
    for (k = 0; k < nz; k++)
        for (i = 0; i < nx; i++) {
            size_t base = (size_t)i + (size_t)nx * (size_t)(ny + 1) * (size_t)k;
            size_t c0 = (size_t)i + sxy * (size_t)k;
            for (j = 1; j < ny; j++)
                L->ky[base + (size_t)nx * (size_t)j] = ibm__g_hm(IBM__GD(c0 + (size_t)nx * (size_t)(j - 1)), IBM__GD(c0 + (size_t)nx * (size_t)j));
            L->ky[base] = ibm__g_bface(g->p.bc[2], ny, IBM__GD(c0), IBM__GD(c0 + (size_t)nx * (size_t)(ny - 1)));
            L->ky[base + (size_t)nx * (size_t)ny] = ibm__g_bface(g->p.bc[3], ny, IBM__GD(c0 + (size_t)nx * (size_t)(ny - 1)), IBM__GD(c0));
        }
    for (p = 0; p < sxy; p++) {
        for (k = 1; k < nz; k++) L->kz[p + sxy * (size_t)k] = ibm__g_hm(IBM__GD(p + sxy * (size_t)(k - 1)), IBM__GD(p + sxy * (size_t)k));
        L->kz[p] = ibm__g_bface(g->p.bc[4], nz, IBM__GD(p), IBM__GD(p + sxy * (size_t)(nz - 1)));
        L->kz[p + sxy * (size_t)nz] = ibm__g_bface(g->p.bc[5], nz, IBM__GD(p + sxy * (size_t)(nz - 1)), IBM__GD(p));
    }
#undef IBM__GD
    ibm__g_dbase(L);
    ibm__g_dirichlet_rhs(g, L, Sb);
    /* coarse levels: a coarse face conducts the sum of D A over its fine
       faces divided by the coarse centre distance (re-discretisation on
       slabs of unequal width); advection is summed */
    for (l = 0; l + 1 < g->n_levels; l++) {
        ibm_grid_level *F = &g->lev[l], *C = &g->lev[l + 1];
        int I, J, K, a, bb, cx = F->c[0], cy = F->c[1], cz = F->c[2];
        size_t v;
        bool per[3];
        ibm__g_per(g, per);
        for (K = 0; K < C->nz; K++)
            for (J = 0; J < C->ny; J++)
                for (I = 0; I <= C->nx; I++) {
                    int fi = cx == 2 ? (2 * I < F->nx ? 2 * I : F->nx) : I;
                    ibm_real sk = 0, sa = 0;
                    for (bb = 0; bb < cz; bb++)
                        for (a = 0; a < cy; a++) {
                            int fj = J * cy + a, fk = K * cz + bb;
                            size_t q;
                            if (fj >= F->ny || fk >= F->nz) continue;
                            q = (size_t)fi + (size_t)(F->nx + 1) * ((size_t)fj + (size_t)F->ny * (size_t)fk);
                            sk += F->kx[q]; sa += F->ax[q];
                        }
                    C->kx[(size_t)I + (size_t)(C->nx + 1) * ((size_t)J + (size_t)C->ny * (size_t)K)] =
                        sk * ibm__g_fdist(F, 0, fi, per[0]) / ibm__g_fdist(C, 0, I, per[0]);
                    C->ax[(size_t)I + (size_t)(C->nx + 1) * ((size_t)J + (size_t)C->ny * (size_t)K)] = sa;
                }
        for (K = 0; K < C->nz; K++)
            for (J = 0; J <= C->ny; J++)
                for (I = 0; I < C->nx; I++) {
                    int fj = cy == 2 ? (2 * J < F->ny ? 2 * J : F->ny) : J;
                    ibm_real sk = 0;
                    for (bb = 0; bb < cz; bb++)
                        for (a = 0; a < cx; a++) {
                            int fi = I * cx + a, fk = K * cz + bb;
                            if (fi >= F->nx || fk >= F->nz) continue;
                            sk += F->ky[(size_t)fi + (size_t)F->nx * ((size_t)fj + (size_t)(F->ny + 1) * (size_t)fk)];
                        }
                    C->ky[(size_t)I + (size_t)C->nx * ((size_t)J + (size_t)(C->ny + 1) * (size_t)K)] =
                        sk * ibm__g_fdist(F, 1, fj, per[1]) / ibm__g_fdist(C, 1, J, per[1]);
                }
        for (K = 0; K <= C->nz; K++)
            for (J = 0; J < C->ny; J++)
                for (I = 0; I < C->nx; I++) {
                    int fk = cz == 2 ? (2 * K < F->nz ? 2 * K : F->nz) : K;
                    ibm_real sk = 0;
                    for (bb = 0; bb < cy; bb++)
                        for (a = 0; a < cx; a++) {
                            int fi = I * cx + a, fj = J * cy + bb;
                            if (fi >= F->nx || fj >= F->ny) continue;
                            sk += F->kz[(size_t)fi + (size_t)F->nx * ((size_t)fj + (size_t)F->ny * (size_t)fk)];
                        }
                    C->kz[(size_t)I + (size_t)C->nx * ((size_t)J + (size_t)C->ny * (size_t)K)] =
                        sk * ibm__g_fdist(F, 2, fk, per[2]) / ibm__g_fdist(C, 2, K, per[2]);
                }
        /* a periodic dimension of one slab couples a voxel to itself: nothing */
        if (per[0] && C->nx == 1) for (v = 0; v < (size_t)2 * C->ny * C->nz; v++) C->kx[v] = C->ax[v] = 0;
        if (per[1] && C->ny == 1) for (v = 0; v < (size_t)2 * C->nx * C->nz; v++) C->ky[v] = 0;
        if (per[2] && C->nz == 1) for (v = 0; v < (size_t)2 * C->nx * C->ny; v++) C->kz[v] = 0;
        ibm__g_dbase(C);
        ibm__g_dirichlet_rhs(g, C, Sb);
    }
    g->built_solute = s;
}

/* R and dR/dS of solute s in voxel v with the solute's value Sv. */
static void ibm__g_react(const ibm_grid *g, int s, size_t v, ibm_real Sv, ibm_real *R, ibm_real *dR)
{
    ibm_real c[IBM_MAX_SOLUTES], rho[IBM_MAX_GROUPS], RR[IBM_MAX_SOLUTES], dd[IBM_MAX_SOLUTES];
    int q;
    for (q = 0; q < g->n_solutes; q++) c[q] = g->conc[(size_t)q * g->n + v];
    c[s] = Sv;
    for (q = 0; q < g->n_groups; q++) rho[q] = g->density[(size_t)q * g->n + v];
    if (g->reaction) g->reaction(g->reaction_user, c, rho, RR, dd);
    else ibm_kinetics_reaction(&g->kin, c, rho, RR, dd);
    *R = RR[s];
    *dR = dd[s];
}

/* S_ref of THE RESIDUAL. */
static ibm_real ibm__g_sref(const ibm_grid *g, int s, const ibm_real *S)
{
    int f;
    size_t v;
    ibm_real m = 0;
    for (f = 0; f < 6; f++) if (g->p.bc[f] == IBM_BC_DIRICHLET && fabs(g->p.bulk[s]) > m) m = fabs(g->p.bulk[s]);
    if (m > 0) return m;
    for (v = 0; v < g->n; v++) if (fabs(S[v]) > m) m = fabs(S[v]);
    return m;   /* 0: no reference; the caller scales by the starting residual */
}

static ibm_real ibm__g_dnorm(const ibm_grid *g)
{
    size_t v;
    ibm_real s = 0;
    for (v = 0; v < g->n; v++) s += g->lev[0].dbase[v] * g->lev[0].dbase[v];
    s = sqrt(s);
    return s > 0 ? s : 1;
}

/* The reaction of coarse voxel v = (i, j, k) of level L, an aggregate of vol
   fine voxels, with the solute's value Sv: vol R and vol dR/dS at the
   aggregate's mean densities (exact for kinetics linear in the biomass,
   as the paper's), the other solutes taken at the aggregate's first fine
   voxel. Only full multigrid's starting guess comes from it. */
static void ibm__g_react_coarse(const ibm_grid *g, int s, const ibm_grid_level *L, int i, int j, int k,
                                ibm_real Sv, ibm_real *R, ibm_real *dR)
{
    ibm_real c[IBM_MAX_SOLUTES], rho[IBM_MAX_GROUPS], RR[IBM_MAX_SOLUTES], dd[IBM_MAX_SOLUTES];
    ibm_real vol = L->wd[0][i] * L->wd[1][j] * L->wd[2][k];
    size_t v = (size_t)i + (size_t)L->nx * ((size_t)j + (size_t)L->ny * (size_t)k);
    size_t f = ibm_grid_index(g, (int)(L->xc[0][i] - 0.5 * L->wd[0][i] + 0.5), (int)(L->xc[1][j] - 0.5 * L->wd[1][j] + 0.5),
                              (int)(L->xc[2][k] - 0.5 * L->wd[2][k] + 0.5));
    int q;
    for (q = 0; q < g->n_solutes; q++) c[q] = g->conc[(size_t)q * g->n + f];
    c[s] = Sv;
    for (q = 0; q < g->n_groups; q++) rho[q] = L->mass[(size_t)q * L->n + v] / vol;
    if (g->reaction) g->reaction(g->reaction_user, c, rho, RR, dd);
    else ibm_kinetics_reaction(&g->kin, c, rho, RR, dd);
    *R = vol * RR[s];
    *dR = vol * dd[s];
}

/* Nonlinear residual of solute s on level l (0: the grid) for that level's
   field S into out (may be NULL); rd (may be NULL) gets the Newton diagonal
   h^2 max(-dR, 0). Returns ||r||_2. */
static ibm_real ibm__g_residual_at(const ibm_grid *g, int s, int l, const ibm_real *S, ibm_real *out, ibm_real *rd)
{
    const ibm_grid_level *L = &g->lev[l];
    bool per[3];
    int i, j, k;
    ibm_real h2 = g->h * g->h, sum = 0;
    ibm__g_per(g, per);
    for (k = 0; k < L->nz; k++)
        for (j = 0; j < L->ny; j++) {
            size_t p0 = (size_t)L->nx * ((size_t)j + (size_t)L->ny * (size_t)k);
            ibm__g_row_nb(L, S, per, j, k, 0, 1, g->row);
            for (i = 0; i < L->nx; i++) {
                size_t v = p0 + (size_t)i;
                ibm_real r = L->b[v] + g->row[i] - L->dbase[v] * S[v], R = 0, dR = 0;
                if (L->act[v]) {
                    if (l == 0) ibm__g_react(g, s, v, S[v], &R, &dR);
                    else ibm__g_react_coarse(g, s, L, i, j, k, S[v], &R, &dR);
                    r += h2 * R;
                }
                if (out) out[v] = r;
                if (rd) rd[v] = h2 * ibm__g_pos(-dR);
                sum += r * r;
            }
        }
    return sqrt(sum);
}

static ibm_real ibm__g_residual(const ibm_grid *g, int s, const ibm_real *S, ibm_real *out, ibm_real *rd)
{
    return ibm__g_residual_at(g, s, 0, S, out, rd);
}

IBM_API double ibm_grid_residual(ibm_grid *g, int s)
{
    const ibm_real *S = ibm_grid_field(g, s);
    ibm__g_build(g, s);
    ibm_real r = ibm__g_residual(g, s, S, NULL, NULL), sref = ibm__g_sref(g, s, S);
    if (sref == 0) return r > 0 ? 1.0 : 0.0;   /* a zero field is its own reference */
    return r / (ibm__g_dnorm(g) * sref);
}

IBM_API double ibm_grid_flux(ibm_grid *g, int s)
{
    const ibm_grid_level *L;
    const ibm_real *S = ibm_grid_field(g, s);
    int nx = g->nx, ny = g->ny, nz = g->nz, i, j, k;
    size_t sxy = (size_t)nx * ny, p;
    ibm_real Sb = g->p.bulk[s], J = 0;
    ibm__g_build(g, s);
    L = &g->lev[0];
    for (k = 0; k < nz; k++)
        for (j = 0; j < ny; j++) {
            size_t row = (size_t)nx * ((size_t)j + (size_t)ny * (size_t)k);
            size_t qx = (size_t)(nx + 1) * ((size_t)j + (size_t)ny * (size_t)k);
            if (g->p.bc[0] == IBM_BC_DIRICHLET)
                J += L->kx[qx] * (Sb - S[row]) + ibm__g_pos(L->ax[qx]) * Sb - ibm__g_pos(-L->ax[qx]) * S[row];
            if (g->p.bc[1] == IBM_BC_DIRICHLET) {
                size_t v = row + (size_t)nx - 1, q = qx + (size_t)nx;
                J += L->kx[q] * (Sb - S[v]) + ibm__g_pos(-L->ax[q]) * Sb - ibm__g_pos(L->ax[q]) * S[v];
            }
        }
    for (k = 0; k < nz; k++)
        for (i = 0; i < nx; i++) {
            size_t c0 = (size_t)i + sxy * (size_t)k, base = (size_t)i + (size_t)nx * (size_t)(ny + 1) * (size_t)k;
            if (g->p.bc[2] == IBM_BC_DIRICHLET) J += L->ky[base] * (Sb - S[c0]);
            if (g->p.bc[3] == IBM_BC_DIRICHLET)
                J += L->ky[base + (size_t)nx * (size_t)ny] * (Sb - S[c0 + (size_t)nx * (size_t)(ny - 1)]);
        }
    for (p = 0; p < sxy; p++) {
        if (g->p.bc[4] == IBM_BC_DIRICHLET) J += L->kz[p] * (Sb - S[p]);
        if (g->p.bc[5] == IBM_BC_DIRICHLET) J += L->kz[p + sxy * (size_t)nz] * (Sb - S[p + sxy * (size_t)(nz - 1)]);
    }
    return J * g->h;   /* back from the form divided by h to kg/s */
}

IBM_API double ibm_grid_reaction_integral(ibm_grid *g, int s)
{
    const ibm_real *S = ibm_grid_field(g, s);
    size_t v;
    double sum = 0;
    for (v = 0; v < g->n; v++) {
        ibm_real R, dR;
        if (!g->active[v]) continue;
        ibm__g_react(g, s, v, S[v], &R, &dR);
        sum += R;
    }
    return sum * g->h * g->h * g->h;
}

IBM_API double ibm_grid_jacobi_rho(const ibm_grid *g)
{
    int n[3], d, active = 0;
    double sum = 0;
    IBM_ASSERT(g);
    n[0] = g->nx; n[1] = g->ny; n[2] = g->nz;
    for (d = 0; d < 3; d++) {
        int dir = (g->p.bc[2 * d] == IBM_BC_DIRICHLET) + (g->p.bc[2 * d + 1] == IBM_BC_DIRICHLET);
        if (n[d] == 1 && dir == 0) continue;
        active++;
        sum += dir == 0 ? 1.0 : dir == 1 ? cos(IBM__G_PI / (2.0 * n[d])) : cos(IBM__G_PI / n[d]);
    }
    return active ? sum / active : 0;
}

IBM_API double ibm_grid_sor_omega(const ibm_grid *g)
{
    double rho = ibm_grid_jacobi_rho(g);   /* asserts g */
    if (g->p.omega > 0) return g->p.omega;
    if (rho >= 1) rho = 1 - 1e-12;
    return 2.0 / (1.0 + sqrt(1.0 - rho * rho));
}

/* ---- 5. Solvers --------------------------------------------------------- */

static ibm_real ibm__g_limit(ibm_real snew, ibm_real sold)
{
    ibm_real floor_ = sold > 0 ? IBM__G_FLOOR * sold : 0;
    return snew > floor_ ? snew : floor_;
}

typedef struct ibm__g_run {
    ibm_grid *g;
    int s, sweeps, cap;
    double work, scale, r0, r;
    ibm_grid_stop stop;
} ibm__g_run;

/* Records a residual norm; returns true when the solve must stop. */
static bool ibm__g_check(ibm__g_run *run, ibm_real norm)
{
    double rel = norm / run->scale;
    run->r = rel;
    if (run->r0 < 0) run->r0 = rel;
    if (run->g->trace) run->g->trace(run->g->trace_user, run->s, run->sweeps, run->work, rel);
    if (rel <= run->g->p.tol) { run->stop = IBM_GRID_CONVERGED; return true; }
    if (!(rel == rel) || rel > 1e300 || rel > 1e4 * (run->r0 > run->g->p.tol ? run->r0 : run->g->p.tol)) {
        run->stop = IBM_GRID_DIVERGING; return true;
    }
    if (run->sweeps >= run->cap) { run->stop = IBM_GRID_CAP; return true; }
    return false;
}

/* Explicit pseudo-time (alpha = dt, uniform) and Jacobi (alpha = 0: 1/J per
   voxel) share one sweep: the residual of the old field comes for free. */
static void ibm__g_pointwise(ibm__g_run *run, bool jacobi)
{
    ibm_grid *g = run->g;
    ibm_grid_level *L = &g->lev[0];
    ibm_real *S = g->conc + (size_t)run->s * g->n, *A = S, *B = L->u, h2 = g->h * g->h, dt = 0;
    bool per[3];
    int i, j, k;
    ibm__g_per(g, per);
    if (!jacobi) {
        /* The largest stable step by Gershgorin's theorem: every eigenvalue
           of the Jacobian J lies in a disc centred at J_vv = dbase_v + h^2
           |dR/dS| with radius o_v = sum_nb w_nb (the row's off-diagonal
           weights, >= 0), so dt = 2 / max_v (J_vv + o_v) keeps every
           eigenvalue of I - dt J in the unit disc; it is also the largest
           dt with ||I - dt J||_inf <= 1 (|1 - dt J_vv| + dt o_v <= 1).
           On the paper grid it is 2 / (12 D) = 1 / (6 D) (h^2 / (6 D) in
           physical pseudo-time, the textbook 3D limit): the Dirichlet top
           row's J_vv is 7 D, but its radius only 5 D. The largest |dR/dS|
           is at S = 0 for Monod (the stiffest point) or at S as it is. o_v
           is the row sum of the weights, ibm__g_row_nb of a field of ones
           (in L->u, free during a pointwise solve). */
        size_t v;
        ibm_real m = 0;
        for (v = 0; v < g->n; v++) B[v] = 1;
        for (k = 0; k < g->nz; k++)
            for (j = 0; j < g->ny; j++) {
                size_t p0 = (size_t)g->nx * ((size_t)j + (size_t)g->ny * (size_t)k);
                ibm__g_row_nb(L, B, per, j, k, 0, 1, g->row);
                for (i = 0; i < g->nx; i++) {
                    ibm_real d, R, dR;
                    v = p0 + (size_t)i;
                    d = L->dbase[v] + g->row[i];
                    if (g->active[v]) {
                        ibm_real d0;
                        ibm__g_react(g, run->s, v, 0, &R, &dR);
                        d0 = fabs(dR);
                        ibm__g_react(g, run->s, v, S[v], &R, &dR);
                        d += h2 * (d0 > fabs(dR) ? d0 : fabs(dR));
                    }
                    if (d > m) m = d;
                }
            }
        dt = 2 * g->p.cfl / (m > 0 ? m : 1);
    }
    /* ping-pong between the field and lev[0].u: the reaction reads solute
       s from A (ibm__g_react is told its value); the other solutes do not
       change during this solve */
    for (;;) {
        ibm_real sum = 0, *tmp;
        for (k = 0; k < g->nz; k++)
            for (j = 0; j < g->ny; j++) {
                size_t p0 = (size_t)g->nx * ((size_t)j + (size_t)g->ny * (size_t)k);
                ibm__g_row_nb(L, A, per, j, k, 0, 1, g->row);
                for (i = 0; i < g->nx; i++) {
                    size_t v = p0 + (size_t)i;
                    ibm_real r = g->b[v] + g->row[i] - L->dbase[v] * A[v], R = 0, dR = 0, J;
                    if (g->active[v]) { ibm__g_react(g, run->s, v, A[v], &R, &dR); r += h2 * R; }
                    J = jacobi ? 1.0 / (L->dbase[v] + h2 * ibm__g_pos(-dR)) : dt;
                    B[v] = ibm__g_limit(A[v] + J * r, A[v]);
                    sum += r * r;
                }
            }
        if (ibm__g_check(run, sqrt(sum))) break;   /* A is the field checked */
        run->sweeps++;
        run->work += 1;
        tmp = A; A = B; B = tmp;
    }
    if (A != S) memcpy(S, A, g->n * sizeof(ibm_real));
}

/* One red-black sweep of the nonlinear pointwise Newton-SOR. */
static void ibm__g_sor_sweep(ibm_grid *g, int s, ibm_real omega)
{
    ibm_grid_level *L = &g->lev[0];
    ibm_real *S = g->conc + (size_t)s * g->n, h2 = g->h * g->h;
    bool per[3];
    int i, j, k, c;
    ibm__g_per(g, per);
    for (c = 0; c < 2; c++)
        for (k = 0; k < g->nz; k++)
            for (j = 0; j < g->ny; j++) {
                size_t p0 = (size_t)g->nx * ((size_t)j + (size_t)g->ny * (size_t)k);
                int i0 = (j + k + c) & 1;
                ibm__g_row_nb(L, S, per, j, k, i0, 2, g->row);
                for (i = i0; i < g->nx; i += 2) {
                    size_t v = p0 + (size_t)i;
                    ibm_real r = g->b[v] + g->row[i] - L->dbase[v] * S[v], R = 0, dR = 0;
                    if (g->active[v]) { ibm__g_react(g, s, v, S[v], &R, &dR); r += h2 * R; }
                    S[v] = ibm__g_limit(S[v] + omega * r / (L->dbase[v] + h2 * ibm__g_pos(-dR)), S[v]);
                }
            }
}

static void ibm__g_sor(ibm__g_run *run)
{
    ibm_grid *g = run->g;
    ibm_real omega = ibm_grid_sor_omega(g);
    int period = g->p.check_period > 0 ? g->p.check_period : 4, m;
    const ibm_real *S = g->conc + (size_t)run->s * g->n;
    run->work += 1;
    if (ibm__g_check(run, ibm__g_residual(g, run->s, S, NULL, NULL))) return;
    for (;;) {
        for (m = 0; m < period && run->sweeps < run->cap; m++) {
            ibm__g_sor_sweep(g, run->s, omega);
            run->sweeps++;
            run->work += 1;
        }
        run->work += 1;   /* the residual check */
        if (ibm__g_check(run, ibm__g_residual(g, run->s, S, NULL, NULL))) break;
    }
}

/* Linear red-black Gauss-Seidel on level L: diag u = f + sum w u_nb. */
static void ibm__g_gs(const ibm_grid *g, ibm_grid_level *L, int sweeps)
{
    bool per[3];
    int i, j, k, c, m;
    ibm__g_per(g, per);
    for (m = 0; m < sweeps; m++)
        for (c = 0; c < 2; c++)
            for (k = 0; k < L->nz; k++)
                for (j = 0; j < L->ny; j++) {
                    size_t p0 = (size_t)L->nx * ((size_t)j + (size_t)L->ny * (size_t)k);
                    int i0 = (j + k + c) & 1;
                    ibm__g_row_nb(L, L->u, per, j, k, i0, 2, g->row);
                    for (i = i0; i < L->nx; i += 2) {
                        size_t v = p0 + (size_t)i;
                        if (L->diag[v] > 0) L->u[v] = (L->f[v] + g->row[i]) / L->diag[v];
                    }
                }
}

/* True when red-black is a 2-colouring of level L: no periodic dimension
   of odd length > 1 (its wrap would join two voxels of one colour). */
static bool ibm__g_two_colour(const ibm_grid *g, const ibm_grid_level *L)
{
    bool per[3];
    ibm__g_per(g, per);
    return !(per[0] && L->nx > 1 && (L->nx & 1)) && !(per[1] && L->ny > 1 && (L->ny & 1))
        && !(per[2] && L->nz > 1 && (L->nz & 1));
}

/* r = f + sum w u_nb - diag u on level L. After a red-black sweep the
   residual of the colour updated last ((i + j + k) odd) is zero (each of its
   voxels was just solved with neighbours of the other colour only), so with
   after_gs on a 2-coloured level only the other colour is computed. */
static void ibm__g_lin_residual(const ibm_grid *g, ibm_grid_level *L, bool after_gs)
{
    bool per[3];
    int i, j, k, st = after_gs ? 2 : 1;
    ibm__g_per(g, per);
    for (k = 0; k < L->nz; k++)
        for (j = 0; j < L->ny; j++) {
            size_t p0 = (size_t)L->nx * ((size_t)j + (size_t)L->ny * (size_t)k);
            int i0 = after_gs ? (j + k) & 1 : 0;
            ibm__g_row_nb(L, L->u, per, j, k, i0, st, g->row);
            if (after_gs) for (i = 1 - i0; i < L->nx; i += 2) L->r[p0 + (size_t)i] = 0;
            for (i = i0; i < L->nx; i += st) {
                size_t v = p0 + (size_t)i;
                L->r[v] = L->f[v] + g->row[i] - L->diag[v] * L->u[v];
            }
        }
}

/* Restriction: out (level C) = sums of in (level L) over the aggregates. */
static void ibm__g_restrict(const ibm_grid_level *L, ibm_grid_level *C, const ibm_real *in, ibm_real *out)
{
    int i, j, k;
    memset(out, 0, C->n * sizeof(ibm_real));
    for (k = 0; k < L->nz; k++)
        for (j = 0; j < L->ny; j++) {
            const ibm_real *r = in + (size_t)L->nx * ((size_t)j + (size_t)L->ny * (size_t)k);
            ibm_real *o = out + (size_t)C->nx * ((size_t)L->pi[1][2 * j] + (size_t)C->ny * (size_t)L->pi[2][2 * k]);
            const int *px = L->pi[0];
            for (i = 0; i < L->nx; i++) o[px[2 * i]] += r[i];
        }
}

static void ibm__g_prolong(const ibm_grid_level *L, const ibm_grid_level *C, const ibm_real *cu, ibm_real *u,
                           ibm_real *tmp, bool set, ibm_real base);

/* Prolongation: u (level L) += P cu (cu on level C = L + 1), tensor-product
   linear in the slab centres. Per fine row the (up to 4) coarse rows are
   combined first in y and z, then interpolated in x (P is separable), into
   tmp (C->nx values). */
static void ibm__g_prolong_add(const ibm_grid_level *L, const ibm_grid_level *C, const ibm_real *cu, ibm_real *u,
                               ibm_real *tmp)
{
    ibm__g_prolong(L, C, cu, u, tmp, false, 0);
}

/* The same, or with set: u = max(base + P cu, 0) (full multigrid's
   interpolation of S - Sb; the clamp only removes rounding, P being a
   convex combination), in the same single pass. */
static void ibm__g_prolong(const ibm_grid_level *L, const ibm_grid_level *C, const ibm_real *cu, ibm_real *u,
                           ibm_real *tmp, bool set, ibm_real base)
{
    int i, j, k, b2, c2, I;
    const int *px = L->pi[0];
    const ibm_real *wx = L->pw[0];
    for (k = 0; k < L->nz; k++)
        for (j = 0; j < L->ny; j++) {
            ibm_real *ur = u + (size_t)L->nx * ((size_t)j + (size_t)L->ny * (size_t)k);
            int any = 0;
            for (c2 = 0; c2 < 2; c2++) {
                ibm_real wz = L->pw[2][2 * k + c2];
                if (wz == 0) continue;
                for (b2 = 0; b2 < 2; b2++) {
                    ibm_real w = wz * L->pw[1][2 * j + b2];
                    const ibm_real *cr;
                    if (w == 0) continue;
                    cr = cu + (size_t)C->nx * ((size_t)L->pi[1][2 * j + b2] + (size_t)C->ny * (size_t)L->pi[2][2 * k + c2]);
                    if (!any) for (I = 0; I < C->nx; I++) tmp[I] = w * cr[I];
                    else for (I = 0; I < C->nx; I++) tmp[I] += w * cr[I];
                    any = 1;
                }
            }
            if (set) {
                if (!any) { for (i = 0; i < L->nx; i++) ur[i] = base > 0 ? base : 0; continue; }
                for (i = 0; i < L->nx; i++) {
                    ibm_real x = base + (wx[2 * i] * tmp[px[2 * i]] + wx[2 * i + 1] * tmp[px[2 * i + 1]]);
                    ur[i] = x > 0 ? x : 0;
                }
                continue;
            }
            if (!any) continue;
            for (i = 0; i < L->nx; i++) ur[i] += wx[2 * i] * tmp[px[2 * i]] + wx[2 * i + 1] * tmp[px[2 * i + 1]];
        }
}

static void ibm__g_vcycle(ibm_grid *g, int l, double *work)
{
    ibm_grid_level *L = &g->lev[l], *C;
    int nu1 = g->p.nu1 > 0 ? g->p.nu1 : IBM__G_NU1, nu2 = g->p.nu2 > 0 ? g->p.nu2 : IBM__G_NU2;
    double frac = (double)L->n / (double)g->n;
    bool half;
    if (l == g->n_levels - 1) {
        int cs = g->p.coarse_sweeps > 0 ? g->p.coarse_sweeps : 40;
        ibm__g_gs(g, L, cs);
        *work += frac * cs;
        return;
    }
    C = &g->lev[l + 1];
    half = ibm__g_two_colour(g, L);
    ibm__g_gs(g, L, nu1);
    ibm__g_lin_residual(g, L, half);
    ibm__g_restrict(L, C, L->r, C->f);
    memset(C->u, 0, C->n * sizeof(ibm_real));   /* counted as a pointwise pass of C */
    *work += frac * (nu1 + (half ? IBM__G_W_HALF_RESIDUAL : 1) + IBM__G_W_RESTRICT + IBM__G_W_PROLONG)
           + IBM__G_W_POINTWISE * (double)C->n / (double)g->n;
    ibm__g_vcycle(g, l + 1, work);
    ibm__g_prolong_add(L, C, C->u, L->u, g->row);
    ibm__g_gs(g, L, nu2);
    *work += frac * nu2;
}

/* The Newton operator on levels l.. from level l's reaction diagonal rd:
   diag = dbase + rd, rd summed over the aggregates below. */
static void ibm__g_newton_operator(ibm_grid *g, int l, double *work)
{
    size_t v;
    int m;
    for (m = l; m < g->n_levels; m++) {
        ibm_grid_level *L = &g->lev[m];
        if (m > l) {
            ibm__g_restrict(&g->lev[m - 1], L, g->lev[m - 1].rd, L->rd);
            *work += IBM__G_W_RESTRICT * (double)g->lev[m - 1].n / (double)g->n;
        }
        /* the diagonal, and on level l the zero start of the correction, in
           one pointwise pass */
        if (m == l) for (v = 0; v < L->n; v++) { L->diag[v] = L->dbase[v] + L->rd[v]; L->u[v] = 0; }
        else for (v = 0; v < L->n; v++) L->diag[v] = L->dbase[v] + L->rd[v];
        *work += IBM__G_W_POINTWISE * (double)L->n / (double)g->n;
    }
}

/* One Newton step on level l for its field S, whose residual and reaction
   diagonal are in lev[l].f and .rd: one linear V-cycle on the correction u,
   then the limited update (see POSITIVITY). On the grid (l = 0) the update
   is Anderson-accelerated with depth 1: with the previous iterate x' and
   correction u', S + u - gamma ((S - x') + (u - u')), gamma minimising
   |u - gamma (u - u')| (Walker & Ni 2011, Eq. 1.3 with m = 1). For a linear
   problem this is one step of a Krylov method (GMRES-like) around the V-cycle:
   it removes the few slow modes the V-cycle leaves (at the biofilm surface). */
static void ibm__g_newton_step(ibm_grid *g, int l, ibm_real *S, double *work)
{
    ibm_grid_level *L = &g->lev[l];
    double frac = (double)L->n / (double)g->n;
    size_t v;
    ibm__g_newton_operator(g, l, work);   /* also L->u = 0 */
    ibm__g_vcycle(g, l, work);
    if (l == 0) {
        ibm_real num = 0, den = 0, gam = 0;
        if (g->aa_have) {
            for (v = 0; v < L->n; v++) {
                ibm_real du = L->u[v] - g->aa_f[v];
                num += L->u[v] * du;
                den += du * du;
            }
            gam = den > 0 ? num / den : 0;
            *work += IBM__G_W_POINTWISE;
        }
        for (v = 0; v < L->n; v++) {
            ibm_real x = S[v], u = L->u[v], xn = x + u;
            if (g->aa_have) xn -= gam * ((x - g->aa_x[v]) + (u - g->aa_f[v]));
            g->aa_x[v] = x;
            g->aa_f[v] = u;
            S[v] = ibm__g_limit(xn, x);
        }
        g->aa_have = true;
    } else {
        for (v = 0; v < L->n; v++) S[v] = ibm__g_limit(S[v] + L->u[v], S[v]);
    }
    *work += IBM__G_W_POINTWISE * frac;
}

/* Full multigrid start (nested iteration): the nonlinear problem is solved
   on the coarsest level, its solution interpolated to the next finer level,
   improved there by IBM__G_FMG_CYCLES Newton V-cycles, and so on up to the
   grid, whose field it overwrites. Coarse levels see the aggregates' mean
   densities (see ibm__g_react_coarse) and the same Dirichlet value; the
   interpolation is the prolongation applied to S - Sb, so that it takes the
   value Sb at Dirichlet walls, and is a convex combination (keeps S >= 0). */
static void ibm__g_fmg(ibm__g_run *run)
{
    ibm_grid *g = run->g;
    int s = run->s, top = g->n_levels - 1, l, q, f, it;
    ibm_real Sb = 0, *S0 = g->conc + (size_t)s * g->n;
    size_t v;
    for (f = 0; f < 6; f++) if (g->p.bc[f] == IBM_BC_DIRICHLET) Sb = g->p.bulk[s];
    g->lev[0].s = S0;
    /* the biomass on every level */
    for (l = 1; l <= top; l++) {
        ibm_grid_level *F = &g->lev[l - 1], *C = &g->lev[l];
        for (q = 0; q < g->n_groups; q++) {
            if (g->present[q]) {
                ibm__g_restrict(F, C, F->mass + (size_t)q * F->n, C->mass + (size_t)q * C->n);
                run->work += IBM__G_W_RESTRICT * (double)F->n / (double)g->n;
            } else memset(C->mass + (size_t)q * C->n, 0, C->n * sizeof(ibm_real));
        }
        for (v = 0; v < C->n; v++) {
            unsigned char a = 0;
            for (q = 0; q < g->n_groups; q++) if (C->mass[(size_t)q * C->n + v] != 0) a = 1;
            C->act[v] = a;
        }
        run->work += IBM__G_W_POINTWISE * (double)C->n / (double)g->n;
    }
    /* the coarsest level (at most 2 x 2 x 2): Newton from the bulk value */
    {
        ibm_grid_level *L = &g->lev[top];
        for (v = 0; v < L->n; v++) L->s[v] = Sb;
        for (it = 0; it < IBM__G_FMG_COARSE_NEWTON; it++) {
            ibm__g_residual_at(g, s, top, L->s, L->f, L->rd);
            ibm__g_newton_step(g, top, L->s, &run->work);
            run->work += (double)L->n / (double)g->n;
        }
    }
    for (l = top - 1; l >= 0; l--) {
        ibm_grid_level *L = &g->lev[l], *C = &g->lev[l + 1];
        for (v = 0; v < C->n; v++) C->u[v] = C->s[v] - Sb;
        ibm__g_prolong(L, C, C->u, L->s, g->row, true, Sb);
        /* the prolongation, and a pointwise pass on C (S - Sb) */
        run->work += IBM__G_W_PROLONG * (double)L->n / (double)g->n + IBM__G_W_POINTWISE * (double)C->n / (double)g->n;
        if (l == 0) break;   /* the grid's own cycles follow, with their residual checks */
        for (it = 0; it < IBM__G_FMG_CYCLES; it++) {
            ibm__g_residual_at(g, s, l, L->s, L->f, L->rd);
            run->work += (double)L->n / (double)g->n;
            ibm__g_newton_step(g, l, L->s, &run->work);
        }
    }
}

static void ibm__g_multigrid(ibm__g_run *run)
{
    ibm_grid *g = run->g;
    ibm_grid_level *L0 = &g->lev[0];
    ibm_real *S = g->conc + (size_t)run->s * g->n;
    ibm_real fmg_above = g->p.fmg_above > 0 ? g->p.fmg_above : IBM__G_FMG_ABOVE;
    double last = -1;
    int fmg = 0;   /* 1: the field is full multigrid's, not yet checked */
    g->aa_have = false;
    for (;;) {
        ibm_real norm = ibm__g_residual(g, run->s, S, L0->f, L0->rd);
        run->work += 1;
        if (fmg == 1) {
            fmg = 2;
            if (norm / run->scale > run->r0) {   /* worse than the start: back to it */
                memcpy(S, g->save, g->n * sizeof(ibm_real));
                norm = ibm__g_residual(g, run->s, S, L0->f, L0->rd);
                run->work += 1;
            }
        }
        if (ibm__g_check(run, norm)) break;
        if (last >= 0 && run->r > last) g->aa_have = false;   /* a step that did not help: restart the acceleration */
        last = run->r;
        if (!fmg && g->p.fmg_above >= 0 && g->n_levels > 1 && run->r > fmg_above) {
            ibm__g_fmg(run);
            fmg = 1;
        } else {
            ibm__g_newton_step(g, 0, S, &run->work);
        }
        run->sweeps++;
    }
}

IBM_API ibm_result ibm_grid_solve(ibm_grid *g, int s, ibm_grid_report *report)
{
    ibm__g_run run;
    ibm_real *S;
    ibm_grid_report rep;
    IBM_ASSERT(g && s >= 0 && s < g->n_solutes);
    S = g->conc + (size_t)s * g->n;
    ibm__g_build(g, s);
    memcpy(g->save, S, g->n * sizeof(ibm_real));
    memset(&run, 0, sizeof run);
    run.g = g; run.s = s;
    run.cap = g->p.max_sweeps > 0 ? g->p.max_sweeps
            : g->p.solver == IBM_SOLVER_MULTIGRID ? 200 : g->p.solver == IBM_SOLVER_SOR ? 1000000 : 10000000;
    run.scale = ibm__g_dnorm(g) * ibm__g_sref(g, s, S);
    if (run.scale == 0) {   /* zero field and no Dirichlet value: relative to the start */
        run.scale = ibm__g_residual(g, s, S, NULL, NULL);
        if (run.scale == 0) run.scale = 1;
    }
    run.r0 = -1;   /* set by the first residual check, of the field as it is */
    switch (g->p.solver) {
    case IBM_SOLVER_EXPLICIT: ibm__g_pointwise(&run, false); break;
    case IBM_SOLVER_JACOBI: ibm__g_pointwise(&run, true); break;
    case IBM_SOLVER_SOR: ibm__g_sor(&run); break;
    case IBM_SOLVER_MULTIGRID: ibm__g_multigrid(&run); break;
    }
    rep.stop = run.stop; rep.sweeps = run.sweeps; rep.work = run.work;
    rep.residual0 = run.r0; rep.residual = run.r;
    g->last[s] = rep;
    if (report) *report = rep;
    if (run.stop == IBM_GRID_DIVERGING) {
        memcpy(S, g->save, g->n * sizeof(ibm_real));
        g->solved[s] = false;
        ibm_log(&g->log, IBM_LOG_ERROR, "grid: solute %d diverged after %d sweeps: residual %g from %g (limit 1e4 times the start); field restored",
                s, run.sweeps, run.r, run.r0);
        return IBM_ERR_DIVERGED;
    }
    if (run.stop == IBM_GRID_CAP)
        ibm_log(&g->log, IBM_LOG_WARN, "grid: solute %d stopped at the cap of %d sweeps with residual %g (tolerance %g)",
                s, run.cap, run.r, g->p.tol);
    g->solved[s] = run.stop == IBM_GRID_CONVERGED;
    g->bulk_solved[s] = g->p.bulk[s];
    if (g->log.fn)
        ibm_log(&g->log, IBM_LOG_DEBUG, "grid: solute %d %s after %d sweeps (%g sweep-equivalents): residual %g from %g",
                s, ibm_grid_stop_string(run.stop), run.sweeps, run.work, run.r, run.r0);
    return IBM_OK;
}

/* ---- 6. Solve-all, bulk, phase ------------------------------------------ */

IBM_API ibm_result ibm_grid_solve_all(ibm_grid *g, bool force, ibm_grid_report *reports)
{
    size_t v, m;
    ibm_real dmax = 0, smax = 0, change;
    bool sources_changed;
    int s;
    ibm_result res = IBM_OK;
    IBM_ASSERT(g);
    m = g->n * (size_t)g->n_groups;
    for (v = 0; v < m; v++) {
        ibm_real d = fabs(g->density[v] - g->snap[v]);
        if (d > dmax) dmax = d;
        if (fabs(g->snap[v]) > smax) smax = fabs(g->snap[v]);
    }
    change = smax > 0 ? dmax / smax : (dmax > 0 ? 1e300 : 0);
    sources_changed = change > g->p.skip_tol || (g->p.skip_tol == 0 && dmax > 0);
    for (s = 0; s < g->n_solutes; s++) {
        ibm_grid_report rep;
        bool bulk_same = fabs(g->p.bulk[s] - g->bulk_solved[s]) <= g->p.skip_tol * fabs(g->bulk_solved[s]);
        if (!force && !sources_changed && bulk_same && g->solved[s]) {
            memset(&rep, 0, sizeof rep);
            rep.stop = IBM_GRID_SKIPPED;
            rep.residual = rep.residual0 = g->last[s].residual;
        } else {
            ibm_result r = ibm_grid_solve(g, s, &rep);
            if (r != IBM_OK && res == IBM_OK) res = r;
        }
        if (reports) reports[s] = rep;
    }
    /* the densities of the last full solve: only when every solve succeeded
       (a failed one, e.g. on a NaN density written by hand, leaves the copy
       as it was, so the next call compares with what was last solved) */
    if ((sources_changed || force) && res == IBM_OK) memcpy(g->snap, g->density, m * sizeof(ibm_real));
    return res;
}

IBM_API ibm_result ibm_grid_update_bulk(ibm_grid *g, ibm_real dt)
{
    int s, f;
    ibm_real area = 0, A[3], Snew[IBM_MAX_SOLUTES];
    IBM_ASSERT(g);
    /* a NaN or negative dt went through the clamp below as 0, an infinite one as inf */
    if (!(dt >= 0) || !isfinite(dt)) {
        ibm_log(&g->log, IBM_LOG_ERROR, "grid: reactor bulk update over dt = %g s: dt must be >= 0 and finite; bulk unchanged", dt);
        return IBM_ERR_INVALID;
    }
    if (!g->p.reactor) return IBM_OK;
    A[0] = g->ny * g->nz * g->h * g->h; A[1] = g->nx * g->nz * g->h * g->h; A[2] = g->nx * g->ny * g->h * g->h;
    for (f = 0; f < 6; f++) if (g->p.bc[f] == IBM_BC_DIRICHLET) area += A[f / 2];
    if (area == 0) return IBM_OK;
    /* every solute's new value first, applied only if all are finite (the
       clamp to >= 0 would turn a NaN into 0 without a word) */
    for (s = 0; s < g->n_solutes; s++) {
        ibm_real J = ibm_grid_flux(g, s) / area;   /* kg / (m^2 s) into the biofilm */
        ibm_real Ar = g->p.reactor_area > 0 ? g->p.reactor_area : area, V = g->p.reactor_volume;
        ibm_real Sb = g->p.bulk[s] + dt * (g->p.reactor_flow / V * (g->p.inflow[s] - g->p.bulk[s]) - Ar / V * J);
        if (!isfinite(Sb)) {
            ibm_log(&g->log, IBM_LOG_ERROR, "grid: the reactor balance of solute %s over dt = %g s gives %g (flux %g kg/(m^2 s), "
                    "bulk %g kg/m^3): not finite; bulk unchanged", g->kin.solute[s].name, dt, Sb, J, g->p.bulk[s]);
            return IBM_ERR_NOT_FINITE;
        }
        Snew[s] = Sb > 0 ? Sb : 0;
    }
    for (s = 0; s < g->n_solutes; s++) g->p.bulk[s] = Snew[s];
    g->built_solute = -1;
    return IBM_OK;
}

/* Whether field f has a voxel that is not finite, and if so the first in
   (k, j, i) order in v[0..2] = (i, j, k); a finite field costs one pass
   (ibm_all_finite). */
static bool ibm__grid_bad_voxel(const ibm_grid *g, const ibm_real *f, int v[3])
{
    int i, j, k;
    if (ibm_all_finite(f, g->n)) return false;
    for (k = 0; k < g->nz; k++)
        for (j = 0; j < g->ny; j++)
            for (i = 0; i < g->nx; i++)
                if (!isfinite(f[ibm_grid_index(g, i, j, k)])) { v[0] = i; v[1] = j; v[2] = k; return true; }
    return false;   /* not reached: ibm_all_finite found one */
}

IBM_API ibm_result ibm_grid_check_finite(const ibm_grid *g)
{
    int s, a, gr, v[3];
    IBM_ASSERT(g);
    for (s = 0; s < g->n_solutes; s++) {
        const ibm_real *f = g->conc + (size_t)s * g->n;
        if (!isfinite(g->p.bulk[s])) {
            ibm_log(&g->log, IBM_LOG_ERROR, "grid: the bulk value of solute %s = %g is not finite", g->kin.solute[s].name, g->p.bulk[s]);
            return IBM_ERR_NOT_FINITE;
        }
        if (ibm__grid_bad_voxel(g, f, v)) {
            ibm_log(&g->log, IBM_LOG_ERROR, "grid: solute %s at voxel (%d, %d, %d) = %g is not finite",
                    g->kin.solute[s].name, v[0], v[1], v[2], f[ibm_grid_index(g, v[0], v[1], v[2])]);
            return IBM_ERR_NOT_FINITE;
        }
    }
    /* The densities: a NaN there (written by hand) makes every solve
       diverge while the fields stay as they were. solve_all no longer
       copies such densities into those of the last full solve (snap), where
       a NaN would hide every later change from the skipping (a comparison
       with NaN is false); snap is checked all the same, as a caller may
       have written the grid's memory by hand. */
    for (a = 0; a < 2; a++)
        for (gr = 0; gr < g->n_groups; gr++) {
            const ibm_real *rho = (a == 0 ? g->density : g->snap) + (size_t)gr * g->n;
            if (ibm__grid_bad_voxel(g, rho, v)) {
                ibm_log(&g->log, IBM_LOG_ERROR, "grid: %s of group %s at voxel (%d, %d, %d) = %g is not finite",
                        a == 0 ? "the density" : "the density of the last full solve",
                        g->kin.group[gr].name, v[0], v[1], v[2], rho[ibm_grid_index(g, v[0], v[1], v[2])]);
                return IBM_ERR_NOT_FINITE;
            }
        }
    return IBM_OK;
}

IBM_API ibm_result ibm_grid_phase(ibm_world *w, void *user)
{
    ibm_grid *g = (ibm_grid *)user;
    ibm_result r;
    IBM_ASSERT(w && g);
    if (w->kin.n_solutes != g->n_solutes || w->kin.n_groups != g->n_groups) {
        ibm_log(&g->log, IBM_LOG_ERROR, "grid: the world has %d solutes and %d groups, the grid %d and %d: they must match",
                w->kin.n_solutes, w->kin.n_groups, g->n_solutes, g->n_groups);
        return IBM_ERR_INVALID;
    }
    /* the deposit first: it validates the pool and changes nothing when it
       refuses, so a refused phase leaves the grid's kinetics as they were too */
    r = ibm_grid_deposit(g, &w->pool);
    if (r != IBM_OK) return r;
    g->kin = w->kin;
    r = ibm_grid_solve_all(g, false, g->phase);
    if (r != IBM_OK) return r;
    r = ibm_grid_update_bulk(g, w->bio.dt);
    if (r != IBM_OK) return r;
    r = ibm_grid_check_finite(g);
    if (r != IBM_OK) return r;
    return ibm_grid_sense(g, &w->pool);
}

IBM_API ibm_result ibm_grid_snapshot(void *grid, ibm_snapshot *s)
{
    ibm_grid *g = (ibm_grid *)grid;
    uint32_t dims[5], want[5];
    unsigned char solved[IBM_MAX_SOLUTES];
    size_t ns, ng;
    int k;
    IBM_ASSERT(g && s);
    want[0] = (uint32_t)g->nx; want[1] = (uint32_t)g->ny; want[2] = (uint32_t)g->nz;
    want[3] = (uint32_t)g->n_solutes; want[4] = (uint32_t)g->n_groups;
    ns = (size_t)g->n_solutes;
    ng = (size_t)(g->n_groups > 0 ? g->n_groups : 1);
    ibm_snap_begin_section(s, "GRID", 1);
    if (ibm_snap_writing(s)) {
        ibm_snap_put(s, want, sizeof want);
    } else {
        ibm_snap_get(s, dims, sizeof dims);
        if (s->err != IBM_OK) return s->err;
        if (memcmp(dims, want, sizeof dims) != 0) {
            char msg[200];
            ibm_format(msg, sizeof msg, "the snapshot's grid is %u x %u x %u with %u solutes and %u groups; "
                       "this grid is %d x %d x %d with %d and %d", (unsigned)dims[0], (unsigned)dims[1], (unsigned)dims[2],
                       (unsigned)dims[3], (unsigned)dims[4], g->nx, g->ny, g->nz, g->n_solutes, g->n_groups);
            ibm_snap_error(s, IBM_ERR_INVALID, msg);
            return s->err;
        }
    }
    for (k = 0; k < g->n_solutes; k++) solved[k] = (unsigned char)g->solved[k];
    ibm_snap_array(s, g->conc, ns * g->n * sizeof(ibm_real));
    ibm_snap_array(s, g->snap, ng * g->n * sizeof(ibm_real));
    ibm_snap_array(s, g->bulk_solved, ns * sizeof(ibm_real));
    ibm_snap_array(s, solved, ns);
    ibm_snap_array(s, g->p.bulk, ns * sizeof(ibm_real));
    ibm_snap_array(s, g->last, ns * sizeof(ibm_grid_report));
    ibm_snap_end_section(s);
    if (s->mode == IBM_SNAP_LOAD && s->err == IBM_OK) {
        for (k = 0; k < g->n_solutes; k++) g->solved[k] = solved[k] != 0;
        g->built_solute = -1;       /* operators are rebuilt from the loaded state */
    }
    return s->err;
}

#ifdef __cplusplus
}
#endif
#endif /* IBM_GRID_IMPL */
