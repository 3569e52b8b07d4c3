/* runner/scene.h - a scene made into a world and run: kinetics and inoculum
   from the scene, the phases (biology, chemistry, mechanics, output) on the
   scheduler, stats.csv, snapshots, detachment.csv and progress.

   Uses only the public API of ibm.h, ibm_grid.h and ibm_dem.h. Part of
   examples/ibm.c (one translation unit). */
#ifndef RN_SCENE_H
#define RN_SCENE_H

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <errno.h>
#include <time.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <unistd.h>
#include <dirent.h>
#include "ini.h"
#include "vtk.h"
#include "render.h"
#include "floc.h"
#include "checkpoint.h"

#define RN_NOUT 4                 /* output files that grow by appending */

/* the runner's path as invoked (argv[0], set by main), for the commands its
   messages suggest (build/ibm render DIR) */
static const char *rn_prog = "ibm";

static double rn_now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static double rn_clock(void *user) { (void)user; return rn_now(); }

/* mkdir -p: -1 with errno set if a component cannot be made or is not a
   directory; the directories this call made are then removed again, so a
   failure leaves the disk as it was (once one is made, every deeper one is
   new too: they are removed from the deepest back to the first made). */
static int rn_mkdirs(const char *path)
{
    char buf[1024];
    size_t i, j, n = strlen(path), first = 0;   /* first: the end of the first directory made, 0 none */
    int e;
    struct stat st;
    if (n == 0 || n >= sizeof buf) { errno = ENAMETOOLONG; return -1; }
    memcpy(buf, path, n + 1);
    for (i = 1; i <= n; i++) {
        if (buf[i] == '/' || buf[i] == '\0') {
            char c = buf[i];
            buf[i] = '\0';
            if (mkdir(buf, 0777) == 0) {
                if (!first) first = i;
            } else if (errno != EEXIST || stat(buf, &st) != 0 || !S_ISDIR(st.st_mode)) {
                if (errno == EEXIST) errno = ENOTDIR;   /* a file of that name */
                e = errno;
                /* the made directories end at the slashes from first to i - 1: deepest first */
                if (first)
                    for (j = i; j-- > first;)
                        if (path[j] == '/') { buf[j] = '\0'; rmdir(buf); }
                errno = e;
                return -1;
            }
            buf[i] = c;
        }
    }
    return 0;
}

typedef struct rn_run {
    const rn_scene *sc;
    const rn_origin *org;
    ibm_world *w;
    ibm_dem *dem;
    ibm_grid *grid;
    char dir[512];
    int quiet, tty;
    const char *tag;              /* "rep-3: " in replicate runs, else "" */
    FILE *stats, *detach;
    rn_pvd_entry *pvd;
    size_t npvd, cappvd;
    ibm_real bulk[IBM_MAX_SOLUTES];
    int n_solutes;
    int ph_bio, ph_chem, ph_mech, ph_out;
    double wall0;
    uint64_t last_snapshot;
    int flow_on;
    double flow_t0;
    double *field_buf;            /* voxels x groups, for the .vti */
    rn_render_buf render;         /* the PNG renderer's buffers, kept between frames */
    /* filled by the chemistry and mechanics phases, for stats.csv */
    int sweeps[IBM_MAX_SOLUTES];
    double residual[IBM_MAX_SOLUTES];
    double flux[IBM_MAX_SOLUTES];   /* kg/s into the domain through the Dirichlet faces */
    long relax_steps;
    double pressure;
    uint64_t detach_events, detached_agents;
    double detached_volume, left_mass;
    int failed;
    uint64_t last_progress;       /* the step of the last progress line */
    const char *stop_why;         /* why the output phase ended the run (IBM_STOPPED_PHASE) */
    double max_height;            /* Eq. 8's h_max of the last stats row (m) */
    int warnings;                 /* warnings printed; repeats beyond a few are counted only */
    int warnings_dropped;
    rn_flocs flocs;               /* [output] flocs: metrics and split/merge events */
    /* checkpoints (runner/checkpoint.h) */
    uint64_t ckpt_every;          /* biological steps between checkpoints; 0: none */
    int finished;                 /* the run reached its end (the last checkpoint says so) */
    uint32_t scene_crc;           /* of DIR/scene.resolved.ini */
    uint64_t offset[RN_NOUT];     /* bytes of stats.csv, detachment.csv, agents.lammpstrj, flocs.csv at the checkpoint */
} rn_run;

static void rn_logger(void *user, ibm_log_level level, const char *msg)
{
    rn_run *r = (rn_run *)user;
    if (level > IBM_LOG_WARN && r->quiet) return;
    if (level == IBM_LOG_DEBUG) return;
    /* a warning per step (a relaxation at its step cap) would bury the progress */
    if (level == IBM_LOG_WARN && ++r->warnings > 5) { r->warnings_dropped++; return; }
    fprintf(stderr, "%s%s: %s\n", r->tag, level == IBM_LOG_ERROR ? "error" : level == IBM_LOG_WARN ? "warning" : "note", msg);
}

/* ---- the world from the scene ------------------------------------------ */

static void rn_kinetics(const rn_scene *s, ibm_kinetics *k)
{
    int g, p;
    if (s->kinetics == RN_KIN_NITRIFIER) ibm_kinetics_preset_nitrifier(k);
    else {
        ibm_kinetics_preset_table1(k);
        for (p = 0; p < k->n_processes; p++) {
            ibm_process *pr = &k->process[p];
            if (pr->group == IBM_HET && pr->kind == IBM_GROWTH) {
                pr->rate_max = s->mu_max;
                pr->factor[0].K = s->ks;
                pr->stoich[IBM_SUB] = -1.0 / s->yield;
                pr->eps_yield = s->eps_yield / s->yield;
            } else if (pr->kind == IBM_LOSS) {
                pr->rate_max = pr->group == IBM_EPS ? s->eps_decay : pr->group == IBM_INERT ? s->inert_decay : s->decay;
            }
        }
    }
    for (g = 0; g < k->n_groups; g++) {
        ibm_group *gr = &k->group[g];
        gr->density = g == k->eps_group ? s->eps_density : s->density;
        if (gr->div_diameter > 0) gr->div_diameter = s->div_d;
        if (gr->death_diameter > 0) gr->death_diameter = s->death_d;
        if (gr->eps_ratio > 0) gr->eps_ratio = s->eps_ratio;
    }
    k->eps_density = s->eps_density;
    if (s->eps_ratio == 0) k->group[IBM_HET].eps_ratio = 0;
}

static ibm_world_desc rn_world_desc(const rn_scene *s)
{
    ibm_world_desc d = ibm_world_default_desc();
    rn_kinetics(s, &d.kinetics);
    d.capacity = (size_t)s->capacity;
    d.seed = (uint64_t)s->seed;
    d.bio.dt = s->dt;
    d.bio.integrator = s->integrator ? IBM_EXACT : IBM_EULER;
    d.bio.removal_diameter = s->removal_d;
    d.box.lx = s->lx; d.box.ly = s->ly; d.box.lz = s->lz;
    d.voxels.nx = (int)s->nx; d.voxels.ny = (int)s->ny; d.voxels.nz = (int)s->nz;
    d.voxels.h = s->lx / (double)s->nx;
    return d;
}

/* The inoculum: cells of 1 um (the diameter key) resting on z = 0, or
   without a substratum at mid-height (z = lz/2). cluster: touching cells on
   an m x m x m lattice (m^3 >= n, filled x first) centred on the box (its
   bottom layer on the substratum if there is one). */
static ibm_result rn_inoculate(const rn_scene *s, ibm_world *w)
{
    long long n = s->n_het + s->n_aob + s->n_nob, k, m = 1;
    double r = 0.5 * s->inoc_d, z = s->substratum ? r : 0.5 * s->lz;
    long long cols = 1, rows;
    ibm_result res;
    while (m * m * m < n) m++;
    if (s->layout == RN_LAYOUT_EVEN) {
        cols = (long long)floor(sqrt((double)n * s->lx / s->ly) + 0.5);
        if (cols < 1) cols = 1;
        if (cols > n) cols = n;
    }
    rows = (n + cols - 1) / cols;
    for (k = 0; k < n; k++) {
        int g = k < s->n_het ? IBM_HET : k < s->n_het + s->n_aob ? IBM_AOB : IBM_NOB;
        double x, y, zk = z;
        if (s->layout == RN_LAYOUT_CLUSTER) {
            double c = 0.5 * (double)(m - 1);
            x = 0.5 * s->lx + ((double)(k % m) - c) * s->inoc_d;
            y = 0.5 * s->ly + ((double)(k / m % m) - c) * s->inoc_d;
            zk = s->substratum ? r + (double)(k / (m * m)) * s->inoc_d : z + ((double)(k / (m * m)) - c) * s->inoc_d;
        } else if (s->layout == RN_LAYOUT_EVEN) {
            x = ((double)(k % cols) + 0.5) * s->lx / (double)cols;
            y = ((double)(k / cols) + 0.5) * s->ly / (double)rows;
        } else if (s->layout == RN_LAYOUT_RANDOM) {
            ibm_rng rng = ibm_rng_make(w->seed, (uint64_t)k, 0, IBM_RNG_USER + 1);
            x = r + (s->lx - 2 * r) * ibm_rng_uniform(&rng);
            y = r + (s->ly - 2 * r) * ibm_rng_uniform(&rng);
        } else {
            x = 0.5 * s->lx + ((double)k - 0.5 * (double)(n - 1)) * s->inoc_d;
            y = 0.5 * s->ly;
        }
        res = ibm_world_add_agent(w, g, x, y, zk, ibm_world_mass_of_diameter(w, g, s->inoc_d), NULL);
        if (res != IBM_OK) return res;
    }
    return IBM_OK;
}

/* ---- chemistry and mechanics ------------------------------------------- */

/* Agents sense the bulk values: no diffusion limitation. */
static ibm_result rn_bulk_phase(ibm_world *w, void *user)
{
    rn_run *r = (rn_run *)user;
    ibm_pool_fill_conc(&w->pool, r->bulk);
    return IBM_OK;
}

static ibm_grid_params rn_grid_params(const rn_scene *s, int n_solutes, double shear)
{
    static const ibm_grid_solver solvers[4] = { IBM_SOLVER_MULTIGRID, IBM_SOLVER_SOR, IBM_SOLVER_JACOBI, IBM_SOLVER_EXPLICIT };
    ibm_grid_params p = ibm_grid_default_params();
    int k;
    ibm_grid_params_bc(&p, s->supply == RN_SUPPLY_BOTTOM ? IBM_GRID_BC_SUBSTRATUM : IBM_GRID_BC_PAPER);
    if (s->supply == RN_SUPPLY_ALL)   /* the bulk around a floc */
        for (k = 0; k < 6; k++) p.bc[k] = IBM_BC_DIRICHLET;
    for (k = 0; k < n_solutes && k < RN_NSOL; k++) {
        p.diffusivity[k] = s->diff[k];
        p.biofilm_ratio[k] = s->diff_ratio;
        p.bulk[k] = s->bulk[k];
    }
    p.solver = solvers[s->grid_solver];
    p.tol = s->grid_tol;
    p.max_sweeps = (int)s->grid_max_iter;
    p.cic = s->grid_cic == RN_COUPLING_CIC;
    p.shear_rate = s->advection ? shear : 0;
    return p;
}

/* The solver columns of a stats row from each solute's report: a skipped
   solve (the biomass changed by less than skip_tol) has 0 sweeps and the
   residual of the last solve; the flux is the field's as it is. */
static void rn_solver_columns(rn_run *r, const ibm_grid_report *reports)
{
    int k;
    for (k = 0; k < r->n_solutes; k++) {
        r->sweeps[k] = reports[k].stop == IBM_GRID_SKIPPED ? 0 : reports[k].sweeps;
        r->residual[k] = reports[k].residual;
        r->flux[k] = ibm_grid_flux(r->grid, k);
    }
}

/* Chemistry: ibm_grid_phase (deposit, solve every solute, sense), then its
   reports into the stats of the step. */
static ibm_result rn_grid_phase(ibm_world *w, void *user)
{
    rn_run *r = (rn_run *)user;
    const ibm_result res = ibm_grid_phase(w, r->grid);
    rn_solver_columns(r, r->grid->phase);
    return res;
}

static int rn_setup_chemistry(rn_run *r)
{
    const rn_scene *s = r->sc;
    ibm_grid_desc d;
    int k;
    if (s->grid_mode == RN_GRID_BULK) {
        if (ibm_world_add_phase(r->w, "chemistry", rn_bulk_phase, r, 1, 10) != IBM_OK) return -1;
        ibm_pool_fill_conc(&r->w->pool, r->bulk);
        return 0;
    }
    d = ibm_grid_desc_of_world(r->w);
    d.params = rn_grid_params(s, r->n_solutes, 0);
    {
        const ibm_result rg = ibm_grid_create(&d, &r->grid);
        if (rg != IBM_OK) return rg == IBM_ERR_NO_MEMORY ? -2 : -1;
    }
    for (k = 0; k < r->n_solutes; k++)
        if (ibm_grid_fill(r->grid, k, r->bulk[k]) != IBM_OK) return -1;
    /* the fields of the inoculum, and what the cells sense, before step 0 */
    if (rn_grid_phase(r->w, r) != IBM_OK) return -1;
    if (ibm_world_add_phase(r->w, "chemistry", rn_grid_phase, r, 1, 10) != IBM_OK) return -1;
    return 0;
}

/* Mechanics: ibm_dem_phase, then its counters into the stats of the step. */
/* The largest stable DEM step for contacts of agents of mass m (m_eff =
   m / 2) and stiffness k: 1 / omega = sqrt(m_eff / k), half the limit
   2 / omega of velocity Verlet on one isolated contact. The drag,
   integrated exactly in the half steps, does not lift that limit: with its
   decay factor near 0 (mu > 0, small agents) the step map of a contact
   becomes x <- x (1 - k dt^2 / (2 m_eff)), stable for k dt^2 / (2 m_eff) < 2,
   the same bound (the spectral radius of the step map (x, v, F) with drag and
   gamma_n crosses 1 there, checked numerically for d = 0.1 .. 10 um and
   kn = 1e-4 .. 1 N/m). In a packed film the springs of several contacts add
   up, so the factor 1/2: tests/scenes/tiny.ini to 24 steps with kn = 1 threw
   no cell off at dt = 0.48 x 2/omega, 2 of 439 at 0.64 x and 53 at 0.96 x;
   with kn = 1e-2, 25 at 0.8 x (the default dt) and none at 0.64 x. Hertz: the
   tangent stiffness 3/2 kn sqrt(delta R_eff) at an overlap delta = R_eff. */
static double rn_contact_dt_limit(const rn_scene *s, double m, double r)
{
    double k = s->contact == RN_CONTACT_HERTZ ? 1.5 * s->kn * (0.5 * r) : s->kn;
    return sqrt(0.5 * m / k);
}

static ibm_result rn_mech_phase(ibm_world *w, void *user)
{
    rn_run *r = (rn_run *)user;
    uint64_t before = r->dem->steps_total;
    ibm_result res;
    if (r->flow_on && r->sc->flow_mech_time > 0) {
        /* a fixed stretch of mechanical time under the flow ([flow]
           mechanics_time). Verlet steps are dt each: one call. Overdamped
           steps come from the stability bound of each list build, so the
           steps are asked for in pieces of half the time left at the step
           in use (which the first piece, one step, establishes) until fewer
           than 64 steps are left; the last piece may overrun the time by
           the change of the bound during it (a few steps). */
        double t_end;
        if (r->dem->time < w->time) r->dem->time = w->time;
        t_end = r->dem->time + r->sc->flow_mech_time;
        if (r->dem->p.implicit_dt > 0) {
            /* backward-Euler steps ([flow] implicit_dt): a whole number fills mechanics_time */
            ibm_dem_report rep;
            uint64_t n = (uint64_t)llround(r->sc->flow_mech_time / r->dem->p.implicit_dt);
            res = ibm_dem_implicit_steps(r->dem, &w->pool, n ? n : 1, &rep);
            if (res == IBM_OK && rep.stop == IBM_DEM_STEP_CAP)
                ibm_log(&w->log, IBM_LOG_WARN, "mechanics: an implicit step reached the cap of %llu FIRE iterations short of qs_force_tol %g",
                        (unsigned long long)r->dem->p.max_steps, r->dem->p.qs_force_tol);
            r->relax_steps = (long)(r->dem->steps_total - before);
            r->pressure = ibm_dem_pressure(r->dem);
            return res;
        }
        res = IBM_OK;
        if (r->dem->p.overdamped) res = ibm_dem_steps(r->dem, &w->pool, 1, NULL);
        while (res == IBM_OK && r->dem->time < t_end - 1e-9 * r->sc->flow_mech_time) {
            double left = (t_end - r->dem->time) / r->dem->dt_step;
            uint64_t n = (uint64_t)ceil(left - 1e-9);
            if (r->dem->p.overdamped && n > 64) n = (uint64_t)ceil(0.5 * left);
            res = ibm_dem_steps(r->dem, &w->pool, n ? n : 1, NULL);
        }
    } else res = ibm_dem_phase(w, r->dem);
    r->relax_steps = (long)(r->dem->steps_total - before);
    r->pressure = ibm_dem_pressure(r->dem);
    if (res != IBM_OK && w->pool.count > 0) {
        /* a blown-up step shows as NaN or as a box too large for the cells:
           name the stability limit of the lightest agent if dt is above it */
        size_t i, light = 0;
        double lim;
        for (i = 1; i < w->pool.count; i++)
            if (w->pool.mass[i] + w->pool.eps_mass[i] < w->pool.mass[light] + w->pool.eps_mass[light]) light = i;
        lim = rn_contact_dt_limit(r->sc, w->pool.mass[light] + w->pool.eps_mass[light], w->pool.outer_radius[light]);
        if (!r->dem->p.overdamped && r->dem->p.dt > lim)
            ibm_log(&w->log, IBM_LOG_ERROR, "mechanics: the step was unstable: dt = %g s is above the stability limit %g s = "
                    "sqrt(m_eff / kn) of a contact of the lightest agent (id %llu, %g kg); lower [mechanics] dt",
                    r->dem->p.dt, lim, (unsigned long long)w->pool.id[light], w->pool.mass[light] + w->pool.eps_mass[light]);
    }
    return res;
}

static void rn_on_detach(void *user, const ibm_dem_detachment *e)
{
    rn_run *r = (rn_run *)user;
    r->detach_events++;
    r->detached_agents += e->agents;
    r->detached_volume += e->volume;
    if (e->removed) r->left_mass += e->biomass;   /* quasi-static: the flow carries it out (the ledger's left) */
    if (r->detach)
        fprintf(r->detach, "%.17g,%llu,%zu,%.9g,%.9g,%llu,%d\n", e->time, (unsigned long long)r->w->step + 1, e->agents,
                e->volume, e->biomass, (unsigned long long)e->id, (int)e->last_link);
}

static void rn_on_leave(void *user, const ibm_agent *a)
{
    rn_run *r = (rn_run *)user;
    r->left_mass += a->mass + a->eps_mass;
}

/* [mechanics] stages' upper limit in ini.h (which does not include ibm_dem.h) is the module's */
typedef char rn_stages_limit_is_the_modules[IBM_DEM_MAX_STAGES == 32 ? 1 : -1];

static ibm_dem_params rn_dem_params(const rn_scene *s, double shear)
{
    ibm_dem_params p = ibm_dem_default_params();
    p.kn = s->kn;
    p.gamma_n = s->gamma_n;
    p.k_eps = s->k_eps;
    p.hertz = s->contact == RN_CONTACT_HERTZ;
    p.overdamped = s->mech_integrator == RN_OVERDAMPED;
    p.od_safety = s->od_safety;
    p.relax_fire = s->mech_relax == RN_RELAX_FIRE;   /* the module falls back to the integrator under flow */
    p.relax_descent = s->mech_relax == RN_RELAX_DESCENT;   /* likewise; rn_scene_validate refused it with verlet */
    if (p.overdamped) p.dt = 1.0;   /* no cap: the stability bound sets the step */
    if (s->mech_dt > 0) p.dt = s->mech_dt;
    if (s->pressure_tol > 0) p.pressure_tol = s->pressure_tol;
    if (s->mech_max_steps > 0) p.max_steps = (uint64_t)s->mech_max_steps;
    if (s->mech_check_every > 0) p.check_every = (uint32_t)s->mech_check_every;
    p.keep_list = s->mech_keep_list != 0;
    p.od_adaptive = s->mech_adaptive != 0;
    /* Runge-Kutta-Chebyshev steps where they apply (rn_scene_validate refused a set value elsewhere) */
    p.od_stages = p.overdamped && s->mech_relax == RN_RELAX_DYNAMICS ? (uint32_t)s->mech_stages : 1;
    p.mu = s->viscosity;
    p.shear_rate = shear;
    p.shear_z0 = s->rest_height;
    p.quasi_static = s->flow_qs != 0;
    p.qs_force_tol = s->qs_force_tol;
    /* the bed is held where the flow acts for a while (to equilibrium, or mechanics_time); the default
       relaxation lets it act ~1e-4 s, and its results stay those of the model without a bed */
    p.anchor_height = s->flow_qs || s->flow_mech_time > 0 ? s->anchor_height : 0;
    /* implicit steps: a whole number of them fills mechanics_time (set at
       create: the module allocates their anchors then) */
    if (s->flow_mech_time > 0 && s->flow_implicit_dt > 0)
        p.implicit_dt = s->flow_mech_time / ceil(s->flow_mech_time / s->flow_implicit_dt - 1e-9);
    /* NUFEB's capped steps, under the flow only (the growth before it relaxes as usual) */
    if (shear > 0 && s->flow_capped_dt > 0) {
        p.od_fixed_step = true;
        p.od_stages = 1;
        p.dt = s->flow_capped_dt;
        p.max_disp = s->flow_capped_disp;
        p.relax_fire = p.relax_descent = false;
    }
    return p;
}

static int rn_setup_mechanics(rn_run *r)
{
    const rn_scene *s = r->sc;
    ibm_dem_desc d;
    if (!s->mech_on) return 0;
    d = ibm_dem_desc_for_world(r->w);
    d.bx = s->boundary_x == RN_OPEN ? IBM_DEM_OPEN : IBM_DEM_PERIODIC;
    d.by = IBM_DEM_PERIODIC;
    d.no_substratum = !s->substratum;
    d.params = rn_dem_params(s, 0);
    d.on_detach = rn_on_detach;
    d.on_leave = rn_on_leave;
    d.user = r;
    {
        const ibm_result rd = ibm_dem_create(&d, &r->dem);
        if (rd != IBM_OK) return rd == IBM_ERR_NO_MEMORY ? -2 : -1;
    }
    if (ibm_world_add_phase(r->w, "mechanics", rn_mech_phase, r, 1, 20) != IBM_OK) return -1;
    return 0;
}

/* The scene against the mechanics module, before anything is written: a DEM
   step above the stability limit of a contact of two inoculum cells (or of
   an EPS bond), and periodic lengths shorter than 3 cells of the module's
   cell list (the interaction range of the largest agent the biology makes,
   plus the skin). Errors as rn_scene_validate's; 0 or -1. */
static int rn_scene_check_mechanics(const rn_scene *s, const rn_origin *o)
{
    const double pi = 3.14159265358979323846;
    ibm_dem_params p;
    double m, lim, growth, rmax, cell, need;
    const char *at;
    if (!s->mech_on) return 0;
    p = rn_dem_params(s, s->shear);
    at = o->line[rn_find_key("mechanics", "dt")] > 0 ? "dt" : "kn";
    m = s->density * pi / 6 * s->inoc_d * s->inoc_d * s->inoc_d;
    lim = rn_contact_dt_limit(s, m, 0.5 * s->inoc_d);
    /* overdamped steps come from the module's own stability bound (dt is
       only a cap there), so these two limits are the Verlet integrator's */
    if (!p.overdamped && p.dt > lim) {
        rn_key_error(o, "mechanics", at, "the DEM step dt = %g s is above the stability limit %g s = sqrt(m_eff / kn) of a "
                     "contact of two inoculum cells (m_eff = %g kg, kn = %g); set [mechanics] dt to at most %g s "
                     "(tc / 10 = %g s keeps it accurate) or lower kn", p.dt, lim, 0.5 * m, s->kn, lim,
                     ibm_dem_contact_time(s->kn, s->gamma_n, 0.5 * m) / 10);
        return -1;
    }
    /* an EPS bond pulls with k_eps (m_eps_i + m_eps_j): on two EPS particles
       (m_eff = m / 2) omega^2 = 4 k_eps, so 1 / omega = 1 / (2 sqrt(k_eps)) as above */
    if (!p.overdamped && s->k_eps > 0 && p.dt > 0.5 / sqrt(s->k_eps)) {
        rn_key_error(o, "mechanics", o->line[rn_find_key("mechanics", "dt")] > 0 ? "dt" : "k_eps",
                     "the DEM step dt = %g s is above the stability limit %g s = 1 / (2 sqrt(k_eps)) of an EPS bond "
                     "(k_eps = %g 1/s^2); lower [mechanics] dt or k_eps", p.dt, 0.5 / sqrt(s->k_eps), s->k_eps);
        return -1;
    }
    /* the largest agent: a cell at its division diameter after one step's
       growth (mass x (1 + mu_max dt), or exp(mu_max dt)) with its shell at
       eps_ratio; its range is 2 r (1 + link_slack), or 2 x 2 r for EPS bonds */
    growth = s->integrator ? exp(s->mu_max * s->dt) : 1 + s->mu_max * s->dt;
    rmax = 0.5 * (s->div_d * cbrt(growth) > s->inoc_d ? s->div_d * cbrt(growth) : s->inoc_d) * (s->eps_ratio > 1 ? s->eps_ratio : 1);
    /* overdamped: the dashpots' gain m gamma_n / zeta must stay below 1/2
       (the module refuses it at run time); checked here on the largest
       agent, m = density x its outer volume, zeta = 6 pi mu r */
    if (p.overdamped) {
        const double mbig = s->density * 4.0 / 3.0 * pi * rmax * rmax * rmax;
        const double gain = mbig * (p.gamma_n + p.gamma_t) / (6 * pi * p.mu * rmax + p.viscous);
        if (!(gain < 0.5)) {
            rn_key_error(o, "mechanics", o->line[rn_find_key("mechanics", "gamma_n")] > 0 ? "gamma_n" : "integrator",
                         "overdamped dynamics needs m gamma_n / zeta < 0.5, but the largest agent (%g m, %g kg) has %g "
                         "with viscosity %g Pa s: its inertia is not negligible; use [mechanics] integrator = verlet",
                         rmax, mbig, gain, p.mu);
            return -1;
        }
    }
    cell = 2 * rmax * (s->k_eps > 0 ? 2.0 : 1 + p.link_slack) + p.skin;
    need = 3 * cell;
    if (s->ly < need || (s->boundary_x == RN_PERIODIC && s->lx < need)) {
        const char *key = s->ly < need ? "ly" : "lx";
        const char *const k[] = { "domain", key, "groups", "division_diameter", "groups", "eps_ratio", "groups", "mu_max",
                                  "run", "dt", "run", "integrator", "inoculum", "diameter", "mechanics", "k_eps", NULL };
        rn_rule_error(o, k, "the periodic length %s = %g m is shorter than 3 cells of the mechanics' cell list, %g m "
                     "(a cell is the interaction range of the largest agent, %g m in radius with its EPS shell, plus the skin %g m); "
                     "make the box at least %g m long", key, s->ly < need ? s->ly : s->lx, need, rmax, p.skin, need);
        return -1;
    }
    return 0;
}

/* The mechanics' and the grid's parameters under the scene's flow: when it
   starts, and when a run that it had started in is loaded (resume, --from). */
static int rn_set_flow_params(rn_run *r)
{
    const rn_scene *s = r->sc;
    if (r->dem) {
        ibm_dem_params p = rn_dem_params(s, s->shear);
        if (ibm_dem_set_params(r->dem, &p) != IBM_OK) return -1;
    }
    if (r->grid && s->advection) {
        ibm_grid_params gp = rn_grid_params(s, r->n_solutes, s->shear);
        if (ibm_grid_set_params(r->grid, &gp) != IBM_OK) return -1;
    }
    return 0;
}

/* The flow starts once its time and height conditions hold (checked after each step). */
static int rn_flow_check(rn_run *r, double time)
{
    const rn_scene *s = r->sc;
    ibm_stats st;
    if (r->flow_on || !(s->shear > 0) || !r->dem || time < s->flow_start - 1e-6 * s->dt) return 0;
    if (s->flow_start_height > 0) {
        ibm_world_stats(r->w, &st);
        if (st.max_height < s->flow_start_height) return 0;
    }
    if (rn_set_flow_params(r) < 0) return -1;
    r->flow_on = 1;
    r->flow_t0 = time;
    if (!r->quiet) fprintf(stderr, "%s%sshear flow %g 1/s from t = %.2f d\n", r->tty ? "\n" : "", r->tag, s->shear, time / 86400.0);
    return 0;
}

/* ---- outputs ----------------------------------------------------------- */

static void rn_stats_header(rn_run *r)
{
    const ibm_kinetics *k = &r->w->kin;
    FILE *f = r->stats;
    int g, s;
    fprintf(f, "step,time,days,agents");
    for (g = 0; g < k->n_groups; g++) fprintf(f, ",agents_%s", k->group[g].name);
    for (g = 0; g < k->n_groups; g++) fprintf(f, ",biomass_%s", k->group[g].name);
    fprintf(f, ",eps_shell_mass");
    for (g = 0; g < k->n_groups; g++) fprintf(f, ",vf_%s", k->group[g].name);
    fprintf(f, ",vf_bacteria,biofilm_volume,biofilm_volume_fraction,mean_height,max_height,roughness,roughness_rel,porosity");
    fprintf(f, ",total_mass,grown,lost,eps_produced,removed,left,divisions,excretions,deaths,removals");
    for (s = 0; s < r->n_solutes; s++)
        fprintf(f, ",sweeps_%s,residual_%s,flux_%s,uptake_%s", k->solute[s].name, k->solute[s].name, k->solute[s].name, k->solute[s].name);
    fprintf(f, ",relax_steps,pressure,shear_rate,detach_events,detached_agents,detached_volume");
    rn_flocs_header(&r->flocs, f);
    fprintf(f, ",wall_biology,wall_chemistry,wall_mechanics,wall_output\n");
}

static double rn_phase_seconds(const rn_run *r, const char *name)
{
    int k;
    for (k = 0; k < r->w->n_phases; k++) if (!strcmp(r->w->phase[k].name, name)) return r->w->phase[k].seconds;
    return 0;
}

/* One row: the state after `step` steps at `time`. */
static void rn_stats_row(rn_run *r, uint64_t step, double time)
{
    ibm_world *w = r->w;
    const ibm_kinetics *k = &w->kin;
    FILE *f = r->stats;
    ibm_stats st;
    double total = 0, grown = 0, lost = 0, vfb = 0;
    size_t i;
    int g, s;
    ibm_world_stats(w, &st);
    r->max_height = st.max_height;   /* for [run] stop_height */
    for (i = 0; i < w->pool.count; i++) total += w->pool.mass[i] + w->pool.eps_mass[i];
    for (g = 0; g < k->n_groups; g++) {
        grown += w->total.grown[g];
        lost += w->total.lost[g];
        if (k->group[g].active) vfb += st.volume_fraction[g];
    }
    fprintf(f, "%llu,%.17g,%.9g,%zu", (unsigned long long)step, time, time / 86400.0, st.agents);
    for (g = 0; g < k->n_groups; g++) fprintf(f, ",%zu", st.agents_group[g]);
    for (g = 0; g < k->n_groups; g++) fprintf(f, ",%.17g", st.biomass_group[g]);
    fprintf(f, ",%.17g", st.eps_shell_mass);
    for (g = 0; g < k->n_groups; g++) fprintf(f, ",%.9g", st.volume_fraction[g]);
    fprintf(f, ",%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g", vfb, st.biofilm_volume, st.biofilm_volume_fraction,
            st.mean_height, st.max_height, st.roughness, st.roughness_rel, st.porosity);
    fprintf(f, ",%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%llu,%llu,%llu,%llu", total, grown, lost, w->total.eps_produced,
            w->total.removed, r->left_mass, (unsigned long long)w->total.divisions, (unsigned long long)w->total.excretions,
            (unsigned long long)w->total.deaths, (unsigned long long)w->total.removals);
    for (s = 0; s < r->n_solutes; s++)
        fprintf(f, ",%d,%.3g,%.9g,%.9g", r->sweeps[s], r->residual[s], r->flux[s], step ? w->ledger.solute[s] : 0.0);
    fprintf(f, ",%ld,%.6g,%.9g,%llu,%llu,%.9g", r->relax_steps, r->pressure, r->flow_on ? r->sc->shear : 0.0,
            (unsigned long long)r->detach_events, (unsigned long long)r->detached_agents, r->detached_volume);
    rn_flocs_row(&r->flocs, f);
    fprintf(f, ",%.4f,%.4f,%.4f,%.4f\n", rn_phase_seconds(r, "biology"), rn_phase_seconds(r, "chemistry"),
            rn_phase_seconds(r, "mechanics"), rn_phase_seconds(r, "output"));
    fflush(f);
}

/* Biomass density of each group per voxel (kg/m^3), by the voxel of the
   centre, clamped into the grid as the grid's deposit clamps it (an agent
   pushed a little below the substratum, which a relaxation can leave for a
   step, is in the bottom layer), so that the fields hold all the biomass. */
static int rn_voxel_of(double x, double h, int n)
{
    const double t = floor(x / h);   /* clamped as a double: the int conversion of a far or NaN t is undefined */
    if (!(t >= 0)) return 0;
    return t > n - 1 ? n - 1 : (int)t;
}

static void rn_density_fields(rn_run *r)
{
    const ibm_world *w = r->w;
    const ibm_voxels v = w->voxels;
    size_t nv = (size_t)v.nx * (size_t)v.ny * (size_t)v.nz, i;
    double vol = v.h * v.h * v.h;
    memset(r->field_buf, 0, sizeof(double) * nv * (size_t)w->kin.n_groups);
    for (i = 0; i < w->pool.count; i++) {
        const int a = rn_voxel_of(w->pool.x[i], v.h, v.nx), b = rn_voxel_of(w->pool.y[i], v.h, v.ny);
        const int c = rn_voxel_of(w->pool.z[i], v.h, v.nz);
        const size_t idx = ((size_t)c * (size_t)v.ny + (size_t)b) * (size_t)v.nx + (size_t)a;
        r->field_buf[(size_t)w->pool.group[i] * nv + idx] += w->pool.mass[i] / vol;
        if (w->pool.eps_mass[i] > 0 && w->kin.eps_group >= 0)
            r->field_buf[(size_t)w->kin.eps_group * nv + idx] += w->pool.eps_mass[i] / vol;
    }
}

/* The same label as `ibm render` draws from the files, so both give one picture. */
static void rn_render_label(char *buf, size_t n, double time, size_t agents)
{
    snprintf(buf, n, "t = %.2f d   N = %zu", time / 86400.0, agents);
}

static int rn_snapshot(rn_run *r, uint64_t step, double time)
{
    const rn_scene *s = r->sc;
    ibm_world *w = r->w;
    char path[768], vtp[64] = "", vti[64] = "";
    if (s->vtk) {
        const char *names[IBM_MAX_GROUPS + IBM_MAX_SOLUTES];
        const double *fields[IBM_MAX_GROUPS + IBM_MAX_SOLUTES];
        char nbuf[IBM_MAX_GROUPS][32];
        size_t nv = (size_t)w->voxels.nx * (size_t)w->voxels.ny * (size_t)w->voxels.nz;
        int g, nf = 0;
        snprintf(vtp, sizeof vtp, "agents_%06llu.vtp", (unsigned long long)step);
        snprintf(vti, sizeof vti, "fields_%06llu.vti", (unsigned long long)step);
        snprintf(path, sizeof path, "%s/%s", r->dir, vtp);
        if (rn_write_vtp(path, &w->pool) < 0) goto fail;
        rn_density_fields(r);
        for (g = 0; g < w->kin.n_groups; g++) {
            snprintf(nbuf[g], sizeof nbuf[g], "density_%s", w->kin.group[g].name);
            names[nf] = nbuf[g];
            fields[nf++] = r->field_buf + (size_t)g * nv;
        }
        for (g = 0; r->grid && g < r->n_solutes; g++) {
            names[nf] = w->kin.solute[g].name;
            fields[nf++] = ibm_grid_field(r->grid, g);
        }
        snprintf(path, sizeof path, "%s/%s", r->dir, vti);
        if (rn_write_vti(path, w->voxels.nx, w->voxels.ny, w->voxels.nz, w->voxels.h, nf, names, fields) < 0) goto fail;
        if (r->npvd == r->cappvd) {
            size_t cap = r->cappvd ? 2 * r->cappvd : 64;
            rn_pvd_entry *e = (rn_pvd_entry *)realloc(r->pvd, cap * sizeof *e);
            if (!e) goto fail;
            r->pvd = e;
            r->cappvd = cap;
        }
        r->pvd[r->npvd].time = time;
        memcpy(r->pvd[r->npvd].vtp, vtp, sizeof vtp);
        memcpy(r->pvd[r->npvd].vti, vti, sizeof vti);
        r->npvd++;
        snprintf(path, sizeof path, "%s/run.pvd", r->dir);
        if (rn_write_pvd(path, r->pvd, r->npvd) < 0) goto fail;   /* rewritten: a stopped run still has one */
    }
    if (s->dump) {
        snprintf(path, sizeof path, "%s/agents.lammpstrj", r->dir);
        if (rn_write_dump(path, &w->pool, step, s->lx, s->ly, s->lz, s->boundary_x == RN_OPEN) < 0) goto fail;
    }
    if (s->png) {
        rn_agents a;
        char label[96];
        a.n = w->pool.count; a.x = w->pool.x; a.y = w->pool.y; a.z = w->pool.z; a.r = w->pool.radius; a.g = w->pool.group;
        rn_render_label(label, sizeof label, time, w->pool.count);
        snprintf(path, sizeof path, "%s/png/side_%06llu.png", r->dir, (unsigned long long)step);
        if (rn_render(&r->render, &a, RN_VIEW_SIDE | (s->substratum ? 0 : RN_VIEW_FREE), s->lx, s->ly, s->lz, (int)s->png_width, label, path) < 0) goto fail;
        snprintf(path, sizeof path, "%s/png/top_%06llu.png", r->dir, (unsigned long long)step);
        if (rn_render(&r->render, &a, RN_VIEW_TOP | (s->substratum ? 0 : RN_VIEW_FREE), s->lx, s->ly, s->lz, (int)s->png_width, label, path) < 0) goto fail;
    }
    r->last_snapshot = step;
    return 0;
fail:
    fprintf(stderr, "%serror: cannot write %s: %s\n", r->tag, path, strerror(errno));
    return -1;
}

/* ---- progress ---------------------------------------------------------- */

static void rn_fmt_secs(char *buf, size_t n, double s)
{
    if (!(s >= 0) || s > 1e7) { snprintf(buf, n, "--:--"); return; }
    if (s >= 3600) snprintf(buf, n, "%d:%02d:%02d", (int)(s / 3600), (int)(s / 60) % 60, (int)s % 60);
    else snprintf(buf, n, "%d:%02d", (int)(s / 60), (int)s % 60);
}

static void rn_progress(rn_run *r, uint64_t step, double time, int last)
{
    const rn_scene *s = r->sc;
    double vf = ibm_world_volume_fraction(r->w), f = 0, el = rn_now() - r->wall0;
    char eta[32], ela[32];
    if (r->quiet) return;
    if (s->stop_time > 0 && time / s->stop_time > f) f = time / s->stop_time;
    if (s->stop_vf > 0 && vf / s->stop_vf > f) f = vf / s->stop_vf;
    if (s->max_steps > 0 && (double)step / (double)s->max_steps > f) f = (double)step / (double)s->max_steps;
    if (s->flow_duration > 0 && r->flow_on && (time - r->flow_t0) / s->flow_duration > f) f = (time - r->flow_t0) / s->flow_duration;
    if (f > 1) f = 1;
    rn_fmt_secs(eta, sizeof eta, f > 0 ? el * (1 - f) / f : -1);
    rn_fmt_secs(ela, sizeof ela, el);
    if (r->tty) {
        char bar[31];
        int k, full = (int)(f * 30);
        for (k = 0; k < 30; k++) bar[k] = k < full ? '#' : '.';
        bar[30] = '\0';
        fprintf(stderr, "\r%s[%s] %5.1f%%  t %6.2f d  %8zu agents  volume %5.2f%%  ETA %s ", r->tag, bar, 100 * f,
                time / 86400.0, r->w->pool.count, 100 * vf, last ? ela : eta);
        if (last) fputc('\n', stderr);
    } else if ((last && step != r->last_progress) || (!last && step % (uint64_t)s->progress_every == 0)) {
        r->last_progress = step;
        fprintf(stderr, "%sstep %llu  t %.2f d  %zu agents  volume %.2f%%  wall %s  ETA %s\n", r->tag,
                (unsigned long long)step, time / 86400.0, r->w->pool.count, 100 * vf, ela, last ? "0:00" : eta);
    }
}

/* ---- the output phase -------------------------------------------------- */

static ibm_result rn_output_phase(ibm_world *w, void *user)
{
    rn_run *r = (rn_run *)user;
    uint64_t step = w->step + 1;              /* the scheduler advances after the phases */
    double time = w->time + w->bio.dt;
    ibm_result verdict = IBM_OK;
    if (rn_flow_check(r, time) < 0) return IBM_ERR_INVALID;
    if (r->flocs.on && (verdict = rn_flocs_update(&r->flocs, r->dem, w, step, time)) != IBM_OK) return verdict;
    rn_stats_row(r, step, time);
    if (step % (uint64_t)r->sc->every == 0 && rn_snapshot(r, step, time) < 0) { r->failed = 1; return IBM_ERR_IO; }
    rn_progress(r, step, time, 0);
    if (r->sc->flow_duration > 0 && r->flow_on && time - r->flow_t0 >= r->sc->flow_duration - 1e-6 * w->bio.dt) {
        verdict = IBM_STOP;
        r->stop_why = "flow duration reached";
    }
    if (r->sc->stop_height > 0 && r->max_height >= r->sc->stop_height) {   /* the height of this step's row */
        verdict = IBM_STOP;
        r->stop_why = "stop_height reached";
    }
    return verdict;
}

/* ---- a whole run --------------------------------------------------------- */

static const char *rn_stop_name(ibm_stop_reason why)
{
    switch (why) {
    case IBM_STOPPED_TIME: return "stop_time reached";
    case IBM_STOPPED_VOLUME: return "stop_volume_fraction reached";
    case IBM_STOPPED_AGENTS: return "agent limit reached";
    case IBM_STOPPED_STEPS: return "max_steps reached";
    case IBM_STOPPED_PHASE: return "flow duration reached";
    case IBM_STOPPED_ERROR: return "error";
    }
    return "?";
}

static int rn_write_resolved(const char *dir, const rn_scene *s, const rn_origin *o, const char *from)
{
    char path[768];
    FILE *f;
    int ok;
    snprintf(path, sizeof path, "%s/scene.resolved.ini", dir);
    f = fopen(path, "w");
    if (!f) return -1;
    if (from) {
        char abs[4096], cwd[3000];
        const char *src = from;   /* absolute, so that the comment holds wherever the run is repeated from */
        if (from[0] != '/' && getcwd(cwd, sizeof cwd)) { snprintf(abs, sizeof abs, "%s/%s", cwd, from); src = abs; }
        fprintf(f, "# every key of the scene with the value used; the run started from the checkpoint of %s:\n"
                   "# `ibm run` on this file with --from %s repeats it\n", src, src);
    }
    else
        fprintf(f, "# every key of the scene with the value used; `ibm run` on this file repeats the run\n");
    rn_scene_write(f, s, o);
    ok = !ferror(f);
    if (fclose(f) != 0) ok = 0;
    return ok ? 0 : -1;
}

/* [output] flocs: on, or auto without a substratum (flocs need the mechanics' links). */
static int rn_flocs_wanted(const rn_scene *s)
{
    return s->mech_on && (s->flocs == RN_FLOCS_ON || (s->flocs == RN_FLOCS_AUTO && !s->substratum));
}

/* ---- checkpoints ------------------------------------------------------------ */

/* The runner's own state in a snapshot section, after the world's, the
   grid's and the dem's: what the outputs had reached (so that a resumed run
   truncates whatever was written after the checkpoint), the flow, the
   cumulative detachment counts and the .pvd entries. (Version 2: four
   output lengths, flocs.csv the fourth.) */
#define RN_CKPT_FILE "checkpoint.bin"

static ibm_result rn_run_snapshot(void *object, ibm_snapshot *s)
{
    rn_run *r = (rn_run *)object;
    uint64_t u[9];     /* every, finished, flow_on, events, agents, last snapshot, npvd, scene crc, step */
    double d[3];       /* flow_t0, detached volume, left mass */
    size_t k;
    u[0] = r->ckpt_every; u[1] = (uint64_t)r->finished; u[2] = (uint64_t)r->flow_on;
    u[3] = r->detach_events; u[4] = r->detached_agents; u[5] = r->last_snapshot;
    u[6] = (uint64_t)r->npvd; u[7] = r->scene_crc; u[8] = r->w->step;
    d[0] = r->flow_t0; d[1] = r->detached_volume; d[2] = r->left_mass;
    ibm_snap_begin_section(s, "RUNR", 2);
    if (ibm_snap_writing(s)) {
        ibm_snap_put(s, u, sizeof u);
        ibm_snap_put(s, d, sizeof d);
        ibm_snap_put(s, r->offset, sizeof r->offset);
        for (k = 0; k < r->npvd; k++) {
            ibm_snap_put(s, &r->pvd[k].time, sizeof(double));
            ibm_snap_put(s, r->pvd[k].vtp, sizeof r->pvd[k].vtp);
            ibm_snap_put(s, r->pvd[k].vti, sizeof r->pvd[k].vti);
        }
        ibm_snap_end_section(s);
        return s->err;
    }
    ibm_snap_get(s, u, sizeof u);
    ibm_snap_get(s, d, sizeof d);
    if (s->err != IBM_OK) return s->err;
    if (u[7] != r->scene_crc) {
        ibm_snap_error(s, IBM_ERR_INVALID, "the checkpoint was written for another scene.resolved.ini (it was changed since)");
        return s->err;
    }
    if (u[6] > (s->cap - s->pos) / (sizeof(double) + 128)) { ibm_snap_error(s, IBM_ERR_FORMAT, "truncated .pvd entries"); return s->err; }
    if (s->mode == IBM_SNAP_LOAD) {
        rn_pvd_entry *e = (rn_pvd_entry *)realloc(r->pvd, (size_t)(u[6] ? u[6] : 1) * sizeof *e);
        if (!e) { ibm_snap_error(s, IBM_ERR_NO_MEMORY, "no memory for the .pvd entries"); return s->err; }
        r->pvd = e;
        r->cappvd = (size_t)(u[6] ? u[6] : 1);
        r->ckpt_every = u[0]; r->finished = (int)u[1]; r->flow_on = (int)u[2];
        r->detach_events = u[3]; r->detached_agents = u[4]; r->last_snapshot = u[5];
        r->npvd = (size_t)u[6];
        r->flow_t0 = d[0]; r->detached_volume = d[1]; r->left_mass = d[2];
        ibm_snap_get(s, r->offset, sizeof r->offset);
        for (k = 0; k < r->npvd; k++) {
            ibm_snap_get(s, &r->pvd[k].time, sizeof(double));
            ibm_snap_get(s, r->pvd[k].vtp, sizeof r->pvd[k].vtp);
            ibm_snap_get(s, r->pvd[k].vti, sizeof r->pvd[k].vti);
            r->pvd[k].vtp[sizeof r->pvd[k].vtp - 1] = '\0';
            r->pvd[k].vti[sizeof r->pvd[k].vti - 1] = '\0';
        }
    } else {
        uint64_t off[RN_NOUT];
        ibm_snap_get(s, off, sizeof off);
        for (k = 0; k < (size_t)u[6]; k++) {
            rn_pvd_entry e;
            ibm_snap_get(s, &e.time, sizeof(double));
            ibm_snap_get(s, e.vtp, sizeof e.vtp);
            ibm_snap_get(s, e.vti, sizeof e.vti);
        }
    }
    ibm_snap_end_section(s);
    return s->err;
}

/* The modules of the run in snapshot order. */
static int rn_snap_modules(rn_run *r, ibm_snap_fn *fns, void **objs)
{
    int n = 0;
    fns[n] = ibm_world_snapshot; objs[n++] = r->w;
    if (r->grid) { fns[n] = ibm_grid_snapshot; objs[n++] = r->grid; }
    if (r->dem) { fns[n] = ibm_dem_snapshot; objs[n++] = r->dem; }
    if (r->flocs.on) { fns[n] = rn_flocs_snapshot; objs[n++] = &r->flocs; }
    fns[n] = rn_run_snapshot; objs[n++] = r;
    return n;
}

static const char *const rn_out_names[RN_NOUT] = { "stats.csv", "detachment.csv", "agents.lammpstrj", "flocs.csv" };

/* DIR/checkpoint.bin now (between steps), after the appended outputs are on disk. */
static int rn_checkpoint(rn_run *r)
{
    ibm_snap_fn fns[5];
    void *objs[5];
    int n = rn_snap_modules(r, fns, objs), k;
    size_t bytes, written = 0;
    unsigned char *buf;
    char what[800];
    FILE *files[RN_NOUT];
    files[0] = r->stats; files[1] = r->detach; files[2] = NULL; files[3] = r->flocs.csv;
    for (k = 0; k < RN_NOUT; k++) {
        char path[768];
        long long len;
        if (files[k] && rn_sync_file(files[k]) < 0) {
            fprintf(stderr, "%serror: cannot write %s/%s: %s\n", r->tag, r->dir, rn_out_names[k], strerror(errno));
            return -1;
        }
        snprintf(path, sizeof path, "%s/%s", r->dir, rn_out_names[k]);
        if (k == 2) {   /* the dump is reopened per frame and closed: its data are in the kernel already */
            int fd = open(path, O_RDONLY);
            if (fd >= 0) { if (fsync(fd) != 0 && errno != EINVAL) { close(fd); return -1; } close(fd); }
        }
        len = rn_file_size(path);
        r->offset[k] = len > 0 ? (uint64_t)len : 0;
    }
    bytes = ibm_snapshot_size(fns, objs, n);
    buf = (unsigned char *)malloc(bytes);
    if (!buf) { fprintf(stderr, "%serror: no memory for a checkpoint of %zu bytes\n", r->tag, bytes); return -1; }
    if (ibm_snapshot_save(fns, objs, n, buf, bytes, &written, &r->w->log) != IBM_OK) { free(buf); return -1; }
    if (rn_write_atomic(r->dir, RN_CKPT_FILE, buf, written, what) < 0) {
        fprintf(stderr, "%serror: cannot write the checkpoint %s: %s\n", r->tag, what, strerror(errno));
        free(buf);
        return -1;
    }
    free(buf);
    return 0;
}

/* ---- a whole run --------------------------------------------------------- */

/* The world, its phases and modules from the scene (no files). 0 or -1. */
/* The world, the grid and the mechanics of the scene, inoculated: 0, -1 if a
   module refused the scene (its message is printed), -2 if memory ran out. */
static int rn_build(rn_run *R)
{
    const rn_scene *s = R->sc;
    ibm_world_desc d = rn_world_desc(s);
    ibm_result r;
    int k;
    d.logger.fn = rn_logger;
    d.logger.user = R;
    d.clock = rn_clock;
    r = ibm_world_create(&d, &R->w);
    if (r != IBM_OK) return r == IBM_ERR_NO_MEMORY ? -2 : -1;
    R->n_solutes = R->w->kin.n_solutes;
    for (k = 0; k < R->n_solutes && k < RN_NSOL; k++) R->bulk[k] = s->bulk[k];
    R->field_buf = (double *)malloc(sizeof(double) * (size_t)(s->nx * s->ny * s->nz) * (size_t)R->w->kin.n_groups);
    if (!R->field_buf) {
        fprintf(stderr, "%serror: no memory for the output's field buffer (%lld voxels)\n", R->tag, s->nx * s->ny * s->nz);
        return -2;
    }
    if (rn_inoculate(s, R->w) != IBM_OK) return -1;
    if (ibm_world_add_phase(R->w, "biology", ibm_bio_phase, NULL, 1, 0) != IBM_OK) return -1;
    {
        int b = rn_setup_chemistry(R);
        if (b == 0) b = rn_setup_mechanics(R);
        if (b < 0) return b;
    }
    if (rn_flocs_wanted(s)) {
        ibm_real period[3] = { 0, 0, 0 };
        if (s->boundary_x == RN_PERIODIC) period[0] = s->lx;
        period[1] = s->ly;
        if (rn_flocs_init(&R->flocs, (size_t)s->capacity, period) < 0) {
            fprintf(stderr, "%serror: no memory for the floc tracking of %lld agents\n", R->tag, s->capacity);
            return -2;
        }
    }
    if (ibm_world_add_phase(R->w, "output", rn_output_phase, R, 1, 30) != IBM_OK) return -1;
    return 0;
}

static void rn_free(rn_run *R)
{
    if (R->stats) fclose(R->stats);
    if (R->detach) fclose(R->detach);
    rn_flocs_free(&R->flocs);
    free(R->pvd);
    free(R->field_buf);
    rn_render_buf_free(&R->render);
    if (R->dem) ibm_dem_destroy(R->dem);
    if (R->grid) ibm_grid_destroy(R->grid);
    if (R->w) ibm_world_destroy(R->w);
}

/* The exit code of a failed rn_build: 2 when a module refused the scene (bad
   input), 1 when memory ran out (the scene is valid; the machine is short). */
static int rn_build_exit(int b) { return b == -2 ? 1 : 2; }

/* The scene built (every module's checks of its parameters, every
   allocation) and freed, writing nothing: run and check do it first, so that
   what a module refuses is refused before anything is written. Returns 0 or
   the exit code. */
static int rn_try_build(const rn_scene *s, const rn_origin *o)
{
    rn_run R;
    int b;
    memset(&R, 0, sizeof R);
    R.sc = s; R.org = o; R.quiet = 1; R.tag = "ibm: ";
    b = rn_build(&R);
    rn_free(&R);
    return b < 0 ? rn_build_exit(b) : 0;
}

/* CRC-32 of DIR/scene.resolved.ini: ties a checkpoint to its scene. */
static int rn_scene_crc(const char *dir, uint32_t *crc)
{
    char path[768], *doc;
    size_t len;
    snprintf(path, sizeof path, "%s/scene.resolved.ini", dir);
    doc = rn_slurp(path, &len);
    if (!doc) return -1;
    *crc = ibm_crc32(0, doc, len);
    free(doc);
    return 0;
}

/* Steps to the end (in pieces of ckpt_every steps, a checkpoint after each),
   the last snapshot, the final checkpoint. Returns the exit code: 0 or 1. */
static int rn_steps(rn_run *R)
{
    const rn_scene *s = R->sc;
    ibm_stop stop;
    ibm_stop_reason why = IBM_STOPPED_ERROR;
    ibm_result res = IBM_OK;
    memset(&stop, 0, sizeof stop);
    stop.time = s->stop_time;
    stop.volume_fraction = s->stop_vf;
    R->wall0 = rn_now();
    for (;;) {
        uint64_t max = (uint64_t)s->max_steps, K = R->ckpt_every;
        if (max && R->w->step >= max) { why = IBM_STOPPED_STEPS; break; }
        stop.steps = max ? max - R->w->step : 0;                 /* [run] max_steps counts from step 0 */
        if (K && (stop.steps == 0 || K - R->w->step % K < stop.steps)) stop.steps = K - R->w->step % K;
        res = ibm_run(R->w, &stop, &why);
        if (res != IBM_OK || R->failed) break;
        if (why != IBM_STOPPED_STEPS || (max && R->w->step >= max)) break;
        if (K && R->w->step % K == 0 && rn_checkpoint(R) < 0) return 1;
    }
    if (res == IBM_OK && !R->failed && R->w->step != R->last_snapshot && rn_snapshot(R, R->w->step, R->w->time) < 0) return 1;
    rn_progress(R, R->w->step, R->w->time, 1);
    if (res != IBM_OK || R->failed) {
        fprintf(stderr, "%serror: the run failed at step %llu (t = %g s): %s\n", R->tag, (unsigned long long)R->w->step,
                R->w->time, ibm_result_string(res));
        if (res == IBM_ERR_POOL_FULL)
            fprintf(stderr, "%s  the pool holds [run] capacity = %lld agents: raise it, e.g. --set run.capacity=%lld\n",
                    R->tag, s->capacity, 2 * s->capacity);
        return 1;
    }
    R->finished = 1;
    if (R->ckpt_every && rn_checkpoint(R) < 0) return 1;
    if (R->warnings_dropped)
        fprintf(stderr, "%s%d more warnings were not shown\n", R->tag, R->warnings_dropped);
    if (!R->quiet) {
        double wall = rn_now() - R->wall0;
        fprintf(stderr, "%sstopped after %llu steps (%.2f d): %s; wall %.2f s (biology %.2f, chemistry %.2f, mechanics %.2f, output %.2f)\n",
                R->tag, (unsigned long long)R->w->step, R->w->time / 86400.0,
                why == IBM_STOPPED_PHASE && R->stop_why ? R->stop_why : rn_stop_name(why), wall,
                rn_phase_seconds(R, "biology"), rn_phase_seconds(R, "chemistry"), rn_phase_seconds(R, "mechanics"),
                rn_phase_seconds(R, "output"));
    }
    return 0;
}

/* ---- loading a run's state (resume, --from) --------------------------------- */

/* 0 if dir holds a run (its scene.resolved.ini), else -1 after an error
   message: "LEAD holds replicates: HINT" or "LEAD is not the output
   directory of a run". */
static int rn_check_run_dir(const char *dir, const char *lead, const char *hint)
{
    char path[768], rep[768];
    snprintf(path, sizeof path, "%s/scene.resolved.ini", dir);
    if (rn_file_size(path) >= 0) return 0;
    snprintf(rep, sizeof rep, "%s/rep-1/scene.resolved.ini", dir);
    if (rn_file_size(rep) >= 0) fprintf(stderr, "ibm: error: %s holds replicates: %s\n", lead, hint);
    else fprintf(stderr, "ibm: error: %s is not the output directory of a run (no %s)\n", lead, path);
    return -1;
}

/* The checkpoint buf into the built run R, checked finite; -1 after an
   error message "LEAD is not valid ..." or "LEAD holds a value ...". */
static int rn_load_state(rn_run *R, char *buf, size_t len, const char *lead)
{
    ibm_snap_fn fns[5];
    void *objs[5];
    ibm_logger log;
    int n = rn_snap_modules(R, fns, objs);
    log.fn = rn_logger;
    log.user = R;
    if (ibm_snapshot_load(fns, objs, n, buf, len, &log) != IBM_OK) {
        fprintf(stderr, "ibm: error: %s is not valid for this build and scene (see above)\n", lead);
        return -1;
    }
    if (ibm_world_check_finite(R->w) != IBM_OK || (R->grid && ibm_grid_check_finite(R->grid) != IBM_OK)) {
        fprintf(stderr, "ibm: error: %s holds a value that is not finite (see above)\n", lead);
        return -1;
    }
    return 0;
}

/* ---- a run from another run's checkpoint (ibm run SCENE --from SRC) ----------
   The state (agents, fields, the mechanics' counters, the random stream,
   whether the flow has started) comes from SRC/checkpoint.bin, and was made
   with SRC's scene. So the scene must equal SRC/scene.resolved.ini in every
   key but those a continuation may change: [flow], [output] and the [run]
   stop keys (stop_time, stop_volume_fraction, max_steps, stop_height). One grown biofilm can then be
   sheared at several rates (Figs. 10-13), and each branch has the bits of a
   run of its own scene from step 0 (tests/test_resume.c, test_fork). A flow
   that had started in SRC stays on, with this scene's [flow] keys. */
static int rn_fork_may_differ(const rn_key *k)
{
    return !strcmp(k->section, "flow") || !strcmp(k->section, "output") ||
           (!strcmp(k->section, "run") &&
            (!strcmp(k->name, "stop_time") || !strcmp(k->name, "stop_volume_fraction") || !strcmp(k->name, "max_steps") ||
             !strcmp(k->name, "stop_height")));
}

/* SRC's checkpoint (malloc'd, *len bytes) and the CRC of its scene, after
   checking that s may continue it; NULL after an error message (bad input:
   nothing has been written anywhere). */
static char *rn_fork_source(const char *src, const rn_scene *s, const rn_origin *o, size_t *len, uint32_t *crc)
{
    rn_scene ss;
    rn_origin so;
    char path[768], ckpt[768], lead[800], hint[800], *buf;
    int i, bad = 0;
    snprintf(lead, sizeof lead, "--from %s", src);
    snprintf(hint, sizeof hint, "start from one of them (--from %s/rep-K)", src);
    if (rn_check_run_dir(src, lead, hint) < 0) return NULL;
    snprintf(path, sizeof path, "%s/scene.resolved.ini", src);
    rn_scene_defaults(&ss, &so);
    if (rn_parse_file(path, &ss, &so) < 0 || rn_scene_validate(&ss, &so, path) < 0) {
        fprintf(stderr, "ibm: error: --from %s: its scene %s is not valid (see above)\n", src, path);
        return NULL;
    }
    for (i = 0; i < RN_NKEYS; i++) {
        char a[64], b[64], where[300];
        if (rn_fork_may_differ(&rn_keys[i])) continue;
        rn_fmt_value(&rn_keys[i], &ss, a, sizeof a);
        rn_fmt_value(&rn_keys[i], s, b, sizeof b);
        if (!strcmp(a, b)) continue;
        if (o->line[i] > 0) snprintf(where, sizeof where, "%s:%d", o->src[i], o->line[i]);
        else snprintf(where, sizeof where, "the default");
        fprintf(stderr, "ibm: error: %s.%s = %s (%s) differs from %s in %s: a run from another run's checkpoint may "
                        "change only [flow], [output] and the [run] stop keys (stop_time, stop_volume_fraction, max_steps, stop_height)\n",
                rn_keys[i].section, rn_keys[i].name, b, where, a, path);
        bad = 1;
    }
    if (bad) return NULL;
    if (rn_scene_crc(src, crc) < 0) {
        fprintf(stderr, "ibm: error: --from %s: cannot read %s\n", src, path);
        return NULL;
    }
    snprintf(ckpt, sizeof ckpt, "%s/%s", src, RN_CKPT_FILE);
    buf = rn_slurp(ckpt, len);
    if (!buf) fprintf(stderr, "ibm: error: --from %s: no checkpoint to start from (%s); a run writes one with --checkpoint-every K\n", src, ckpt);
    return buf;
}

/* Loads SRC's checkpoint into the built run R (R->scene_crc is SRC's) and
   makes it the start of a new run: its own checkpoint period, not finished,
   no .pvd entries (they name SRC's files), the flow's parameters if the flow
   is on. Returns 0, or -1 after an error message (nothing written). */
static int rn_fork_load(rn_run *R, const char *src, char *buf, size_t len)
{
    uint64_t every = R->ckpt_every;
    char lead[800];
    snprintf(lead, sizeof lead, "--from %s: its checkpoint", src);
    if (rn_load_state(R, buf, len, lead) < 0) return -1;
    R->ckpt_every = every;
    R->finished = 0;
    R->npvd = 0;
    /* the first row's solver columns: the last solve of the fields loaded
       (its reports come with them), not the build's solve of the inoculum */
    if (R->grid) rn_solver_columns(R, R->grid->last);
    return R->flow_on ? rn_set_flow_params(R) : 0;   /* this scene's flow, as rn_flow_check sets it */
}

/* Whether name is prefix, then one or more digits, then ext: a frame file's
   name as rn_snapshot writes it (agents_000012.vtp). */
static int rn_is_frame(const char *name, const char *prefix, const char *ext)
{
    size_t lp = strlen(prefix), d = 0;
    if (strncmp(name, prefix, lp) != 0) return 0;
    name += lp;
    while (name[d] >= '0' && name[d] <= '9') d++;
    return d > 0 && strcmp(name + d, ext) == 0;
}

/* Removes from sub (dir or dir/png) the files whose names match one of the
   frame patterns; -1 with errno set if one cannot be removed. */
static int rn_clear_frames_in(const char *sub, const char *const *prefix, const char *const *ext, int np)
{
    DIR *d = opendir(sub);
    struct dirent *de;
    char path[1024];
    int k, rc = 0;
    if (!d) return errno == ENOENT ? 0 : -1;
    while ((de = readdir(d)) != NULL) {
        for (k = 0; k < np; k++) {
            if (!rn_is_frame(de->d_name, prefix[k], ext[k])) continue;
            snprintf(path, sizeof path, "%s/%s", sub, de->d_name);
            if (unlink(path) != 0 && errno != ENOENT) rc = -1;
            break;
        }
    }
    closedir(d);
    return rc;
}

/* An earlier run's output in dir, before a new run writes its own: its
   frames (agents_N.vtp, fields_N.vti, png/side_N.png, png/top_N.png) and the
   outputs this run may not write (run.pvd, agents.lammpstrj, flocs.csv), so
   that every output file in dir is this run's. Other files are left alone. */
static int rn_clear_old_outputs(const char *dir)
{
    static const char *const fp[2] = { "agents_", "fields_" }, *const fe[2] = { ".vtp", ".vti" };
    static const char *const pp[2] = { "side_", "top_" }, *const pe[2] = { ".png", ".png" };
    static const char *const single[3] = { "run.pvd", "agents.lammpstrj", "flocs.csv" };
    char path[1024];
    int k;
    if (rn_clear_frames_in(dir, fp, fe, 2) < 0) return -1;
    snprintf(path, sizeof path, "%s/png", dir);
    if (rn_clear_frames_in(path, pp, pe, 2) < 0) return -1;
    for (k = 0; k < 3; k++) {
        snprintf(path, sizeof path, "%s/%s", dir, single[k]);
        if (unlink(path) != 0 && errno != ENOENT) return -1;
    }
    return 0;
}

/* Runs the scene into dir, a checkpoint every ckpt_every steps (0: none).
   Returns the exit code: 0 done, 1 failed, 2 bad input (the directory
   cannot be written). */
static int rn_run_scene(const rn_scene *s, const rn_origin *o, const char *dir, int quiet, const char *tag,
                        uint64_t ckpt_every, const char *from)
{
    rn_run R;
    char path[768];
    int rc = 1;
    uint64_t step0 = 0;
    double t0 = 0;
    memset(&R, 0, sizeof R);
    R.sc = s; R.org = o; R.quiet = quiet; R.tag = tag ? tag : "";
    R.ckpt_every = ckpt_every;
    /* replicates share stderr: one line per N steps each, never a bar */
    R.tty = isatty(2) && !strstr(R.tag, "rep-");
    snprintf(R.dir, sizeof R.dir, "%s", dir);
    if (from) {
        /* the whole source is checked and loaded before anything is written */
        size_t len;
        char *buf;
        struct stat a, b;
        if (stat(from, &a) == 0 && stat(dir, &b) == 0 && a.st_dev == b.st_dev && a.st_ino == b.st_ino) {
            fprintf(stderr, "%serror: --from %s is the output directory %s: the run would overwrite the state it starts from\n",
                    R.tag, from, dir);
            return 2;
        }
        buf = rn_fork_source(from, s, o, &len, &R.scene_crc);
        if (!buf) return 2;
        {
            const int built = rn_build(&R);
            if (built < 0) { free(buf); rn_free(&R); return rn_build_exit(built); }
        }
        rc = rn_fork_load(&R, from, buf, len);
        free(buf);
        if (rc < 0) { rn_free(&R); return 2; }
        rc = 1;
        step0 = R.w->step;
        t0 = R.w->time;
    }
    if (!from) {
        /* built before anything is written: a module's refusal writes nothing */
        const int built = rn_build(&R);
        if (built < 0) { rn_free(&R); return rn_build_exit(built); }
    }
    /* DIR and DIR/png in one call, so that a failure removes what it made */
    if (s->png) snprintf(path, sizeof path, "%s/png", dir); else snprintf(path, sizeof path, "%s", dir);
    if (rn_mkdirs(path) < 0 || access(dir, W_OK) != 0) {
        fprintf(stderr, "%serror: cannot create or write the output directory %s (at %s): %s\n", R.tag, dir, path, strerror(errno));
        rn_free(&R);
        return 2;
    }
    if (rn_write_resolved(dir, s, o, from) < 0 || rn_scene_crc(dir, &R.scene_crc) < 0) {
        fprintf(stderr, "%serror: cannot write %s/scene.resolved.ini: %s\n", R.tag, dir, strerror(errno));
        rn_free(&R);
        return 2;
    }
    /* a checkpoint of an earlier run in this directory would resume that run over this one's files */
    snprintf(path, sizeof path, "%s/%s", dir, RN_CKPT_FILE);
    if (unlink(path) != 0 && errno != ENOENT) {
        fprintf(stderr, "%serror: cannot remove the old %s: %s\n", R.tag, path, strerror(errno));
        rn_free(&R);
        return 2;
    }
    /* and an earlier run's frames, which would otherwise lie among this run's */
    if (rn_clear_old_outputs(dir) < 0) {
        fprintf(stderr, "%serror: cannot remove an earlier run's output files in %s: %s\n", R.tag, dir, strerror(errno));
        rn_free(&R);
        return 2;
    }
    if (from && !quiet)
        fprintf(stderr, "%sstarting from %s at step %llu (t = %.2f d)\n", R.tag, from, (unsigned long long)step0, t0 / 86400.0);
    snprintf(path, sizeof path, "%s/stats.csv", dir);
    R.stats = fopen(path, "w");
    snprintf(path, sizeof path, "%s/detachment.csv", dir);
    R.detach = fopen(path, "w");
    if (!R.stats || !R.detach) { fprintf(stderr, "%serror: cannot write in %s\n", R.tag, dir); goto done; }
    fprintf(R.detach, "time,step,agents,volume,biomass,id,last_link\n");
    fflush(R.detach);
    if (s->dump) {   /* the dump is appended per frame: start it empty */
        FILE *f;
        snprintf(path, sizeof path, "%s/agents.lammpstrj", dir);
        f = fopen(path, "w");
        if (!f) goto done;
        fclose(f);
    }
    /* a flow from t = 0 acts in the first step (from SRC: as if checked at the end of its last step) */
    if (rn_flow_check(&R, t0) < 0) goto done;
    if (R.flocs.on) {
        if (rn_flocs_open(&R.flocs, dir, 0) < 0) { fprintf(stderr, "%serror: cannot write %s/flocs.csv\n", R.tag, dir); goto done; }
        if (!from && rn_flocs_update(&R.flocs, R.dem, R.w, 0, 0) != IBM_OK) goto done;
    }
    rn_stats_header(&R);
    rn_stats_row(&R, step0, t0);   /* the state the run starts from, before any phase of this run */
    if (rn_snapshot(&R, step0, t0) < 0) goto done;
    if (R.ckpt_every && rn_checkpoint(&R) < 0) goto done;   /* from here on every kill can be resumed */
    rc = rn_steps(&R);
done:
    rn_free(&R);
    return rc;
}

/* Continues the run in dir from dir/checkpoint.bin: the scene from
   dir/scene.resolved.ini, every output cut back to its length at the
   checkpoint, then the steps as rn_run_scene. ckpt_every 0: the period of
   the checkpoint. Returns the exit code; 2 for a directory or checkpoint
   that cannot be resumed, which changes nothing. */
static int rn_resume_scene(const char *dir, int quiet, uint64_t ckpt_every)
{
    rn_run R;
    rn_scene s;
    rn_origin o;
    char path[768], ckpt[768], lead[1700], *buf;
    size_t len;
    int k, rc = 2;
    memset(&R, 0, sizeof R);
    R.sc = &s; R.org = &o; R.quiet = quiet; R.tag = "ibm: ";
    R.tty = isatty(2);
    snprintf(R.dir, sizeof R.dir, "%s", dir);
    snprintf(lead, sizeof lead, "resume each of them (%s resume %s/rep-K)", rn_prog, dir);
    if (rn_check_run_dir(dir, dir, lead) < 0) return 2;
    snprintf(path, sizeof path, "%s/scene.resolved.ini", dir);
    snprintf(ckpt, sizeof ckpt, "%s/%s", dir, RN_CKPT_FILE);
    buf = rn_slurp(ckpt, &len);
    if (!buf) {
        fprintf(stderr, "ibm: error: %s: no checkpoint to resume from (%s); a run writes one with --checkpoint-every K\n", dir, ckpt);
        return 2;
    }
    rn_scene_defaults(&s, &o);
    if (rn_parse_file(path, &s, &o) < 0 || rn_scene_validate(&s, &o, path) < 0 || rn_scene_check_mechanics(&s, &o) < 0 ||
        rn_scene_crc(dir, &R.scene_crc) < 0) {
        free(buf);
        return 2;
    }
    R.ckpt_every = 0;
    if (rn_build(&R) < 0) { rc = 1; goto done; }
    snprintf(lead, sizeof lead, "%s cannot be resumed: the checkpoint %s", dir, ckpt);
    if (rn_load_state(&R, buf, len, lead) < 0) goto done;
    if (R.finished) {
        if (!quiet) fprintf(stderr, "ibm: %s: the run finished at step %llu; nothing to resume\n", dir, (unsigned long long)R.w->step);
        rc = 0;
        goto done;
    }
    if (ckpt_every) R.ckpt_every = ckpt_every;
    /* every output must hold at least what the checkpoint counted, before any is cut */
    for (k = 0; k < RN_NOUT; k++) {
        long long have;
        if ((k == 2 && !s.dump) || (k == 3 && !R.flocs.on)) continue;
        snprintf(path, sizeof path, "%s/%s", dir, rn_out_names[k]);
        have = rn_file_size(path);
        if (have < (long long)R.offset[k]) {
            fprintf(stderr, "ibm: error: %s cannot be resumed: %s has %lld bytes, the checkpoint counted %llu (the outputs were changed)\n",
                    dir, path, have, (unsigned long long)R.offset[k]);
            goto done;
        }
    }
    rc = 1;
    for (k = 0; k < RN_NOUT; k++) {
        if ((k == 2 && !s.dump) || (k == 3 && !R.flocs.on)) continue;
        snprintf(path, sizeof path, "%s/%s", dir, rn_out_names[k]);
        if (truncate(path, (off_t)R.offset[k]) != 0) {
            fprintf(stderr, "ibm: error: cannot cut %s back to %llu bytes: %s\n", path, (unsigned long long)R.offset[k], strerror(errno));
            goto done;
        }
    }
    if (s.vtk) {
        snprintf(path, sizeof path, "%s/run.pvd", dir);
        if (rn_write_pvd(path, R.pvd, R.npvd) < 0) { fprintf(stderr, "ibm: error: cannot write %s\n", path); goto done; }
    }
    snprintf(path, sizeof path, "%s/stats.csv", dir);
    R.stats = fopen(path, "a");
    snprintf(path, sizeof path, "%s/detachment.csv", dir);
    R.detach = fopen(path, "a");
    if (!R.stats || !R.detach || (R.flocs.on && rn_flocs_open(&R.flocs, dir, 1) < 0)) {
        fprintf(stderr, "ibm: error: cannot write in %s\n", dir);
        goto done;
    }
    if (R.flow_on && rn_set_flow_params(&R) < 0) goto done;   /* the flow's parameters, as rn_flow_check set them */
    R.last_progress = R.w->step;
    if (!quiet) fprintf(stderr, "ibm: resuming %s at step %llu (t = %.2f d)\n", dir, (unsigned long long)R.w->step, R.w->time / 86400.0);
    rc = rn_steps(&R);
done:
    free(buf);
    rn_free(&R);
    return rc;
}

#endif /* RN_SCENE_H */
