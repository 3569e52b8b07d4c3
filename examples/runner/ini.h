/* runner/ini.h - the scene file: one key table, a strict INI parser, the
   resolved scene and the Markdown key reference.

   Everything about a key (section, name, type, default, allowed range, unit,
   meaning, where it lives in rn_scene) is in rn_keys[] below, once. The parser,
   `ibm check`, scene.resolved.ini and docs/scenes.md (`ibm keys` prints its
   table; a test compares the two) all read it, so they cannot drift apart.

   Errors name FILE:LINE, the key, the value and what is allowed; the first
   error stops the parse. Part of examples/ibm.c (one translation unit). */
#ifndef RN_INI_H
#define RN_INI_H

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <stddef.h>
#include <stdarg.h>
#include <errno.h>
#include <math.h>
#include <ctype.h>

/* The runner's functions are static (one translation unit); tests that read
   the key table include this file without using every function. */
#if defined(__GNUC__) || defined(__clang__)
#define RN_API static __attribute__((unused))
#else
#define RN_API static
#endif

#define RN_NSOL 5                 /* solutes of the nitrifier preset: S O2 NH4 NO2 NO3 */

enum { RN_REAL, RN_INT, RN_BOOL, RN_ENUM };
enum { RN_LO_OPEN = 1, RN_HI_OPEN = 2 };

/* enum values, in the order of their choice strings */
enum { RN_PERIODIC = 0, RN_OPEN = 1 };
enum { RN_GRID_SOLVE = 0, RN_GRID_BULK = 1 };
enum { RN_SUPPLY_TOP = 0, RN_SUPPLY_BOTTOM = 1, RN_SUPPLY_ALL = 2 };
enum { RN_KIN_TABLE1 = 0, RN_KIN_NITRIFIER = 1 };
enum { RN_LAYOUT_EVEN = 0, RN_LAYOUT_RANDOM = 1, RN_LAYOUT_CENTER = 2, RN_LAYOUT_CLUSTER = 3 };
enum { RN_CONTACT_HOOKE = 0, RN_CONTACT_HERTZ = 1 };
enum { RN_OVERDAMPED = 0, RN_VERLET = 1 };
enum { RN_RELAX_FIRE = 0, RN_RELAX_DYNAMICS = 1, RN_RELAX_DESCENT = 2 };
enum { RN_SOLVER_MULTIGRID = 0, RN_SOLVER_SOR = 1, RN_SOLVER_JACOBI = 2, RN_SOLVER_EXPLICIT = 3 };
enum { RN_COUPLING_VOXEL = 0, RN_COUPLING_CIC = 1 };
enum { RN_FLOCS_AUTO = 0, RN_FLOCS_ON = 1, RN_FLOCS_OFF = 2 };

typedef struct rn_scene {
    /* [domain] */
    double lx, ly, lz;
    int boundary_x, substratum;
    /* [grid] */
    long long nx, ny, nz;
    int grid_mode, supply, grid_solver, grid_cic;
    double grid_tol;
    long long grid_max_iter;
    double diff_ratio;
    /* [solutes] */
    int kinetics;
    double bulk[RN_NSOL], diff[RN_NSOL];
    /* [groups] */
    double mu_max, ks, yield, eps_yield, decay, eps_decay, inert_decay;
    double density, eps_density, div_d, death_d, removal_d, eps_ratio;
    /* [inoculum] */
    long long n_het, n_aob, n_nob;
    int layout;
    double inoc_d;
    /* [mechanics] */
    int mech_on, contact, mech_integrator, mech_relax, mech_keep_list, mech_adaptive;
    double od_safety;
    double kn, gamma_n, k_eps, mech_dt, pressure_tol;
    long long mech_max_steps, mech_check_every, mech_stages;
    /* [flow] */
    double shear, viscosity, flow_start, flow_start_height, flow_duration, rest_height, flow_mech_time;
    int advection, flow_qs;
    double qs_force_tol, anchor_height, flow_implicit_dt, flow_capped_dt, flow_capped_disp;
    /* [run] */
    long long seed;
    double dt;
    int integrator;
    double stop_time, stop_vf, stop_height;
    long long max_steps, capacity;
    /* [output] */
    long long every, png_width, progress_every;
    int vtk, dump, png, flocs;
} rn_scene;

typedef struct rn_key {
    const char *section, *name;
    int type;
    double def;               /* RN_REAL, RN_INT, RN_BOOL: the default; RN_ENUM: the index */
    int required;             /* no default: the scene must set it */
    double lo, hi;            /* allowed range (RN_REAL, RN_INT) */
    int open;                 /* RN_LO_OPEN | RN_HI_OPEN */
    const char *choices;      /* RN_ENUM: "a|b|c" */
    const char *unit, *doc;
    size_t off;
} rn_key;

#define RN_OFF(f) offsetof(rn_scene, f)
#define RN_R(sec, nm, def, lo, hi, open, unit, f, doc) { sec, nm, RN_REAL, def, 0, lo, hi, open, NULL, unit, doc, RN_OFF(f) }
#define RN_RREQ(sec, nm, lo, hi, open, unit, f, doc) { sec, nm, RN_REAL, 0, 1, lo, hi, open, NULL, unit, doc, RN_OFF(f) }
#define RN_I(sec, nm, def, lo, hi, f, doc) { sec, nm, RN_INT, def, 0, lo, hi, 0, NULL, "-", doc, RN_OFF(f) }
#define RN_B(sec, nm, def, f, doc) { sec, nm, RN_BOOL, def, 0, 0, 1, 0, NULL, "-", doc, RN_OFF(f) }
#define RN_E(sec, nm, def, choices, f, doc) { sec, nm, RN_ENUM, def, 0, 0, 0, 0, choices, "-", doc, RN_OFF(f) }

static const char *const rn_sections[] = {
    "domain", "grid", "solutes", "groups", "inoculum", "mechanics", "flow", "run", "output"
};
#define RN_NSECTIONS ((int)(sizeof rn_sections / sizeof rn_sections[0]))


/* THE key table. Defaults are the paper's Table 1 (Jayathilake et al. 2017). */
static const rn_key rn_keys[] = {
    RN_RREQ("domain", "lx", 0, 1e-2, RN_LO_OPEN, "m", lx, "box length in x (Table 1: 100e-6; 200e-6 for detachment)"),
    RN_RREQ("domain", "ly", 0, 1e-2, RN_LO_OPEN, "m", ly, "box length in y (Table 1: 40e-6)"),
    RN_RREQ("domain", "lz", 0, 1e-2, RN_LO_OPEN, "m", lz, "box height; the substratum (if any) is z = 0 (Table 1: 100e-6)"),
    RN_E("domain", "boundary_x", RN_PERIODIC, "periodic|open", boundary_x,
         "x faces: periodic, or open (agents carried out through x = 0 or x = lx leave the run; needs mechanics)"),
    RN_B("domain", "substratum", 1, substratum,
         "a substratum: a wall at z = 0 that agents rest and stick on; false: no walls (flocs, planktonic cells): x and y as set, z unbounded both ways"),

    RN_I("grid", "nx", 30, 1, 1024, nx, "voxels in x; voxels are cubes: lx/nx = ly/ny = lz/nz"),
    RN_I("grid", "ny", 12, 1, 1024, ny, "voxels in y"),
    RN_I("grid", "nz", 30, 1, 1024, nz, "voxels in z"),
    RN_E("grid", "mode", RN_GRID_SOLVE, "solve|bulk", grid_mode,
         "solve: solute fields at quasi-steady state after every biological step (Eq. 2); bulk: every agent senses the bulk values (no diffusion limitation)"),
    RN_E("grid", "supply", RN_SUPPLY_TOP, "top|bottom|all", supply,
         "where the bulk concentration is held: top (Dirichlet at z = lz, no flux at the substratum), bottom (Fig 7: Dirichlet at z = 0, no flux at the top) or all (Dirichlet on all six faces: the bulk around a floc)"),
    RN_E("grid", "solver", RN_SOLVER_MULTIGRID, "multigrid|sor|jacobi|explicit", grid_solver,
         "steady-state solver of ibm_grid.h (explicit: NUFEB's pseudo-time iteration, the slow baseline)"),
    RN_R("grid", "tolerance", 1e-8, 0, 1, RN_LO_OPEN | RN_HI_OPEN, "-", grid_tol,
         "a solve stops when the true residual, relative to one diffusion term at the bulk value, is below this"),
    RN_I("grid", "max_iterations", 0, 0, 10000000, grid_max_iter,
         "cap on iterations per solve (multigrid cycles or sweeps); 0: the module's default (200 cycles; 1e6 SOR sweeps; 1e7 Jacobi/explicit)"),
    RN_E("grid", "coupling", RN_COUPLING_VOXEL, "voxel|cic", grid_cic,
         "voxel: an agent's biomass goes to, and it senses, the voxel of its centre (the paper); cic: cloud-in-cell over the 8 nearest voxels"),
    RN_R("grid", "diffusivity_ratio", 0.8, 0, 1, RN_LO_OPEN, "-", diff_ratio,
         "effective diffusivity in voxels holding biomass, as a fraction of the bulk value"),

    RN_E("solutes", "kinetics", RN_KIN_TABLE1, "table1|nitrifier", kinetics,
         "table1: one solute S and HET (Table 1, the keys of [groups]); nitrifier: S O2 NH4 NO2 NO3 with HET AOB NOB (NUFEB's values)"),
    RN_R("solutes", "bulk_S", 1e-4, 0, 10, 0, "kg/m^3", bulk[0], "bulk substrate S_b (Table 1: 1e-4; nitrifier example: 3e-3)"),
    RN_R("solutes", "bulk_O2", 1e-2, 0, 10, 0, "kg/m^3", bulk[1], "bulk oxygen (kinetics = nitrifier only)"),
    RN_R("solutes", "bulk_NH4", 1e-2, 0, 10, 0, "kg/m^3", bulk[2], "bulk ammonium (kinetics = nitrifier only)"),
    RN_R("solutes", "bulk_NO2", 0, 0, 10, 0, "kg/m^3", bulk[3], "bulk nitrite (kinetics = nitrifier only)"),
    RN_R("solutes", "bulk_NO3", 0, 0, 10, 0, "kg/m^3", bulk[4], "bulk nitrate (kinetics = nitrifier only)"),
    RN_R("solutes", "diffusivity_S", 1.6e-9, 0, 1e-6, RN_LO_OPEN, "m^2/s", diff[0], "diffusivity of S in water (Table 1: 1.6e-9; nitrifier example: 1.1574e-9)"),
    RN_R("solutes", "diffusivity_O2", 2.3e-9, 0, 1e-6, RN_LO_OPEN, "m^2/s", diff[1], "diffusivity of O2"),
    RN_R("solutes", "diffusivity_NH4", 1.97e-9, 0, 1e-6, RN_LO_OPEN, "m^2/s", diff[2], "diffusivity of NH4"),
    RN_R("solutes", "diffusivity_NO2", 1.85e-9, 0, 1e-6, RN_LO_OPEN, "m^2/s", diff[3], "diffusivity of NO2"),
    RN_R("solutes", "diffusivity_NO3", 1.85e-9, 0, 1e-6, RN_LO_OPEN, "m^2/s", diff[4], "diffusivity of NO3"),

    RN_R("groups", "mu_max", 1.0 / 3600.0, 0, 1e-2, 0, "1/s", mu_max, "HET maximum specific growth rate mu_m (1 1/h; kinetics = table1 only)"),
    RN_R("groups", "ks", 3.5e-5, 0, 10, 0, "kg/m^3", ks, "HET substrate affinity Ks; 0: S does not limit (kinetics = table1 only)"),
    RN_R("groups", "yield", 0.61, 0, 1, RN_LO_OPEN, "-", yield, "HET yield Y (kinetics = table1 only)"),
    RN_R("groups", "eps_yield", 0.18, 0, 1, RN_HI_OPEN, "-", eps_yield, "EPS yield Y_EPS (kinetics = table1 only)"),
    RN_R("groups", "decay", 1.33e-2 / 3600.0, 0, 1e-3, 0, "1/s", decay, "decay b of HET, lost (1.33e-2 1/h; kinetics = table1 only)"),
    /* Table 1's one decay rate b is the bacteria's. With EPS and inert mass
       decaying at b too, the biofilm's steady state holds about delta^2 / beta
       = 1.8 % of the box as biomass (supply D S_b Y / Lz against decay b) and
       the Figs 4-6 runs never reach the paper's 15 %; so they do not decay
       unless a scene says so (docs/reproduction.md) */
    RN_R("groups", "eps_decay", 0, 0, 1e-3, 0, "1/s", eps_decay, "decay of EPS particles back to S (Table 1 gives none: 0; kinetics = table1 only)"),
    RN_R("groups", "inert_decay", 0, 0, 1e-3, 0, "1/s", inert_decay, "decay of inert agents back to S (Table 1 gives none: 0; kinetics = table1 only)"),
    RN_R("groups", "density", 150, 0, 2000, RN_LO_OPEN, "kg/m^3", density, "biomass density rho_X of HET, AOB, NOB and inert"),
    RN_R("groups", "eps_density", 30, 0, 2000, RN_LO_OPEN, "kg/m^3", eps_density, "density of EPS (shells and particles)"),
    RN_R("groups", "division_diameter", 1.36e-6, 0, 1e-4, RN_LO_OPEN, "m", div_d, "active cells divide at this diameter"),
    RN_R("groups", "death_diameter", 0.8e-6, 0, 1e-4, 0, "m", death_d, "active cells below it become inert; below division_diameter"),
    RN_R("groups", "removal_diameter", 1e-7, 0, 1e-4, 0, "m", removal_d, "agents below it are removed"),
    RN_R("groups", "eps_ratio", 1.25, 0, 10, 0, "-", eps_ratio, "HET excrete an EPS particle when shell/cell diameter reaches this; 0: never (else > 1)"),

    RN_I("inoculum", "het", 40, 0, 1000000, n_het, "HET cells inoculated at t = 0 (where: layout)"),
    RN_I("inoculum", "aob", 0, 0, 1000000, n_aob, "AOB cells (kinetics = nitrifier)"),
    RN_I("inoculum", "nob", 0, 0, 1000000, n_nob, "NOB cells (kinetics = nitrifier)"),
    RN_E("inoculum", "layout", RN_LAYOUT_EVEN, "even|random|center|cluster", layout,
         "even: a regular lattice over the substratum; random: uniform over it (from the seed); center: a row along x at the centre; cluster: touching cells on a cubic lattice around the centre (a floc's seed)"),
    RN_R("inoculum", "diameter", 1e-6, 0, 1e-5, RN_LO_OPEN, "m", inoc_d, "diameter of every inoculated cell (they rest on z = 0; without a substratum they are at mid-height, z = lz/2)"),

    RN_B("mechanics", "enabled", 1, mech_on, "relax to force equilibrium after every biological step (Eq. 3); false: agents never move"),
    RN_E("mechanics", "contact", RN_CONTACT_HOOKE, "hooke|hertz", contact, "contact law (Eq. 4)"),
    RN_R("mechanics", "kn", 1e-4, 0, 1, RN_LO_OPEN, "N/m", kn, "normal contact spring k_n (N/m; with contact = hertz, N/m^2: the force is kn delta sqrt(delta R_eff))"),
    RN_R("mechanics", "gamma_n", 1e-5, 0, 1, 0, "1/s", gamma_n, "normal contact damping gamma_n"),
    RN_R("mechanics", "k_eps", 5e9, 0, 1e15, 0, "1/s^2", k_eps, "EPS adhesion stiffness per EPS mass (Eq. 5); 0: no adhesion"),
    RN_E("mechanics", "integrator", RN_OVERDAMPED, "overdamped|verlet", mech_integrator,
         "overdamped: zeta dx/dt = F + drag (the inertia-free limit of Eq. 3, Stokes friction zeta = 6 pi mu r), explicit Euler at a step from the stability bound; verlet: Eq. 3 with inertia (velocity Verlet, NUFEB's integration)"),
    RN_E("mechanics", "relaxation", RN_RELAX_DYNAMICS, "fire|dynamics|descent", mech_relax,
         "without flow: fire minimises to an equilibrium (FIRE, Bitzek et al. 2006; far fewer steps on a dense film, but a pair that separates may end apart by up to one step instead of touching); dynamics runs the integrator; descent (overdamped only) moves each agent od_safety / K_i along its force, K_i its stiffness bound (preconditioned steepest descent: the same fixed points F = 0 by another path; 2.2x fewer steps on make run); with flow the integrator always runs"),
    RN_R("mechanics", "od_safety", 0.9, 0, 1, RN_LO_OPEN, "-", od_safety, "overdamped: the step as a fraction of the stability bound (Gershgorin)"),
    RN_R("mechanics", "dt", 0, 0, 1, 0, "s", mech_dt, "DEM time step (verlet) or its cap (overdamped); 0: verlet 1e-7 s, overdamped no cap"),
    RN_R("mechanics", "pressure_tolerance", 0, 0, 1e6, 0, "Pa", pressure_tol, "relaxation ends when the growth-induced pressure is below this; 0: the module's default"),
    RN_I("mechanics", "max_steps", 0, 0, 100000000, mech_max_steps, "cap on DEM steps per relaxation; 0: the module's default"),
    RN_B("mechanics", "adaptive_step", 1, mech_adaptive, "overdamped: the step from the links of each step's state, recomputed at every step (about 1.35x as long in a biofilm; not with descent or FIRE); false: the module's default, a bound until the next list build (every pair within the skin counted)"),
    RN_B("mechanics", "keep_list", 1, mech_keep_list, "keep the neighbour list past skin / 2 while every pair of the agents beyond it that is within range was listed at the build (with adaptive_step; without it: has closed by at most the skin): the forces of a fresh list with fewer builds (not the same bits); false: rebuild once an agent has moved skin / 2, as LAMMPS and NUFEB"),
    RN_I("mechanics", "stages", 1, 1, 32 /* IBM_DEM_MAX_STAGES: scene.h checks it */, mech_stages, "overdamped dynamics relaxation: force evaluations per step; 1: explicit Euler; more: first-order Runge-Kutta-Chebyshev steps (ibm_dem.h RELAXATION) spanning about 0.97 stages^2 Euler steps each, the pressure checked after each (Fig. 4(b): 2.5x fewer evaluations at 3 stages, but films 0.7-1.4 % taller over 8-10 replicates: docs/dem.md); applies with integrator = overdamped and relaxation = dynamics, and is 1 under NUFEB's capped steps"),
    RN_I("mechanics", "check_every", 0, 0, 1000000, mech_check_every, "Euler steps (stages = 1): the pressure is checked every this many DEM steps, and the relaxation ends at the first check that finds it below the tolerance; 0: the module's default (10); 1 checks after every step, as NUFEB"),

    RN_R("flow", "shear_rate", 0, 0, 1e4, 0, "1/s", shear, "linear shear flow u_x = shear_rate * (z - rest_height) (Eq. 6); 0: no flow"),
    RN_R("flow", "rest_height", 0, 0, 1e-2, 0, "m", rest_height, "the height where the flow is at rest: 0 the substratum; a floc's centre (lz/2) shears it about itself"),
    RN_R("flow", "viscosity", 1e-3, 0, 10, RN_LO_OPEN, "Pa s", viscosity, "fluid viscosity mu (Stokes drag)"),
    RN_B("flow", "advection", 1, advection, "the solutes are carried by the flow too (the U . grad S term of Eq. 2)"),
    RN_R("flow", "start_time", 0, 0, 1e9, 0, "s", flow_start, "the flow starts at the first step at or after this time ..."),
    RN_R("flow", "start_height", 0, 0, 1e-2, 0, "m", flow_start_height, "... at which the biofilm's maximum height has reached this"),
    RN_R("flow", "duration", 0, 0, 1e9, 0, "s", flow_duration, "the run stops this long after the flow started; 0: no such stop"),
    RN_R("flow", "mechanics_time", 0, 0, 1e5, 0, "s", flow_mech_time,
         "under flow, each biological step's mechanics runs this long (a strain shear_rate * mechanics_time per step; verlet: mechanics_time / dt DEM steps) instead of relaxing to the pressure tolerance; above 10 s only with implicit_dt or capped_dt; 0: relax"),
    RN_B("flow", "quasi_static", 0, flow_qs,
         "under flow, each biological step relaxes (FIRE) to the equilibrium with the drag on agents at rest as a load; clusters without one detach and are removed"),
    RN_R("flow", "qs_force_tol", 0.01, 0, 1, RN_LO_OPEN, "-", qs_force_tol,
         "quasi-static: equilibrium when every net force is below this fraction of the largest drag load"),
    RN_R("flow", "implicit_dt", 0, 0, 10, 0, "s", flow_implicit_dt,
         "with mechanics_time (overdamped): backward-Euler steps of about this length (a whole number of them fills mechanics_time), each solved by FIRE to qs_force_tol; the contacts' stiffness does not limit them; 0: explicit steps at the stability bound"),
    RN_R("flow", "capped_dt", 0, 0, 1e4, 0, "s", flow_capped_dt,
         "with mechanics_time (overdamped): NUFEB's integration under the flow, steps of exactly this length whatever the stability bound, each agent's displacement cut to capped_disp (NUFEB's inputs: 10 s under nve/limit 1e-8 m); not convergent, for comparison with NUFEB; 0: off"),
    RN_R("flow", "capped_disp", 1e-8, 0, 1e-6, RN_LO_OPEN, "m", flow_capped_disp, "with capped_dt: the largest displacement of an agent in one step"),
    RN_R("flow", "anchor_height", 2e-6, 0, 1e-2, 0, "m", anchor_height,
         "with quasi_static or mechanics_time: agents whose centre is below this height are held in place, a bed fixed to the substratum (NUFEB's 2 um); 0: none"),

    RN_I("run", "seed", 1, 0, 4294967295.0, seed, "random seed (division, excretion, random inoculum); --seed overrides"),
    RN_R("run", "dt", 1000, 0, 1e5, RN_LO_OPEN, "s", dt, "biological step dt_bio"),
    RN_E("run", "integrator", 0, "euler|exact", integrator, "euler: m += dt r m (Eq. 1, as the paper); exact: m *= exp(r dt)"),
    RN_R("run", "stop_time", 0, 0, 1e9, 0, "s", stop_time, "stop at this simulated time; 0: no time limit"),
    RN_R("run", "stop_volume_fraction", 0.15, 0, 1, 0, "-", stop_vf, "stop when the biofilm fills this fraction of the box (the paper: 0.15); 0: no limit"),
    RN_R("run", "stop_height", 0, 0, 1e-2, 0, "m", stop_height,
         "stop after the step at which the biofilm's maximum height (Eq. 8's h_max) reaches this; 0: no such stop"),
    RN_I("run", "max_steps", 0, 0, 100000000, max_steps, "stop after this many biological steps; 0: no limit"),
    RN_I("run", "capacity", 200000, 1, 100000000, capacity, "the most agents the run can hold (a full pool stops the run with an error)"),

    RN_I("output", "every", 10, 1, 100000000, every, "snapshots (VTK, dump, PNG) every this many steps, and at the end"),
    RN_B("output", "vtk", 1, vtk, "write agents .vtp, fields .vti and the .pvd collection"),
    RN_B("output", "dump", 1, dump, "write the LAMMPS text dump agents.lammpstrj (OVITO)"),
    RN_B("output", "png", 1, png, "write side and top PNG renders"),
    RN_I("output", "png_width", 800, 64, 8192, png_width, "width of the PNG renders in pixels"),
    RN_I("output", "progress_every", 10, 1, 100000000, progress_every, "when stderr is not a terminal, one progress line every this many steps"),
    RN_E("output", "flocs", RN_FLOCS_AUTO, "auto|on|off", flocs,
         "floc metrics per step in stats.csv and split/merge events in flocs.csv (needs mechanics); auto: on when there is no substratum and mechanics is on"),
};
#define RN_NKEYS ((int)(sizeof rn_keys / sizeof rn_keys[0]))

/* Where each key's value came from: line 0 means the default. */
typedef struct rn_origin {
    const char *src[RN_NKEYS];   /* file name or "--set" */
    int line[RN_NKEYS];
} rn_origin;

/* ---- messages --------------------------------------------------------- */

RN_API void rn_error(const char *src, int line, const char *fmt, ...)
{
    va_list ap;
    if (src && line > 0) fprintf(stderr, "ibm: error: %s:%d: ", src, line);
    else if (src) fprintf(stderr, "ibm: error: %s: ", src);
    else fprintf(stderr, "ibm: error: ");
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    va_end(ap);
    fputc('\n', stderr);
}

/* Shortest %g that reads back as the same double. */
RN_API void rn_fmt_real(char *buf, size_t n, double v)
{
    int p;
    for (p = 6; p <= 17; p++) {
        snprintf(buf, n, "%.*g", p, v);
        if (strtod(buf, NULL) == v) return;
    }
}

RN_API void rn_fmt_range(const rn_key *k, char *buf, size_t n)
{
    char a[40], b[40];
    if (k->type == RN_BOOL) { snprintf(buf, n, "true|false"); return; }
    if (k->type == RN_ENUM) { snprintf(buf, n, "%s", k->choices); return; }
    if (k->type == RN_INT) {
        snprintf(buf, n, "integer in [%.0f, %.0f]", k->lo, k->hi);
        return;
    }
    rn_fmt_real(a, sizeof a, k->lo);
    rn_fmt_real(b, sizeof b, k->hi);
    snprintf(buf, n, "%s%s, %s%s", (k->open & RN_LO_OPEN) ? "(" : "[", a, b, (k->open & RN_HI_OPEN) ? ")" : "]");
}

/* The i-th choice of "a|b|c" into buf. */
RN_API int rn_choice(const char *choices, int i, char *buf, size_t n)
{
    const char *p = choices;
    size_t len;
    while (i > 0 && p) { p = strchr(p, '|'); if (p) p++; i--; }
    if (!p) return 0;
    len = strcspn(p, "|");
    if (len >= n) len = n - 1;
    memcpy(buf, p, len);
    buf[len] = '\0';
    return 1;
}

RN_API void rn_fmt_value(const rn_key *k, const rn_scene *s, char *buf, size_t n)
{
    const char *base = (const char *)s + k->off;
    switch (k->type) {
    case RN_REAL: { double v; memcpy(&v, base, sizeof v); rn_fmt_real(buf, n, v); break; }
    case RN_INT: { long long v; memcpy(&v, base, sizeof v); snprintf(buf, n, "%lld", v); break; }
    case RN_BOOL: { int v; memcpy(&v, base, sizeof v); snprintf(buf, n, "%s", v ? "true" : "false"); break; }
    default: { int v; memcpy(&v, base, sizeof v); if (!rn_choice(k->choices, v, buf, n)) snprintf(buf, n, "?"); break; }
    }
}

RN_API void rn_fmt_default(const rn_key *k, char *buf, size_t n)
{
    if (k->required) { snprintf(buf, n, "required"); return; }
    switch (k->type) {
    case RN_REAL: rn_fmt_real(buf, n, k->def); break;
    case RN_INT: snprintf(buf, n, "%.0f", k->def); break;
    case RN_BOOL: snprintf(buf, n, "%s", k->def != 0 ? "true" : "false"); break;
    default: rn_choice(k->choices, (int)k->def, buf, n); break;
    }
}

/* ---- parsing ----------------------------------------------------------- */

RN_API void rn_scene_defaults(rn_scene *s, rn_origin *o)
{
    int i;
    memset(s, 0, sizeof *s);
    if (o) memset(o, 0, sizeof *o);
    for (i = 0; i < RN_NKEYS; i++) {
        const rn_key *k = &rn_keys[i];
        char *base = (char *)s + k->off;
        if (k->type == RN_REAL) { double v = k->def; memcpy(base, &v, sizeof v); }
        else if (k->type == RN_INT) { long long v = (long long)k->def; memcpy(base, &v, sizeof v); }
        else { int v = (int)k->def; memcpy(base, &v, sizeof v); }
    }
}

RN_API int rn_find_key(const char *section, const char *name)
{
    int i;
    for (i = 0; i < RN_NKEYS; i++)
        if (!strcmp(rn_keys[i].section, section) && !strcmp(rn_keys[i].name, name)) return i;
    return -1;
}

RN_API int rn_find_section(const char *name)
{
    int i;
    for (i = 0; i < RN_NSECTIONS; i++) if (!strcmp(rn_sections[i], name)) return i;
    return -1;
}

RN_API void rn_keys_of(const char *section, char *buf, size_t n)
{
    int i;
    size_t len = 0;
    buf[0] = '\0';
    for (i = 0; i < RN_NKEYS; i++) {
        if (strcmp(rn_keys[i].section, section)) continue;
        len += (size_t)snprintf(buf + len, len < n ? n - len : 0, "%s%s", len ? ", " : "", rn_keys[i].name);
        if (len >= n) break;
    }
}

RN_API char *rn_trim(char *s)
{
    char *e;
    while (*s && isspace((unsigned char)*s)) s++;
    e = s + strlen(s);
    while (e > s && isspace((unsigned char)e[-1])) *--e = '\0';
    return s;
}

/* Parses `value` into key ki of s. Returns 0, or -1 after printing the error. */
RN_API int rn_set_value(rn_scene *s, int ki, const char *value, const char *src, int line)
{
    const rn_key *k = &rn_keys[ki];
    char *base = (char *)s + k->off, allowed[160], *end;
    rn_fmt_range(k, allowed, sizeof allowed);
    if (!*value) {
        rn_error(src, line, "[%s] %s has no value; allowed: %s", k->section, k->name, allowed);
        return -1;
    }
    if (k->type == RN_REAL || k->type == RN_INT) {
        double v;
        errno = 0;
        if (k->type == RN_REAL) {
            v = strtod(value, &end);
            /* ERANGE with a finite result is an underflow (1e-310: a subnormal or 0), which reads fine */
            if (*end || end == value || (errno == ERANGE && !(fabs(v) < 1)) || !isfinite(v)) {
                rn_error(src, line, "[%s] %s = \"%s\" is not a finite number; allowed: %s (%s)", k->section, k->name, value, allowed, k->unit);
                return -1;
            }
        } else {
            long long iv = strtoll(value, &end, 10);
            if (*end || end == value || errno == ERANGE) {
                rn_error(src, line, "[%s] %s = \"%s\" is not an integer; allowed: %s", k->section, k->name, value, allowed);
                return -1;
            }
            v = (double)iv;
        }
        if (v == 0) v = 0;   /* -0 is 0 (and is written back as 0) */
        if (v < k->lo || v > k->hi || ((k->open & RN_LO_OPEN) && v == k->lo) || ((k->open & RN_HI_OPEN) && v == k->hi)) {
            rn_error(src, line, "[%s] %s = \"%s\" is out of range; allowed: %s%s%s", k->section, k->name, value, allowed,
                     k->type == RN_REAL ? " " : "", k->type == RN_REAL ? k->unit : "");
            return -1;
        }
        if (k->type == RN_REAL) memcpy(base, &v, sizeof v);
        else { long long iv = (long long)v; memcpy(base, &iv, sizeof iv); }
        return 0;
    }
    if (k->type == RN_BOOL) {
        int v;
        if (!strcmp(value, "true") || !strcmp(value, "yes") || !strcmp(value, "on") || !strcmp(value, "1")) v = 1;
        else if (!strcmp(value, "false") || !strcmp(value, "no") || !strcmp(value, "off") || !strcmp(value, "0")) v = 0;
        else {
            rn_error(src, line, "[%s] %s = \"%s\" is not a boolean; allowed: true|false (also yes|no, on|off, 1|0)", k->section, k->name, value);
            return -1;
        }
        memcpy(base, &v, sizeof v);
        return 0;
    }
    {
        int i;
        char c[32];
        for (i = 0; rn_choice(k->choices, i, c, sizeof c); i++) {
            if (!strcmp(c, value)) { memcpy(base, &i, sizeof i); return 0; }
        }
        rn_error(src, line, "[%s] %s = \"%s\" is not one of the choices; allowed: %s", k->section, k->name, value, k->choices);
        return -1;
    }
}

/* Reads a scene file into s (which holds the defaults). Returns 0 or -1. */
RN_API int rn_parse_file(const char *path, rn_scene *s, rn_origin *o)
{
    FILE *f = fopen(path, "rb");
    char raw[1024], section[64] = "";
    int line = 0, ch;
    if (!f) {
        rn_error(path, 0, "cannot open the scene file: %s", strerror(errno));
        return -1;
    }
    for (;;) {
        char *p, *eq, *key, *val, *c;
        size_t n = 0;
        /* one line, read byte by byte so that a NUL or a lone carriage return is seen */
        while ((ch = fgetc(f)) != EOF && ch != '\n') {
            if (ch == '\r') {
                const int next = fgetc(f);
                if (next == '\n' || next == EOF) { ch = next; break; }   /* \r\n, or a \r that ends the file */
                rn_error(path, line + 1, "a carriage return inside the line (old Mac line endings?); save the file with \\n line ends");
                fclose(f);
                return -1;
            }
            if (ch == '\0') {
                rn_error(path, line + 1, "a NUL byte in the line (a binary file?)");
                fclose(f);
                return -1;
            }
            if (n + 1 >= sizeof raw) {
                rn_error(path, line + 1, "line longer than %d characters", (int)sizeof raw - 2);
                fclose(f);
                return -1;
            }
            raw[n++] = (char)ch;
        }
        if (ch == EOF && ferror(f)) {
            rn_error(path, 0, "cannot read the scene file: %s", strerror(errno));
            fclose(f);
            return -1;
        }
        if (ch == EOF && n == 0) break;
        raw[n] = '\0';
        line++;
        if (line == 1 && n >= 3 && !memcmp(raw, "\xEF\xBB\xBF", 3)) memmove(raw, raw + 3, n - 2);   /* a UTF-8 byte order mark */
        if ((c = strpbrk(raw, "#;")) != NULL) *c = '\0';   /* comments: # or ; to the end of the line */
        p = rn_trim(raw);
        if (!*p) continue;
        if (*p == '[') {
            char *close = strchr(p, ']');
            if (!close || close[1] != '\0') {
                rn_error(path, line, "malformed section header \"%s\"; expected [name] alone on its line", p);
                fclose(f);
                return -1;
            }
            *close = '\0';
            p = rn_trim(p + 1);
            if (rn_find_section(p) < 0) {
                char all[256];
                size_t i, len = 0;
                for (i = 0; i < (size_t)RN_NSECTIONS; i++)
                    len += (size_t)snprintf(all + len, sizeof all - len, "%s[%s]", i ? " " : "", rn_sections[i]);
                rn_error(path, line, "unknown section [%s]; allowed: %s", p, all);
                fclose(f);
                return -1;
            }
            snprintf(section, sizeof section, "%s", p);
            continue;
        }
        eq = strchr(p, '=');
        if (!eq) {
            rn_error(path, line, "malformed line \"%s\"; expected key = value, [section], or a # comment", p);
            fclose(f);
            return -1;
        }
        *eq = '\0';
        key = rn_trim(p);
        val = rn_trim(eq + 1);
        if (!*key) {
            rn_error(path, line, "malformed line: no key before '='");
            fclose(f);
            return -1;
        }
        if (!*section) {
            rn_error(path, line, "key \"%s\" before any [section]; put it under one of the sections", key);
            fclose(f);
            return -1;
        }
        {
            int ki = rn_find_key(section, key);
            if (ki < 0) {
                char keys[1024];
                rn_keys_of(section, keys, sizeof keys);
                rn_error(path, line, "unknown key \"%s\" in [%s] (value \"%s\"); allowed keys: %s", key, section, val, keys);
                fclose(f);
                return -1;
            }
            if (o && o->line[ki] > 0 && o->src[ki] == path) {
                rn_error(path, line, "[%s] %s = %s is set twice (first on line %d)", section, key, val, o->line[ki]);
                fclose(f);
                return -1;
            }
            if (rn_set_value(s, ki, val, path, line) < 0) { fclose(f); return -1; }
            if (o) { o->src[ki] = path; o->line[ki] = line; }
        }
    }
    fclose(f);
    return 0;
}

/* --set section.key=value (argument number argi, for the message). */
RN_API int rn_parse_set(const char *arg, int argi, rn_scene *s, rn_origin *o)
{
    char buf[512], *dot, *eq, *sec, *key, *val;
    int ki;
    snprintf(buf, sizeof buf, "%s", arg);
    eq = strchr(buf, '=');
    dot = strchr(buf, '.');
    if (!eq || !dot || dot > eq) {
        rn_error("--set", argi, "\"%s\" is malformed; expected --set section.key=value", arg);
        return -1;
    }
    *dot = '\0';
    *eq = '\0';
    sec = rn_trim(buf);
    key = rn_trim(dot + 1);
    val = rn_trim(eq + 1);
    if (rn_find_section(sec) < 0) {
        rn_error("--set", argi, "unknown section [%s] in \"%s\"", sec, arg);
        return -1;
    }
    ki = rn_find_key(sec, key);
    if (ki < 0) {
        char keys[1024];
        rn_keys_of(sec, keys, sizeof keys);
        rn_error("--set", argi, "unknown key \"%s\" in [%s] (value \"%s\"); allowed keys: %s", key, sec, val, keys);
        return -1;
    }
    if (rn_set_value(s, ki, val, "--set", argi) < 0) return -1;
    if (o) { o->src[ki] = "--set"; o->line[ki] = argi; }
    return 0;
}

#define RN_KEY_INDEX(sec, name) rn_find_key(sec, name)

/* Error at key (sec, name), located where its value came from. */
RN_API void rn_key_error(const rn_origin *o, const char *sec, const char *name, const char *fmt, ...)
{
    int ki = rn_find_key(sec, name);
    char msg[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (ki >= 0 && o->line[ki] > 0) rn_error(o->src[ki], o->line[ki], "[%s] %s: %s", sec, name, msg);
    else rn_error(NULL, 0, "[%s] %s (default): %s", sec, name, msg);
}

/* Error of a rule that joins keys: keys holds (section, name) pairs, the
   rule's own key first, then NULL. The error is located where the user last
   acted on the rule: the last --set among its keys, else its own key if the
   file sets it, else the key the file sets last, else its own key (default);
   and it names where each of the other keys was set (those not at their
   defaults). */
RN_API void rn_rule_error(const rn_origin *o, const char *const *keys, const char *fmt, ...)
{
    char msg[512], where[640];
    size_t len = 0;
    int k, at = 0, best = -1;
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    for (k = 0; keys[2 * k]; k++) {
        int ki = rn_find_key(keys[2 * k], keys[2 * k + 1]), rank;
        if (ki < 0 || o->line[ki] <= 0) continue;
        /* --set (by position) over the file; in the file the rule's own key, then the later line */
        rank = !strcmp(o->src[ki], "--set") ? 3000000 + o->line[ki] : k == 0 ? 2000000 : o->line[ki];
        if (rank > best) { best = rank; at = k; }
    }
    where[0] = '\0';
    for (k = 0; keys[2 * k]; k++) {
        int ki = rn_find_key(keys[2 * k], keys[2 * k + 1]);
        if (k == at || ki < 0 || len >= sizeof where) continue;
        if (o->line[ki] > 0)   /* (the keys at their defaults are not listed) */
            len += (size_t)snprintf(where + len, sizeof where - len, "%s[%s] %s at %s:%d", len ? ", " : "", keys[2 * k],
                                    keys[2 * k + 1], o->src[ki], o->line[ki]);
    }
    rn_key_error(o, keys[2 * at], keys[2 * at + 1], "%s%s%s%s", msg, where[0] ? " (the rule's other keys set: " : "", where,
                 where[0] ? ")" : "");
}

/* Set, and to a value other than its default (scene.resolved.ini lists every
   key, so a key of the other kinetics preset appears there at its default). */
RN_API int rn_is_set(const rn_scene *s, const rn_origin *o, const char *sec, const char *name)
{
    int ki = rn_find_key(sec, name);
    double v;
    if (ki < 0 || o->line[ki] == 0) return 0;
    if (rn_keys[ki].type != RN_REAL) return 1;
    memcpy(&v, (const char *)s + rn_keys[ki].off, sizeof v);
    return v != rn_keys[ki].def;
}

/* Required keys and the rules that join keys. `scene` names the file for
   the messages about missing keys. Returns 0 or -1. */
RN_API int rn_scene_validate(const rn_scene *s, const rn_origin *o, const char *scene)
{
    int i;
    double h;
    for (i = 0; i < RN_NKEYS; i++) {
        if (rn_keys[i].required && o->line[i] == 0) {
            char allowed[160];
            rn_fmt_range(&rn_keys[i], allowed, sizeof allowed);
            rn_error(scene, 0, "missing required key [%s] %s (%s); allowed: %s %s", rn_keys[i].section, rn_keys[i].name,
                     rn_keys[i].doc, allowed, rn_keys[i].unit);
            return -1;
        }
    }
    h = s->lx / (double)s->nx;
    if (fabs(s->ly / (double)s->ny - h) > 1e-9 * h || fabs(s->lz / (double)s->nz - h) > 1e-9 * h) {
        static const char *const k[] = { "grid", "nx", "grid", "ny", "grid", "nz", "domain", "lx", "domain", "ly", "domain", "lz", NULL };
        rn_rule_error(o, k, "voxels must be cubes: lx/nx = %g m, ly/ny = %g m, lz/nz = %g m differ "
                     "(lx %g, ly %g, lz %g m with %lld x %lld x %lld voxels)", h, s->ly / (double)s->ny, s->lz / (double)s->nz,
                     s->lx, s->ly, s->lz, s->nx, s->ny, s->nz);
        return -1;
    }
    if (s->nx * s->ny * s->nz > 64LL * 1024 * 1024) {
        static const char *const k[] = { "grid", "nx", "grid", "ny", "grid", "nz", NULL };
        rn_rule_error(o, k, "%lld voxels is above the limit of 67108864", s->nx * s->ny * s->nz);
        return -1;
    }
    if (s->death_d >= s->div_d) {
        static const char *const k[] = { "groups", "death_diameter", "groups", "division_diameter", NULL };
        rn_rule_error(o, k, "death_diameter = %g m must be below division_diameter = %g m", s->death_d, s->div_d);
        return -1;
    }
    if (s->eps_ratio != 0 && !(s->eps_ratio > 1)) {
        rn_key_error(o, "groups", "eps_ratio", "%g must be 0 (no excretion) or > 1", s->eps_ratio);
        return -1;
    }
    if (s->removal_d >= s->inoc_d) {
        static const char *const k[] = { "groups", "removal_diameter", "inoculum", "diameter", NULL };
        rn_rule_error(o, k, "removal_diameter = %g m must be below the inoculum diameter %g m", s->removal_d, s->inoc_d);
        return -1;
    }
    if (s->kinetics == RN_KIN_NITRIFIER) {
        static const char *const only[] = { "mu_max", "ks", "yield", "eps_yield", "decay", "eps_decay", "inert_decay" };
        for (i = 0; i < 7; i++) {
            if (rn_is_set(s, o, "groups", only[i])) {
                rn_key_error(o, "groups", only[i], "applies to kinetics = table1 only (the nitrifier preset uses NUFEB's values); remove it or leave it at its default");
                return -1;
            }
        }
    } else {
        /* forward Euler (Eq. 1) keeps a mass >= 0 only while its loss rate times dt < 1
           (ibm.h refuses it at the world's creation; here with the scene's keys) */
        static const char *const loss[3] = { "decay", "eps_decay", "inert_decay" };
        const double rate[3] = { s->decay, s->eps_decay, s->inert_decay };
        for (i = 0; i < 3 && s->integrator == 0; i++) {
            if (rate[i] * s->dt >= 1) {
                const char *const k[] = { "groups", loss[i], "run", "dt", "run", "integrator", NULL };
                rn_rule_error(o, k, "%s = %g 1/s with dt = %g s: forward Euler (integrator = euler) would make the mass negative "
                              "(it needs %s x dt < 1, dt < %g s); use a smaller [run] dt or integrator = exact",
                              loss[i], rate[i], s->dt, loss[i], 1 / rate[i]);
                return -1;
            }
        }
        static const char *const only[] = { "bulk_O2", "bulk_NH4", "bulk_NO2", "bulk_NO3", "diffusivity_O2",
                                            "diffusivity_NH4", "diffusivity_NO2", "diffusivity_NO3" };
        for (i = 0; i < 8; i++) {
            if (rn_is_set(s, o, "solutes", only[i])) {
                rn_key_error(o, "solutes", only[i], "applies to kinetics = nitrifier only (table1 has the one solute S); remove it or leave it at its default");
                return -1;
            }
        }
        if (s->n_aob || s->n_nob) {
            rn_key_error(o, "inoculum", s->n_aob ? "aob" : "nob", "AOB and NOB grow only with kinetics = nitrifier");
            return -1;
        }
    }
    if (s->n_het + s->n_aob + s->n_nob == 0) {
        rn_key_error(o, "inoculum", "het", "the inoculum is empty: set het, aob or nob above 0");
        return -1;
    }
    if (s->n_het + s->n_aob + s->n_nob > s->capacity) {
        static const char *const k[] = { "run", "capacity", "inoculum", "het", "inoculum", "aob", "inoculum", "nob", NULL };
        rn_rule_error(o, k, "capacity = %lld is below the %lld inoculated cells", s->capacity, s->n_het + s->n_aob + s->n_nob);
        return -1;
    }
    if (s->inoc_d > s->lx || s->inoc_d > s->ly || s->inoc_d > s->lz) {
        static const char *const k[] = { "inoculum", "diameter", "domain", "lx", "domain", "ly", "domain", "lz", NULL };
        rn_rule_error(o, k, "cells of %g m do not fit in the %g x %g x %g m box", s->inoc_d, s->lx, s->ly, s->lz);
        return -1;
    }
    if ((double)(s->n_het + s->n_aob + s->n_nob) * s->inoc_d * s->inoc_d > s->lx * s->ly) {
        static const char *const k[] = { "inoculum", "het", "inoculum", "aob", "inoculum", "nob", "inoculum", "diameter",
                                         "domain", "lx", "domain", "ly", NULL };
        rn_rule_error(o, k, "%lld cells of %g m do not fit side by side on the %g x %g m substratum",
                     s->n_het + s->n_aob + s->n_nob, s->inoc_d, s->lx, s->ly);
        return -1;
    }
    if (s->layout == RN_LAYOUT_CENTER && (double)(s->n_het + s->n_aob + s->n_nob) * s->inoc_d > s->lx) {
        static const char *const k[] = { "inoculum", "layout", "inoculum", "het", "inoculum", "aob", "inoculum", "nob",
                                         "inoculum", "diameter", "domain", "lx", NULL };
        rn_rule_error(o, k, "center puts the cells in a row along x; %lld cells of %g m exceed lx = %g m",
                     s->n_het + s->n_aob + s->n_nob, s->inoc_d, s->lx);
        return -1;
    }
    if (s->stop_time == 0 && s->stop_vf == 0 && s->max_steps == 0 && s->stop_height == 0 && s->flow_duration == 0) {
        rn_key_error(o, "run", "stop_time", "the run has no end: set one of [run] stop_time, stop_volume_fraction, "
                     "max_steps, stop_height or [flow] duration above 0");
        return -1;
    }
    {
        /* heights in the box: the biofilm's h_max (Eq. 8, over the box's voxels) never exceeds lz,
           so a stop or a start above it would never come */
        static const char *const hk[3][2] = { { "run", "stop_height" }, { "flow", "start_height" }, { "flow", "rest_height" } };
        const double hv[3] = { s->stop_height, s->flow_start_height, s->rest_height };
        for (i = 0; i < 3; i++) {
            if (hv[i] > s->lz) {
                const char *const k[] = { hk[i][0], hk[i][1], "domain", "lz", NULL };
                rn_rule_error(o, k, "%s = %g m is above the box's height lz = %g m (%s); allowed: [0, lz]", hk[i][1], hv[i], s->lz,
                              i == 2 ? "the flow's rest height must lie in the box" : "the biofilm's height never exceeds lz, so it would never come");
                return -1;
            }
        }
    }
    if (s->boundary_x == RN_OPEN && !s->mech_on) {
        rn_key_error(o, "domain", "boundary_x", "open needs [mechanics] enabled = true (agents leave only by moving)");
        return -1;
    }
    if (s->flocs == RN_FLOCS_ON && !s->mech_on) {
        rn_key_error(o, "output", "flocs", "on needs [mechanics] enabled = true (flocs are the components of its contacts and EPS bonds)");
        return -1;
    }
    if (s->layout == RN_LAYOUT_CLUSTER) {
        long long n = s->n_het + s->n_aob + s->n_nob, m = 1;
        while (m * m * m < n) m++;
        if ((double)m * s->inoc_d > fmin(s->lx, fmin(s->ly, s->lz))) {
            static const char *const k[] = { "inoculum", "layout", "inoculum", "het", "inoculum", "aob", "inoculum", "nob",
                                             "inoculum", "diameter", "domain", "lx", "domain", "ly", "domain", "lz", NULL };
            rn_rule_error(o, k, "cluster puts the cells on a %lld x %lld x %lld lattice of %g m; it exceeds the "
                         "box (%g x %g x %g m)", m, m, m, s->inoc_d, s->lx, s->ly, s->lz);
            return -1;
        }
    }
    if (s->shear > 0 && s->advection && s->rest_height != 0 && s->grid_mode == RN_GRID_SOLVE) {
        rn_key_error(o, "flow", "rest_height", "%g m with advection: the solver carries the solutes by u_x = shear_rate z "
                     "(at rest at z = 0 only); set [flow] advection = false", s->rest_height);
        return -1;
    }
    if (s->shear > 0 && !s->mech_on) {
        rn_key_error(o, "flow", "shear_rate", "%g 1/s needs [mechanics] enabled = true (the flow acts through drag)", s->shear);
        return -1;
    }
    if (s->flow_qs && s->flow_mech_time > 0) {
        rn_key_error(o, "flow", "quasi_static", "true together with mechanics_time = %g s: a step either relaxes to the "
                     "equilibrium under the load or runs a stretch of DEM time; set one of them", s->flow_mech_time);
        return -1;
    }
    if (s->mech_check_every > 0 && s->mech_stages > 1 && s->mech_integrator == RN_OVERDAMPED && s->mech_relax == RN_RELAX_DYNAMICS) {
        rn_key_error(o, "mechanics", "check_every", "%lld applies to Euler steps (stages = 1); the relaxation's Runge-Kutta-Chebyshev "
                     "steps (stages = %lld) are checked after each step's last stage; set stages = 1 to check every so many Euler steps",
                     s->mech_check_every, s->mech_stages);
        return -1;
    }
    if (rn_is_set(s, o, "mechanics", "stages") && s->mech_stages > 1 &&
        (s->mech_integrator != RN_OVERDAMPED || s->mech_relax != RN_RELAX_DYNAMICS)) {
        rn_key_error(o, "mechanics", "stages", "%lld needs integrator = overdamped and relaxation = dynamics (Runge-Kutta-Chebyshev "
                     "steps of the overdamped relaxation); set stages = 1 or leave it out", s->mech_stages);
        return -1;
    }
    if (s->mech_relax == RN_RELAX_DESCENT && s->mech_integrator != RN_OVERDAMPED) {
        rn_key_error(o, "mechanics", "relaxation", "descent needs integrator = overdamped (it is a step of the overdamped model "
                     "with a step per agent)");
        return -1;
    }
    if (s->flow_implicit_dt > 0 && s->flow_mech_time == 0) {
        rn_key_error(o, "flow", "implicit_dt", "%g s is set but mechanics_time is 0 (implicit steps fill each step's mechanics_time)",
                     s->flow_implicit_dt);
        return -1;
    }
    if (s->flow_implicit_dt > 0 && s->mech_integrator != RN_OVERDAMPED) {
        rn_key_error(o, "flow", "implicit_dt", "%g s needs [mechanics] integrator = overdamped (the steps are backward Euler of the "
                     "overdamped model)", s->flow_implicit_dt);
        return -1;
    }
    if (s->flow_mech_time > 0 && !s->flow_qs && s->mech_integrator == RN_VERLET && s->anchor_height > 0) {
        /* ibm_dem.h holds a bed only in the overdamped dynamics (or quasi-static) */
        static const char *const k[] = { "flow", "anchor_height", "mechanics", "integrator", "flow", "mechanics_time", NULL };
        rn_rule_error(o, k, "anchor_height = %g m holds a bed of agents under the flow's mechanics_time, which only the "
                      "overdamped integrator does; set [flow] anchor_height = 0 (no bed) or [mechanics] integrator = overdamped",
                      s->anchor_height);
        return -1;
    }
    if (s->flow_implicit_dt > 0 && s->boundary_x == RN_PERIODIC) {
        /* the module compares each agent with its start by minimum image: a
           step may carry no agent more than lx / 4 (checked at the box's top) */
        double htop = s->lz - s->rest_height > s->rest_height ? s->lz - s->rest_height : s->rest_height;
        double step = s->flow_mech_time / ceil(s->flow_mech_time / s->flow_implicit_dt - 1e-9);
        if (s->shear * htop * step > 0.25 * s->lx) {
            rn_key_error(o, "flow", "implicit_dt", "%g s carries the flow at the top of the box (%g m/s) %g m in one step, more than "
                         "a quarter of the periodic length lx = %g m; use at most %g s or boundary_x = open", s->flow_implicit_dt,
                         s->shear * htop, s->shear * htop * step, s->lx, 0.25 * s->lx / (s->shear * htop));
            return -1;
        }
    }
    if (s->flow_mech_time > 10 && s->flow_implicit_dt == 0 && s->flow_capped_dt == 0) {
        rn_key_error(o, "flow", "mechanics_time", "%g s of explicit steps (about 5 us each at the contacts' stability bound) per biological "
                     "step: at most 10 s, or set implicit_dt or capped_dt", s->flow_mech_time);
        return -1;
    }
    if (s->flow_capped_dt > 0 && (s->flow_mech_time == 0 || s->mech_integrator != RN_OVERDAMPED || s->flow_implicit_dt > 0)) {
        rn_key_error(o, "flow", "capped_dt", "%g s needs mechanics_time > 0 (it is %g s), [mechanics] integrator = overdamped and "
                     "implicit_dt = 0 (it is %g s)", s->flow_capped_dt, s->flow_mech_time, s->flow_implicit_dt);
        return -1;
    }
    if (s->flow_mech_time > 0 && s->shear == 0) {
        rn_key_error(o, "flow", "mechanics_time", "%g s is set but shear_rate is 0", s->flow_mech_time);
        return -1;
    }
    /* Verlet steps are dt each (1e-7 s: the mechanics module's default);
       overdamped steps come from the stability bound at run time */
    if (s->flow_mech_time > 0 && s->mech_integrator == RN_VERLET && s->flow_mech_time / (s->mech_dt > 0 ? s->mech_dt : 1e-7) > 1e8) {
        rn_key_error(o, "flow", "mechanics_time", "%g s is more than 1e8 DEM steps of %g s", s->flow_mech_time,
                     s->mech_dt > 0 ? s->mech_dt : 1e-7);
        return -1;
    }
    if (s->flow_duration > 0 && s->shear == 0) {
        rn_key_error(o, "flow", "duration", "%g s is set but shear_rate is 0", s->flow_duration);
        return -1;
    }
    return 0;
}

/* The resolved scene: every key with its value, the origin as a comment. */
RN_API void rn_scene_write(FILE *f, const rn_scene *s, const rn_origin *o)
{
    int sec, i;
    for (sec = 0; sec < RN_NSECTIONS; sec++) {
        fprintf(f, "%s[%s]\n", sec ? "\n" : "", rn_sections[sec]);
        for (i = 0; i < RN_NKEYS; i++) {
            char v[64], line[128];
            if (strcmp(rn_keys[i].section, rn_sections[sec])) continue;
            rn_fmt_value(&rn_keys[i], s, v, sizeof v);
            snprintf(line, sizeof line, "%s = %s", rn_keys[i].name, v);
            if (o && o->line[i] > 0) fprintf(f, "%-36s # %s:%d\n", line, o->src[i], o->line[i]);
            else fprintf(f, "%-36s # default\n", line);
        }
    }
}

/* A table cell: a '|' of the text must not end the cell. */
RN_API void rn_md_cell(FILE *f, const char *s)
{
    for (; *s; s++) {
        if (*s == '|') fputc('\\', f);
        fputc(*s, f);
    }
}

/* The Markdown key reference of docs/scenes.md (between its markers). */
RN_API void rn_keys_markdown(FILE *f)
{
    int sec, i;
    for (sec = 0; sec < RN_NSECTIONS; sec++) {
        fprintf(f, "%s### [%s]\n\n| key | default | allowed | unit | meaning |\n|---|---|---|---|---|\n",
                sec ? "\n" : "", rn_sections[sec]);
        for (i = 0; i < RN_NKEYS; i++) {
            char d[64], r[160];
            if (strcmp(rn_keys[i].section, rn_sections[sec])) continue;
            rn_fmt_default(&rn_keys[i], d, sizeof d);
            rn_fmt_range(&rn_keys[i], r, sizeof r);
            fprintf(f, "| `%s` | %s | ", rn_keys[i].name, d);
            rn_md_cell(f, r);
            fprintf(f, " | %s | ", rn_keys[i].unit);
            rn_md_cell(f, rn_keys[i].doc);
            fprintf(f, " |\n");
        }
    }
}

#endif /* RN_INI_H */
