/* ibm.h - individual-based models of microbial communities: the core.   v0.1.0

   An embeddable, header-only C99 kernel for biofilms and flocs of spherical
   bacteria (the model of Jayathilake et al., PLOS ONE 2017, the model behind
   NUFEB). This header holds the agents, their kinetics and biology, the
   diagnostics of the paper's Eq. 8 and a small scheduler. The nutrient
   fields live in ibm_grid.h and the mechanics in ibm_dem.h; each needs only
   this header, and a scene wires them together through the scheduler.

   USING IT
       Do this in *one* C (or C++) file:
           #define IBM_IMPLEMENTATION
           #include "ibm.h"
       and include "ibm.h" without the define everywhere else.
       IBM_IMPLEMENTATION also switches on ibm_grid.h and ibm_dem.h when they
       are included after it in the same file. Link with -lm.

   A COMPLETE EXAMPLE (a colony at fixed substrate, no grid, no mechanics;
   make test compiles and runs it)

       #define IBM_IMPLEMENTATION
       #include "ibm.h"
       #include <stdio.h>
       int main(void) {
           ibm_world_desc d = ibm_world_default_desc();    // Table 1 preset
           ibm_world *w = NULL;
           ibm_real s[1] = { 1e-4 };                       // S_S, kg/m^3
           ibm_stop stop = { 0 };
           ibm_result r;
           d.capacity = 5000;
           if (ibm_world_create(&d, &w) != IBM_OK) return 1;
           ibm_world_add_agent(w, IBM_HET, 50e-6, 20e-6, 0.5e-6, 0, NULL);
           ibm_pool_fill_conc(&w->pool, s);
           if (ibm_world_add_phase(w, "biology", ibm_bio_phase, NULL, 1, 0) != IBM_OK) return 1;
           stop.time = 10 * 3600.0;                        // ten hours (36 steps)
           r = ibm_run(w, &stop, NULL);    // d.logger, if set, gets the details
           if (r != IBM_OK) fprintf(stderr, "ibm_run: %s\n", ibm_result_string(r));
           printf("%zu agents after %g s\n", w->pool.count, w->time);
           ibm_world_destroy(w);
           return r == IBM_OK ? 0 : 1;
       }

   CONTENTS (the file follows this order)
       1. Config macros          5. Kinetics (Monod, inhibition, presets)
       2. Results and logging    6. The world and the biological step (Eq. 1)
       3. Random numbers         7. Diagnostics (Eq. 8)
       4. The agent pool         8. Scheduler    9. Snapshots   10. Writers (CSV)

   CONFIG MACROS (define before including the implementation)
       IBM_IMPLEMENTATION   compile the implementation into this unit.
       IBM_STATIC           make every function static (implementation and
                            users in the same unit; allows several copies).
       IBM_API              the linkage of every public function (default
                            extern; IBM_STATIC sets it to static).
       IBM_ASSERT(c)        programmer errors (NULL, index out of range);
                            default assert() from <assert.h>.
       IBM_MALLOC(sz, ctx) / IBM_FREE(p, ctx)
                            used only by the *_create/_destroy conveniences,
                            never inside a step; define both or neither. ctx
                            is the desc's alloc_ctx. Default malloc/free.
       IBM_NO_STDIO         leave out everything that touches files (the CSV
                            writers). Messages are formatted without stdio.
       IBM_MAX_SOLUTES (8), IBM_MAX_GROUPS (8), IBM_MAX_PROCESSES (32),
       IBM_MAX_FACTORS (4), IBM_MAX_PHASES (16)
                            compile-time table sizes.

   UNITS
       SI everywhere: m, kg, s; concentrations and densities in kg/m^3, rates
       in 1/s. ibm_real is double.

   MEMORY
       Capacities are fixed at init. Either ask ibm_world_mem_size() and hand
       ibm_world_init() one block (suitably aligned, e.g. from malloc), or use
       ibm_world_create()/ibm_world_destroy(), which call IBM_MALLOC/IBM_FREE
       once each. No function allocates inside a step.

   ERRORS
       Functions that can fail return ibm_result: IBM_OK (0) or a negative
       error; ibm_result_string() names it. Errors caused by data (a full pool,
       a bad parameter) are returned with a message to the optional logger
       that names the value and the limit, and leave the state as it was
       before the call. Programmer errors (NULL pointers, indices out of range)
       trip IBM_ASSERT. The kernel never prints by itself.

   AGENTS, INDICES AND IDS
       Agents are stored densely as a structure of arrays (w->pool.x[i], ...).
       Indices change: removal moves the last agent into the hole, and
       ibm_pool_permute() re-orders the pool (ibm_dem.h does so to sort
       agents by cell). Each agent also has a 64-bit id that is never reused;
       follow an agent by its id. When an agent divides, it keeps its id and
       the other daughter gets a new id whose parent is that id; an excreted
       EPS particle gets a new id whose parent is the excreting cell.

   KINETICS
       A table of solutes, groups and processes (ibm_kinetics). Each process
       belongs to one group and has a rate rate_max * prod(factors), the
       factors Monod S/(K+S) or inhibition K/(K+S) on one solute each (K = 0:
       no limitation), a stoichiometry (kg of each solute per kg of biomass
       gained or lost) and, for growth, an EPS yield. Presets:
       ibm_kinetics_preset_table1() (the paper's single-species Table 1) and
       ibm_kinetics_preset_nitrifier() (HET, AOB, NOB on five solutes).
       ibm_kinetics_eval() is the only place where rates are computed: the
       biology calls it per agent, the grid's reaction term per voxel (through
       ibm_kinetics_reaction), so chemistry and biology cannot disagree.

   THE BIOLOGICAL STEP (ibm_bio_step, Eq. 1), in this order:
       1. growth: each agent's biomass follows dm/dt = (growth - loss) m at
          the rates of its sensed concentrations (pool.conc), by forward Euler
          (the paper) or exactly (m e^{r dt}); its EPS shell gains
          eps_yield x growth; if the new agents would not fit, IBM_ERR_POOL_FULL
          and nothing has changed;
       2. death: an agent of a group with a death diameter that falls below it
          becomes its dead_group (inert);
       3. in the order of the agents' ids: EPS excretion when the outer
          (shell) diameter reaches eps_ratio (1.25) times the cell's, then
          division at the division diameter (see ibm__excrete, ibm__divide);
       4. removal of agents whose cell diameter is below removal_diameter.
       The ledger (w->ledger for the step, w->total since init) records the
       biomass grown and lost per group, EPS produced, solutes produced or
       consumed as the stoichiometry implies, and mass removed, so that a
       caller can close the mass balance.

   DETERMINISM
       The same seed and inputs give the same bits. Random numbers come from a
       counter-based generator (Philox4x32-10) keyed by (seed, agent id,
       step, purpose), so no draw depends on the order of a loop; new agents
       are created in the order of their parents' ids, so the state per id does
       not depend on the order of the pool either. Build with
       -ffp-contract=off so that compilers do not fuse a*b+c differently.

   CHECKPOINTS
       ibm_snapshot_save()/ibm_snapshot_load() write the state of the world
       (and of any module with an ibm_snap_fn) to a caller's buffer and back;
       a run continued from a snapshot gives the same bits as one that never
       stopped. See section 9.

   THREADS
       Serial. Nothing is global: separate worlds may be used from separate
       threads at the same time. A world must not be used by two threads at
       once.

   LICENSE: MIT, at the end of the file.
*/
#ifndef IBM_INCLUDED
#define IBM_INCLUDED

#include <stddef.h>
#include <stdint.h>
#include <stdbool.h>

#define IBM_VERSION_MAJOR 0
#define IBM_VERSION_MINOR 1
#define IBM_VERSION_PATCH 0
#define IBM_VERSION_STRING "0.1.0"

/* ---- 1. Config macros --------------------------------------------------- */

#if defined(__GNUC__) || defined(__clang__)
#define IBM__UNUSED __attribute__((unused))
#else
#define IBM__UNUSED
#endif

#ifndef IBM_API
#ifdef IBM_STATIC
#define IBM_API static IBM__UNUSED
#else
#define IBM_API extern
#endif
#endif

#ifndef IBM_MAX_SOLUTES
#define IBM_MAX_SOLUTES 8
#endif
#ifndef IBM_MAX_GROUPS
#define IBM_MAX_GROUPS 8
#endif
#ifndef IBM_MAX_PROCESSES
#define IBM_MAX_PROCESSES 32
#endif
#ifndef IBM_MAX_FACTORS
#define IBM_MAX_FACTORS 4
#endif
#ifndef IBM_MAX_PHASES
#define IBM_MAX_PHASES 16
#endif

#if (defined(IBM_MALLOC) && !defined(IBM_FREE)) || (!defined(IBM_MALLOC) && defined(IBM_FREE))
#error "ibm.h: define both IBM_MALLOC and IBM_FREE, or neither"
#endif

#ifdef __cplusplus
extern "C" {
#endif

typedef double ibm_real;

/* ---- 2. Results and logging --------------------------------------------- */

typedef enum ibm_result {
    IBM_STOP = 1,             /* not an error: a phase asks the run to stop */
    IBM_OK = 0,
    IBM_ERR_INVALID = -1,     /* a parameter out of its allowed range */
    IBM_ERR_POOL_FULL = -2,   /* a step would need more agents than capacity */
    IBM_ERR_NO_MEMORY = -3,   /* allocation failed, or a buffer too small */
    IBM_ERR_DIVERGED = -4,    /* a solver's residual grew */
    IBM_ERR_NOT_FINITE = -5,  /* NaN or Inf in the state */
    IBM_ERR_FORMAT = -6,      /* a snapshot or file that does not parse */
    IBM_ERR_IO = -7,          /* a file that cannot be read or written */
    IBM_ERR_UNSTABLE = -8,    /* a time step above the stability limit */
    IBM_ERR_CAPACITY = -9     /* a fixed-size table is full */
} ibm_result;

IBM_API const char *ibm_result_string(ibm_result r);

typedef enum ibm_log_level {
    IBM_LOG_ERROR = 0, IBM_LOG_WARN = 1, IBM_LOG_INFO = 2, IBM_LOG_DEBUG = 3
} ibm_log_level;

/* A logger receives one formatted line (no trailing newline). */
typedef void (*ibm_log_fn)(void *user, ibm_log_level level, const char *msg);
typedef struct ibm_logger {
    ibm_log_fn fn;   /* NULL: messages are dropped */
    void *user;
} ibm_logger;

/* printf-like, into the logger; supports %s %c %d %i %u %x with the l, ll
   and z modifiers, %g and %e with an optional precision, and %%. It does not
   need stdio, so it works under IBM_NO_STDIO. Exposed for the other headers. */
IBM_API void ibm_log(const ibm_logger *log, ibm_log_level level, const char *fmt, ...);
IBM_API size_t ibm_format(char *buf, size_t size, const char *fmt, ...);

/* ---- 3. Random numbers -------------------------------------------------- */

/* Philox4x32-10 (Salmon et al., SC'11) used as a keyed hash: the key is
   derived from (seed, purpose, step), the counter is (agent id, step, draw
   block). A stream made for one (seed, id, step, purpose) gives the same
   numbers whenever it is made, and holds 2^34 words. */
typedef struct ibm_rng {
    uint32_t key[2];
    uint32_t ctr[4];
    uint32_t out[4];
    int used;           /* words of out[] already handed out */
} ibm_rng;

enum {                  /* purposes used by the kernel; users start at 256 */
    IBM_RNG_DIVIDE = 1, IBM_RNG_EXCRETE = 2, IBM_RNG_INOCULUM = 3,
    IBM_RNG_USER = 256
};

IBM_API ibm_rng ibm_rng_make(uint64_t seed, uint64_t id, uint64_t step, uint32_t purpose);
IBM_API void ibm_philox4x32(const uint32_t ctr[4], const uint32_t key[2], uint32_t out[4]);
IBM_API uint32_t ibm_rng_u32(ibm_rng *r);
IBM_API double ibm_rng_uniform(ibm_rng *r);          /* [0, 1), 53 bits */
IBM_API double ibm_rng_normal(ibm_rng *r);           /* mean 0, variance 1 */
IBM_API void ibm_rng_direction(ibm_rng *r, ibm_real out[3]); /* uniform on the unit sphere */

/* ---- 4. The agent pool -------------------------------------------------- */

/* Structure of arrays, dense: agents 0..count-1. conc holds what each agent
   senses (count x n_solutes, row per agent), filled by the caller (the grid
   module's ibm_grid_sense). Indices change on removal and permutation. */
typedef struct ibm_pool {
    size_t count, capacity;
    int n_solutes;
    uint64_t next_id;               /* the id the next new agent gets */
    ibm_real *x, *y, *z;            /* centre (m) */
    ibm_real *vx, *vy, *vz;         /* velocity (m/s) */
    ibm_real *fx, *fy, *fz;         /* force (N) */
    ibm_real *mass;                 /* biomass of the cell (kg) */
    ibm_real *radius;               /* cell radius, from mass and density (m) */
    ibm_real *outer_radius;         /* with the EPS shell (m) */
    ibm_real *eps_mass;             /* EPS-shell mass (kg) */
    int32_t *group;
    uint64_t *id, *parent;          /* parent 0: none (inoculum) */
    ibm_real *conc;                 /* sensed concentrations (kg/m^3) */
    uint64_t *scratch;              /* capacity words, for permute */
} ibm_pool;

/* One agent's fields, for ibm_pool_add and ibm_pool_get. */
typedef struct ibm_agent {
    ibm_real x, y, z, vx, vy, vz, fx, fy, fz;
    ibm_real mass, radius, outer_radius, eps_mass;
    int32_t group;
    uint64_t id, parent;
} ibm_agent;

/* The bytes of a pool; SIZE_MAX when they would overflow a size_t. */
IBM_API size_t ibm_pool_mem_size(size_t capacity, int n_solutes);
/* IBM_ERR_INVALID for capacity 0, one whose bytes overflow a size_t, or
   n_solutes outside 0..IBM_MAX_SOLUTES; IBM_ERR_NO_MEMORY for bytes below
   ibm_pool_mem_size(). *p is untouched then (a pool has no logger). */
IBM_API ibm_result ibm_pool_init(ibm_pool *p, size_t capacity, int n_solutes, void *mem, size_t bytes);
/* Adds an agent with a new id (a->id is ignored); conc starts at 0. */
IBM_API ibm_result ibm_pool_add(ibm_pool *p, const ibm_agent *a, size_t *index_out);
IBM_API ibm_agent ibm_pool_get(const ibm_pool *p, size_t i);
/* Removes agent i: the last agent moves into index i. */
IBM_API void ibm_pool_remove(ibm_pool *p, size_t i);
/* Re-orders the pool: the agent at old index order[i] moves to index i.
   order must be a permutation of 0..count-1 (checked: IBM_ERR_INVALID and
   nothing moved otherwise). Ids, and everything else per agent, move along. */
IBM_API ibm_result ibm_pool_permute(ibm_pool *p, const size_t *order);
/* Index of the agent with this id, or (size_t)-1. O(count). */
IBM_API size_t ibm_pool_find(const ibm_pool *p, uint64_t id);
/* Sets every agent's sensed concentrations to conc[0..n_solutes-1]. */
IBM_API void ibm_pool_fill_conc(ibm_pool *p, const ibm_real *conc);

/* ---- 5. Kinetics -------------------------------------------------------- */

/* Built-in groups and solutes: the presets use these indices. */
enum { IBM_HET = 0, IBM_AOB = 1, IBM_NOB = 2, IBM_EPS = 3, IBM_INERT = 4, IBM_N_BUILTIN_GROUPS = 5 };
enum { IBM_SUB = 0, IBM_O2 = 1, IBM_NH4 = 2, IBM_NO2 = 3, IBM_NO3 = 4 };

typedef enum ibm_factor_kind {
    IBM_MONOD = 0,       /* S / (K + S) */
    IBM_INHIBITION = 1   /* K / (K + S) */
} ibm_factor_kind;

/* A factor with K = 0 means "this solute does not limit": it is exactly 1. */
typedef struct ibm_factor {
    int solute;
    ibm_factor_kind kind;
    ibm_real K;          /* half-saturation or inhibition constant (kg/m^3) */
} ibm_factor;

typedef enum ibm_process_kind {
    IBM_GROWTH = 0,      /* biomass gained: dm/dt += rate * m            */
    IBM_LOSS = 1         /* biomass lost (decay, maintenance): -= rate * m */
} ibm_process_kind;

/* A process of one group: specific rate = rate_max * prod(factors), in 1/s.
   stoich[s] is kg of solute s produced (+) or consumed (-) per kg of biomass
   gained (growth) or lost (loss). eps_yield is kg of EPS shell produced per kg
   of biomass gained (Y_EPS / Y for HET growth). */
typedef struct ibm_process {
    char name[24];
    int group;
    ibm_process_kind kind;
    ibm_real rate_max;
    int n_factors;
    ibm_factor factor[IBM_MAX_FACTORS];
    ibm_real stoich[IBM_MAX_SOLUTES];
    ibm_real eps_yield;
} ibm_process;

typedef struct ibm_group {
    char name[16];
    ibm_real density;          /* kg/m^3 of cell volume */
    ibm_real div_diameter;     /* divides at this diameter (m); 0: never */
    ibm_real death_diameter;   /* becomes dead_group below it (m); 0: never */
    int dead_group;            /* -1: none */
    ibm_real eps_ratio;        /* excretes EPS when shell/cell diameter reaches
                                  this (1.25); 0: no excretion */
    bool active;               /* a bacterium (counts as "bacteria" in fractions) */
} ibm_group;

typedef struct ibm_solute {
    char name[16];
} ibm_solute;

typedef struct ibm_kinetics {
    int n_solutes, n_groups, n_processes;
    ibm_solute solute[IBM_MAX_SOLUTES];
    ibm_group group[IBM_MAX_GROUPS];
    ibm_process process[IBM_MAX_PROCESSES];
    int eps_group;             /* group of excreted EPS particles; -1: none */
    ibm_real eps_density;      /* density of EPS, shells and particles (kg/m^3) */
} ibm_kinetics;

/* What ibm_kinetics_eval returns for one point. Only entries [g < n_groups]
   and [s < n_solutes] are written. */
typedef struct ibm_rates {
    ibm_real growth[IBM_MAX_GROUPS];    /* 1/s, specific biomass gain */
    ibm_real loss[IBM_MAX_GROUPS];      /* 1/s, specific biomass loss */
    ibm_real eps[IBM_MAX_GROUPS];       /* 1/s, EPS-shell mass produced per kg biomass */
    ibm_real q[IBM_MAX_GROUPS][IBM_MAX_SOLUTES];  /* kg solute / (kg biomass s) */
    ibm_real dq[IBM_MAX_GROUPS][IBM_MAX_SOLUTES]; /* d q[g][s] / d S_s (m^3/(kg s)) */
} ibm_rates;

/* Table 1 of the paper: one solute (S_S); HET (mu_m, b, Ks, Y, Y_EPS), EPS
   and inert, with AOB and NOB present but without processes. EPS particles
   and inert agents decay back to S_S at the HET's rate b (DESIGN.md); the
   scene runner's table1 kinetics set these two rates by [groups] eps_decay
   and inert_decay, 0 by default (the paper's Table 1 gives none). */
IBM_API void ibm_kinetics_preset_table1(ibm_kinetics *k);
/* Five solutes (S_S, O2, NH4, NO2, NO3) and HET (aerobic, anoxic on NO3 and
   NO2), AOB, NOB, EPS, inert, with NUFEB's nitrifying-biofilm values. */
IBM_API void ibm_kinetics_preset_nitrifier(ibm_kinetics *k);
/* Checks ranges (every number finite) and indices; logs the first problem. */
IBM_API ibm_result ibm_kinetics_validate(const ibm_kinetics *k, const ibm_logger *log);
/* Append a group or a process. They take no logger: IBM_ERR_CAPACITY when
   the table is full, IBM_ERR_INVALID for an entry that no table can make
   valid (a density that is not finite and > 0, diameters or eps_ratio out
   of range, a group, dead_group or solute index beyond IBM_MAX_GROUPS or
   IBM_MAX_SOLUTES, n_factors outside 0..IBM_MAX_FACTORS, an unknown kind,
   a rate or yield not finite and >= 0, a NaN or Inf stoichiometry); the
   table is unchanged then. Indices to groups or solutes not added yet are
   accepted; ibm_kinetics_validate (which ibm_world_init runs) checks them
   against the final table and names any problem. */
IBM_API ibm_result ibm_kinetics_add_group(ibm_kinetics *k, const ibm_group *g, int *index_out);
IBM_API ibm_result ibm_kinetics_add_process(ibm_kinetics *k, const ibm_process *p);

/* THE evaluation: specific rates for local concentrations conc[n_solutes].
   group < 0 evaluates every group, otherwise only that one. Concentrations
   below 0 are read as 0. Both the biology (per agent) and the grid's
   reaction term (per voxel) come through here. */
IBM_API void ibm_kinetics_eval(const ibm_kinetics *k, const ibm_real *conc, int group, ibm_rates *out);
/* Volumetric reaction of a voxel: R[s] = sum_g density[g] q[g][s] (kg/m^3/s)
   and its diagonal derivative dR[s] = dR[s]/dS_s (1/s; may be NULL), from
   ibm_kinetics_eval. density[g] is the biomass of group g per voxel volume. */
IBM_API void ibm_kinetics_reaction(const ibm_kinetics *k, const ibm_real *conc,
                                   const ibm_real *density, ibm_real *R, ibm_real *dR);
IBM_API ibm_real ibm_monod(ibm_real S, ibm_real K);       /* 1 when K == 0 */
IBM_API ibm_real ibm_inhibition(ibm_real S, ibm_real K);  /* 1 when K == 0 */

/* ---- 6. The world and the biological step ------------------------------- */

typedef struct ibm_world ibm_world;

typedef enum ibm_integrator {
    IBM_EULER = 0,       /* m += dt r m (Eq. 1, as the paper) */
    IBM_EXACT = 1        /* m *= exp(r dt) at the rates of the step's start */
} ibm_integrator;

typedef struct ibm_bio_params {
    ibm_real dt;                   /* biological step (s), 1000 */
    ibm_integrator integrator;
    ibm_real split_min, split_max; /* division mass fraction, 0.4 .. 0.6 */
    ibm_real eps_keep_min, eps_keep_max; /* shell fraction kept at excretion, 0.4 .. 0.6 */
    ibm_real removal_diameter;     /* agents below it are removed (m), 1e-7 */
} ibm_bio_params;

/* The box the agents live in; the substratum is z = 0. */
typedef struct ibm_box {
    ibm_real lx, ly, lz;           /* m; 100e-6 x 40e-6 x 100e-6 */
} ibm_box;

/* The voxels of the diagnostics (Eq. 8): nx x ny x nz cubes of side h whose
   corner is at the origin. */
typedef struct ibm_voxels {
    int nx, ny, nz;
    ibm_real h;
} ibm_voxels;

/* Mass balance of biological steps (kg). Over any number of steps,
   sum of agents' (mass + eps_mass) changes by
       sum(grown) - sum(lost) + eps_produced - removed
   and the solutes change by solute[] (as implied by the stoichiometry). */
typedef struct ibm_ledger {
    double grown[IBM_MAX_GROUPS];
    double lost[IBM_MAX_GROUPS];
    double eps_produced;
    double solute[IBM_MAX_SOLUTES];
    double removed;
    uint64_t divisions, excretions, deaths, removals;
} ibm_ledger;

typedef struct ibm_phase {
    char name[16];
    ibm_result (*fn)(ibm_world *w, void *user);
    void *user;
    uint64_t period;               /* runs when step % period == 0 */
    int order;                     /* lower runs first; ties by registration */
    double seconds;                /* wall time spent, if the desc has a clock */
    uint64_t calls;
} ibm_phase;

typedef struct ibm_world_desc {
    size_t capacity;               /* maximum number of agents (required) */
    uint64_t seed;
    ibm_kinetics kinetics;
    ibm_bio_params bio;
    ibm_box box;
    ibm_voxels voxels;             /* diagnostics grid; 0: cubes of lz / 30 (the paper's
                                      3.33 um) tiling the box, 30 x 12 x 30 in the paper's */
    ibm_logger logger;
    double (*clock)(void *user);   /* optional wall clock (s) for phase timings */
    void *clock_user;
    void *alloc_ctx;               /* passed to IBM_MALLOC / IBM_FREE */
    bool skip_finite_check;        /* true: no NaN/Inf scan after each phase */
} ibm_world_desc;

struct ibm_world {
    ibm_pool pool;
    ibm_kinetics kin;
    ibm_bio_params bio;
    ibm_box box;
    ibm_voxels voxels;
    ibm_logger log;
    uint64_t seed;
    uint64_t step;                 /* biological steps done */
    double time;                   /* s */
    ibm_ledger ledger;             /* the last biological step */
    ibm_ledger total;              /* since init */
    int n_phases;
    ibm_phase phase[IBM_MAX_PHASES];
    double (*clock)(void *user);
    void *clock_user;
    /* scratch, sized at init */
    size_t *events;                /* capacity entries */
    ibm_real *next_mass, *next_eps; /* capacity entries: a step's results before commit */
    ibm_real *next_radius, *next_outer; /* capacity entries: their sizes (the cube roots pass 1 takes, for pass 2) */
    int *next_group;               /* capacity entries: the group after the death check */
    unsigned char *filled;         /* nx*ny*nz voxel flags */
    int *column;                   /* nx*ny column heights (voxels) */
    void *owned;                   /* memory to free in ibm_world_destroy */
    void *alloc_ctx;
    bool check_finite;
};

/* Table 1 kinetics and parameters, the paper's box, capacity 0 (set it). */
IBM_API ibm_world_desc ibm_world_default_desc(void);
IBM_API ibm_bio_params ibm_bio_default_params(void);
/* SIZE_MAX when the size overflows a size_t (init and create refuse such a
   desc, naming the capacity that fits). */
IBM_API size_t ibm_world_mem_size(const ibm_world_desc *d);
IBM_API ibm_result ibm_world_init(const ibm_world_desc *d, void *mem, size_t bytes, ibm_world *w);
IBM_API ibm_result ibm_world_create(const ibm_world_desc *d, ibm_world **out);
IBM_API void ibm_world_destroy(ibm_world *w);

/* Cell radius from biomass, and outer radius with the shell. */
IBM_API ibm_real ibm_world_radius(const ibm_world *w, int group, ibm_real mass);
IBM_API ibm_real ibm_world_outer_radius(const ibm_world *w, int group, ibm_real mass, ibm_real eps_mass);
/* Mass of a cell of the group with this diameter. */
IBM_API ibm_real ibm_world_mass_of_diameter(const ibm_world *w, int group, ibm_real diameter);
/* Adds an agent of the group at (x, y, z) with the given biomass (0: a cell of
   1 um diameter) and no shell. Checks the group and the box. */
IBM_API ibm_result ibm_world_add_agent(ibm_world *w, int group, ibm_real x, ibm_real y,
                                       ibm_real z, ibm_real mass, size_t *index_out);
/* Recomputes radius and outer radius of every agent from its masses. */
IBM_API void ibm_world_update_radii(ibm_world *w);

/* One biological step of length w->bio.dt (Eq. 1), at w->step: growth and
   loss from each agent's sensed concentrations, EPS-shell growth and
   excretion, division, death, removal. Fills w->ledger and adds it to
   w->total. Does not advance w->step or w->time (the scheduler does).
   IBM_ERR_POOL_FULL when the new agents would not fit, IBM_ERR_NOT_FINITE
   when a sensed concentration is NaN or Inf (the agent id and the solute
   logged): nothing changed. */
IBM_API ibm_result ibm_bio_step(ibm_world *w);
/* ibm_bio_step as a scheduler phase. */
IBM_API ibm_result ibm_bio_phase(ibm_world *w, void *user);

/* ---- 7. Diagnostics (Eq. 8) --------------------------------------------- */

/* A voxel is FILLED when the centre of at least one agent (any group) lies in
   it. The height of a column (i, j) is the top of its highest filled voxel,
   (k + 1) h, or 0. Then
       mean height   H = (1/N) sum h_ij over the N = nx ny columns,
       roughness     sigma = sqrt((1/N) sum (h_ij - H)^2)   (m),
       relative      sigma / H,
       porosity      1 - filled / (nx ny k_max), k_max the highest column in voxels.
   Volumes are cell volumes mass/density and shell volumes eps_mass/eps_density;
   the shells count with the EPS group. */
typedef struct ibm_stats {
    uint64_t step;
    double time;
    size_t agents;
    size_t agents_group[IBM_MAX_GROUPS];
    double biomass_group[IBM_MAX_GROUPS];   /* kg, cells */
    double eps_shell_mass;                  /* kg, in shells */
    double volume_group[IBM_MAX_GROUPS];    /* m^3, shells in the EPS group */
    double volume_fraction[IBM_MAX_GROUPS]; /* of the biofilm volume */
    double biofilm_volume;                  /* m^3 */
    double biofilm_volume_fraction;         /* of the box */
    double mean_height, max_height, roughness, roughness_rel, porosity;
    size_t filled_voxels;
} ibm_stats;

/* The structure (heights, roughness, porosity) over voxels vx. filled needs
   vx.nx*vx.ny*vx.nz bytes and column vx.nx*vx.ny ints of scratch. Agents
   outside the voxels' x-y extent are clamped in, as are agents below z = 0
   (counted in the bottom layer); agents above the voxels are ignored.
   IBM_ERR_INVALID, with nothing written, unless nx, ny, nz > 0 and h is
   finite and > 0 (and the voxels' bytes fit a size_t). */
IBM_API ibm_result ibm_diag_structure(const ibm_pool *p, ibm_voxels vx, unsigned char *filled,
                                      int *column, ibm_stats *out);
/* Everything in ibm_stats for the world now. */
IBM_API void ibm_world_stats(ibm_world *w, ibm_stats *out);
/* Total agent volume (cells and shells) over the box volume. */
IBM_API double ibm_world_volume_fraction(const ibm_world *w);

/* Aggregates (flocs, clusters): measures of a set of agents, members[0..n),
   as a floc is measured. period[a] > 0 makes axis a periodic with that
   length (the centre is the circular mean there, distances are minimum
   images); NULL or 0: not periodic. scratch holds 2 n reals. Each member
   weighs its mass (cell and shell); members that are all massless weigh 1
   each (the centre of their positions).
       eq_diameter        (6 V / pi)^(1/3), V the cells' and shells' volume;
       radius_gyration    sqrt(sum m_i (|r_i - c|^2 + 3/5 a_i^2) / sum m_i), each
                          agent a solid sphere of its outer radius a_i;
       fractal_dimension  slope of the least-squares line of log M(r) against
                          log r at 12 radii evenly spaced in log r over
                          [fit_rmin, fit_rmax] = [3 mean outer radius,
                          0.8 max |r_i - c|], M(r) the mass within r of c;
                          0 (and the range 0) when that range is shorter than
                          a factor 2, there are fewer than 10 agents, or no
                          mass lies within fit_rmin of c (a ring or a thread
                          around a periodic axis, its centre in empty space). */
typedef struct ibm_aggregate {
    size_t agents;
    double mass;                   /* kg, cells and shells */
    double volume;                 /* m^3 */
    double eq_diameter;            /* m */
    double centre[3];              /* centre of mass (m) */
    double radius_gyration;        /* m */
    double fractal_dimension;
    double fit_rmin, fit_rmax;     /* m */
} ibm_aggregate;

IBM_API void ibm_aggregate_measure(const ibm_pool *p, const ibm_kinetics *k, const size_t *members, size_t n,
                                   const ibm_real period[3], ibm_real *scratch, ibm_aggregate *out);

/* Floc tracking: splits and merges of components (flocs, clusters) between
   two labellings of the agents, "before" (step n) and "after" (step n+1),
   matched by agent id. An agent of after descends from the before agent of
   its own id, or else of its parent's id, or else of its parent's parent's
   (the parent born in the same interval), and so on; its component then
   descends from that agent's component. Agents without such an ancestor
   (none in before) and agents that are gone (dead and removed, left the box)
   link nothing.
       split  a component of before whose agents (and their offspring) are
              in more than one component of after;
       merge  more than one component of before whose agents are in one
              component of after.
   A component can split and merge in one interval (a fragment breaks off
   and joins a neighbour): both are reported. A part's sizes are those of
   the whole component it is (after for a split, before for a merge).
   Labels of a frame are 0 .. n_components - 1, n_components <= n (a
   component holds an agent); ids are unique in a frame.
   scratch needs ibm_floc_match_mem_size() bytes (SIZE_MAX: more than a
   size_t counts), aligned for uint64_t (as malloc's); nothing is allocated.
   Events go to fn (may be NULL) in order: splits by the before label, then
   merges by the after label; parts are ordered by label. The event and its
   parts are valid during the call only. Errors (the message to log, which
   may be NULL; no event is reported then): IBM_ERR_NO_MEMORY for scratch
   below the size, IBM_ERR_INVALID for n_components above n, a label out of
   range or an id that appears twice in a frame. O((n_before + n_after) log n). */
typedef enum ibm_floc_kind { IBM_FLOC_SPLIT = 1, IBM_FLOC_MERGE = 2 } ibm_floc_kind;

typedef struct ibm_floc_frame {
    size_t n;                      /* agents */
    size_t n_components;
    const uint64_t *id;            /* n */
    const uint64_t *parent;        /* n; 0: none; NULL: no births to trace */
    const uint32_t *label;         /* n, component of each agent */
    const ibm_real *mass;          /* n, kg per agent (cells and shells); NULL: 0 */
} ibm_floc_frame;

typedef struct ibm_floc_part {
    uint32_t label;                /* in its frame */
    size_t agents;
    double mass;                   /* kg */
} ibm_floc_part;

typedef struct ibm_floc_event {
    ibm_floc_kind kind;
    ibm_floc_part whole;           /* split: the component before; merge: after */
    size_t n_parts;
    const ibm_floc_part *parts;    /* split: the components after; merge: before */
} ibm_floc_event;

typedef void (*ibm_floc_event_fn)(void *user, const ibm_floc_event *e);

IBM_API size_t ibm_floc_match_mem_size(size_t n_before, size_t n_after, size_t nc_before, size_t nc_after);
/* splits and merges (may be NULL) get the number of events of each kind. */
IBM_API ibm_result ibm_floc_match(const ibm_floc_frame *before, const ibm_floc_frame *after, void *scratch,
                                  size_t bytes, const ibm_logger *log, ibm_floc_event_fn fn, void *user,
                                  size_t *splits, size_t *merges);

/* ---- 8. Scheduler ------------------------------------------------------- */

typedef ibm_result (*ibm_phase_fn)(ibm_world *w, void *user);

/* Registers a phase that runs every `period` steps (0 means 1), ordered by
   `order` (ties: registration order). The standard pipeline is biology (0),
   chemistry (10), mechanics (20), observers (30); phases not registered cost
   nothing. The name (NULL: "") has at most 15 characters and is not another
   phase's (IBM_ERR_INVALID otherwise): snapshots restore the phases'
   counters by name. */
IBM_API ibm_result ibm_world_add_phase(ibm_world *w, const char *name, ibm_phase_fn fn,
                                       void *user, uint64_t period, int order);

/* 0 means "no limit" for every field; time and volume_fraction must be
   >= 0 (NaN or negative: IBM_ERR_INVALID). With every field 0 a run ends
   only at a phase's IBM_STOP or an error (a NULL stop is one step). */
typedef struct ibm_stop {
    double time;                   /* s */
    double volume_fraction;        /* biofilm volume / box volume */
    size_t agents;
    uint64_t steps;                /* steps of this run call */
} ibm_stop;

typedef enum ibm_stop_reason {
    IBM_STOPPED_TIME = 1, IBM_STOPPED_VOLUME = 2, IBM_STOPPED_AGENTS = 3,
    IBM_STOPPED_STEPS = 4, IBM_STOPPED_PHASE = 5, IBM_STOPPED_ERROR = 6
} ibm_stop_reason;

/* One step: the phases due at w->step in order, then step += 1 and
   time += bio.dt. A phase error stops the step and is returned (the later
   phases do not run, time does not advance); IBM_STOP from a phase finishes
   the step and is returned. */
IBM_API ibm_result ibm_world_step(ibm_world *w);
/* Steps until a stop condition holds; they are checked before each step, so
   a run ends at the first whole step at or after stop->time (a stop time
   within a millionth of a step of a step's end counts as that step). NULL
   stop: one step. Returns IBM_OK or the error (IBM_ERR_INVALID, no step
   run, for a NaN or negative stop time or volume fraction). */
IBM_API ibm_result ibm_run(ibm_world *w, const ibm_stop *stop, ibm_stop_reason *why);

/* ---- 9. Snapshots ------------------------------------------------------ */

/* The state of a run into a caller's buffer and back, for checkpoints and
   restarts. A snapshot is a header (magic "IBMSNAP", format version,
   endianness, sizes of ibm_real and of ids, total length), sections written
   by each module (tag, section version, length, payload) and a CRC-32 of all
   of it. It holds the state (agents, clocks, ledgers, and the modules'
   fields); the configuration (kinetics, parameters, phases) is made again
   from the same scene before loading, and the counts that must agree are
   checked, and so is every agent (ibm_world_snapshot: a group of the world,
   finite numbers, masses >= 0, a unique id below next_id; the clock finite and
   >= 0). Loading another version, a truncated buffer, one with a bad
   checksum or with such an agent is an error with a message and changes
   nothing: every section is checked before any is applied.

   A module provides one function of type ibm_snap_fn that writes, checks or
   loads its sections according to s->mode; ibm_world_snapshot is the core's.
   To save a world with a grid:
       ibm_snap_fn fns[2] = { ibm_world_snapshot, ibm_grid_snapshot };
       void *objs[2] = { w, grid };
       size_t n = ibm_snapshot_size(fns, objs, 2);
       ibm_snapshot_save(fns, objs, 2, buf, n, &n, &log);
       ...
       ibm_snapshot_load(fns, objs, 2, buf, n, &log);                        */
typedef enum ibm_snap_mode {
    IBM_SNAP_SIZE = 0,   /* count the bytes only */
    IBM_SNAP_WRITE = 1,
    IBM_SNAP_CHECK = 2,  /* read and validate, change nothing */
    IBM_SNAP_LOAD = 3
} ibm_snap_mode;

typedef struct ibm_snapshot {
    ibm_snap_mode mode;
    unsigned char *buf;
    size_t cap, pos;
    size_t section_at;        /* offset of the open section's header */
    uint32_t section_version; /* of the section being read */
    ibm_result err;           /* first error; later operations do nothing */
    const ibm_logger *log;
    bool checked;             /* LOAD: ibm_snapshot_load's CHECK pass has run over these bytes, so a
                                 module may skip the checks it made there (ibm_world_snapshot's per-agent
                                 ones); false when a module is called in LOAD mode directly (a caller
                                 that fills an ibm_snapshot itself zero-initialises it first) */
} ibm_snapshot;

typedef ibm_result (*ibm_snap_fn)(void *object, ibm_snapshot *s);

#define IBM_SNAPSHOT_FORMAT 1

IBM_API uint32_t ibm_crc32(uint32_t crc, const void *data, size_t n);   /* crc 0 to start */
IBM_API size_t ibm_snapshot_size(ibm_snap_fn const *fns, void *const *objs, int n);
IBM_API ibm_result ibm_snapshot_save(ibm_snap_fn const *fns, void *const *objs, int n,
                                     void *buf, size_t cap, size_t *written, const ibm_logger *log);
IBM_API ibm_result ibm_snapshot_load(ibm_snap_fn const *fns, void *const *objs, int n,
                                     const void *buf, size_t size, const ibm_logger *log);
/* For modules writing their own sections: */
IBM_API void ibm_snap_begin_section(ibm_snapshot *s, const char tag[4], uint32_t version);
IBM_API void ibm_snap_end_section(ibm_snapshot *s);
IBM_API void ibm_snap_put(ibm_snapshot *s, const void *p, size_t n);     /* SIZE, WRITE */
IBM_API void ibm_snap_get(ibm_snapshot *s, void *p, size_t n);           /* CHECK, LOAD */
/* Bulk data: written from live (WRITE), read into live (LOAD), skipped (CHECK). */
IBM_API void ibm_snap_array(ibm_snapshot *s, void *live, size_t n);
IBM_API void ibm_snap_error(ibm_snapshot *s, ibm_result r, const char *what);
IBM_API bool ibm_snap_writing(const ibm_snapshot *s);
/* The core's state: clocks, ledgers, the pool. In CHECK and LOAD mode the
   whole section is checked before anything is applied, so a direct LOAD
   call that fails also leaves the world as it was. */
IBM_API ibm_result ibm_world_snapshot(void *world, ibm_snapshot *s);

/* NaN or Inf in any agent's position, velocity, force, masses, radii or
   sensed concentrations: IBM_ERR_NOT_FINITE, with a message naming the agent
   id and the quantity (the solute for a sensed concentration).
   The scheduler runs it after every phase unless desc.skip_finite_check. */
IBM_API ibm_result ibm_world_check_finite(const ibm_world *w);
/* Whether every a[0..n-1] is finite (neither NaN nor +-Inf). */
IBM_API bool ibm_all_finite(const ibm_real *a, size_t n);

/* ---- 10. Writers -------------------------------------------------------- */
#ifndef IBM_NO_STDIO
/* id,parent,group,x,y,z,mass,radius,outer_radius,eps_mass,vx,vy,vz */
IBM_API ibm_result ibm_write_agents_csv(const ibm_pool *p, const char *path);
/* One CSV row of the stats (header first when the file is new or empty). */
IBM_API ibm_result ibm_write_stats_csv(const ibm_world *w, const ibm_stats *s, const char *path);
#endif

#ifdef __cplusplus
}
#endif
#endif /* IBM_INCLUDED */

/* ======================================================================== */
/*                              IMPLEMENTATION                              */
/* ======================================================================== */
#if defined(IBM_IMPLEMENTATION) && !defined(IBM_IMPL)
#define IBM_IMPL
#endif

#if defined(IBM_IMPL) && !defined(IBM__IMPL_DONE)
#define IBM__IMPL_DONE

#include <math.h>
#include <string.h>
#include <stdarg.h>
#include <limits.h>
#ifndef IBM_ASSERT
#include <assert.h>
#define IBM_ASSERT(c) assert(c)
#endif
#ifndef IBM_MALLOC
#include <stdlib.h>
#define IBM_MALLOC(sz, ctx) ((void)(ctx), malloc(sz))
#define IBM_FREE(p, ctx) ((void)(ctx), free(p))
#endif
#ifndef IBM_NO_STDIO
#include <stdio.h>
#endif

#define IBM__PI 3.14159265358979323846

/* ---- 2. Results and logging --------------------------------------------- */

IBM_API const char *ibm_result_string(ibm_result r)
{
    switch (r) {
    case IBM_STOP: return "stop requested";
    case IBM_OK: return "ok";
    case IBM_ERR_INVALID: return "invalid parameter";
    case IBM_ERR_POOL_FULL: return "agent pool full";
    case IBM_ERR_NO_MEMORY: return "out of memory or buffer too small";
    case IBM_ERR_DIVERGED: return "solver diverged";
    case IBM_ERR_NOT_FINITE: return "NaN or Inf in the state";
    case IBM_ERR_FORMAT: return "malformed data";
    case IBM_ERR_IO: return "input/output error";
    case IBM_ERR_UNSTABLE: return "time step above the stability limit";
    case IBM_ERR_CAPACITY: return "table full";
    }
    return "unknown result";
}

typedef struct ibm__out { char *buf; size_t size, n; } ibm__out;

static void ibm__putc(ibm__out *o, char c)
{
    if (o->n + 1 < o->size) o->buf[o->n] = c;
    o->n++;
}

static void ibm__puts(ibm__out *o, const char *s)
{
    if (!s) s = "(null)";
    while (*s) ibm__putc(o, *s++);
}

static void ibm__putu(ibm__out *o, unsigned long long v, unsigned base)
{
    char tmp[24];
    int n = 0;
    do { tmp[n++] = "0123456789abcdef"[v % base]; v /= base; } while (v);
    while (n) ibm__putc(o, tmp[--n]);
}

/* v 10^p for a finite v > 0 and the p of ibm__putd (-308 .. 340). 10^p
   overflows a double above p = 308 (v below 1e-292: the smallest normals
   and the subnormals), so a larger p is applied in two factors, 10^300
   first: v 10^300 is at least 4.9e-24, a normal number, and the second
   factor is below 1e41. Up to p = 300 the product is the one it always was. */
static double ibm__scale10(double v, int p)
{
    if (p > 300) return (v * 1e300) * pow(10.0, p - 300);
    return v * pow(10.0, p);
}

/* %g (conv 'g') or %e (conv 'e') with prec digits, without stdio. Rounds to
   the nearest representable digit string; enough for messages. Every
   finite double, subnormals included, gets its digits; the scaled value is
   below 10^18 (sig <= 17 and e at most one off), so it fits the integer. */
static void ibm__putd(ibm__out *o, double v, int prec, char conv)
{
    int sig = conv == 'e' ? prec + 1 : (prec == 0 ? 1 : prec);
    unsigned long long digits, lim;
    char d[20];
    int e, i, nd;
    if (v != v) { ibm__puts(o, "nan"); return; }
    if (v < 0 || (v == 0 && 1.0 / v < 0)) { ibm__putc(o, '-'); v = -v; }
    if (v > 1.7976931348623157e308) { ibm__puts(o, "inf"); return; }
    if (sig > 17) sig = 17;
    lim = 1;
    for (i = 0; i < sig; i++) lim *= 10;
    if (v == 0) { digits = 0; e = 0; }
    else {
        e = (int)floor(log10(v));
        digits = (unsigned long long)floor(ibm__scale10(v, sig - 1 - e) + 0.5);
        if (digits >= lim) { digits = (digits + 5) / 10; e++; }
        if (digits < lim / 10) { digits = (unsigned long long)floor(ibm__scale10(v, sig - e) + 0.5); e--; }
    }
    for (i = sig - 1; i >= 0; i--) { d[i] = (char)('0' + digits % 10); digits /= 10; }
    nd = sig;
    if (conv == 'g') while (nd > 1 && d[nd - 1] == '0') nd--;
    if (conv == 'e' || e < -4 || e >= sig) {
        ibm__putc(o, d[0]);
        if (nd > 1) { ibm__putc(o, '.'); for (i = 1; i < nd; i++) ibm__putc(o, d[i]); }
        ibm__putc(o, 'e');
        ibm__putc(o, e < 0 ? '-' : '+');
        if (e < 0) e = -e;
        if (e < 10) ibm__putc(o, '0');
        ibm__putu(o, (unsigned long long)e, 10);
    } else if (e < 0) {
        ibm__puts(o, "0.");
        for (i = -1; i > e; i--) ibm__putc(o, '0');
        for (i = 0; i < nd; i++) ibm__putc(o, d[i]);
    } else {
        for (i = 0; i <= e; i++) ibm__putc(o, i < nd ? d[i] : '0');
        if (nd > e + 1) { ibm__putc(o, '.'); for (i = e + 1; i < nd; i++) ibm__putc(o, d[i]); }
    }
}

static size_t ibm__vformat(char *buf, size_t size, const char *fmt, va_list ap)
{
    ibm__out o;
    o.buf = buf; o.size = size; o.n = 0;
    for (; *fmt; fmt++) {
        int lng = 0, prec = -1;
        if (*fmt != '%') { ibm__putc(&o, *fmt); continue; }
        fmt++;
        if (*fmt == '.') {
            prec = 0;
            for (fmt++; *fmt >= '0' && *fmt <= '9'; fmt++) prec = prec * 10 + (*fmt - '0');
        }
        while (*fmt == 'l') { lng++; fmt++; }
        if (*fmt == 'z') { lng = 3; fmt++; }
        switch (*fmt) {
        case 's': ibm__puts(&o, va_arg(ap, const char *)); break;
        case 'c': ibm__putc(&o, (char)va_arg(ap, int)); break;
        case 'd': case 'i': {
            long long v = lng == 0 ? va_arg(ap, int) : lng == 1 ? va_arg(ap, long)
                        : lng == 3 ? (long long)va_arg(ap, size_t) : va_arg(ap, long long);
            if (v < 0) { ibm__putc(&o, '-'); ibm__putu(&o, (unsigned long long)(-(v + 1)) + 1u, 10); }
            else ibm__putu(&o, (unsigned long long)v, 10);
            break;
        }
        case 'u': case 'x': {
            unsigned long long v = lng == 0 ? va_arg(ap, unsigned) : lng == 1 ? va_arg(ap, unsigned long)
                                 : lng == 3 ? va_arg(ap, size_t) : va_arg(ap, unsigned long long);
            ibm__putu(&o, v, *fmt == 'x' ? 16u : 10u);
            break;
        }
        case 'g': case 'e': ibm__putd(&o, va_arg(ap, double), prec < 0 ? 6 : prec, *fmt); break;
        case '%': ibm__putc(&o, '%'); break;
        case '\0': fmt--; break;
        default: ibm__putc(&o, '%'); ibm__putc(&o, *fmt); break;
        }
    }
    if (size) buf[o.n < size ? o.n : size - 1] = '\0';
    return o.n;
}

IBM_API size_t ibm_format(char *buf, size_t size, const char *fmt, ...)
{
    size_t n;
    va_list ap;
    va_start(ap, fmt);
    n = ibm__vformat(buf, size, fmt, ap);
    va_end(ap);
    return n;
}

IBM_API void ibm_log(const ibm_logger *log, ibm_log_level level, const char *fmt, ...)
{
    char msg[512];
    va_list ap;
    if (!log || !log->fn) return;
    va_start(ap, fmt);
    ibm__vformat(msg, sizeof msg, fmt, ap);
    va_end(ap);
    log->fn(log->user, level, msg);
}

/* ---- 3. Random numbers -------------------------------------------------- */

IBM_API void ibm_philox4x32(const uint32_t ctr[4], const uint32_t key[2], uint32_t out[4])
{
    uint32_t c0 = ctr[0], c1 = ctr[1], c2 = ctr[2], c3 = ctr[3];
    uint32_t k0 = key[0], k1 = key[1];
    int round;
    for (round = 0; round < 10; round++) {
        uint64_t p0 = (uint64_t)0xD2511F53u * c0;
        uint64_t p1 = (uint64_t)0xCD9E8D57u * c2;
        uint32_t hi0 = (uint32_t)(p0 >> 32), lo0 = (uint32_t)p0;
        uint32_t hi1 = (uint32_t)(p1 >> 32), lo1 = (uint32_t)p1;
        c0 = hi1 ^ c1 ^ k0;
        c1 = lo1;
        c2 = hi0 ^ c3 ^ k1;
        c3 = lo0;
        k0 += 0x9E3779B9u;
        k1 += 0xBB67AE85u;
    }
    out[0] = c0; out[1] = c1; out[2] = c2; out[3] = c3;
}

IBM_API ibm_rng ibm_rng_make(uint64_t seed, uint64_t id, uint64_t step, uint32_t purpose)
{
    /* The stream's key is a Philox hash of (seed, purpose, high half of the
       step) under a fixed key; the counter is (id, low half of the step,
       block). So every (seed, id, step, purpose) has its own stream of 2^34
       words, and no stream overlaps another (keys collide with probability
       2^-64). */
    static const uint32_t fixed[2] = { 0x5bd1e995u, 0x68e31da4u };
    uint32_t in[4], k[4];
    ibm_rng r;
    in[0] = (uint32_t)seed; in[1] = (uint32_t)(seed >> 32);
    in[2] = purpose;        in[3] = (uint32_t)(step >> 32);
    ibm_philox4x32(in, fixed, k);
    r.key[0] = k[0];
    r.key[1] = k[1];
    r.ctr[0] = (uint32_t)id;
    r.ctr[1] = (uint32_t)(id >> 32);
    r.ctr[2] = (uint32_t)step;
    r.ctr[3] = 0;           /* the block of 4 words */
    r.out[0] = r.out[1] = r.out[2] = r.out[3] = 0;
    r.used = 4;
    return r;
}

IBM_API uint32_t ibm_rng_u32(ibm_rng *r)
{
    if (r->used == 4) {
        ibm_philox4x32(r->ctr, r->key, r->out);
        r->ctr[3]++;
        r->used = 0;
    }
    return r->out[r->used++];
}

IBM_API double ibm_rng_uniform(ibm_rng *r)
{
    uint32_t a = ibm_rng_u32(r) >> 5, b = ibm_rng_u32(r) >> 6;
    return ((double)a * 67108864.0 + (double)b) * (1.0 / 9007199254740992.0);
}

IBM_API double ibm_rng_normal(ibm_rng *r)
{
    double u1 = 1.0 - ibm_rng_uniform(r);   /* (0, 1]: log is finite */
    double u2 = ibm_rng_uniform(r);
    return sqrt(-2.0 * log(u1)) * cos(2.0 * IBM__PI * u2);
}

IBM_API void ibm_rng_direction(ibm_rng *r, ibm_real out[3])
{
    /* Archimedes: z uniform on [-1, 1] and the azimuth uniform give a uniform
       point on the sphere (NUFEB's polar angle uniform in [0, pi) does not). */
    double z = 2.0 * ibm_rng_uniform(r) - 1.0;
    double phi = 2.0 * IBM__PI * ibm_rng_uniform(r);
    double s = sqrt(1.0 - z * z);
    out[0] = s * cos(phi);
    out[1] = s * sin(phi);
    out[2] = z;
}

/* ---- 4. The agent pool -------------------------------------------------- */

/* Offsets of the arrays of one memory block. Every size is computed with
   overflow checks: a capacity whose bytes do not fit a size_t sets
   overflow, and the size asked of it is then SIZE_MAX (no block can be that
   large), instead of a small wrapped-around size that would be accepted
   and overrun. */
typedef struct ibm__arena { char *base; size_t off; bool overflow; } ibm__arena;

/* n items of size bytes, at the next multiple of 64 bytes. The end stays
   below SIZE_MAX - 64, so that the block's size (64 more) is below the
   SIZE_MAX that means overflow. */
static void *ibm__take(ibm__arena *a, size_t n, size_t size)
{
    size_t o;
    if (a->overflow || (size != 0 && n > SIZE_MAX / size) || a->off > SIZE_MAX - 128u) { a->overflow = true; return NULL; }
    o = (a->off + 63u) & ~(size_t)63u;                  /* <= SIZE_MAX - 65 */
    if (n * size >= SIZE_MAX - 64u - o) { a->overflow = true; return NULL; }
    a->off = o + n * size;
    return a->base ? (void *)(a->base + o) : NULL;
}

/* The block's size: its arrays and 64 bytes to align its start; SIZE_MAX on overflow. */
static size_t ibm__arena_size(const ibm__arena *a)
{
    return a->overflow ? SIZE_MAX : a->off + 64u;
}

static void ibm__pool_layout(ibm_pool *p, ibm__arena *a, size_t cap, int ns)
{
    const size_t R = sizeof(ibm_real);
    p->x = (ibm_real *)ibm__take(a, cap, R);  p->y = (ibm_real *)ibm__take(a, cap, R);  p->z = (ibm_real *)ibm__take(a, cap, R);
    p->vx = (ibm_real *)ibm__take(a, cap, R); p->vy = (ibm_real *)ibm__take(a, cap, R); p->vz = (ibm_real *)ibm__take(a, cap, R);
    p->fx = (ibm_real *)ibm__take(a, cap, R); p->fy = (ibm_real *)ibm__take(a, cap, R); p->fz = (ibm_real *)ibm__take(a, cap, R);
    p->mass = (ibm_real *)ibm__take(a, cap, R);
    p->radius = (ibm_real *)ibm__take(a, cap, R);
    p->outer_radius = (ibm_real *)ibm__take(a, cap, R);
    p->eps_mass = (ibm_real *)ibm__take(a, cap, R);
    p->group = (int32_t *)ibm__take(a, cap, sizeof(int32_t));
    p->id = (uint64_t *)ibm__take(a, cap, sizeof(uint64_t));
    p->parent = (uint64_t *)ibm__take(a, cap, sizeof(uint64_t));
    p->conc = (ibm_real *)ibm__take(a, cap, R * (size_t)(ns > 0 ? ns : 1));
    p->scratch = (uint64_t *)ibm__take(a, cap, sizeof(uint64_t));
}

IBM_API size_t ibm_pool_mem_size(size_t capacity, int n_solutes)
{
    ibm_pool p;
    ibm__arena a;
    a.base = NULL; a.off = 0; a.overflow = false;
    ibm__pool_layout(&p, &a, capacity, n_solutes);
    return ibm__arena_size(&a);
}

IBM_API ibm_result ibm_pool_init(ibm_pool *p, size_t capacity, int n_solutes, void *mem, size_t bytes)
{
    ibm__arena a;
    size_t pad, need;
    IBM_ASSERT(p && mem);
    if (capacity == 0 || n_solutes < 0 || n_solutes > IBM_MAX_SOLUTES) return IBM_ERR_INVALID;
    need = ibm_pool_mem_size(capacity, n_solutes);
    if (need == SIZE_MAX) return IBM_ERR_INVALID;   /* its bytes overflow a size_t */
    if (bytes < need) return IBM_ERR_NO_MEMORY;
    memset(p, 0, sizeof *p);
    pad = (64u - (size_t)((uintptr_t)mem & 63u)) & 63u;
    a.base = (char *)mem + pad;
    a.off = 0; a.overflow = false;
    ibm__pool_layout(p, &a, capacity, n_solutes);
    p->capacity = capacity;
    p->n_solutes = n_solutes;
    p->next_id = 1;
    return IBM_OK;
}

static void ibm__pool_set(ibm_pool *p, size_t i, const ibm_agent *a)
{
    p->x[i] = a->x; p->y[i] = a->y; p->z[i] = a->z;
    p->vx[i] = a->vx; p->vy[i] = a->vy; p->vz[i] = a->vz;
    p->fx[i] = a->fx; p->fy[i] = a->fy; p->fz[i] = a->fz;
    p->mass[i] = a->mass; p->radius[i] = a->radius;
    p->outer_radius[i] = a->outer_radius; p->eps_mass[i] = a->eps_mass;
    p->group[i] = a->group; p->id[i] = a->id; p->parent[i] = a->parent;
}

IBM_API ibm_agent ibm_pool_get(const ibm_pool *p, size_t i)
{
    ibm_agent a;
    IBM_ASSERT(p && i < p->count);
    a.x = p->x[i]; a.y = p->y[i]; a.z = p->z[i];
    a.vx = p->vx[i]; a.vy = p->vy[i]; a.vz = p->vz[i];
    a.fx = p->fx[i]; a.fy = p->fy[i]; a.fz = p->fz[i];
    a.mass = p->mass[i]; a.radius = p->radius[i];
    a.outer_radius = p->outer_radius[i]; a.eps_mass = p->eps_mass[i];
    a.group = p->group[i]; a.id = p->id[i]; a.parent = p->parent[i];
    return a;
}

IBM_API ibm_result ibm_pool_add(ibm_pool *p, const ibm_agent *a, size_t *index_out)
{
    size_t i;
    int s;
    IBM_ASSERT(p && a);
    if (p->count >= p->capacity) return IBM_ERR_POOL_FULL;
    i = p->count++;
    ibm__pool_set(p, i, a);
    p->id[i] = p->next_id++;
    for (s = 0; s < p->n_solutes; s++) p->conc[i * (size_t)p->n_solutes + (size_t)s] = 0;
    if (index_out) *index_out = i;
    return IBM_OK;
}

/* Copies every field of agent src into slot dst. */
static void ibm__pool_copy(ibm_pool *p, size_t dst, size_t src)
{
    size_t ns = (size_t)p->n_solutes;
    ibm_agent a = ibm_pool_get(p, src);
    ibm__pool_set(p, dst, &a);
    if (ns) memmove(p->conc + dst * ns, p->conc + src * ns, ns * sizeof(ibm_real));
}

IBM_API void ibm_pool_remove(ibm_pool *p, size_t i)
{
    IBM_ASSERT(p && i < p->count);
    if (i != p->count - 1) ibm__pool_copy(p, i, p->count - 1);
    p->count--;
}

static void ibm__gather_real(ibm_real *a, const size_t *order, size_t n, size_t stride, size_t k, ibm_real *tmp)
{
    size_t i;
    for (i = 0; i < n; i++) tmp[i] = a[order[i] * stride + k];
    for (i = 0; i < n; i++) a[i * stride + k] = tmp[i];
}

static void ibm__gather_u64(uint64_t *a, const size_t *order, size_t n, uint64_t *tmp)
{
    size_t i;
    for (i = 0; i < n; i++) tmp[i] = a[order[i]];
    for (i = 0; i < n; i++) a[i] = tmp[i];
}

IBM_API ibm_result ibm_pool_permute(ibm_pool *p, const size_t *order)
{
    size_t i, n, s, ns;
    ibm_real *tmp;
    ibm_real *reals[13];
    int k;
    IBM_ASSERT(p != NULL);
    n = p->count; ns = (size_t)p->n_solutes;
    tmp = (ibm_real *)(void *)p->scratch;
    IBM_ASSERT(order || n == 0);
    /* Check that order is a permutation before anything moves. */
    for (i = 0; i < n; i++) p->scratch[i] = 0;
    for (i = 0; i < n; i++) {
        if (order[i] >= n || p->scratch[order[i]]) return IBM_ERR_INVALID;
        p->scratch[order[i]] = 1;
    }
    reals[0] = p->x; reals[1] = p->y; reals[2] = p->z;
    reals[3] = p->vx; reals[4] = p->vy; reals[5] = p->vz;
    reals[6] = p->fx; reals[7] = p->fy; reals[8] = p->fz;
    reals[9] = p->mass; reals[10] = p->radius; reals[11] = p->outer_radius; reals[12] = p->eps_mass;
    for (k = 0; k < 13; k++) ibm__gather_real(reals[k], order, n, 1, 0, tmp);
    for (s = 0; s < ns; s++) ibm__gather_real(p->conc, order, n, ns, s, tmp);
    ibm__gather_u64(p->id, order, n, p->scratch);
    ibm__gather_u64(p->parent, order, n, p->scratch);
    for (i = 0; i < n; i++) p->scratch[i] = (uint64_t)(int64_t)p->group[order[i]];
    for (i = 0; i < n; i++) p->group[i] = (int32_t)(int64_t)p->scratch[i];
    return IBM_OK;
}

IBM_API size_t ibm_pool_find(const ibm_pool *p, uint64_t id)
{
    size_t i;
    IBM_ASSERT(p != NULL);
    for (i = 0; i < p->count; i++) if (p->id[i] == id) return i;
    return (size_t)-1;
}

IBM_API void ibm_pool_fill_conc(ibm_pool *p, const ibm_real *conc)
{
    size_t i, ns;
    IBM_ASSERT(p && (conc || p->n_solutes == 0 || p->count == 0));
    ns = (size_t)p->n_solutes;
    for (i = 0; i < p->count; i++) memcpy(p->conc + i * ns, conc, ns * sizeof(ibm_real));
}

/* ---- 5. Kinetics -------------------------------------------------------- */

IBM_API ibm_real ibm_monod(ibm_real S, ibm_real K)
{
    if (K == 0) return 1;
    if (S < 0) S = 0;
    return S / (K + S);
}

IBM_API ibm_real ibm_inhibition(ibm_real S, ibm_real K)
{
    if (K == 0) return 1;
    if (S < 0) S = 0;
    return K / (K + S);
}

/* Value of one factor and its derivative with respect to its solute. */
static ibm_real ibm__factor(const ibm_factor *f, ibm_real S, ibm_real *dfdS)
{
    ibm_real den;
    if (f->K == 0) { *dfdS = 0; return 1; }
    if (S < 0) { /* read as 0; the one-sided derivative keeps Newton moving up */
        S = 0;
    }
    den = f->K + S;
    if (f->kind == IBM_MONOD) { *dfdS = f->K / (den * den); return S / den; }
    *dfdS = -f->K / (den * den);
    return f->K / den;
}

IBM_API void ibm_kinetics_eval(const ibm_kinetics *k, const ibm_real *conc, int group, ibm_rates *out)
{
    int g, s, p, j, l;
    int g0 = group < 0 ? 0 : group, g1 = group < 0 ? k->n_groups : group + 1;
    IBM_ASSERT(k && out && group < k->n_groups);
    for (g = g0; g < g1; g++) {
        out->growth[g] = out->loss[g] = out->eps[g] = 0;
        for (s = 0; s < k->n_solutes; s++) out->q[g][s] = out->dq[g][s] = 0;
    }
    for (p = 0; p < k->n_processes; p++) {
        const ibm_process *pr = &k->process[p];
        ibm_real f[IBM_MAX_FACTORS], df[IBM_MAX_FACTORS], rate = pr->rate_max;
        g = pr->group;
        if (g < g0 || g >= g1) continue;
        for (j = 0; j < pr->n_factors; j++) {
            f[j] = ibm__factor(&pr->factor[j], conc[pr->factor[j].solute], &df[j]);
            rate *= f[j];
        }
        if (pr->kind == IBM_GROWTH) { out->growth[g] += rate; out->eps[g] += pr->eps_yield * rate; }
        else out->loss[g] += rate;
        for (s = 0; s < k->n_solutes; s++) {
            ibm_real drate = 0;
            if (pr->stoich[s] == 0) continue;
            out->q[g][s] += pr->stoich[s] * rate;
            /* d rate / d S_s: product rule over the factors of solute s */
            for (j = 0; j < pr->n_factors; j++) {
                ibm_real t;
                if (pr->factor[j].solute != s) continue;
                t = pr->rate_max * df[j];
                for (l = 0; l < pr->n_factors; l++) if (l != j) t *= f[l];
                drate += t;
            }
            out->dq[g][s] += pr->stoich[s] * drate;
        }
    }
}

IBM_API void ibm_kinetics_reaction(const ibm_kinetics *k, const ibm_real *conc,
                                   const ibm_real *density, ibm_real *R, ibm_real *dR)
{
    ibm_rates r;
    int g, s;
    ibm_kinetics_eval(k, conc, -1, &r);
    for (s = 0; s < k->n_solutes; s++) {
        ibm_real sum = 0, dsum = 0;
        for (g = 0; g < k->n_groups; g++) {
            if (density[g] == 0) continue;
            sum += density[g] * r.q[g][s];
            dsum += density[g] * r.dq[g][s];
        }
        R[s] = sum;
        if (dR) dR[s] = dsum;
    }
}

static void ibm__name(char *dst, size_t n, const char *src)
{
    size_t i;
    for (i = 0; i + 1 < n && src[i]; i++) dst[i] = src[i];
    for (; i < n; i++) dst[i] = '\0';
}

static ibm_group ibm__group(const char *name, ibm_real density, ibm_real div_d, ibm_real death_d,
                            int dead, ibm_real eps_ratio, bool active)
{
    ibm_group g;
    memset(&g, 0, sizeof g);
    ibm__name(g.name, sizeof g.name, name);
    g.density = density; g.div_diameter = div_d; g.death_diameter = death_d;
    g.dead_group = dead; g.eps_ratio = eps_ratio; g.active = active;
    return g;
}

static ibm_process *ibm__process(ibm_kinetics *k, const char *name, int group, ibm_process_kind kind, ibm_real rate)
{
    ibm_process *p = &k->process[k->n_processes++];
    memset(p, 0, sizeof *p);
    ibm__name(p->name, sizeof p->name, name);
    p->group = group; p->kind = kind; p->rate_max = rate;
    return p;
}

static void ibm__factor_add(ibm_process *p, int solute, ibm_factor_kind kind, ibm_real K)
{
    ibm_factor *f = &p->factor[p->n_factors++];
    f->solute = solute; f->kind = kind; f->K = K;
}

static void ibm__builtin_groups(ibm_kinetics *k, ibm_real rho_x, ibm_real rho_eps)
{
    k->n_groups = IBM_N_BUILTIN_GROUPS;
    k->group[IBM_HET] = ibm__group("HET", rho_x, 1.36e-6, 0.8e-6, IBM_INERT, 1.25, true);
    k->group[IBM_AOB] = ibm__group("AOB", rho_x, 1.36e-6, 0.8e-6, IBM_INERT, 0, true);
    k->group[IBM_NOB] = ibm__group("NOB", rho_x, 1.36e-6, 0.8e-6, IBM_INERT, 0, true);
    k->group[IBM_EPS] = ibm__group("EPS", rho_eps, 0, 0, -1, 0, false);
    k->group[IBM_INERT] = ibm__group("inert", rho_x, 0, 0, -1, 0, false);
    k->eps_group = IBM_EPS;
    k->eps_density = rho_eps;
}

IBM_API void ibm_kinetics_preset_table1(ibm_kinetics *k)
{
    const ibm_real mu_m = 1.0 / 3600.0, b = 1.33e-2 / 3600.0, Ks = 3.5e-5, Y = 0.61, Y_eps = 0.18;
    ibm_process *p;
    memset(k, 0, sizeof *k);
    k->n_solutes = 1;
    ibm__name(k->solute[IBM_SUB].name, sizeof k->solute[0].name, "S");
    ibm__builtin_groups(k, 150.0, 30.0);
    p = ibm__process(k, "HET growth", IBM_HET, IBM_GROWTH, mu_m);
    ibm__factor_add(p, IBM_SUB, IBM_MONOD, Ks);
    p->stoich[IBM_SUB] = -1.0 / Y;
    p->eps_yield = Y_eps / Y;
    ibm__process(k, "HET decay", IBM_HET, IBM_LOSS, b);
    p = ibm__process(k, "EPS decay", IBM_EPS, IBM_LOSS, b);
    p->stoich[IBM_SUB] = 1.0;
    p = ibm__process(k, "inert decay", IBM_INERT, IBM_LOSS, b);
    p->stoich[IBM_SUB] = 1.0;
}

IBM_API void ibm_kinetics_preset_nitrifier(ibm_kinetics *k)
{
    const ibm_real YH = 0.61, YA = 0.15, YN = 0.041, Yeps = 0.18, eta = 0.6, muH = 6.9e-5;
    const ibm_real ox = 1.0 - YH - Yeps;   /* electron acceptor per substrate */
    const char *names[5] = { "S", "O2", "NH4", "NO2", "NO3" };
    ibm_process *p;
    int s;
    memset(k, 0, sizeof *k);
    k->n_solutes = 5;
    for (s = 0; s < 5; s++) ibm__name(k->solute[s].name, sizeof k->solute[s].name, names[s]);
    ibm__builtin_groups(k, 150.0, 30.0);

    p = ibm__process(k, "HET aerobic", IBM_HET, IBM_GROWTH, muH);
    ibm__factor_add(p, IBM_SUB, IBM_MONOD, 4e-3);
    ibm__factor_add(p, IBM_O2, IBM_MONOD, 2e-4);
    p->stoich[IBM_SUB] = -1.0 / YH; p->stoich[IBM_O2] = -ox / YH; p->eps_yield = Yeps / YH;
    p = ibm__process(k, "HET anoxic NO3", IBM_HET, IBM_GROWTH, eta * muH);
    ibm__factor_add(p, IBM_SUB, IBM_MONOD, 4e-3);
    ibm__factor_add(p, IBM_NO3, IBM_MONOD, 3e-4);
    ibm__factor_add(p, IBM_O2, IBM_INHIBITION, 2e-4);
    p->stoich[IBM_SUB] = -1.0 / YH; p->stoich[IBM_NO3] = -ox / (2.86 * YH); p->eps_yield = Yeps / YH;
    p = ibm__process(k, "HET anoxic NO2", IBM_HET, IBM_GROWTH, eta * muH);
    ibm__factor_add(p, IBM_SUB, IBM_MONOD, 4e-3);
    ibm__factor_add(p, IBM_NO2, IBM_MONOD, 3e-4);
    ibm__factor_add(p, IBM_O2, IBM_INHIBITION, 2e-4);
    p->stoich[IBM_SUB] = -1.0 / YH; p->stoich[IBM_NO2] = -ox / (1.17 * YH); p->eps_yield = Yeps / YH;
    ibm__process(k, "HET decay", IBM_HET, IBM_LOSS, 9.17e-7);
    p = ibm__process(k, "HET maintenance", IBM_HET, IBM_LOSS, 3.694e-6);
    ibm__factor_add(p, IBM_O2, IBM_MONOD, 2e-4);
    p->stoich[IBM_O2] = -1.0;

    p = ibm__process(k, "AOB growth", IBM_AOB, IBM_GROWTH, 2.3727e-5);
    ibm__factor_add(p, IBM_NH4, IBM_MONOD, 1e-3);
    ibm__factor_add(p, IBM_O2, IBM_MONOD, 5e-4);
    p->stoich[IBM_NH4] = -1.0 / YA; p->stoich[IBM_NO2] = 1.0 / YA; p->stoich[IBM_O2] = -(3.42 - YA) / YA;
    ibm__process(k, "AOB decay", IBM_AOB, IBM_LOSS, 1.27314e-6);
    p = ibm__process(k, "AOB maintenance", IBM_AOB, IBM_LOSS, 1.505e-6);
    ibm__factor_add(p, IBM_O2, IBM_MONOD, 5e-4);
    p->stoich[IBM_O2] = -1.0;

    p = ibm__process(k, "NOB growth", IBM_NOB, IBM_GROWTH, 1.6782e-5);
    ibm__factor_add(p, IBM_NO2, IBM_MONOD, 1.3e-3);
    ibm__factor_add(p, IBM_O2, IBM_MONOD, 6.8e-4);
    p->stoich[IBM_NO2] = -1.0 / YN; p->stoich[IBM_NO3] = 1.0 / YN; p->stoich[IBM_O2] = -(1.15 - YN) / YN;
    ibm__process(k, "NOB decay", IBM_NOB, IBM_LOSS, 1.27314e-6);
    p = ibm__process(k, "NOB maintenance", IBM_NOB, IBM_LOSS, 6.94e-7);
    ibm__factor_add(p, IBM_O2, IBM_MONOD, 6.8e-4);
    p->stoich[IBM_O2] = -1.0;

    p = ibm__process(k, "EPS decay", IBM_EPS, IBM_LOSS, 1.96759e-6);
    p->stoich[IBM_SUB] = 1.0;
    p = ibm__process(k, "inert decay", IBM_INERT, IBM_LOSS, 9.17e-7);
    p->stoich[IBM_SUB] = 1.0;
}

/* x is a finite number >= 0 (false for NaN and +-Inf). */
static bool ibm__finite_nonneg(double x) { return x >= 0 && isfinite(x); }

/* One group g of a table of n_groups groups: what it needs by itself (the
   kinetics' eps_group is checked by ibm_kinetics_validate). */
static ibm_result ibm__check_group(const ibm_group *gr, int g, int n_groups, const ibm_logger *log)
{
    if (!(gr->density > 0) || !isfinite(gr->density) || !ibm__finite_nonneg(gr->div_diameter) ||
        !ibm__finite_nonneg(gr->death_diameter)) {
        ibm_log(log, IBM_LOG_ERROR, "group %s: density %g kg/m^3 must be finite and > 0, diameters %g and %g m finite and >= 0",
                gr->name, gr->density, gr->div_diameter, gr->death_diameter);
        return IBM_ERR_INVALID;
    }
    if (gr->div_diameter > 0 && gr->death_diameter >= gr->div_diameter) {
        ibm_log(log, IBM_LOG_ERROR, "group %s: death diameter %g m must be below the division diameter %g m",
                gr->name, gr->death_diameter, gr->div_diameter);
        return IBM_ERR_INVALID;
    }
    if (gr->dead_group < -1 || gr->dead_group >= n_groups || gr->dead_group == g) {
        ibm_log(log, IBM_LOG_ERROR, "group %s: dead_group = %d is not another group or -1", gr->name, gr->dead_group);
        return IBM_ERR_INVALID;
    }
    if (gr->death_diameter > 0 && gr->dead_group < 0) {
        ibm_log(log, IBM_LOG_ERROR, "group %s: has a death diameter but no dead_group", gr->name);
        return IBM_ERR_INVALID;
    }
    if (gr->eps_ratio != 0 && (!(gr->eps_ratio > 1) || !isfinite(gr->eps_ratio))) {
        ibm_log(log, IBM_LOG_ERROR, "group %s: eps_ratio = %g must be finite and > 1 (or 0: no excretion)", gr->name, gr->eps_ratio);
        return IBM_ERR_INVALID;
    }
    return IBM_OK;
}

/* One process of a table of n_groups groups and n_solutes solutes (their
   names in solute[], for the messages). */
static ibm_result ibm__check_process(const ibm_process *pr, int n_groups, int n_solutes, const ibm_solute *solute,
                                     const ibm_logger *log)
{
    int j, s;
    if (pr->group < 0 || pr->group >= n_groups) {
        ibm_log(log, IBM_LOG_ERROR, "process %s: group = %d is outside 0..%d", pr->name, pr->group, n_groups - 1);
        return IBM_ERR_INVALID;
    }
    if (pr->kind != IBM_GROWTH && pr->kind != IBM_LOSS) {
        ibm_log(log, IBM_LOG_ERROR, "process %s: kind = %d is neither IBM_GROWTH (%d) nor IBM_LOSS (%d)",
                pr->name, (int)pr->kind, (int)IBM_GROWTH, (int)IBM_LOSS);
        return IBM_ERR_INVALID;
    }
    if (!ibm__finite_nonneg(pr->rate_max) || !ibm__finite_nonneg(pr->eps_yield)) {
        ibm_log(log, IBM_LOG_ERROR, "process %s: rate_max = %g 1/s and eps_yield = %g must be finite and >= 0",
                pr->name, pr->rate_max, pr->eps_yield);
        return IBM_ERR_INVALID;
    }
    if (pr->n_factors < 0 || pr->n_factors > IBM_MAX_FACTORS) {
        ibm_log(log, IBM_LOG_ERROR, "process %s: n_factors = %d is outside 0..%d", pr->name, pr->n_factors, IBM_MAX_FACTORS);
        return IBM_ERR_INVALID;
    }
    for (j = 0; j < pr->n_factors; j++) {
        const ibm_factor *f = &pr->factor[j];
        if (f->solute < 0 || f->solute >= n_solutes || !ibm__finite_nonneg(f->K) ||
            (f->kind != IBM_MONOD && f->kind != IBM_INHIBITION)) {
            ibm_log(log, IBM_LOG_ERROR, "process %s: factor %d on solute %d with K = %g and kind %d: solute must be "
                    "0..%d, K finite and >= 0, the kind IBM_MONOD or IBM_INHIBITION",
                    pr->name, j, f->solute, f->K, (int)f->kind, n_solutes - 1);
            return IBM_ERR_INVALID;
        }
    }
    for (s = 0; s < n_solutes; s++) {
        if (!isfinite(pr->stoich[s])) {
            ibm_log(log, IBM_LOG_ERROR, "process %s: stoichiometry of %s is not finite", pr->name, solute[s].name);
            return IBM_ERR_INVALID;
        }
    }
    return IBM_OK;
}

IBM_API ibm_result ibm_kinetics_validate(const ibm_kinetics *k, const ibm_logger *log)
{
    int g, p;
    ibm_result r;
    IBM_ASSERT(k != NULL);
    if (k->n_solutes < 0 || k->n_solutes > IBM_MAX_SOLUTES) {
        ibm_log(log, IBM_LOG_ERROR, "kinetics: n_solutes = %d is outside 0..%d (IBM_MAX_SOLUTES)", k->n_solutes, IBM_MAX_SOLUTES);
        return IBM_ERR_INVALID;
    }
    if (k->n_groups < 1 || k->n_groups > IBM_MAX_GROUPS) {
        ibm_log(log, IBM_LOG_ERROR, "kinetics: n_groups = %d is outside 1..%d (IBM_MAX_GROUPS)", k->n_groups, IBM_MAX_GROUPS);
        return IBM_ERR_INVALID;
    }
    if (k->n_processes < 0 || k->n_processes > IBM_MAX_PROCESSES) {
        ibm_log(log, IBM_LOG_ERROR, "kinetics: n_processes = %d is outside 0..%d (IBM_MAX_PROCESSES)", k->n_processes, IBM_MAX_PROCESSES);
        return IBM_ERR_INVALID;
    }
    if (k->eps_group < -1 || k->eps_group >= k->n_groups) {
        ibm_log(log, IBM_LOG_ERROR, "kinetics: eps_group = %d is not a group (0..%d) or -1", k->eps_group, k->n_groups - 1);
        return IBM_ERR_INVALID;
    }
    if (!(k->eps_density > 0) || !isfinite(k->eps_density)) {
        ibm_log(log, IBM_LOG_ERROR, "kinetics: eps_density = %g kg/m^3 must be finite and > 0", k->eps_density);
        return IBM_ERR_INVALID;
    }
    for (g = 0; g < k->n_groups; g++) {
        const ibm_group *gr = &k->group[g];
        if ((r = ibm__check_group(gr, g, k->n_groups, log)) != IBM_OK) return r;
        if (gr->eps_ratio > 0 && k->eps_group < 0) {
            ibm_log(log, IBM_LOG_ERROR, "group %s: excretes EPS but the kinetics have no eps_group", gr->name);
            return IBM_ERR_INVALID;
        }
    }
    for (p = 0; p < k->n_processes; p++)
        if ((r = ibm__check_process(&k->process[p], k->n_groups, k->n_solutes, k->solute, log)) != IBM_OK) return r;
    return IBM_OK;
}

/* The add functions have no logger: they refuse (IBM_ERR_INVALID, nothing
   added) what no later table can make valid, against the table's fixed
   sizes, since groups and solutes may still be added after; the rest is
   ibm_kinetics_validate's, which names it. */
IBM_API ibm_result ibm_kinetics_add_group(ibm_kinetics *k, const ibm_group *g, int *index_out)
{
    IBM_ASSERT(k && g);
    if (k->n_groups < 0 || k->n_groups > IBM_MAX_GROUPS) return IBM_ERR_INVALID;
    if (k->n_groups == IBM_MAX_GROUPS) return IBM_ERR_CAPACITY;
    if (ibm__check_group(g, k->n_groups, IBM_MAX_GROUPS, NULL) != IBM_OK) return IBM_ERR_INVALID;
    k->group[k->n_groups] = *g;
    if (index_out) *index_out = k->n_groups;
    k->n_groups++;
    return IBM_OK;
}

IBM_API ibm_result ibm_kinetics_add_process(ibm_kinetics *k, const ibm_process *p)
{
    IBM_ASSERT(k && p);
    if (k->n_processes < 0 || k->n_processes > IBM_MAX_PROCESSES) return IBM_ERR_INVALID;
    if (k->n_processes == IBM_MAX_PROCESSES) return IBM_ERR_CAPACITY;
    if (ibm__check_process(p, IBM_MAX_GROUPS, IBM_MAX_SOLUTES, k->solute, NULL) != IBM_OK) return IBM_ERR_INVALID;
    k->process[k->n_processes++] = *p;
    return IBM_OK;
}

/* ---- 6. The world and the biological step ------------------------------- */

IBM_API ibm_bio_params ibm_bio_default_params(void)
{
    ibm_bio_params b;
    b.dt = 1000.0;
    b.integrator = IBM_EULER;
    b.split_min = 0.4; b.split_max = 0.6;
    b.eps_keep_min = 0.4; b.eps_keep_max = 0.6;
    b.removal_diameter = 1e-7;
    return b;
}

IBM_API ibm_world_desc ibm_world_default_desc(void)
{
    ibm_world_desc d;
    memset(&d, 0, sizeof d);
    ibm_kinetics_preset_table1(&d.kinetics);
    d.bio = ibm_bio_default_params();
    d.box.lx = 100e-6; d.box.ly = 40e-6; d.box.lz = 100e-6;
    d.seed = 1;
    return d;
}

/* Voxels of side h along a box side of length len, rounded; 0 when that is
   no int (an infinite or NaN box, or a side of more than INT_MAX voxels):
   the conversion of such a double to int is undefined, and
   ibm__check_desc refuses the box before it uses the count. */
static int ibm__voxel_count(double len, double h)
{
    double n = floor(len / h + 0.5);
    return n >= 0 && n <= (double)INT_MAX ? (int)n : 0;
}

/* Voxels a grid can be made of: positive counts, a positive finite side
   (ibm__check_desc's test of the world's, ibm_diag_structure's of any). */
static bool ibm__voxels_valid(ibm_voxels v)
{
    return v.nx > 0 && v.ny > 0 && v.nz > 0 && v.h > 0 && isfinite(v.h);
}

static bool ibm__default_voxels(const ibm_world_desc *d)
{
    return d->voxels.nx == 0 && d->voxels.ny == 0 && d->voxels.nz == 0 && d->voxels.h == 0;
}

static ibm_voxels ibm__voxels_of(const ibm_world_desc *d)
{
    /* default: the paper's voxel (Lz / 30, 3.33 um in every paper box),
       as many as tile the box */
    ibm_voxels v = d->voxels;
    if (ibm__default_voxels(d) && d->box.lz > 0) {
        v.nz = 30;
        v.h = d->box.lz / 30.0;
        v.nx = ibm__voxel_count(d->box.lx, v.h);
        v.ny = ibm__voxel_count(d->box.ly, v.h);
    }
    return v;
}

typedef struct ibm__world_mem {
    size_t pool_off, events_off, filled_off, column_off, mass_off, eps_off, radius_off, outer_off, group_off, total;
} ibm__world_mem;

/* The offset of the next array of n items of size bytes, which it takes. */
static size_t ibm__take_at(ibm__arena *a, size_t n, size_t size)
{
    size_t at;
    ibm__take(a, 0, 1);          /* aligns a->off */
    at = a->off;
    ibm__take(a, n, size);
    return at;
}

/* The world's block; total is SIZE_MAX when its size overflows a size_t. */
static ibm__world_mem ibm__world_layout(const ibm_world_desc *d)
{
    ibm__world_mem m;
    ibm__arena a;
    ibm_voxels v = ibm__voxels_of(d);
    size_t nx = (size_t)(v.nx > 0 ? v.nx : 1), ny = (size_t)(v.ny > 0 ? v.ny : 1), nz = (size_t)(v.nz > 0 ? v.nz : 1);
    size_t columns = nx <= SIZE_MAX / ny ? nx * ny : SIZE_MAX;   /* SIZE_MAX columns overflow below */
    a.base = NULL; a.off = 0; a.overflow = false;
    m.pool_off = ibm__take_at(&a, 1, ibm_pool_mem_size(d->capacity, d->kinetics.n_solutes));
    m.events_off = ibm__take_at(&a, d->capacity, sizeof(size_t));
    m.mass_off = ibm__take_at(&a, d->capacity, sizeof(ibm_real));
    m.eps_off = ibm__take_at(&a, d->capacity, sizeof(ibm_real));
    m.radius_off = ibm__take_at(&a, d->capacity, sizeof(ibm_real));
    m.outer_off = ibm__take_at(&a, d->capacity, sizeof(ibm_real));
    m.group_off = ibm__take_at(&a, d->capacity, sizeof(int));
    m.filled_off = ibm__take_at(&a, columns, nz);
    m.column_off = ibm__take_at(&a, columns, sizeof(int));
    m.total = ibm__arena_size(&a);
    return m;
}

/* What ibm_world_create allocates before the world's block: the struct. */
static size_t ibm__world_head(void)
{
    return (sizeof(ibm_world) + 63u) & ~(size_t)63u;
}

/* Whether the world of d, and ibm_world_create's head before it, fit a size_t. */
static bool ibm__world_fits(const ibm_world_desc *d)
{
    size_t total = ibm__world_layout(d).total;
    return total != SIZE_MAX && total <= SIZE_MAX - ibm__world_head();
}

/* The most agents of a world like d that fit (d does not); 0: none, the
   voxels alone are too many. Bisection: on the error path only. */
static size_t ibm__world_max_capacity(const ibm_world_desc *d)
{
    ibm_world_desc t = *d;
    size_t lo = 1, hi = d->capacity;   /* lo fits, hi does not */
    t.capacity = 1;
    if (!ibm__world_fits(&t)) return 0;
    while (hi - lo > 1) {
        t.capacity = lo + (hi - lo) / 2;
        if (ibm__world_fits(&t)) lo = t.capacity; else hi = t.capacity;
    }
    return lo;
}

IBM_API size_t ibm_world_mem_size(const ibm_world_desc *d)
{
    return ibm__world_layout(d).total;
}

static ibm_result ibm__check_desc(const ibm_world_desc *d, const ibm_logger *log)
{
    ibm_voxels v = ibm__voxels_of(d);
    const ibm_bio_params *b = &d->bio;
    ibm_result r;
    if (d->capacity == 0) {
        ibm_log(log, IBM_LOG_ERROR, "world: capacity = 0; set the maximum number of agents");
        return IBM_ERR_INVALID;
    }
    if (!(b->dt > 0) || !isfinite(b->dt)) {
        ibm_log(log, IBM_LOG_ERROR, "biology: dt = %g s must be > 0", b->dt);
        return IBM_ERR_INVALID;
    }
    if (b->integrator != IBM_EULER && b->integrator != IBM_EXACT) {
        ibm_log(log, IBM_LOG_ERROR, "biology: integrator = %d is neither IBM_EULER nor IBM_EXACT", (int)b->integrator);
        return IBM_ERR_INVALID;
    }
    if (!(b->split_min > 0) || !(b->split_min <= b->split_max) || !(b->split_max < 1)) {
        ibm_log(log, IBM_LOG_ERROR, "biology: division split [%g, %g] must satisfy 0 < min <= max < 1", b->split_min, b->split_max);
        return IBM_ERR_INVALID;
    }
    if (!(b->eps_keep_min >= 0) || !(b->eps_keep_min <= b->eps_keep_max) || !(b->eps_keep_max < 1)) {
        ibm_log(log, IBM_LOG_ERROR, "biology: EPS kept at excretion [%g, %g] must satisfy 0 <= min <= max < 1", b->eps_keep_min, b->eps_keep_max);
        return IBM_ERR_INVALID;
    }
    if (!(b->removal_diameter >= 0) || !isfinite(b->removal_diameter)) {
        ibm_log(log, IBM_LOG_ERROR, "biology: removal_diameter = %g m must be finite and >= 0", b->removal_diameter);
        return IBM_ERR_INVALID;
    }
    /* the box before the voxels: the default voxels are counted from it */
    if (!(d->box.lx > 0) || !(d->box.ly > 0) || !(d->box.lz > 0)) {
        ibm_log(log, IBM_LOG_ERROR, "world: box %g x %g x %g m must be > 0 in every direction", d->box.lx, d->box.ly, d->box.lz);
        return IBM_ERR_INVALID;
    }
    if (!isfinite(d->box.lx) || !isfinite(d->box.ly) || !isfinite(d->box.lz)) {
        ibm_log(log, IBM_LOG_ERROR, "world: box %g x %g x %g m must be finite in every direction", d->box.lx, d->box.ly, d->box.lz);
        return IBM_ERR_INVALID;
    }
    if (ibm__default_voxels(d) && (v.nx < 1 || v.ny < 1)) {
        double h = d->box.lz / 30.0;
        ibm_log(log, IBM_LOG_ERROR, "world: box %g x %g x %g m: the default voxels, cubes of lz / 30 = %g m, would be "
                "%g x %g x 30, and each count must be 1..%d; set desc.voxels or another box",
                d->box.lx, d->box.ly, d->box.lz, h, floor(d->box.lx / h + 0.5), floor(d->box.ly / h + 0.5), INT_MAX);
        return IBM_ERR_INVALID;
    }
    if (!ibm__voxels_valid(v)) {
        ibm_log(log, IBM_LOG_ERROR, "world: diagnostic voxels %d x %d x %d of side %g m must all be > 0 (and the side finite)",
                v.nx, v.ny, v.nz, v.h);
        return IBM_ERR_INVALID;
    }
    if (fabs(v.nx * v.h - d->box.lx) > 1e-9 * d->box.lx || fabs(v.ny * v.h - d->box.ly) > 1e-9 * d->box.ly ||
        fabs(v.nz * v.h - d->box.lz) > 1e-9 * d->box.lz) {
        ibm_log(log, IBM_LOG_ERROR, "world: %d x %d x %d voxels of %g m (%g x %g x %g m) do not tile the box %g x %g x %g m; "
                "set desc.voxels", v.nx, v.ny, v.nz, v.h, v.nx * v.h, v.ny * v.h, v.nz * v.h, d->box.lx, d->box.ly, d->box.lz);
        return IBM_ERR_INVALID;
    }
    r = ibm_kinetics_validate(&d->kinetics, log);
    if (r != IBM_OK) return r;
    if (b->integrator == IBM_EULER) {
        /* forward Euler keeps m >= 0 only while the largest loss rate times dt < 1 */
        int g, p;
        for (g = 0; g < d->kinetics.n_groups; g++) {
            ibm_real loss = 0;
            for (p = 0; p < d->kinetics.n_processes; p++)
                if (d->kinetics.process[p].group == g && d->kinetics.process[p].kind == IBM_LOSS)
                    loss += d->kinetics.process[p].rate_max;
            if (loss * b->dt >= 1) {
                ibm_log(log, IBM_LOG_ERROR, "biology: group %s loses up to %g 1/s; with dt = %g s forward Euler would "
                        "make mass negative (needs loss * dt < 1, dt < %g s); use a smaller dt or IBM_EXACT",
                        d->kinetics.group[g].name, loss, b->dt, 1.0 / loss);
                return IBM_ERR_UNSTABLE;
            }
        }
    }
    /* last: the sizes need the voxels and the solutes checked */
    if (!ibm__world_fits(d)) {
        size_t max = ibm__world_max_capacity(d);
        if (max == 0)
            ibm_log(log, IBM_LOG_ERROR, "world: %d x %d x %d diagnostic voxels need more bytes than a size_t holds (%zu)",
                    v.nx, v.ny, v.nz, (size_t)SIZE_MAX);
        else
            ibm_log(log, IBM_LOG_ERROR, "world: capacity = %zu agents needs more bytes than a size_t holds (%zu); with %d "
                    "solutes and these voxels at most %zu agents fit", d->capacity, (size_t)SIZE_MAX,
                    d->kinetics.n_solutes, max);
        return IBM_ERR_INVALID;
    }
    return IBM_OK;
}

IBM_API ibm_result ibm_world_init(const ibm_world_desc *d, void *mem, size_t bytes, ibm_world *w)
{
    ibm__world_mem m;
    char *base;
    ibm_result r;
    IBM_ASSERT(d && w);
    r = ibm__check_desc(d, &d->logger);
    if (r != IBM_OK) return r;
    m = ibm__world_layout(d);
    if (!mem || bytes < m.total) {
        ibm_log(&d->logger, IBM_LOG_ERROR, "world: memory block of %zu bytes is below the %zu bytes needed", bytes, m.total);
        return IBM_ERR_NO_MEMORY;
    }
    memset(w, 0, sizeof *w);
    base = (char *)mem + ((64u - (size_t)((uintptr_t)mem & 63u)) & 63u);
    r = ibm_pool_init(&w->pool, d->capacity, d->kinetics.n_solutes, base + m.pool_off,
                      ibm_pool_mem_size(d->capacity, d->kinetics.n_solutes));
    if (r != IBM_OK) return r;
    w->events = (size_t *)(void *)(base + m.events_off);
    w->filled = (unsigned char *)(base + m.filled_off);
    w->column = (int *)(void *)(base + m.column_off);
    w->kin = d->kinetics;
    w->bio = d->bio;
    w->box = d->box;
    {
        /* field by field: a struct copy would bring the padding of the
           caller's desc into the world (whose bytes are otherwise all set) */
        const ibm_voxels v = ibm__voxels_of(d);
        w->voxels.nx = v.nx; w->voxels.ny = v.ny; w->voxels.nz = v.nz; w->voxels.h = v.h;
    }
    w->log = d->logger;
    w->seed = d->seed;
    w->clock = d->clock;
    w->clock_user = d->clock_user;
    w->alloc_ctx = d->alloc_ctx;
    w->check_finite = !d->skip_finite_check;
    /* the next masses of a step, kept apart so that a failing step changes nothing */
    w->next_mass = (ibm_real *)(void *)(base + m.mass_off);
    w->next_eps = (ibm_real *)(void *)(base + m.eps_off);
    w->next_radius = (ibm_real *)(void *)(base + m.radius_off);
    w->next_outer = (ibm_real *)(void *)(base + m.outer_off);
    w->next_group = (int *)(void *)(base + m.group_off);
    return IBM_OK;
}

IBM_API ibm_result ibm_world_create(const ibm_world_desc *d, ibm_world **out)
{
    size_t bytes, head = ibm__world_head();
    char *mem;
    ibm_result r;
    IBM_ASSERT(d && out);
    *out = NULL;
    r = ibm__check_desc(d, &d->logger);
    if (r != IBM_OK) return r;
    bytes = head + ibm_world_mem_size(d);
    mem = (char *)IBM_MALLOC(bytes, d->alloc_ctx);
    if (!mem) {
        ibm_log(&d->logger, IBM_LOG_ERROR, "world: allocation of %zu bytes failed", bytes);
        return IBM_ERR_NO_MEMORY;
    }
    r = ibm_world_init(d, mem + head, bytes - head, (ibm_world *)(void *)mem);
    if (r != IBM_OK) { IBM_FREE(mem, d->alloc_ctx); return r; }
    ((ibm_world *)(void *)mem)->owned = mem;
    *out = (ibm_world *)(void *)mem;
    return IBM_OK;
}

IBM_API void ibm_world_destroy(ibm_world *w)
{
    if (w && w->owned) {
        void *ctx = w->alloc_ctx;
        IBM_FREE(w->owned, ctx);
        (void)ctx;
    }
}

/* The sizes of a group's cells, unchecked: the steps call them per agent
   with groups that are valid (checked on entry, on load and by the kinetics),
   so the public functions below check the group once, at the API. */
static ibm_real ibm__radius(const ibm_world *w, int group, ibm_real mass)
{
    return cbrt(3.0 * mass / (4.0 * IBM__PI * w->kin.group[group].density));
}

static ibm_real ibm__outer_radius(const ibm_world *w, int group, ibm_real mass, ibm_real eps_mass)
{
    ibm_real v = mass / w->kin.group[group].density + eps_mass / w->kin.eps_density;
    return cbrt(3.0 * v / (4.0 * IBM__PI));
}

static ibm_real ibm__mass_of_diameter(const ibm_world *w, int group, ibm_real diameter)
{
    return w->kin.group[group].density * IBM__PI / 6.0 * diameter * diameter * diameter;
}

/* A group outside 0..n_groups-1 is a programmer error (the functions return a value, no code). */
IBM_API ibm_real ibm_world_radius(const ibm_world *w, int group, ibm_real mass)
{
    IBM_ASSERT(w && group >= 0 && group < w->kin.n_groups);
    return ibm__radius(w, group, mass);
}

IBM_API ibm_real ibm_world_outer_radius(const ibm_world *w, int group, ibm_real mass, ibm_real eps_mass)
{
    IBM_ASSERT(w && group >= 0 && group < w->kin.n_groups);
    return ibm__outer_radius(w, group, mass, eps_mass);
}

IBM_API ibm_real ibm_world_mass_of_diameter(const ibm_world *w, int group, ibm_real diameter)
{
    IBM_ASSERT(w && group >= 0 && group < w->kin.n_groups);
    return ibm__mass_of_diameter(w, group, diameter);
}

IBM_API ibm_result ibm_world_add_agent(ibm_world *w, int group, ibm_real x, ibm_real y,
                                       ibm_real z, ibm_real mass, size_t *index_out)
{
    ibm_agent a;
    IBM_ASSERT(w != NULL);
    if (group < 0 || group >= w->kin.n_groups) {
        ibm_log(&w->log, IBM_LOG_ERROR, "agent: group %d is outside 0..%d", group, w->kin.n_groups - 1);
        return IBM_ERR_INVALID;
    }
    if (mass == 0) mass = ibm__mass_of_diameter(w, group, 1e-6);
    if (!(mass > 0) || !isfinite(mass)) {
        ibm_log(&w->log, IBM_LOG_ERROR, "agent: mass %g kg must be > 0", mass);
        return IBM_ERR_INVALID;
    }
    if (!(x >= 0 && x <= w->box.lx && y >= 0 && y <= w->box.ly && z >= 0 && z <= w->box.lz)) {
        ibm_log(&w->log, IBM_LOG_ERROR, "agent: position (%g, %g, %g) m is outside the box [0, %g] x [0, %g] x [0, %g]",
                x, y, z, w->box.lx, w->box.ly, w->box.lz);
        return IBM_ERR_INVALID;
    }
    if (w->pool.count >= w->pool.capacity) {
        ibm_log(&w->log, IBM_LOG_ERROR, "agent: pool full (capacity %zu)", w->pool.capacity);
        return IBM_ERR_POOL_FULL;
    }
    memset(&a, 0, sizeof a);
    a.x = x; a.y = y; a.z = z;
    a.mass = mass;
    a.group = group;
    a.radius = a.outer_radius = ibm__radius(w, group, mass);
    return ibm_pool_add(&w->pool, &a, index_out);
}

IBM_API void ibm_world_update_radii(ibm_world *w)
{
    size_t i;
    ibm_pool *p;
    IBM_ASSERT(w != NULL);
    p = &w->pool;
    for (i = 0; i < p->count; i++) {
        p->radius[i] = ibm__radius(w, p->group[i], p->mass[i]);
        p->outer_radius[i] = p->eps_mass[i] > 0
            ? ibm__outer_radius(w, p->group[i], p->mass[i], p->eps_mass[i]) : p->radius[i];
    }
}

/* Eq. 1 for agent i over one step: its next biomass and shell mass, and its
   contributions to the ledger. Pure: reads the world, writes only *L. */
static void ibm__grow(const ibm_world *w, size_t i, ibm_ledger *L, ibm_real *m1, ibm_real *e1)
{
    const ibm_pool *p = &w->pool;
    int g = p->group[i], s;
    ibm_rates r;
    ibm_real m0 = p->mass[i], dt = w->bio.dt, rnet, I, grown, lost, eps;
    ibm_kinetics_eval(&w->kin, p->conc + i * (size_t)p->n_solutes, g, &r);
    rnet = r.growth[g] - r.loss[g];
    /* I = integral of m over the step: m0 dt (Euler) or m0 (e^{r dt} - 1) / r */
    if (w->bio.integrator == IBM_EXACT && rnet != 0) I = m0 * expm1(rnet * dt) / rnet;
    else I = m0 * dt;
    grown = r.growth[g] * I;
    lost = r.loss[g] * I;
    eps = r.eps[g] * I;
    *m1 = m0 + grown - lost;   /* >= 0: init refuses an Euler dt with loss dt >= 1 */
    *e1 = p->eps_mass[i] + eps;
    L->grown[g] += grown;
    L->lost[g] += lost;
    L->eps_produced += eps;
    for (s = 0; s < p->n_solutes; s++) L->solute[s] += r.q[g][s] * I;
}

enum { IBM__EXCRETE = 1, IBM__DIVIDE = 2, IBM__REMOVE = 4 };

/* What happens to an agent of group g with biomass m, shell e, diameter d
   and outer radius ro (the sizes of m and e: 2 ibm__radius, ibm__outer_radius). */
static int ibm__events_sized(const ibm_world *w, int g, ibm_real m, ibm_real e, ibm_real d, ibm_real ro)
{
    const ibm_group *gr = &w->kin.group[g];
    int ev = 0;
    if (d < w->bio.removal_diameter || !(m > 0)) return IBM__REMOVE;
    if (gr->eps_ratio > 0 && e > 0 && 2.0 * ro >= gr->eps_ratio * d) ev |= IBM__EXCRETE;
    if (gr->div_diameter > 0 && d >= gr->div_diameter) ev |= IBM__DIVIDE;
    return ev;
}

/* The same for pool agent i, from the sizes its masses were given
   (ibm__set_size, ibm__spawn: the same cube roots, so the same events
   without taking them again). Within ibm_bio_step every agent's sizes are
   its masses' from pass 2 on: pass 2 sets them, and so do excretion,
   division and the new agents. */
static int ibm__events_now(const ibm_world *w, size_t i)
{
    const ibm_pool *p = &w->pool;
    return ibm__events_sized(w, p->group[i], p->mass[i], p->eps_mass[i], 2.0 * p->radius[i], p->outer_radius[i]);
}

/* Heap sort of idx[0..n) by id[idx[k]], ascending. In place, no allocation. */
static void ibm__sift(size_t *idx, const uint64_t *id, size_t root, size_t n)
{
    for (;;) {
        size_t c = 2 * root + 1, t;
        if (c >= n) return;
        if (c + 1 < n && id[idx[c + 1]] > id[idx[c]]) c++;
        if (id[idx[root]] >= id[idx[c]]) return;
        t = idx[root]; idx[root] = idx[c]; idx[c] = t;
        root = c;
    }
}

static void ibm__sort_by_id(size_t *idx, size_t n, const uint64_t *id)
{
    size_t k, t;
    if (n < 2) return;
    for (k = n / 2; k-- > 0;) ibm__sift(idx, id, k, n);
    for (k = n - 1; k > 0; k--) {
        t = idx[0]; idx[0] = idx[k]; idx[k] = t;
        ibm__sift(idx, id, 0, k);
    }
}

/* A new agent like agent `from` (velocity, sensed concentrations), with a new
   id whose parent is from's id. The caller has checked the capacity. */
static size_t ibm__spawn(ibm_world *w, size_t from, int group, ibm_real mass, ibm_real eps,
                         ibm_real x, ibm_real y, ibm_real z)
{
    ibm_pool *p = &w->pool;
    ibm_agent a;
    size_t j, ns = (size_t)p->n_solutes;
    memset(&a, 0, sizeof a);
    a.x = x; a.y = y; a.z = z;
    a.vx = p->vx[from]; a.vy = p->vy[from]; a.vz = p->vz[from];
    a.mass = mass; a.eps_mass = eps; a.group = group;
    a.radius = ibm__radius(w, group, mass);
    a.outer_radius = eps > 0 ? ibm__outer_radius(w, group, mass, eps) : a.radius;
    a.parent = p->id[from];
    ibm_pool_add(p, &a, &j);
    if (ns) memcpy(p->conc + j * ns, p->conc + from * ns, ns * sizeof(ibm_real));
    return j;
}

static void ibm__set_size(ibm_world *w, size_t i)
{
    ibm_pool *p = &w->pool;
    p->radius[i] = ibm__radius(w, p->group[i], p->mass[i]);
    p->outer_radius[i] = p->eps_mass[i] > 0
        ? ibm__outer_radius(w, p->group[i], p->mass[i], p->eps_mass[i]) : p->radius[i];
}

/* EPS excretion: the shell keeps a random fraction in [eps_keep_min,
   eps_keep_max]; the rest becomes an EPS particle touching the cell's new
   outer surface in a uniformly random direction. */
static void ibm__excrete(ibm_world *w, size_t i)
{
    ibm_pool *p = &w->pool;
    ibm_rng r = ibm_rng_make(w->seed, p->id[i], w->step, IBM_RNG_EXCRETE);
    ibm_real keep = w->bio.eps_keep_min + (w->bio.eps_keep_max - w->bio.eps_keep_min) * ibm_rng_uniform(&r);
    ibm_real dir[3], e_out = p->eps_mass[i] * (1 - keep), dist;
    int ge = w->kin.eps_group;
    ibm_rng_direction(&r, dir);
    p->eps_mass[i] -= e_out;
    ibm__set_size(w, i);
    dist = p->outer_radius[i] + ibm__radius(w, ge, e_out);
    ibm__spawn(w, i, ge, e_out, 0, p->x[i] + dist * dir[0], p->y[i] + dist * dir[1], p->z[i] + dist * dir[2]);
    w->ledger.excretions++;
}

/* Division: mass and shell split by f uniform in [split_min, split_max]; the
   daughters touch (outer surfaces), along a direction uniform on the sphere,
   about the mother's centre of mass. */
static void ibm__divide(ibm_world *w, size_t i)
{
    ibm_pool *p = &w->pool;
    ibm_rng r = ibm_rng_make(w->seed, p->id[i], w->step, IBM_RNG_DIVIDE);
    ibm_real f = w->bio.split_min + (w->bio.split_max - w->bio.split_min) * ibm_rng_uniform(&r);
    ibm_real dir[3], m = p->mass[i], e = p->eps_mass[i], x = p->x[i], y = p->y[i], z = p->z[i];
    ibm_real mb = m - f * m, eb = e - f * e, L;
    size_t j;
    ibm_rng_direction(&r, dir);
    p->mass[i] = m - mb;            /* so that the two masses add up to m exactly */
    p->eps_mass[i] = e - eb;
    ibm__set_size(w, i);
    j = ibm__spawn(w, i, p->group[i], mb, eb, x, y, z);
    L = p->outer_radius[i] + p->outer_radius[j];
    p->x[i] = x + dir[0] * (1 - f) * L; p->y[i] = y + dir[1] * (1 - f) * L; p->z[i] = z + dir[2] * (1 - f) * L;
    p->x[j] = x - dir[0] * f * L;       p->y[j] = y - dir[1] * f * L;       p->z[j] = z - dir[2] * f * L;
    w->ledger.divisions++;
}

static void ibm__ledger_add(ibm_ledger *to, const ibm_ledger *a)
{
    int k;
    for (k = 0; k < IBM_MAX_GROUPS; k++) { to->grown[k] += a->grown[k]; to->lost[k] += a->lost[k]; }
    for (k = 0; k < IBM_MAX_SOLUTES; k++) to->solute[k] += a->solute[k];
    to->eps_produced += a->eps_produced;
    to->removed += a->removed;
    to->divisions += a->divisions; to->excretions += a->excretions;
    to->deaths += a->deaths; to->removals += a->removals;
}

/* The sensed concentrations, agent-major (conc[i * n_solutes + s]): the
   first that is NaN or +-Inf is logged, after the prefix, with its agent
   and solute. One branch-free pass (ibm_all_finite) when all are finite. */
static ibm_result ibm__check_conc(const ibm_world *w, const char *prefix)
{
    const ibm_pool *p = &w->pool;
    const size_t ns = (size_t)p->n_solutes;
    size_t i;
    if (ibm_all_finite(p->conc, p->count * ns)) return IBM_OK;
    for (i = 0; i < p->count * ns; i++)
        if (!isfinite(p->conc[i])) {
            const size_t a = i / ns, sol = i % ns;
            ibm_log(&w->log, IBM_LOG_ERROR, "%sagent id %llu (index %zu): sensed %s = %g is not finite", prefix,
                    (unsigned long long)p->id[a], a, w->kin.solute[sol].name, p->conc[i]);
            break;
        }
    return IBM_ERR_NOT_FINITE;
}

IBM_API ibm_result ibm_bio_step(ibm_world *w)
{
    ibm_pool *p;
    size_t n0, i, k, births = 0, nev = 0, keep;
    ibm_ledger L;
    IBM_ASSERT(w != NULL);
    p = &w->pool;
    n0 = p->count;
    /* A NaN or Inf concentration makes the agent's rates and next mass NaN,
       the removal test (!(m > 0)) then removes it and the ledger turns NaN,
       and the scheduler's finite check after the phase finds nothing left to
       blame: refuse the step before anything changes. (Negative values are
       read as 0 by ibm_kinetics_eval, as documented.) A world made with
       desc.skip_finite_check skips this pass too, as it skips the
       scheduler's checks. */
    if (w->check_finite && !ibm_all_finite(p->conc, n0 * (size_t)p->n_solutes)) {
        char prefix[96];
        ibm_format(prefix, sizeof prefix, "biology: step %llu refused, nothing was changed: ", (unsigned long long)w->step);
        return ibm__check_conc(w, prefix);
    }
    memset(&L, 0, sizeof L);

    /* Pass 1: the step's results into scratch, so that nothing changes if
       the new agents would not fit: the masses, the group after the death
       check (an agent below its group's death diameter joins dead_group)
       and the sizes, the cube roots taken once (pass 2 commits them, as
       ibm__set_size would give them), and the events they give. */
    for (i = 0; i < n0; i++) {
        const int g0 = p->group[i];
        const ibm_group *gr = &w->kin.group[g0];
        ibm_real m, e, r;
        int g, ev;
        ibm__grow(w, i, &L, &w->next_mass[i], &w->next_eps[i]);
        m = w->next_mass[i]; e = w->next_eps[i];
        r = ibm__radius(w, g0, m);
        g = gr->death_diameter > 0 && 2.0 * r < gr->death_diameter ? gr->dead_group : g0;   /* the death check, on the diameter 2 r */
        if (g != g0) r = ibm__radius(w, g, m);
        w->next_group[i] = g;
        w->next_radius[i] = r;
        w->next_outer[i] = e > 0 ? ibm__outer_radius(w, g, m, e) : r;
        ev = ibm__events_sized(w, g, m, e, 2.0 * r, w->next_outer[i]);   /* as ibm__events_now will read them */
        births += (size_t)((ev & IBM__EXCRETE) != 0) + (size_t)((ev & IBM__DIVIDE) != 0);
    }
    if (births > p->capacity - n0) {
        ibm_log(&w->log, IBM_LOG_ERROR, "biology: step %llu needs %zu agents (%zu now, %zu new), above the capacity of %zu; "
                "nothing was changed", (unsigned long long)w->step, n0 + births, n0, births, p->capacity);
        return IBM_ERR_POOL_FULL;
    }

    /* Pass 2: commit growth and death; collect the agents with events. */
    w->ledger = L;
    for (i = 0; i < n0; i++) {
        int g = w->next_group[i], ev;
        if (g != p->group[i]) { p->group[i] = g; w->ledger.deaths++; }
        p->mass[i] = w->next_mass[i];
        p->eps_mass[i] = w->next_eps[i];
        p->radius[i] = w->next_radius[i];   /* ibm__set_size's */
        p->outer_radius[i] = w->next_outer[i];
        ev = ibm__events_now(w, i);
        if (ev & (IBM__EXCRETE | IBM__DIVIDE)) w->events[nev++] = i;
    }
    /* New agents in the order of their parents' ids: the state per id does
       not depend on the order of the pool. */
    ibm__sort_by_id(w->events, nev, p->id);
    for (k = 0; k < nev; k++) {
        size_t a = w->events[k];
        int ev = ibm__events_now(w, a);
        if (ev & IBM__EXCRETE) ibm__excrete(w, a);
        if (ev & IBM__DIVIDE) ibm__divide(w, a);
    }
    /* Removal below the removal diameter; a stable compaction keeps the order. */
    for (i = 0, keep = 0; i < p->count; i++) {
        if (ibm__events_now(w, i) & IBM__REMOVE) {
            w->ledger.removed += p->mass[i] + p->eps_mass[i];
            w->ledger.removals++;
            continue;
        }
        if (keep != i) ibm__pool_copy(p, keep, i);
        keep++;
    }
    p->count = keep;
    ibm__ledger_add(&w->total, &w->ledger);
    return IBM_OK;
}

IBM_API ibm_result ibm_bio_phase(ibm_world *w, void *user)
{
    (void)user;
    return ibm_bio_step(w);
}

/* ---- 7. Diagnostics (Eq. 8) --------------------------------------------- */

/* The voxel index floor(f) clamped to 0..n-1, in double before the
   conversion: a coordinate far outside (or NaN) would not fit an int, and
   converting it is undefined (x86 gives INT_MIN: the far +x side went to
   column 0). NaN goes to 0. */
static int ibm__clamp_cell(double f, int n)
{
    f = floor(f);
    return !(f > 0) ? 0 : f < (double)(n - 1) ? (int)f : n - 1;
}

IBM_API ibm_result ibm_diag_structure(const ibm_pool *p, ibm_voxels vx, unsigned char *filled,
                                      int *column, ibm_stats *out)
{
    size_t i, ncol, nfill = 0;
    double sum2 = 0, mean;
    int64_t cells = 0;   /* sum of the column heights, in voxels */
    int kmax = 0;
    IBM_ASSERT(p && out);
    /* nx = 0 would clamp a column index to -1, h = 0 or NaN divides */
    if (!ibm__voxels_valid(vx) ||
        (size_t)vx.nx > SIZE_MAX / (size_t)vx.ny || (size_t)vx.nx * (size_t)vx.ny > SIZE_MAX / (size_t)vx.nz)
        return IBM_ERR_INVALID;
    IBM_ASSERT(filled && column);
    ncol = (size_t)vx.nx * (size_t)vx.ny;
    memset(filled, 0, ncol * (size_t)vx.nz);
    for (i = 0; i < ncol; i++) column[i] = 0;
    for (i = 0; i < p->count; i++) {
        double fk = floor(p->z[i] / vx.h);
        int a, b, c;
        size_t v;
        if (!(fk < vx.nz)) continue;             /* above the voxels (or NaN) */
        a = ibm__clamp_cell(p->x[i] / vx.h, vx.nx);
        b = ibm__clamp_cell(p->y[i] / vx.h, vx.ny);
        c = fk < 0 ? 0 : (int)fk;
        v = ((size_t)c * (size_t)vx.ny + (size_t)b) * (size_t)vx.nx + (size_t)a;
        if (!filled[v]) { filled[v] = 1; nfill++; }
        if (c + 1 > column[(size_t)b * (size_t)vx.nx + (size_t)a]) column[(size_t)b * (size_t)vx.nx + (size_t)a] = c + 1;
    }
    for (i = 0; i < ncol; i++) {
        cells += column[i];
        if (column[i] > kmax) kmax = column[i];
    }
    mean = (double)cells * vx.h / (double)ncol;
    /* The deviations in integers, h_ij - H = h (N c_ij - sum c) / N, so that a
       flat film has sigma = 0 exactly rather than the round-off of a mean
       that is not representable (1.5e-19 m on a flat 7-voxel film). N c_ij -
       sum c is exact in a double below 2^53. */
    for (i = 0; i < ncol; i++) {
        double d = (double)((int64_t)column[i] * (int64_t)ncol - cells);
        sum2 += d * d;
    }
    out->mean_height = mean;
    out->max_height = kmax * vx.h;
    out->roughness = vx.h * sqrt(sum2 / (double)ncol) / (double)ncol;
    out->roughness_rel = mean > 0 ? out->roughness / mean : 0;
    out->porosity = kmax > 0 ? 1.0 - (double)nfill / ((double)ncol * kmax) : 0;
    out->filled_voxels = nfill;
    return IBM_OK;
}

IBM_API double ibm_world_volume_fraction(const ibm_world *w)
{
    const ibm_pool *p;
    double v = 0;
    size_t i;
    IBM_ASSERT(w != NULL);
    p = &w->pool;
    for (i = 0; i < p->count; i++)
        v += p->mass[i] / w->kin.group[p->group[i]].density + p->eps_mass[i] / w->kin.eps_density;
    return v / (w->box.lx * w->box.ly * w->box.lz);
}

IBM_API void ibm_world_stats(ibm_world *w, ibm_stats *out)
{
    const ibm_pool *p;
    size_t i;
    int g, ge;
    IBM_ASSERT(w && out);
    p = &w->pool;
    ge = w->kin.eps_group;
    memset(out, 0, sizeof *out);
    out->step = w->step;
    out->time = w->time;
    out->agents = p->count;
    for (i = 0; i < p->count; i++) {
        g = p->group[i];
        out->agents_group[g]++;
        out->biomass_group[g] += p->mass[i];
        out->volume_group[g] += p->mass[i] / w->kin.group[g].density;
        out->eps_shell_mass += p->eps_mass[i];
        out->volume_group[ge >= 0 ? ge : g] += p->eps_mass[i] / w->kin.eps_density;
    }
    for (g = 0; g < w->kin.n_groups; g++) out->biofilm_volume += out->volume_group[g];
    for (g = 0; g < w->kin.n_groups; g++)
        out->volume_fraction[g] = out->biofilm_volume > 0 ? out->volume_group[g] / out->biofilm_volume : 0;
    out->biofilm_volume_fraction = out->biofilm_volume / (w->box.lx * w->box.ly * w->box.lz);
    (void)ibm_diag_structure(p, w->voxels, w->filled, w->column, out);   /* the world's voxels were checked at init */
}

/* Heap sort of n (key, value) pairs stored as kv[2 i], kv[2 i + 1], by key,
   ascending, in place and without allocation; one definition for each type
   (ibm_real pairs for the aggregate's radii, uint64_t pairs for ids). */
#define IBM__DEFINE_SORT_PAIRS(sift, sort, T)                                   \
    static void sift(T *kv, size_t root, size_t n)                              \
    {                                                                           \
        for (;;) {                                                              \
            size_t c = 2 * root + 1;                                            \
            T t0, t1;                                                           \
            if (c >= n) return;                                                 \
            if (c + 1 < n && kv[2 * (c + 1)] > kv[2 * c]) c++;                  \
            if (kv[2 * root] >= kv[2 * c]) return;                              \
            t0 = kv[2 * root]; t1 = kv[2 * root + 1];                           \
            kv[2 * root] = kv[2 * c]; kv[2 * root + 1] = kv[2 * c + 1];         \
            kv[2 * c] = t0; kv[2 * c + 1] = t1;                                 \
            root = c;                                                           \
        }                                                                       \
    }                                                                           \
    static void sort(T *kv, size_t n)                                           \
    {                                                                           \
        size_t k;                                                               \
        T t0, t1;                                                               \
        if (n < 2) return;                                                      \
        for (k = n / 2; k-- > 0;) sift(kv, k, n);                               \
        for (k = n - 1; k > 0; k--) {                                           \
            t0 = kv[0]; t1 = kv[1];                                             \
            kv[0] = kv[2 * k]; kv[1] = kv[2 * k + 1];                           \
            kv[2 * k] = t0; kv[2 * k + 1] = t1;                                 \
            sift(kv, 0, k);                                                     \
        }                                                                       \
    }
IBM__DEFINE_SORT_PAIRS(ibm__sift_pairs, ibm__sort_pairs, ibm_real)

IBM_API void ibm_aggregate_measure(const ibm_pool *p, const ibm_kinetics *k, const size_t *members, size_t n,
                                   const ibm_real period[3], ibm_real *scratch, ibm_aggregate *out)
{
    const ibm_real *pos[3];
    double msum = 0, wsum, c[3] = { 0, 0, 0 }, sn[3] = { 0, 0, 0 }, cs[3] = { 0, 0, 0 }, rg2 = 0, asum = 0, dmax = 0;
    size_t i;
    int a, unit;
    memset(out, 0, sizeof *out);
    out->agents = n;
    if (n == 0) return;
    pos[0] = p->x; pos[1] = p->y; pos[2] = p->z;
    for (i = 0; i < n; i++) msum += p->mass[members[i]] + p->eps_mass[members[i]];
    unit = !(msum > 0);   /* massless members: each weighs 1 (the centre of their positions), not 0 / 0 */
    wsum = unit ? (double)n : msum;   /* the weights' sum (msum is the masses' in the loop's order) */
    for (i = 0; i < n; i++) {
        size_t j = members[i];
        double m = unit ? 1 : p->mass[j] + p->eps_mass[j];
        out->volume += p->mass[j] / k->group[p->group[j]].density + p->eps_mass[j] / k->eps_density;
        asum += p->outer_radius[j];
        for (a = 0; a < 3; a++) {
            if (period && period[a] > 0) {
                double th = 2 * IBM__PI * pos[a][j] / period[a];
                sn[a] += m * sin(th); cs[a] += m * cos(th);
            } else c[a] += m * pos[a][j];
        }
    }
    out->mass = msum;
    out->eq_diameter = cbrt(6 * out->volume / IBM__PI);
    for (a = 0; a < 3; a++) {
        if (period && period[a] > 0) {
            double th = atan2(sn[a], cs[a]);
            if (th < 0) th += 2 * IBM__PI;
            c[a] = th / (2 * IBM__PI) * period[a];
        } else c[a] /= wsum;
        out->centre[a] = c[a];
    }
    for (i = 0; i < n; i++) {
        size_t j = members[i];
        double m = unit ? 1 : p->mass[j] + p->eps_mass[j], r2 = 0, ra = p->outer_radius[j];
        for (a = 0; a < 3; a++) {
            double d = pos[a][j] - c[a];
            if (period && period[a] > 0) d -= period[a] * floor(d / period[a] + 0.5);
            r2 += d * d;
        }
        rg2 += m * (r2 + 0.6 * ra * ra);
        scratch[2 * i] = sqrt(r2);
        scratch[2 * i + 1] = m;
        if (scratch[2 * i] > dmax) dmax = scratch[2 * i];
    }
    out->radius_gyration = sqrt(rg2 / wsum);
    {
        const int K = 12;
        double rlo = 3 * asum / (double)n, rhi = 0.8 * dmax, sx = 0, sy = 0, sxx = 0, sxy = 0, cum = 0;
        size_t next = 0;
        int q;
        if (n < 10 || rhi < 2 * rlo) return;
        ibm__sort_pairs(scratch, n);
        for (q = 0; q < K; q++) {
            double r = rlo * pow(rhi / rlo, (double)q / (K - 1)), x, y;
            while (next < n && scratch[2 * next] <= r) cum += scratch[2 * next++ + 1];
            if (cum <= 0) return;
            x = log(r); y = log(cum);
            sx += x; sy += y; sxx += x * x; sxy += x * y;
        }
        out->fractal_dimension = (K * sxy - sx * sy) / (K * sxx - sx * sx);
        out->fit_rmin = rlo;
        out->fit_rmax = rhi;
    }
}

IBM__DEFINE_SORT_PAIRS(ibm__sift_u64_pairs, ibm__sort_u64_pairs, uint64_t)

/* Index of key in the sorted pairs kv[0..n), or n. */
static size_t ibm__find_u64_pair(const uint64_t *kv, size_t n, uint64_t key)
{
    size_t lo = 0, hi = n;
    while (lo < hi) {
        size_t mid = lo + (hi - lo) / 2;
        if (kv[2 * mid] < key) lo = mid + 1; else hi = mid;
    }
    return lo < n && kv[2 * lo] == key ? lo : n;
}

/* *sum += n * size; false (and *sum SIZE_MAX) when that overflows a size_t. */
static bool ibm__add_product(size_t *sum, size_t n, size_t size)
{
    if (*sum == SIZE_MAX || (size != 0 && n > SIZE_MAX / size) || n * size > SIZE_MAX - 1u - *sum) {
        *sum = SIZE_MAX;
        return false;
    }
    *sum += n * size;
    return true;
}

IBM_API size_t ibm_floc_match_mem_size(size_t n_before, size_t n_after, size_t nc_before, size_t nc_after)
{
    size_t ncmax = nc_before > nc_after ? nc_before : nc_after, bytes = 0;
    /* before by id, after by id, ancestor label per after agent, edges (all
       64-bit words); agents and mass per component of each frame; the parts
       of one event; slack to align the parts. Each term checked: a sum that
       wrapped around would accept a scratch far too small. */
    ibm__add_product(&bytes, n_before, 2 * sizeof(uint64_t));
    ibm__add_product(&bytes, n_after, 5 * sizeof(uint64_t));
    ibm__add_product(&bytes, nc_before, sizeof(uint64_t) + sizeof(double));
    ibm__add_product(&bytes, nc_after, sizeof(uint64_t) + sizeof(double));
    ibm__add_product(&bytes, ncmax, sizeof(ibm_floc_part));
    ibm__add_product(&bytes, 1, sizeof(ibm_floc_part));
    return bytes;
}

/* The frame's component count, before any size is computed from it. */
static ibm_result ibm__floc_check_count(const ibm_floc_frame *f, const char *name, const ibm_logger *log)
{
    IBM_ASSERT(f->n == 0 || (f->id && f->label));
    if (f->n_components > f->n) {
        ibm_log(log, IBM_LOG_ERROR, "floc match: the %s frame has n_components = %zu, above its %zu agents (each "
                "component holds at least one agent)", name, f->n_components, f->n);
        return IBM_ERR_INVALID;
    }
    return IBM_OK;
}

static ibm_result ibm__floc_check(const ibm_floc_frame *f, const char *name, const ibm_logger *log)
{
    size_t i;
    for (i = 0; i < f->n; i++) {
        if (f->label[i] >= f->n_components) {
            ibm_log(log, IBM_LOG_ERROR, "floc match: %s agent %zu (id %llu) has label %lu, not below its %zu components",
                    name, i, (unsigned long long)f->id[i], (unsigned long)f->label[i], f->n_components);
            return IBM_ERR_INVALID;
        }
    }
    return IBM_OK;
}

/* Agents and mass per component of a frame. */
static void ibm__floc_sums(const ibm_floc_frame *f, uint64_t *agents, double *mass)
{
    size_t i;
    for (i = 0; i < f->n_components; i++) { agents[i] = 0; mass[i] = 0; }
    for (i = 0; i < f->n; i++) {
        agents[f->label[i]]++;
        if (f->mass) mass[f->label[i]] += f->mass[i];
    }
}

/* Reports every run of equal high halves with more than one distinct low
   half in the sorted unique keys e[0..m) (pairs: key, unused). */
static size_t ibm__floc_report(const uint64_t *e, size_t m, ibm_floc_kind kind, const uint64_t *whole_agents,
                               const double *whole_mass, const uint64_t *part_agents, const double *part_mass,
                               ibm_floc_part *parts, ibm_floc_event_fn fn, void *user)
{
    size_t a = 0, events = 0;
    while (a < m) {
        size_t b = a + 1, q;
        uint32_t hi = (uint32_t)(e[2 * a] >> 32);
        while (b < m && (uint32_t)(e[2 * b] >> 32) == hi) b++;
        if (b - a > 1) {
            ibm_floc_event ev;
            for (q = a; q < b; q++) {
                uint32_t lo = (uint32_t)(e[2 * q] & 0xFFFFFFFFu);
                parts[q - a].label = lo;
                parts[q - a].agents = (size_t)part_agents[lo];
                parts[q - a].mass = part_mass[lo];
            }
            ev.kind = kind;
            ev.whole.label = hi;
            ev.whole.agents = (size_t)whole_agents[hi];
            ev.whole.mass = whole_mass[hi];
            ev.n_parts = b - a;
            ev.parts = parts;
            events++;
            if (fn) fn(user, &ev);
        }
        a = b;
    }
    return events;
}

IBM_API ibm_result ibm_floc_match(const ibm_floc_frame *before, const ibm_floc_frame *after, void *scratch,
                                  size_t bytes, const ibm_logger *log, ibm_floc_event_fn fn, void *user,
                                  size_t *splits, size_t *merges)
{
    const size_t none = (size_t)-1;
    size_t nb, na, need, i, m = 0, u;
    uint64_t *B, *A, *anc, *E, *agents_b, *agents_a;
    double *mass_b, *mass_a;
    ibm_floc_part *parts;
    ibm_result r;
    IBM_ASSERT(before && after);
    nb = before->n;
    na = after->n;
    if (splits) *splits = 0;
    if (merges) *merges = 0;
    if ((r = ibm__floc_check_count(before, "before", log)) != IBM_OK || (r = ibm__floc_check_count(after, "after", log)) != IBM_OK)
        return r;
    need = ibm_floc_match_mem_size(nb, na, before->n_components, after->n_components);
    if (need == SIZE_MAX) {
        ibm_log(log, IBM_LOG_ERROR, "floc match: frames of %zu and %zu agents need more scratch than a size_t holds", nb, na);
        return IBM_ERR_NO_MEMORY;
    }
    IBM_ASSERT((scratch || need == 0) && ((uintptr_t)scratch & 7) == 0);
    if (bytes < need) {
        ibm_log(log, IBM_LOG_ERROR, "floc match: scratch of %zu bytes is below the %zu needed", bytes, need);
        return IBM_ERR_NO_MEMORY;
    }
    if ((r = ibm__floc_check(before, "before", log)) != IBM_OK || (r = ibm__floc_check(after, "after", log)) != IBM_OK)
        return r;
    B = (uint64_t *)scratch;
    A = B + 2 * nb;
    anc = A + 2 * na;
    E = anc + na;
    agents_b = E + 2 * na;
    agents_a = agents_b + before->n_components;
    mass_b = (double *)(void *)(agents_a + after->n_components);
    mass_a = mass_b + before->n_components;
    parts = (ibm_floc_part *)(void *)(mass_a + after->n_components);
    for (i = 0; i < nb; i++) { B[2 * i] = before->id[i]; B[2 * i + 1] = before->label[i]; }
    for (i = 0; i < na; i++) { A[2 * i] = after->id[i]; A[2 * i + 1] = i; }
    ibm__sort_u64_pairs(B, nb);
    ibm__sort_u64_pairs(A, na);
    for (i = 1; i < nb || i < na; i++) {
        const uint64_t *S = i < nb && B[2 * i] == B[2 * i - 2] ? B : i < na && A[2 * i] == A[2 * i - 2] ? A : NULL;
        if (S) {
            ibm_log(log, IBM_LOG_ERROR, "floc match: id %llu appears twice in the %s frame", (unsigned long long)S[2 * i],
                    S == B ? "before" : "after");
            return IBM_ERR_INVALID;
        }
    }
    /* each after agent's ancestor in before: itself, or up its parents
       through agents born since (ids only grow, so the walk ends; the cap
       guards against a cycle in bad input) */
    for (i = 0; i < na; i++) {
        uint64_t id = after->id[i];
        size_t j = i, hops = 0, at;
        anc[i] = UINT64_MAX;
        for (;;) {
            at = ibm__find_u64_pair(B, nb, id);
            if (at < nb) { anc[i] = B[2 * at + 1]; break; }
            if (!after->parent || j == none || hops++ > na) break;
            id = after->parent[j];
            if (id == 0) break;
            at = ibm__find_u64_pair(A, na, id);
            j = at < na ? (size_t)A[2 * at + 1] : none;
        }
        if (anc[i] != UINT64_MAX) { E[2 * m] = anc[i] << 32 | after->label[i]; E[2 * m + 1] = 0; m++; }
    }
    ibm__floc_sums(before, agents_b, mass_b);
    ibm__floc_sums(after, agents_a, mass_a);
    /* unique (before, after) component links, by before: splits */
    ibm__sort_u64_pairs(E, m);
    for (i = 0, u = 0; i < m; i++) if (u == 0 || E[2 * i] != E[2 * (u - 1)]) { E[2 * u] = E[2 * i]; u++; }
    m = u;
    u = ibm__floc_report(E, m, IBM_FLOC_SPLIT, agents_b, mass_b, agents_a, mass_a, parts, fn, user);
    if (splits) *splits = u;
    /* the same links by after: merges */
    for (i = 0; i < m; i++) E[2 * i] = E[2 * i] << 32 | E[2 * i] >> 32;
    ibm__sort_u64_pairs(E, m);
    u = ibm__floc_report(E, m, IBM_FLOC_MERGE, agents_a, mass_a, agents_b, mass_b, parts, fn, user);
    if (merges) *merges = u;
    return IBM_OK;
}

/* ---- 8. Scheduler ------------------------------------------------------- */

IBM_API ibm_result ibm_world_add_phase(ibm_world *w, const char *name, ibm_phase_fn fn,
                                       void *user, uint64_t period, int order)
{
    int k;
    ibm_phase ph;
    IBM_ASSERT(w && fn);
    if (!name) name = "";
    /* a snapshot restores the phases' counters by name: a name cut to fit,
       or one used twice, would give them to the wrong phase */
    if (strlen(name) >= sizeof ph.name) {
        ibm_log(&w->log, IBM_LOG_ERROR, "scheduler: phase name \"%s\" has %zu characters, above the %zu a phase name holds",
                name, strlen(name), sizeof ph.name - 1);
        return IBM_ERR_INVALID;
    }
    for (k = 0; k < w->n_phases; k++)
        if (strcmp(w->phase[k].name, name) == 0) {
            ibm_log(&w->log, IBM_LOG_ERROR, "scheduler: a phase named \"%s\"%s is registered already; phase names must be unique "
                    "(snapshots restore the phases' counters by name)", name, *name ? "" : " (no name)");
            return IBM_ERR_INVALID;
        }
    if (w->n_phases >= IBM_MAX_PHASES) {
        ibm_log(&w->log, IBM_LOG_ERROR, "scheduler: phase %s does not fit: %d phases is the maximum (IBM_MAX_PHASES)",
                name, IBM_MAX_PHASES);
        return IBM_ERR_CAPACITY;
    }
    memset(&ph, 0, sizeof ph);
    ibm__name(ph.name, sizeof ph.name, name);
    ph.fn = fn; ph.user = user; ph.period = period ? period : 1; ph.order = order;
    for (k = w->n_phases; k > 0 && w->phase[k - 1].order > order; k--) w->phase[k] = w->phase[k - 1];
    w->phase[k] = ph;
    w->n_phases++;
    return IBM_OK;
}

IBM_API ibm_result ibm_world_step(ibm_world *w)
{
    int k;
    ibm_result verdict = IBM_OK;
    IBM_ASSERT(w != NULL);
    for (k = 0; k < w->n_phases; k++) {
        ibm_phase *ph = &w->phase[k];
        double t0 = 0;
        ibm_result r;
        if (w->step % ph->period != 0) continue;
        if (w->clock) t0 = w->clock(w->clock_user);
        r = ph->fn(w, ph->user);
        if (w->clock) ph->seconds += w->clock(w->clock_user) - t0;
        ph->calls++;
        if (r >= 0 && w->check_finite && ibm_world_check_finite(w) != IBM_OK) r = IBM_ERR_NOT_FINITE;
        if (r < 0) {
            ibm_log(&w->log, IBM_LOG_ERROR, "step %llu: phase %s failed: %s", (unsigned long long)w->step, ph->name, ibm_result_string(r));
            return r;
        }
        if (r == IBM_STOP) verdict = IBM_STOP;
    }
    w->step++;
    w->time += w->bio.dt;
    return verdict;
}

static bool ibm__stop_due(const ibm_world *w, const ibm_stop *s, uint64_t done, ibm_stop_reason *why)
{
    if (s->steps && done >= s->steps) { *why = IBM_STOPPED_STEPS; return true; }
    /* within a millionth of a step of the end counts as the end (time is a sum of dt) */
    if (s->time > 0 && w->time >= s->time - 1e-6 * w->bio.dt) { *why = IBM_STOPPED_TIME; return true; }
    if (s->agents && w->pool.count >= s->agents) { *why = IBM_STOPPED_AGENTS; return true; }
    if (s->volume_fraction > 0 && ibm_world_volume_fraction(w) >= s->volume_fraction) { *why = IBM_STOPPED_VOLUME; return true; }
    return false;
}

IBM_API ibm_result ibm_run(ibm_world *w, const ibm_stop *stop, ibm_stop_reason *why)
{
    uint64_t done = 0;
    ibm_stop_reason reason = IBM_STOPPED_STEPS;
    ibm_stop none;
    IBM_ASSERT(w != NULL);
    if (!stop) { memset(&none, 0, sizeof none); none.steps = 1; stop = &none; }
    /* a NaN or negative limit is never reached (the comparisons with NaN
       are false, and > 0 skips a negative one): the run would not end */
    if (!(stop->time >= 0) || !(stop->volume_fraction >= 0)) {
        ibm_log(&w->log, IBM_LOG_ERROR, "run: stop.time = %g s and stop.volume_fraction = %g must be >= 0 "
                "(0: no limit); no step was run", stop->time, stop->volume_fraction);
        if (why) *why = IBM_STOPPED_ERROR;
        return IBM_ERR_INVALID;
    }
    while (!ibm__stop_due(w, stop, done, &reason)) {
        ibm_result r = ibm_world_step(w);
        done++;
        if (r < 0) { if (why) *why = IBM_STOPPED_ERROR; return r; }
        if (r == IBM_STOP) { reason = IBM_STOPPED_PHASE; break; }
    }
    if (why) *why = reason;
    return IBM_OK;
}

/* ---- 9. Snapshots ------------------------------------------------------ */

IBM_API uint32_t ibm_crc32(uint32_t crc, const void *data, size_t n)
{
    /* CRC-32 (IEEE 802.3, reflected 0xEDB88320), a nibble at a time */
    static const uint32_t t[16] = {
        0x00000000u, 0x1DB71064u, 0x3B6E20C8u, 0x26D930ACu, 0x76DC4190u, 0x6B6B51F4u, 0x4DB26158u, 0x5005713Cu,
        0xEDB88320u, 0xF00F9344u, 0xD6D6A3E8u, 0xCB61B38Cu, 0x9B64C2B0u, 0x86D3D2D4u, 0xA00AE278u, 0xBDBDF21Cu };
    const unsigned char *p = (const unsigned char *)data;
    crc = ~crc;
    if (n >= 4096) {
        /* Slicing by 8 (Kounavis and Berry, 2008): T[0][b] is the CRC step
           of the byte b, T[k][b] that of b followed by k zero bytes, so
           eight bytes take eight independent lookups instead of sixteen
           dependent ones. The tables (8 KiB, on the stack: no state shared
           between threads) take 2304 lookups, about what 1 KiB takes a
           nibble at a time (2048).
           The bytes are combined by shifts, so the result does not depend
           on the machine's endianness. */
        uint32_t T[8][256];
        int b, k;
        for (b = 0; b < 256; b++) {
            uint32_t c = (uint32_t)b;
            c = (c >> 4) ^ t[c & 15u];
            T[0][b] = (c >> 4) ^ t[c & 15u];
        }
        for (k = 1; k < 8; k++)
            for (b = 0; b < 256; b++) T[k][b] = (T[k - 1][b] >> 8) ^ T[0][T[k - 1][b] & 255u];
        for (; n >= 8; n -= 8, p += 8) {
            crc ^= (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
            crc = T[7][crc & 255u] ^ T[6][(crc >> 8) & 255u] ^ T[5][(crc >> 16) & 255u] ^ T[4][crc >> 24]
                  ^ T[3][p[4]] ^ T[2][p[5]] ^ T[1][p[6]] ^ T[0][p[7]];
        }
    }
    while (n--) {
        crc ^= *p++;
        crc = (crc >> 4) ^ t[crc & 15u];
        crc = (crc >> 4) ^ t[crc & 15u];
    }
    return ~crc;
}

IBM_API bool ibm_snap_writing(const ibm_snapshot *s)
{
    return s->mode == IBM_SNAP_SIZE || s->mode == IBM_SNAP_WRITE;
}

IBM_API void ibm_snap_error(ibm_snapshot *s, ibm_result r, const char *what)
{
    if (s->err != IBM_OK) return;
    s->err = r;
    ibm_log(s->log, IBM_LOG_ERROR, "snapshot: %s (at byte %zu)", what, s->pos);
}

IBM_API void ibm_snap_put(ibm_snapshot *s, const void *p, size_t n)
{
    if (s->err != IBM_OK) return;
    IBM_ASSERT(ibm_snap_writing(s));
    if (s->mode == IBM_SNAP_WRITE) {
        if (n > s->cap - s->pos) { ibm_snap_error(s, IBM_ERR_NO_MEMORY, "buffer too small"); return; }
        memcpy(s->buf + s->pos, p, n);
    }
    s->pos += n;
}

IBM_API void ibm_snap_get(ibm_snapshot *s, void *p, size_t n)
{
    if (s->err != IBM_OK) return;
    IBM_ASSERT(!ibm_snap_writing(s));
    if (n > s->cap - s->pos) { ibm_snap_error(s, IBM_ERR_FORMAT, "truncated"); memset(p, 0, n); return; }
    memcpy(p, s->buf + s->pos, n);
    s->pos += n;
}

IBM_API void ibm_snap_array(ibm_snapshot *s, void *live, size_t n)
{
    if (s->err != IBM_OK || n == 0) return;
    if (ibm_snap_writing(s)) { ibm_snap_put(s, live, n); return; }
    if (n > s->cap - s->pos) { ibm_snap_error(s, IBM_ERR_FORMAT, "truncated"); return; }
    if (s->mode == IBM_SNAP_LOAD) memcpy(live, s->buf + s->pos, n);
    s->pos += n;
}

IBM_API void ibm_snap_begin_section(ibm_snapshot *s, const char tag[4], uint32_t version)
{
    uint64_t len = 0;
    char got[5];
    if (s->err != IBM_OK) return;
    s->section_at = s->pos;
    if (ibm_snap_writing(s)) {
        ibm_snap_put(s, tag, 4);
        ibm_snap_put(s, &version, 4);
        ibm_snap_put(s, &len, 8);          /* patched by ibm_snap_end_section */
        s->section_version = version;
        return;
    }
    ibm_snap_get(s, got, 4);
    ibm_snap_get(s, &s->section_version, 4);
    ibm_snap_get(s, &len, 8);
    if (s->err != IBM_OK) return;
    got[4] = '\0';
    if (memcmp(got, tag, 4) != 0) {
        char msg[64];
        ibm_format(msg, sizeof msg, "expected section %c%c%c%c, found %s", tag[0], tag[1], tag[2], tag[3], got);
        ibm_snap_error(s, IBM_ERR_FORMAT, msg);
        return;
    }
    if (len > s->cap - s->pos) ibm_snap_error(s, IBM_ERR_FORMAT, "section longer than the snapshot");
    else if (s->section_version != version) {
        char msg[96];
        ibm_format(msg, sizeof msg, "section %s has version %u, this build reads version %u", got,
                   (unsigned)s->section_version, (unsigned)version);
        ibm_snap_error(s, IBM_ERR_FORMAT, msg);
    }
}

IBM_API void ibm_snap_end_section(ibm_snapshot *s)
{
    uint64_t len;
    if (s->err != IBM_OK) return;
    if (s->mode == IBM_SNAP_WRITE) {
        len = (uint64_t)(s->pos - s->section_at - 16);
        memcpy(s->buf + s->section_at + 8, &len, 8);
    } else if (!ibm_snap_writing(s)) {
        memcpy(&len, s->buf + s->section_at + 8, 8);
        if (len != (uint64_t)(s->pos - s->section_at - 16))
            ibm_snap_error(s, IBM_ERR_FORMAT, "section length does not match its contents");
    }
}

typedef struct ibm__snap_header {
    char magic[8];
    uint32_t format, endian, real_size, id_size;
    uint64_t total;
} ibm__snap_header;

static void ibm__snap_header_make(ibm__snap_header *h, uint64_t total)
{
    memset(h, 0, sizeof *h);
    memcpy(h->magic, "IBMSNAP", 8);
    h->format = IBM_SNAPSHOT_FORMAT;
    h->endian = 0x01020304u;
    h->real_size = (uint32_t)sizeof(ibm_real);
    h->id_size = (uint32_t)sizeof(uint64_t);
    h->total = total;
}

static ibm_result ibm__snap_run(ibm_snap_fn const *fns, void *const *objs, int n, ibm_snapshot *s)
{
    int k;
    for (k = 0; k < n && s->err == IBM_OK; k++) {
        ibm_result r = fns[k](objs[k], s);
        if (r != IBM_OK && s->err == IBM_OK) s->err = r;
    }
    return s->err;
}

IBM_API size_t ibm_snapshot_size(ibm_snap_fn const *fns, void *const *objs, int n)
{
    ibm_snapshot s;
    IBM_ASSERT(n >= 0 && (n == 0 || (fns && objs)));
    memset(&s, 0, sizeof s);
    s.mode = IBM_SNAP_SIZE;
    s.pos = sizeof(ibm__snap_header);
    ibm__snap_run(fns, objs, n, &s);
    return s.pos + 4;
}

IBM_API ibm_result ibm_snapshot_save(ibm_snap_fn const *fns, void *const *objs, int n,
                                     void *buf, size_t cap, size_t *written, const ibm_logger *log)
{
    ibm_snapshot s;
    ibm__snap_header h;
    uint32_t crc;
    IBM_ASSERT(n >= 0 && (n == 0 || (fns && objs)));
    memset(&s, 0, sizeof s);
    s.mode = IBM_SNAP_WRITE;
    s.buf = (unsigned char *)buf;
    s.cap = cap;
    s.log = log;
    if (cap < sizeof h + 4) { ibm_snap_error(&s, IBM_ERR_NO_MEMORY, "buffer too small"); return s.err; }
    s.pos = sizeof h;
    if (ibm__snap_run(fns, objs, n, &s) != IBM_OK) return s.err;
    if (cap - s.pos < 4) { ibm_snap_error(&s, IBM_ERR_NO_MEMORY, "buffer too small"); return s.err; }
    ibm__snap_header_make(&h, (uint64_t)(s.pos + 4));
    memcpy(s.buf, &h, sizeof h);
    crc = ibm_crc32(0, s.buf, s.pos);
    memcpy(s.buf + s.pos, &crc, 4);
    if (written) *written = s.pos + 4;
    return IBM_OK;
}

IBM_API ibm_result ibm_snapshot_load(ibm_snap_fn const *fns, void *const *objs, int n,
                                     const void *buf, size_t size, const ibm_logger *log)
{
    ibm_snapshot s;
    ibm__snap_header h, want;
    uint32_t crc;
    IBM_ASSERT(n >= 0 && (n == 0 || (fns && objs)));
    memset(&s, 0, sizeof s);
    s.buf = (unsigned char *)(uintptr_t)buf;   /* only read in CHECK and LOAD */
    s.log = log;
    if (!buf || size < sizeof h + 4) {
        ibm_log(log, IBM_LOG_ERROR, "snapshot: %zu bytes is shorter than the smallest snapshot (%zu bytes)", size, sizeof h + 4);
        return IBM_ERR_FORMAT;
    }
    memcpy(&h, buf, sizeof h);
    ibm__snap_header_make(&want, h.total);
    if (memcmp(h.magic, want.magic, 8) != 0) { ibm_log(log, IBM_LOG_ERROR, "snapshot: not an ibm snapshot (bad magic)"); return IBM_ERR_FORMAT; }
    if (h.endian != want.endian) { ibm_log(log, IBM_LOG_ERROR, "snapshot: written on a machine of other endianness"); return IBM_ERR_FORMAT; }
    if (h.format != want.format) {
        ibm_log(log, IBM_LOG_ERROR, "snapshot: format version %u, this build reads version %u", (unsigned)h.format, (unsigned)want.format);
        return IBM_ERR_FORMAT;
    }
    if (h.real_size != want.real_size || h.id_size != want.id_size) {
        ibm_log(log, IBM_LOG_ERROR, "snapshot: real and id sizes %u and %u bytes, this build uses %u and %u",
                (unsigned)h.real_size, (unsigned)h.id_size, (unsigned)want.real_size, (unsigned)want.id_size);
        return IBM_ERR_FORMAT;
    }
    if (h.total != (uint64_t)size) {
        ibm_log(log, IBM_LOG_ERROR, "snapshot: %zu bytes, but its header says %llu (truncated or padded)", size, (unsigned long long)h.total);
        return IBM_ERR_FORMAT;
    }
    memcpy(&crc, (const unsigned char *)buf + size - 4, 4);
    if (crc != ibm_crc32(0, buf, size - 4)) { ibm_log(log, IBM_LOG_ERROR, "snapshot: bad checksum (the data are corrupt)"); return IBM_ERR_FORMAT; }
    s.cap = size - 4;
    /* every section is checked before any is applied */
    s.mode = IBM_SNAP_CHECK;
    s.pos = sizeof h;
    if (ibm__snap_run(fns, objs, n, &s) != IBM_OK) return s.err;
    if (s.pos != s.cap) { ibm_snap_error(&s, IBM_ERR_FORMAT, "bytes left over after the last section"); return s.err; }
    s.mode = IBM_SNAP_LOAD;
    s.checked = true;
    s.pos = sizeof h;
    return ibm__snap_run(fns, objs, n, &s);
}

/* The bytes of a WRLD section's phase records (name, calls, seconds). */
#define IBM__SNAP_PHASE_BYTES 32u

/* The pool's real arrays that must stay finite, in the order of
   ibm_world_check_finite's and the snapshot's checks. */
static const char *const ibm__finite_names[13] = { "x", "y", "z", "vx", "vy", "vz", "fx", "fy", "fz",
                                                   "mass", "radius", "outer_radius", "eps_mass" };

/* The agents' arrays of a WRLD section, read where they lie in the buffer
   (at agents, count agents, in the order ibm_world_snapshot writes them)
   and checked for what the pool keeps true of every agent: finite
   positions, velocities, forces, masses, radii and sensed concentrations
   (as ibm_world_check_finite), masses >= 0, a group of this world, an id
   in 1 .. next_id - 1 (ids are handed out from next_id), and no id twice.
   A group out of range would index past the kinetics' tables at the next
   step or stats; a repeated id would give two agents one random stream
   (ibm_rng_make is keyed by the id) and one identity in the flocs'
   matching. The ids are sorted in the pool's and the world's scratch
   arrays (capacity words each, no state), so nothing is allocated. */
static ibm_result ibm__snap_check_agents(ibm_snapshot *s, const ibm_world *w, const unsigned char *agents,
                                         size_t count, uint64_t next_id)
{
    const size_t R = count * sizeof(ibm_real), ns = (size_t)w->pool.n_solutes;
    const unsigned char *group = agents + 13 * R, *id = group + count * sizeof(int32_t);
    const unsigned char *conc = id + 2 * count * sizeof(uint64_t);
    char msg[192];
    size_t i, k;
    for (i = 0; i < count; i++) {
        uint64_t idi;
        int32_t g;
        memcpy(&idi, id + i * sizeof(uint64_t), sizeof idi);
        memcpy(&g, group + i * sizeof(int32_t), sizeof g);
        if (idi == 0 || idi >= next_id) {
            ibm_format(msg, sizeof msg, "agent index %zu has id %llu, not in 1..%llu (below the snapshot's next_id %llu)",
                       i, (unsigned long long)idi, (unsigned long long)(next_id - 1), (unsigned long long)next_id);
            ibm_snap_error(s, IBM_ERR_FORMAT, msg);
            return s->err;
        }
        if (g < 0 || g >= w->kin.n_groups) {
            ibm_format(msg, sizeof msg, "agent id %llu (index %zu) has group %d, not a group of this world (0..%d)",
                       (unsigned long long)idi, i, (int)g, w->kin.n_groups - 1);
            ibm_snap_error(s, IBM_ERR_FORMAT, msg);
            return s->err;
        }
        for (k = 0; k < 13; k++) {
            ibm_real v;
            memcpy(&v, agents + k * R + i * sizeof(ibm_real), sizeof v);
            if (!isfinite(v) || ((k == 9 || k == 12) && v < 0)) {
                ibm_format(msg, sizeof msg, "agent id %llu (index %zu): %s = %g %s", (unsigned long long)idi, i, ibm__finite_names[k], v,
                           isfinite(v) ? "kg must be >= 0" : "is not finite");
                ibm_snap_error(s, IBM_ERR_FORMAT, msg);
                return s->err;
            }
        }
        for (k = 0; k < ns; k++) {
            ibm_real v;
            memcpy(&v, conc + (i * ns + k) * sizeof(ibm_real), sizeof v);
            if (!isfinite(v)) {
                ibm_format(msg, sizeof msg, "agent id %llu (index %zu): sensed %s = %g is not finite",
                           (unsigned long long)idi, i, w->kin.solute[k].name, v);
                ibm_snap_error(s, IBM_ERR_FORMAT, msg);
                return s->err;
            }
        }
    }
    {
        uint64_t *ids = w->pool.scratch;
        size_t *ord = w->events;
        for (i = 0; i < count; i++) { memcpy(&ids[i], id + i * sizeof(uint64_t), sizeof ids[i]); ord[i] = i; }
        ibm__sort_by_id(ord, count, ids);
        for (i = 1; i < count; i++)
            if (ids[ord[i]] == ids[ord[i - 1]]) {
                const size_t a = ord[i] < ord[i - 1] ? ord[i] : ord[i - 1], b = ord[i] ^ ord[i - 1] ^ a;
                ibm_format(msg, sizeof msg, "agents index %zu and %zu have the same id %llu (ids are unique)", a, b,
                           (unsigned long long)ids[a]);
                ibm_snap_error(s, IBM_ERR_FORMAT, msg);
                return s->err;
            }
    }
    return IBM_OK;
}

IBM_API ibm_result ibm_world_snapshot(void *world, ibm_snapshot *s)
{
    ibm_world *w = (ibm_world *)world;
    ibm_pool *p;
    uint64_t seed, step, count, next_id;
    double time;
    uint32_t ns, ng, nph, k;
    ibm_ledger last, total;
    size_t R;
    IBM_ASSERT(w && s);
    p = &w->pool;
    seed = w->seed; step = w->step; count = p->count; next_id = p->next_id;
    time = w->time;
    ns = (uint32_t)p->n_solutes; ng = (uint32_t)w->kin.n_groups; nph = (uint32_t)w->n_phases;
    last = w->ledger; total = w->total;
    ibm_snap_begin_section(s, "WRLD", 1);
    if (ibm_snap_writing(s)) {
        ibm_snap_put(s, &seed, 8); ibm_snap_put(s, &step, 8); ibm_snap_put(s, &time, 8);
        ibm_snap_put(s, &ns, 4); ibm_snap_put(s, &ng, 4);
        ibm_snap_put(s, &count, 8); ibm_snap_put(s, &next_id, 8);
        ibm_snap_put(s, &last, sizeof last); ibm_snap_put(s, &total, sizeof total);
        ibm_snap_put(s, &nph, 4);
        for (k = 0; k < nph; k++) {
            ibm_snap_put(s, w->phase[k].name, sizeof w->phase[k].name);
            ibm_snap_put(s, &w->phase[k].calls, 8);
            ibm_snap_put(s, &w->phase[k].seconds, 8);
        }
    } else {
        ibm_snap_get(s, &seed, 8); ibm_snap_get(s, &step, 8); ibm_snap_get(s, &time, 8);
        ibm_snap_get(s, &ns, 4); ibm_snap_get(s, &ng, 4);
        ibm_snap_get(s, &count, 8); ibm_snap_get(s, &next_id, 8);
        ibm_snap_get(s, &last, sizeof last); ibm_snap_get(s, &total, sizeof total);
        ibm_snap_get(s, &nph, 4);
        if (s->err != IBM_OK) return s->err;
        if (count > p->capacity || ns != (uint32_t)p->n_solutes || ng != (uint32_t)w->kin.n_groups) {
            char msg[160];
            ibm_format(msg, sizeof msg, "the snapshot has %llu agents, %u solutes, %u groups; this world holds %zu agents, %d solutes, %d groups",
                       (unsigned long long)count, (unsigned)ns, (unsigned)ng, p->capacity, p->n_solutes, w->kin.n_groups);
            ibm_snap_error(s, IBM_ERR_INVALID, msg);
            return s->err;
        }
        if (nph > 1000) { ibm_snap_error(s, IBM_ERR_FORMAT, "implausible phase count"); return s->err; }
        if (!(time >= 0) || !isfinite(time) || next_id == 0) {
            char msg[160];
            ibm_format(msg, sizeof msg, "the snapshot's clock time = %g s must be finite and >= 0 and its next_id = %llu must be >= 1",
                       time, (unsigned long long)next_id);
            ibm_snap_error(s, IBM_ERR_FORMAT, msg);
            return s->err;
        }
        /* Everything, up to the section's end, is checked before anything is
           applied: in LOAD as in CHECK, since a module may call this in LOAD
           mode directly, without ibm_snapshot_load's CHECK pass first. The
           sizes fit: count <= capacity, whose arrays are in memory. The
           agents' pass (about 75 ns an agent in bench_core, half of a load)
           is not made twice when ibm_snapshot_load's CHECK pass made it
           over the same bytes. */
        {
            const size_t ph_bytes = (size_t)nph * IBM__SNAP_PHASE_BYTES, nc = (size_t)count;
            const size_t agent_bytes = (13 + (size_t)ns) * nc * sizeof(ibm_real) + nc * (sizeof(int32_t) + 2 * sizeof(uint64_t));
            uint64_t len;
            if (ph_bytes > s->cap - s->pos || agent_bytes > s->cap - s->pos - ph_bytes) {
                ibm_snap_error(s, IBM_ERR_FORMAT, "truncated");
                return s->err;
            }
            memcpy(&len, s->buf + s->section_at + 8, 8);
            if (len != (uint64_t)(s->pos + ph_bytes + agent_bytes - s->section_at - 16)) {
                ibm_snap_error(s, IBM_ERR_FORMAT, "section length does not match its contents");
                return s->err;
            }
            if (!(s->mode == IBM_SNAP_LOAD && s->checked) && ibm__snap_check_agents(s, w, s->buf + s->pos + ph_bytes, nc, next_id) != IBM_OK)
                return s->err;
        }
        for (k = 0; k < nph; k++) {
            char name[16];
            uint64_t calls = 0;
            double secs = 0;
            int j;
            ibm_snap_get(s, name, sizeof name); ibm_snap_get(s, &calls, 8); ibm_snap_get(s, &secs, 8);
            if (s->mode != IBM_SNAP_LOAD || s->err != IBM_OK) continue;
            for (j = 0; j < w->n_phases; j++)
                if (memcmp(w->phase[j].name, name, sizeof name) == 0) { w->phase[j].calls = calls; w->phase[j].seconds = secs; }
        }
        if (s->mode == IBM_SNAP_LOAD && s->err == IBM_OK) {
            w->seed = seed; w->step = step; w->time = time;
            w->ledger = last; w->total = total;
            p->count = (size_t)count; p->next_id = next_id;
        }
    }
    R = (size_t)count * sizeof(ibm_real);
    ibm_snap_array(s, p->x, R); ibm_snap_array(s, p->y, R); ibm_snap_array(s, p->z, R);
    ibm_snap_array(s, p->vx, R); ibm_snap_array(s, p->vy, R); ibm_snap_array(s, p->vz, R);
    ibm_snap_array(s, p->fx, R); ibm_snap_array(s, p->fy, R); ibm_snap_array(s, p->fz, R);
    ibm_snap_array(s, p->mass, R); ibm_snap_array(s, p->radius, R);
    ibm_snap_array(s, p->outer_radius, R); ibm_snap_array(s, p->eps_mass, R);
    ibm_snap_array(s, p->group, (size_t)count * sizeof(int32_t));
    ibm_snap_array(s, p->id, (size_t)count * sizeof(uint64_t));
    ibm_snap_array(s, p->parent, (size_t)count * sizeof(uint64_t));
    ibm_snap_array(s, p->conc, R * ns);
    ibm_snap_end_section(s);
    return s->err;
}

/* x * 0 is +-0 for a finite x and NaN for NaN or +-Inf, so a sum of them
   is 0 exactly when every x is finite. Four sums, so that the additions
   overlap instead of waiting on each other (the scheduler's scan after
   every phase was 1.2 % of the Fig. 4(b) fork with one): their order does
   not matter, as a NaN makes its sum NaN and zeros sum to zero. */
IBM_API bool ibm_all_finite(const ibm_real *a, size_t n)
{
    ibm_real s0 = 0, s1 = 0, s2 = 0, s3 = 0;
    size_t i = 0;
    for (; i + 4 <= n; i += 4) {
        s0 += a[i] * 0; s1 += a[i + 1] * 0; s2 += a[i + 2] * 0; s3 += a[i + 3] * 0;
    }
    for (; i < n; i++) s0 += a[i] * 0;
    return (s0 + s1) + (s2 + s3) == 0;
}

IBM_API ibm_result ibm_world_check_finite(const ibm_world *w)
{
    const ibm_pool *p;
    const ibm_real *arr[13];
    size_t i;
    int k;
    IBM_ASSERT(w != NULL);
    p = &w->pool;
    arr[0] = p->x; arr[1] = p->y; arr[2] = p->z; arr[3] = p->vx; arr[4] = p->vy; arr[5] = p->vz;
    arr[6] = p->fx; arr[7] = p->fy; arr[8] = p->fz; arr[9] = p->mass; arr[10] = p->radius;
    arr[11] = p->outer_radius; arr[12] = p->eps_mass;
    for (k = 0; k < 13; k++) {
        const ibm_real *a = arr[k];
        if (ibm_all_finite(a, p->count)) continue;
        for (i = 0; i < p->count; i++)
            if (!isfinite(a[i])) {
                ibm_log(&w->log, IBM_LOG_ERROR, "agent id %llu (index %zu): %s = %g is not finite",
                        (unsigned long long)p->id[i], i, ibm__finite_names[k], a[i]);
                return IBM_ERR_NOT_FINITE;
            }
    }
    return ibm__check_conc(w, "");
}

/* ---- 10. Writers -------------------------------------------------------- */
#ifndef IBM_NO_STDIO

IBM_API ibm_result ibm_write_agents_csv(const ibm_pool *p, const char *path)
{
    FILE *f = fopen(path, "w");
    size_t i;
    int ok;
    if (!f) return IBM_ERR_IO;
    fprintf(f, "id,parent,group,x,y,z,mass,radius,outer_radius,eps_mass,vx,vy,vz\n");
    for (i = 0; i < p->count; i++)
        fprintf(f, "%llu,%llu,%d,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g\n",
                (unsigned long long)p->id[i], (unsigned long long)p->parent[i], (int)p->group[i],
                p->x[i], p->y[i], p->z[i], p->mass[i], p->radius[i], p->outer_radius[i], p->eps_mass[i],
                p->vx[i], p->vy[i], p->vz[i]);
    ok = !ferror(f);
    if (fclose(f) != 0) ok = 0;
    return ok ? IBM_OK : IBM_ERR_IO;
}

IBM_API ibm_result ibm_write_stats_csv(const ibm_world *w, const ibm_stats *s, const char *path)
{
    FILE *f = fopen(path, "a");
    int g, ok;
    if (!f) return IBM_ERR_IO;
    if (ftell(f) == 0) {
        fprintf(f, "step,time,agents");
        for (g = 0; g < w->kin.n_groups; g++) fprintf(f, ",agents_%s", w->kin.group[g].name);
        for (g = 0; g < w->kin.n_groups; g++) fprintf(f, ",biomass_%s", w->kin.group[g].name);
        fprintf(f, ",eps_shell_mass");
        for (g = 0; g < w->kin.n_groups; g++) fprintf(f, ",vf_%s", w->kin.group[g].name);
        fprintf(f, ",biofilm_volume,biofilm_volume_fraction,mean_height,max_height,roughness,roughness_rel,porosity\n");
    }
    fprintf(f, "%llu,%.17g,%zu", (unsigned long long)s->step, s->time, s->agents);
    for (g = 0; g < w->kin.n_groups; g++) fprintf(f, ",%zu", s->agents_group[g]);
    for (g = 0; g < w->kin.n_groups; g++) fprintf(f, ",%.17g", s->biomass_group[g]);
    fprintf(f, ",%.17g", s->eps_shell_mass);
    for (g = 0; g < w->kin.n_groups; g++) fprintf(f, ",%.17g", s->volume_fraction[g]);
    fprintf(f, ",%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g\n", s->biofilm_volume, s->biofilm_volume_fraction,
            s->mean_height, s->max_height, s->roughness, s->roughness_rel, s->porosity);
    ok = !ferror(f);
    if (fclose(f) != 0) ok = 0;
    return ok ? IBM_OK : IBM_ERR_IO;
}
#endif /* IBM_NO_STDIO */

#endif /* IBM_IMPL */

/*
   MIT License

   Copyright (c) 2026 the ibm authors

   Permission is hereby granted, free of charge, to any person obtaining a copy
   of this software and associated documentation files (the "Software"), to deal
   in the Software without restriction, including without limitation the rights
   to use, copy, modify, merge, publish, distribute, sublicense, and/or sell
   copies of the Software, and to permit persons to whom the Software is
   furnished to do so, subject to the following conditions:

   The above copyright notice and this permission notice shall be included in
   all copies or substantial portions of the Software.

   THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND, EXPRESS OR
   IMPLIED, INCLUDING BUT NOT LIMITED TO THE WARRANTIES OF MERCHANTABILITY,
   FITNESS FOR A PARTICULAR PURPOSE AND NONINFRINGEMENT. IN NO EVENT SHALL THE
   AUTHORS OR COPYRIGHT HOLDERS BE LIABLE FOR ANY CLAIM, DAMAGES OR OTHER
   LIABILITY, WHETHER IN AN ACTION OF CONTRACT, TORT OR OTHERWISE, ARISING FROM,
   OUT OF OR IN CONNECTION WITH THE SOFTWARE OR THE USE OR OTHER DEALINGS IN THE
   SOFTWARE.
*/
