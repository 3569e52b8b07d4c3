/* ibm_dem.h - mechanics: DEM relaxation, adhesion, shear, detachment for ibm.h.   v0.2.0

   The mechanical part of the model of Jayathilake et al. (PLOS ONE 2017),
   Eqs. 3-6: the agents of an ibm_pool are soft spheres that push on each
   other (Hookean or Hertzian spring-dashpot contacts, walls as spheres of
   infinite radius), stick through their EPS (Eq. 5), and are dragged by a
   linear shear flow (Eq. 6). After each biological step the pool is relaxed
   to force equilibrium (until the growth-induced pressure is below a
   tolerance); under shear, clusters that lose their last link to the
   substratum are reported as detachment events and leave through an open
   boundary.

   USING IT
       Include ibm.h first. In *one* C or C++ file:
           #define IBM_IMPLEMENTATION        (or IBM_DEM_IMPL for this header only)
           #include "ibm.h"
           #include "ibm_dem.h"
       Everywhere else include both without the define. Link with -lm.

   A COMPLETE EXAMPLE (mechanics after every biological step; make test
   compiles and runs it)

       #define IBM_IMPLEMENTATION
       #include "ibm.h"
       #include "ibm_dem.h"
       #include <stdio.h>
       int main(void) {
           ibm_world_desc wd = ibm_world_default_desc();
           ibm_world *w = NULL;
           ibm_dem *dem = NULL;
           ibm_real s[1] = { 1e-4 };
           ibm_stop stop = { 0 };
           ibm_result r;
           wd.capacity = 10000;
           if (ibm_world_create(&wd, &w) != IBM_OK) return 1;
           ibm_world_add_agent(w, IBM_HET, 50e-6, 20e-6, 0.5e-6, 0, NULL);
           ibm_pool_fill_conc(&w->pool, s);
           ibm_dem_desc dd = ibm_dem_desc_for_world(w);  // box, capacity, logger
           if (ibm_dem_create(&dd, &dem) != IBM_OK) return 1;
           if (ibm_world_add_phase(w, "biology", ibm_bio_phase, NULL, 1, 0) != IBM_OK ||
               ibm_world_add_phase(w, "mechanics", ibm_dem_phase, dem, 1, 20) != IBM_OK) return 1;
           stop.time = 10 * 3600.0;                      // ten hours
           r = ibm_run(w, &stop, NULL);                  // wd.logger, if set, gets the details
           if (r != IBM_OK) fprintf(stderr, "ibm_run: %s\n", ibm_result_string(r));
           printf("%zu agents after %g s\n", w->pool.count, w->time);
           ibm_dem_destroy(dem);
           ibm_world_destroy(w);
           return r == IBM_OK ? 0 : 1;
       }

   CONTENTS (the file follows this order)
       1. Parameters and the desc      5. Neighbour search (cells, Verlet lists)
       2. The dem object, reports      6. Forces (the specialised kernels)
       3. Lifetime (mem_size, init,    7. Integration, relaxation, the phase
          create, destroy)             8. Clusters and detachment
       4. Checks (parameters, dt guard)

   CONFIG MACROS
       The ones of ibm.h (IBM_API, IBM_STATIC, IBM_ASSERT, IBM_MALLOC/IBM_FREE,
       IBM_NO_STDIO). This header adds:
       IBM_DEM_IMPL         compile this header's implementation (implied by
                            IBM_IMPLEMENTATION).
       IBM_DEM_NO_AVX       no AVX-encoded copy of the SSE2 pair kernel and
                            list build (and so no AVX-512 kernels either).
       IBM_DEM_NO_AVX512    no AVX-512 kernels (the eight-lane pair kernel,
                            Verlet pass and list scans).

   THE BOX
       x and y are each IBM_DEM_PERIODIC (default, lengths lx, ly),
       IBM_DEM_OPEN (an agent whose centre leaves [0, L) is reported to
       on_leave and removed from the pool) or IBM_DEM_UNBOUNDED (no boundary).
       z: the substratum is a wall at z = 0 (no_substratum switches it off);
       top_wall > 0 puts a second wall at z = top_wall. z is never periodic.
       Periodic directions must be at least 3 cell widths long (a cell is the
       largest interaction range plus the skin); a shorter box is refused.

   FORCES (on agent i from j; n = (x_i - x_j) / d, delta = R - d, R = r_i + r_j
   with r the OUTER radius (cell plus EPS shell), v_n = (v_i - v_j) . n,
   m = mass + eps_mass, m_eff = m_i m_j / (m_i + m_j))
       contact (Eq. 4, LAMMPS gran/hooke):  F = (kn delta - m_eff gamma_n v_n) n
           limit_damping: max(0, .) as LAMMPS's option of that name;
           tangential damping: - m_eff gamma_t v_t (v_t = relative translational
           velocity minus its normal part; agents carry no spin, so there is
           no rotation and no torque);
           hertz: both terms times sqrt(delta R_eff), R_eff = r_i r_j / R
           (the LAMMPS gran/hertz convention; kn is then in N/m^2).
       walls: a sphere of infinite radius and mass, so m_eff = m_i and
           delta = r_i - h (h the distance to the plane), same kn, gamma_n,
           gamma_t; NOT clamped unless wall_limit_damping (LAMMPS's
           wall/gran has no limit_damping).
       EPS adhesion (Eq. 5): for R < d < 2 R,
           F = - k_eps (m_eps_i + m_eps_j) (d - R) n, zero beyond 2 R (the bond
           has broken) and inside contact. m_eps is the shell mass eps_mass,
           plus the whole mass for agents of the EPS group (eps_group).
       wall adhesion (wall_adhesion): the wall has no EPS, so
           F = - k_eps m_eps_i (h - r_i) towards the wall for r_i < h < 2 r_i.
       Stokes drag (Eq. 6): 6 pi mu r (u(z) - v), u = (shear_rate (z - shear_z0), 0, 0).
       viscous damping: - viscous v (kg/s), as LAMMPS's fix viscous.
       Drag and viscous damping are linear in v and are integrated exactly
       (v relaxes exponentially to 6 pi mu r u / (6 pi mu r + viscous) over
       each half step), so they are stable at any dt.
       max_disp > 0 caps |v| dt after each half kick (LAMMPS's nve/limit).

   INTEGRATION
       Velocity Verlet (LAMMPS's nve order): drag half step, v += dt/2 f/m,
       x += dt v, [leavers, list check], forces, v += dt/2 f/m, drag half
       step. Each call of ibm_dem_steps/_relax first evaluates the forces of
       the current state (the pool may have changed since the last call).
       During a call the positions, velocities and forces live in the dem's
       own arrays (one 64-byte line per agent, in neighbour-list order) and
       are written back to the pool at the end of the call and before
       on_leave and cluster checks (on_detach), so callbacks and the caller
       see the pool as usual; the results are the bits of a pool-based loop.
       Time-step guard: with neither drag, viscous damping nor a displacement
       cap, dt > tc / 10 with tc = pi / sqrt(kn / m_eff - gamma_n^2 / 4) for
       the lightest pair is refused (IBM_ERR_UNSTABLE, both numbers logged).
       With drag or damping (not a displacement cap) dt is still refused at
       or above the hard limit of velocity Verlet, omega dt >= 2: a Hookean
       contact of the two lightest agents (omega^2 = kn / m_eff) or an EPS
       bond of two agents like the most EPS-laden one (omega^2 = 4 k_eps
       m_eps / m); drag does not stabilise a spring the step cannot follow.
       overdamped: the inertia-free limit of Eq. 3, for cells in a viscous
       fluid (the velocity relaxes to its terminal value in m / (6 pi mu r),
       8 ns for the paper's cells): zeta dx/dt = F + 6 pi mu r u(z),
       zeta = 6 pi mu r + viscous, by explicit Euler. The step is
       od_safety / max_i (K_i / zeta_i), never more than dt, where K_i bounds
       the stiffness of agent i's links until the next list build (Gershgorin:
       the step is stable, and the contact energy cannot rise, for
       od_safety <= 1); dem->dt_step is the step in use. od_adaptive: the
       bound is taken at every step from the links of that step's state
       (pairs touching or bonded now, delta+ = R - d), so the step is stable
       for the state it starts from (Gershgorin on its Jacobian) but no
       longer bounds a contact that forms during it, and the energy can rise
       in such a step; in a biofilm it is about 1.35x as long (fewer listed
       pairs within the skin count; medians of the steps in use, docs/dem.md) and costs the bound's sums at every
       force evaluation (docs/dem.md: 35 % fewer relaxation agent-steps in
       Fig. 4(b), the films the same over 15 replicates). Not with FIRE or
       the descent, whose steps keep the bound until the next build. Needs mu or viscous
       > 0; refused (IBM_ERR_UNSTABLE) when m (gamma_n + gamma_t) / zeta >= 1/2,
       where inertia is not negligible. The velocities hold u + F / zeta.
       od_fixed_step (with max_disp > 0): every step is dt whatever the
       bound, and each displacement dt (u + F / zeta) is cut to max_disp.
       This is NUFEB's integration (its inputs: DEM steps of 10 s under
       nve/limit 1e-8 m), in which nearly every agent moves max_disp per step
       along its force and an agent at rest jitters by up to max_disp about
       its equilibrium: not a convergent scheme, but the one to compare with.

   RELAXATION
       ibm_dem_relax steps until the growth-induced pressure
           P = sum over contacts, bonds and wall contacts of (r_ij . F_ij)
               / (3 V),   V = sum 4/3 pi r_outer^3 (the biomass volume),
       checked every check_every steps, satisfies |P| < pressure_tol (Pa), or
       max_steps steps are done; the report says which and how many steps.
       check_every is 10 by default; with 1 the relaxation ends at the
       first step after which the criterion holds, as NUFEB's run_style
       nufeb tests its pairtol. In Fig. 4(b) that takes 11 % fewer steps
       but no less time (docs/dem.md): a call's list builds and cluster
       searches do not shrink with its steps. A state that already
       satisfies the criterion takes no step.
       od_stages s > 1 (overdamped, not with FIRE, the descent, a cap or
       fixed steps): the relaxation's steps are first-order
       Runge-Kutta-Chebyshev steps (van der Houwen and Sommeijer 1980,
       damping eps = 0.05) of s force evaluations each, the pressure checked
       after each step's last stage (check_every is for Euler steps). One
       step of length h has the stability interval h lambda in [-beta, 0],
       beta = (1 + w0) / w1, about 1.93 s^2, against Euler's [-2, 0], so it
       spans beta / 2 Euler steps (s = 2: 3.9, 3: 8.7, 4: 15.5, 8: 62) at
       the same bound: s evaluations where Euler would take beta / 2. It
       follows the same overdamped dynamics to first order in h (tests:
       the exact Chebyshev polynomial on a linear pair, first-order
       convergence on a cluster). The step is the Euler step of the state
       at the first stage, by the bound in use (od_adaptive or the list's),
       and ends at any stage whose state's bound is lower (a contact
       formed): the next step starts there. Each stage counts as a step in
       max_steps and the report. The stages' velocity slots hold the
       stages' combinations of the forces, so the dashpots are off for such
       a call (as for the descent: a correction of m gamma_n / zeta in the
       overdamped model) and the call's end sets u + F / zeta as usual. The
       internal stages are not monotone: a contact that opens within a step
       leaves the pair coasting on the stages' combination of the forces
       before, so pairs end further apart than the dynamics' own relaxation
       would leave them, and more so for larger s (docs/dem.md; Euler at the
       stability bound overshoots too). In Fig. 4(b) that makes other films
       (taller by 0.7-1.4 % in the mean over 8-10 replicates each at 2, 3
       and 4 stages, and at 3 smoother), so the default is 1. ibm_dem_steps stays Euler.
       relax_fire: without flow (shear_rate == 0) the steps are those of the
       FIRE minimiser (Bitzek et al., PRL 97, 170201, 2006; LAMMPS's
       min_style fire) instead of the integrator's: only the equilibrium
       matters there, and steepest descent (overdamped) on a jammed film
       needs O(L^2) steps (FIRE: 20x fewer on fig7). Same forces, walls, bonds and
       stopping rule (report.fire says FIRE ran). MD with one fictitious
       mass m_f for all agents (the mean mass) by semi-implicit Euler, and
           P = F . v > 0: v <- (1 - alpha) v + alpha |v| F / |F|; after more
                          than fire_n_min such steps in a row dt <- min(dt
                          fire_f_inc, dt_max), alpha <- alpha fire_f_alpha
           P <= 0:        half the last drift back, v <- 0, dt <- dt
                          fire_f_dec, alpha <- fire_alpha_start
       (Bitzek's constants 5, 1.1, 0.5, 0.1, 0.99; the half step back is
       FIRE 2.0's). Stable step: omega_max^2 <= 2 max_i K_i / m_f
       (Gershgorin, K_i as for the overdamped step, at every list build), so
       dt_max = fire_dt_max sqrt(2 m_f / max_i K_i), i.e. fire_dt_max times
       the bound 2 / omega_max; the first step is fire_dt_start dt_max.
       During FIRE the dashpots and the drag are off (they act on
       velocities, which are fictitious here; at rest they vanish, so the
       equilibrium is the same), the dem clock does not move, and the
       state (dt, alpha, v = 0) starts afresh at each call (so it is not
       in the snapshot). At the end the velocities are the integrator's at
       rest: overdamped u + F / zeta, Verlet 0. FIRE's inertia can carry
       a pair that separates past contact by up to one drift (no force acts
       there), where overdamped relaxation ends touching. With flow the
       path is physical (drag, detachment), so the integrator runs and
       relax_fire changes nothing (the same bits). ibm_dem_steps always
       runs the integrator.
       relax_descent (overdamped only; not with relax_fire): without flow
       each step moves every agent by its own bound, x_i += od_safety F_i /
       K_i (K_i as for the overdamped step, from each list build), instead
       of the worst agent's, x_i += dt F_i / zeta_i with dt = od_safety /
       max_j (K_j / zeta_j): steepest descent preconditioned by D =
       diag(K_i). The rows of D^-1 H sum to at most 2 (Gershgorin), so the
       energy cannot rise for od_safety <= 1, as for the overdamped step,
       and the fixed points are the same (F = 0); the path is not the
       physical one, so the dashpots are off, the clock does not move and
       the velocity slots hold each step's displacement during the call
       (at its end u + F / zeta, as after overdamped steps). The pressure
       test and max_disp (a cap on each displacement) are unchanged. It
       needs 2x fewer steps on a jammed packing (tests/test_dem.c) and on
       the runner's make run (docs/dem.md). With flow the integrator runs
       (the same bits as without the option).
       quasi_static (with shear_rate > 0): the flow acts for the whole
       biological step (~1000 s), far longer than a film needs to reach
       mechanical equilibrium (contacts zeta / kn ~ 1e-4 s, EPS bonds
       zeta / (k_eps m_eps) ~ 0.1 s), so the state at the end of a step is
       the equilibrium under the drag on agents at rest, if one exists
       (athermal quasi-static shear). ibm_dem_relax then runs FIRE with the
       load 6 pi mu r_i u(z_i) along x added to each agent's force, until
       max_i |F_i + load_i| <= qs_force_tol max_i |load_i| (instead of the
       pressure criterion) or max_steps. A cluster that loses its link to
       the substratum has no equilibrium: clusters are checked every
       cluster_every steps (0: every 10) and detached ones are
       reported and removed at once (remove_detached is on for the call).
       No equilibrium exists without a fixed bed: contacts, bonds and walls
       exert central or normal forces, so nothing balances the total drag
       along x, and a film slides along the substratum (tested). Agents whose
       centre is below anchor_height at the start of the call are held in
       place and count as attached (NUFEB's deformation scene likewise fixes
       the agents below 2 um). Limitation: FIRE's inertia can stretch a bond
       past its range on the way to an equilibrium that exists (from rest,
       a single bond loaded to 0.8 of its strength k d0 broke in the test,
       where the overdamped path would hold), so bonds loaded near their
       strength break more often than on the physical path. An agent moving
       against its own net force is stopped (v = 0) in each quasi-static step.

   IMPLICIT STEPS
       ibm_dem_implicit_steps(dem, pool, n, report) takes n backward-Euler
       steps of the overdamped model (v = ufac u(z) + F / zeta, Eq. 6 with
       the contact and bond forces of Eqs. 4-5): each step finds the x with
           F(x) + zeta (ufac u(z) - (x - x_n) / implicit_dt) = 0,
       by FIRE from x_n (the residual is the force FIRE follows; every
       agent's anchor x_n is a spring of stiffness zeta / implicit_dt, so
       the minimisation is well posed even where a film has floppy modes),
       until max_i |residual_i| <= qs_force_tol x the largest drag on an
       agent at rest, zeta_i |u(z_i)| (without flow: the largest |F_i| at
       the step's start), or max_steps iterations (report->stop =
       IBM_DEM_STEP_CAP). Why: the explicit step is bounded
       by the stiffest contact, dt < 2 zeta / sum k (about 5 us on the
       paper's films at kn = 1e-4 N/m), while the flow deforms a film over
       seconds; backward Euler is stable at any step (L-stable: stiff modes
       settle, they do not ring) and first-order accurate (tested: halving
       the step halves the error against fine explicit steps), so its step
       is chosen for accuracy, a fraction of the time over which the flow
       moves neighbours past each other. Clusters are checked at the end of
       every step (detached clusters stay in the flow unless
       remove_detached); the dem clock moves implicit_dt per step; the
       dashpots are off for the call (FIRE's velocities are fictitious; in
       the overdamped model they are a small correction at m gamma_n /
       zeta < 1/2). Needs overdamped = true and mu > 0, and implicit_dt > 0
       at create: the anchors (3 reals per agent) are allocated only then.
       In a periodic x the flow may carry no agent more than lx / 4 in one
       step (the anchors are compared by minimum image): refused, named.
       Unlike quasi-static FIRE, an agent moving against its force is not
       stopped: on the 18 um film the per-agent stop took 4 times the
       iterations. Limitation: a step's iterates start at x_n and can cross
       2 d0 on their way to the step's solution, which then loses its bond.
       A bond loaded to 0.9 of its strength holds at steps of one bond time
       zeta / (k_eps (m_i + m_j)) (tested); at 10 bond times it held in a
       periodic box and broke in an open one (with or without the stop). So
       bonds near their strength are only followed faithfully at steps of
       about a bond time (0.06 s for two EPS particles of the paper's
       films). Measured on the 18 um Fig. 10 film (17,900 agents, 0.2 1/s,
       qs_force_tol 0.01): about 4,500 FIRE iterations per
       step of 0.1 s and 6,600 per step of 0.5 s, so 13,000 per second of
       flow at 0.5 s, against 200,000 explicit steps. Tried and dropped:
       starting FIRE from x_n + (x_n - x_{n-1}) (no fewer iterations), and
       heavy-ball iterations with the step's spectral bounds (1.4 times
       fewer at 0.1 s; they broke the 0.9 k d0 bond at 10 bond times in the
       periodic box where FIRE held it).

   NEIGHBOURS
       A cell list (cells at least the largest interaction range plus the
       skin: contacts reach R (1 + link_slack), EPS bonds 2 R), a half stencil
       (13 neighbour cells plus the own cell) with Newton's third law; where
       cells would hold 8 agents or more on average (EPS-rich biofilms, whose
       cells are sized for the bonds of the largest agent), cells of half
       that width and a stencil of +-2 cells, scanned as 13 columns of
       contiguous slots (about 40 % fewer candidates; a different list order, so
       not the same bits as the coarse grid would give); where those columns
       are long (a thick film), each agent's are cut to the cells it can
       reach (ibm_dem.trim; the same list from fewer candidates), and a
       Verlet list rebuilt only when some agent has moved more than skin / 2
       since the last build. With keep_list (the default) the list is kept
       past that while every pair of the agents beyond skin / 2 (at most 1024
       of them) that is within range has closed by at most the skin since
       the build (with od_adaptive: was listed at the build), and none of
       them has neared a wall by more than the skin (not with od_adaptive)
       or gone L / 4 out of the periodic box: the guarantee of the skin / 2 rule, so the
       forces, links and step bound of a fresh list, with fewer builds (a
       few agents pushed out of their overlaps no longer rebuild everyone's
       list); the list's order, and so the bits, differ. keep_list = false
       is LAMMPS's rule (`neigh_modify check yes`). Every sort_every builds (and at the first build
       of each call) the pool is re-ordered by cell with ibm_pool_permute
       (once that build's list is complete: a build that fails leaves the
       order), so INDICES CHANGE inside every call; ids do not.

   CLUSTERS AND DETACHMENT
       Agents are linked by contacts (d < R (1 + link_slack)), EPS bonds
       (d < 2 R, at least one EPS carrier, k_eps > 0) and, to the substratum,
       by wall contacts (z < r (1 + link_slack)) or wall adhesion (z < 2 r).
       Connected components come from a union-find over these links. A
       component that was attached at the previous check and is not attached
       now is a detachment event: time, agents, volume, biomass and the link
       that broke last (the broken link closest to its range: with
       cluster_every = 1 it is the link broken in the last step). Detached
       agents stay in the flow and in the pool (they may break up or
       re-attach, which makes them attached again) until they leave through an
       open boundary; remove_detached removes them at once. Checks run every
       cluster_every steps and at the end of each call when on_detach is set
       or remove_detached is on. The detached ids are remembered between calls
       (an agent whose parent was detached counts as detached too).

   MEMORY
       All capacities are fixed at init: agents (capacity, at most 2^28: a
       list entry holds the slot in 28 bits),
       neighbour-list entries (max_neighbors, default 32 per agent), cells
       (max_cells, default 2 per agent + 4096; cells grow beyond the range
       when the box would need more). ibm_dem_mem_size() then ibm_dem_init()
       on one block, or ibm_dem_create()/ibm_dem_destroy() with IBM_MALLOC.
       No function allocates in a step. ibm_dem_bytes_per_agent() tells the
       cost (about 200 bytes of it are the packed state of a call; a dem
       created overdamped adds 8 for the descent's per-agent steps, one
       created with implicit_dt > 0 adds 24 for the anchors: options set
       later by ibm_dem_set_params that need them are refused).

   ERRORS
       IBM_ERR_INVALID for a bad parameter (the message names the value and
       the limit; nothing changes), IBM_ERR_UNSTABLE for a dt above the guard,
       IBM_ERR_CAPACITY when the pool holds more agents than capacity or the
       neighbour list needs more than max_neighbors entries (a build sorts
       the pool only once its list is built, so a call whose first build
       fails leaves the pool as it was; a later step stops after its drift,
       which is undone to round-off), IBM_ERR_NOT_FINITE when a position
       becomes NaN/Inf: the call's state is dropped, never written to the
       pool, which is then as before the call (every byte, and the dem clock)
       unless the call wrote it back on its way (a sort, a cluster check, a
       leaver: it keeps the last of those, a finite state). Two agents at one
       centre (d = 0: their force has no direction) make ibm_dem_steps,
       _relax and _implicit_steps return IBM_ERR_INVALID naming both, before
       any step and with the pool as it was; ibm_dem_forces leaves the pair
       out of the forces and warns. (Found from the first evaluation's
       virial, which the NaN reaches, so at no cost in the kernels; with
       limit_damping and neither EPS nor tangential damping the pair's force
       comes out 0, not NaN, and such a pool is not refused.) A failed
       ibm_dem_phase leaves the dem clock where it was.

   THREADS AND DETERMINISM
       Serial. A dem object must not be used by two threads at once; separate
       dem objects on separate pools may run in parallel. The two-lane SSE2
       pair kernel (Hookean, with or without EPS) and the list build are
       also compiled in AVX encoding and chosen at run time where the CPU has
       AVX (GCC/clang on x86-64, by cpuid and xgetbv in the header: no
       library beyond libc and libm; IBM_DEM_NO_AVX turns it off), and where it
       has AVX-512 the pair kernel runs eight list entries at a time, the
       Verlet pass eight agents and the list scans eight candidates
       (IBM_DEM_NO_AVX512 turns them off; ibm_dem.simd shows the choice);
       scalar, SSE2, AVX and AVX-512 give the same lists and bits (tested),
       and so do the kernels with and without their
       software prefetch (ibm_dem.prefetch), and the list builds with and
       without the trimmed columns of dense cells (ibm_dem.trim: the same
       list, from fewer candidates). Forces are summed in a fixed
       order that depends only on the pool order, so the same inputs give
       the same bits.

   UNITS
       SI (m, kg, s, N, Pa). Nothing depends on the units except the
       defaults, so the LAMMPS benchmark scene in reduced units runs as is.

   LICENSE: MIT (see ibm.h).
*/
#ifndef IBM_DEM_INCLUDED
#define IBM_DEM_INCLUDED
#ifndef IBM_INCLUDED
#error "include ibm.h before ibm_dem.h"
#endif

#define IBM_DEM_VERSION_MAJOR 0
#define IBM_DEM_VERSION_MINOR 2
#define IBM_DEM_VERSION_PATCH 0

#ifdef __cplusplus
extern "C" {
#endif

IBM_API const char *ibm_dem_version(void);

/* ---- 1. Parameters and the desc ------------------------------------------ */

/* The most stages of a Runge-Kutta-Chebyshev step (od_stages). */
#define IBM_DEM_MAX_STAGES 32

typedef struct ibm_dem_params {
    ibm_real dt;              /* s; 1e-7 */
    ibm_real kn;              /* normal stiffness, N/m (Hertz: N/m^2); 1e-4 (Table 1) */
    ibm_real gamma_n;         /* normal damping, 1/s; 1e-5 (Table 1) */
    ibm_real gamma_t;         /* tangential damping, 1/s; 0 */
    bool hertz;               /* Hertzian factor sqrt(delta R_eff); false */
    bool limit_damping;       /* pair normal force >= 0; false */
    bool wall_limit_damping;  /* the same for walls; false (as LAMMPS) */
    ibm_real k_eps;           /* EPS stiffness per EPS mass, 1/s^2; 5e9 (Table 1); 0 off */
    bool wall_adhesion;       /* EPS carriers stick to the substratum; true */
    ibm_real mu;              /* fluid viscosity, Pa s; 1e-3 (Table 1); 0: no drag */
    ibm_real shear_rate;      /* 1/s, u_x = shear_rate (z - shear_z0); 0 */
    ibm_real shear_z0;        /* m, the height where the flow is at rest (a floc's centre); 0: the substratum */
    ibm_real viscous;         /* extra damping -viscous v, kg/s; 0 */
    ibm_real max_disp;        /* displacement cap per step, m; 0 off */
    ibm_real skin;            /* Verlet skin, m; 2e-7 */
    ibm_real link_slack;      /* contacts up to R (1 + slack) count as links; 0.01 */
    ibm_real pressure_tol;    /* relaxation target |P|, Pa; 1 */
    uint64_t max_steps;       /* relaxation step cap; 100000 */
    uint32_t check_every;     /* pressure check period, steps; 10 */
    uint32_t cluster_every;   /* detachment check period, steps; 0: end of call only */
    uint32_t sort_every;      /* re-sort the pool every this many list builds; 20; 0 never */
    bool keep_list;           /* keep the Verlet list past skin / 2 while every pair of the agents beyond it has closed by at most the skin (see NEIGHBOURS); true; false: rebuild at skin / 2, as LAMMPS */
    bool remove_detached;     /* remove detached clusters at once; false */
    bool overdamped;          /* first-order (Stokes) dynamics instead of velocity Verlet; false */
    ibm_real od_safety;       /* overdamped: the step is od_safety x the stability bound (<= dt); 0.9 */
    bool od_adaptive;         /* overdamped: the bound from the links of each step's state, recomputed at every step (see DYNAMICS); false: from the links that can form before the next list build */
    uint32_t od_stages;       /* overdamped relaxation (ibm_dem_relax): stages of each first-order Runge-Kutta-Chebyshev step, 1 to IBM_DEM_MAX_STAGES (see RELAXATION); 1: explicit Euler */
    bool od_fixed_step;       /* overdamped: every step is dt, whatever the stability bound; needs max_disp > 0, which then bounds each displacement (NUFEB's integration: DEM steps of 10 s under nve/limit 1e-8 m); false */
    /* FIRE minimisation for ibm_dem_relax without flow (see RELAXATION); Bitzek et al. 2006's constants */
    bool relax_fire;          /* relax by FIRE when shear_rate == 0 (with flow: the integrator); false */
    bool relax_descent;       /* overdamped: relax by preconditioned steepest descent when shear_rate == 0 (each agent steps od_safety / K_i along its force; see RELAXATION); false */
    ibm_real fire_dt_max;     /* the largest FIRE step as a fraction of the stability bound 2 / omega_max; 0.9 */
    ibm_real fire_dt_start;   /* the first FIRE step as a fraction of the largest (Bitzek: dt_max = 10 dt_MD); 0.1 */
    uint32_t fire_n_min;      /* steps with F.v > 0 before the step grows (N_min); 5 */
    ibm_real fire_f_inc;      /* step growth (f_inc); 1.1 */
    ibm_real fire_f_dec;      /* step cut when F.v <= 0 (f_dec); 0.5 */
    ibm_real fire_alpha_start;/* mixing (alpha_start); 0.1 */
    ibm_real fire_f_alpha;    /* mixing decay (f_alpha); 0.99 */
    /* Quasi-static shear (see RELAXATION): under flow, relax by FIRE to the equilibrium with the drag on agents at rest as a load */
    bool quasi_static;        /* with shear_rate > 0: FIRE with the load 6 pi mu r u(z); detached clusters removed; false */
    ibm_real qs_force_tol;    /* converged when max_i |F_i + load_i| <= this x max_i |load_i|; 0.01 */
    ibm_real anchor_height;   /* under flow: agents whose centre is below this at the start of a call are held in place (a fixed bed, as NUFEB's); overdamped or quasi_static; 0 none */
    /* Implicit overdamped steps (see IMPLICIT STEPS): ibm_dem_implicit_steps takes backward-Euler steps of the overdamped model */
    ibm_real implicit_dt;     /* s, the step; > 0 needs overdamped, mu > 0, and must be set at create (its anchors are allocated then); 0 none */
} ibm_dem_params;

typedef enum ibm_dem_boundary {
    IBM_DEM_PERIODIC = 0, IBM_DEM_OPEN = 1, IBM_DEM_UNBOUNDED = 2
} ibm_dem_boundary;

typedef enum ibm_dem_link {
    IBM_DEM_LINK_NONE = 0, IBM_DEM_LINK_CONTACT = 1, IBM_DEM_LINK_EPS = 2,
    IBM_DEM_LINK_WALL = 3, IBM_DEM_LINK_WALL_EPS = 4
} ibm_dem_link;

/* A detachment event (passed to on_detach; valid during the call only). */
typedef struct ibm_dem_detachment {
    double time;              /* s, the dem clock */
    size_t agents;
    double volume;            /* m^3, outer volumes */
    double biomass;           /* kg, mass + eps_mass */
    uint64_t id;              /* the smallest id in the cluster */
    ibm_dem_link last_link;   /* the link that broke last */
    uint64_t link_a, link_b;  /* ids: a in the cluster, b outside (0: the wall) */
    double link_ratio;        /* distance / range of that link now (> 1) */
    bool removed;             /* removed at once (remove_detached) */
} ibm_dem_detachment;

typedef void (*ibm_dem_detach_fn)(void *user, const ibm_dem_detachment *e);
/* An agent that leaves through an open boundary, just before its removal. */
typedef void (*ibm_dem_leave_fn)(void *user, const ibm_agent *a);

typedef struct ibm_dem_desc {
    size_t capacity;          /* maximum agents (required) */
    size_t max_neighbors;     /* list entries; 0: 32 per agent (a dense EPS film lists about 22) */
    size_t max_cells;         /* 0: 2 per agent + 4096 */
    ibm_dem_boundary bx, by;  /* default periodic */
    ibm_real lx, ly;          /* box lengths (periodic or open), m */
    ibm_real top_wall;        /* z of the top wall; 0: none */
    bool no_substratum;       /* no wall at z = 0 */
    int eps_group;            /* group whose whole mass is EPS; IBM_EPS */
    ibm_dem_params params;
    ibm_logger logger;
    ibm_dem_detach_fn on_detach;
    ibm_dem_leave_fn on_leave;
    void *user;               /* for on_detach and on_leave */
    void *alloc_ctx;          /* for IBM_MALLOC/IBM_FREE */
} ibm_dem_desc;

/* The paper's values (Table 1) and the numerical defaults listed above. */
IBM_API ibm_dem_params ibm_dem_default_params(void);
/* Default params, periodic x and y, substratum, no top wall, capacity 0. */
IBM_API ibm_dem_desc ibm_dem_default_desc(void);
/* The default desc with the world's capacity, box (lx, ly), logger and EPS group. */
IBM_API ibm_dem_desc ibm_dem_desc_for_world(const ibm_world *w);

/* ---- 2. The dem object, reports ------------------------------------------- */

typedef enum ibm_dem_stop {
    IBM_DEM_DONE = 0,         /* ibm_dem_steps: the steps asked for */
    IBM_DEM_CONVERGED = 1,    /* |P| < pressure_tol */
    IBM_DEM_STEP_CAP = 2      /* max_steps reached first */
} ibm_dem_stop;

typedef struct ibm_dem_report {
    ibm_dem_stop stop;
    uint64_t steps;           /* steps done by this call */
    double pressure;          /* Pa, at the last check (relax) or the last step */
    uint64_t list_builds;     /* during this call */
    uint64_t list_kept;       /* steps of this call at which some agent was beyond skin / 2 and the list was kept (keep_list) */
    size_t detachments;       /* events during this call */
    size_t left;              /* agents removed through open boundaries */
    size_t removed_detached;  /* agents removed with their detached cluster */
    bool fire;                /* relax: the steps were FIRE's (relax_fire and no flow), not the integrator's */
} ibm_dem_report;

/* Opaque in spirit: read the counters, change params only with ibm_dem_set_params. */
typedef struct ibm_dem {
    ibm_dem_params p;
    ibm_dem_boundary bx, by;
    ibm_real lx, ly, top_wall;
    bool substratum;
    int eps_group;
    int simd;                 /* 0 scalar pair kernel, 1 SSE2, 2 SSE2 in AVX encoding (and the list build), 3 as 2 with
                                 the AVX-512 kernels (pair kernel, Verlet pass, list scans); chosen at create by the CPU
                                 (cpuid and xgetbv); may be lowered after create (all give the same bits) */
    int prefetch;             /* 1: the pair kernels prefetch the slots ahead (a hint: the same bits) */
    int trim;                 /* the list build trims the columns of dense cells to each agent's reach (the same list):
                                 1 where the columns are long (default), 2 everywhere, 0 nowhere */
    size_t strip_agents;      /* the cell order's strips (ibm__dem_col): a strip's y-row of cells holds about this many
                                 agents at most (IBM__DEM_STRIP_AGENTS; sparse cells only) */
    size_t capacity, max_neighbors, max_cells;
    ibm_logger log;
    ibm_dem_detach_fn on_detach;
    ibm_dem_leave_fn on_leave;
    void *user;
    double time;              /* s of mechanics simulated (the phase moves it to the world's time) */
    double dt_step;           /* s, the step in use: dt (Verlet) or the overdamped step of the last list build */
    double dt_bound;          /* s, overdamped: the stability bound of the last list build (0: no contacts) */
    double k_bound;           /* N/m, max_i K_i (the Gershgorin stiffness bound) of the last overdamped or FIRE list build */
    bool fire_on;             /* a FIRE relaxation is running (its list builds compute k_bound) */
    bool descent_on;          /* a relaxation by preconditioned steepest descent is running (relax_descent, no flow) */
    double dt_taken;          /* s, the drift of the last advance: the step's dt (a Runge-Kutta-Chebyshev stage: rkc_dt) */
    bool rkc_on;              /* a Runge-Kutta-Chebyshev relaxation is running (od_stages > 1; see RELAXATION) */
    ibm_real rkc_a, rkc_m;    /* its stage: v <- rkc_a v + rkc_m (u + F / zeta), then x += rkc_dt v */
    double rkc_dt, rkc_dtime; /* s: the Euler step at the step's first stage (frozen for the step), the time the stage advances */
    bool bed_on;              /* a call under flow with anchor_height > 0: the bed below it is held and attached */
    uint64_t steps_total, list_builds_total;
    size_t detachments_total;
    uint64_t writebacks;      /* write-backs of the packed state into the pool: a call that fails on NaN/Inf with none
                                 since its start restores the pool as it was (else the pool keeps the last one) */
    double wb_time;           /* the dem clock and step count at the last write-back */
    uint64_t wb_steps;
    /* state of the current list */
    size_t n;                 /* agents the list was built for */
    size_t n_pairs;           /* entries in the list */
    ibm_real cell_size;       /* the cut / cell_m (the cells' width where not periodic) */
    int ncx, ncy, ncz;
    int strip_w;              /* cells in x per strip of the cell order (ncx: one strip; ibm__dem_col) */
    int cell_m;               /* cells per interaction range plus skin: 1, or 2 (stencil +-2) for dense cells */
    ibm_real ox, oy, oz;      /* origin of the cell grid */
    bool list_valid;
    ibm_real list_reach;      /* the largest interaction range at the last build, m (without the skin) */
    uint32_t builds_since_sort;
    double virial;            /* sum r_ij . F_ij of the last force evaluation with virial */
    double bio_volume;        /* sum 4/3 pi r^3 (m^3) */
    size_t contacts;          /* particle-particle contacts of the last evaluation */
    size_t n_detached_ids;
    /* per agent (capacity) */
    ibm_real *x0, *y0, *z0;   /* positions at the last build */
    ibm_real *mt, *meps;      /* dynamic mass, adhesive EPS mass */
    ibm_real *dfac, *ufac;    /* drag: half-step decay factor, u weight */
    ibm_real *hdm;            /* dt / (2 m) */
    unsigned char *attached, *mark;
    unsigned char *held;      /* quasi-static: below anchor_height at the start of the call, held in place */
    ibm_real *xa, *ya, *za;   /* implicit steps: the positions at the start of the step (pool order; anchor_cap of them) */
    size_t anchor_cap;        /* capacity when implicit_dt > 0 at create, else 0 */
    size_t hstep_cap;         /* capacity when overdamped at create, else 0 */
    bool anchors_on;          /* an implicit step is running: xa, ya, za follow the pool's permutations and removals */
    uint32_t *cell, *ord, *nb_start, *uf;
    uint32_t *nb;             /* max_neighbors: j | image code << 28 */
    uint32_t *cell_start;     /* max_cells + 1 */
    size_t *order;            /* for ibm_pool_permute */
    uint64_t *detached_ids;   /* sorted */
    ibm_real *agg_vol, *agg_bio, *agg_ratio; /* cluster sums per root */
    uint32_t *agg_count;
    uint64_t *agg_a, *agg_b, *agg_min;
    unsigned char *agg_kind;
    /* the state during a call, in list order (slot p is row p of the list,
       pool agent pidx[p]; see "packed state" in the implementation) */
    ibm_real *P, *P2;         /* 8 per agent: x, y, z, outer radius, vx, vy, vz, m; P2 scratch */
    ibm_real *F;              /* 4 per agent: fx, fy, fz, dt / (2 m) */
    ibm_real *G;              /* 4 per agent: EPS mass, drag decay, drag u weight, 0 */
    ibm_real *hstep;          /* per slot: od_safety / K_i of the last list build of a descent (the step, m/N; hstep_cap of them) */
    uint32_t *pidx, *inv;     /* slot -> pool index, pool index -> slot */
    bool packed;              /* P, F hold the state; the pool's positions, velocities, forces are stale */
    bool nb_slot;             /* nb, x0, y0, z0 are in slots (else pool indices) */
    bool walls_due;           /* F lacks the wall forces (added by the next pass that reads F) */
    bool bound_due;           /* the last build's step bound is still to compute: by the next
                                 evaluation's SSE2 kernel (fused), or ibm__dem_bound_now */
    size_t zahead;            /* largest slot distance from a row to a candidate after it */
    size_t zreach;            /* the same without periodic images (the prefetch distance) */
    void *owned;
    void *alloc_ctx;
} ibm_dem;

/* ---- 3. Lifetime ------------------------------------------------------------ */

IBM_API size_t ibm_dem_mem_size(const ibm_dem_desc *d);
IBM_API ibm_result ibm_dem_init(const ibm_dem_desc *d, void *mem, size_t bytes, ibm_dem *out);
IBM_API ibm_result ibm_dem_create(const ibm_dem_desc *d, ibm_dem **out);
IBM_API void ibm_dem_destroy(ibm_dem *dem);
/* Bytes of dem state per agent of capacity (lists included), without the pool. */
IBM_API double ibm_dem_bytes_per_agent(const ibm_dem_desc *d);

/* ---- 4. Checks ---------------------------------------------------------------- */

/* Validates and sets new parameters; on error nothing changes. */
IBM_API ibm_result ibm_dem_set_params(ibm_dem *dem, const ibm_dem_params *p);
IBM_API ibm_result ibm_dem_check_params(const ibm_dem_params *p, const ibm_logger *log);
/* Damped contact time pi / sqrt(kn / m_eff - gamma_n^2 / 4) (s); the
   undamped one when the contact is overdamped. */
IBM_API double ibm_dem_contact_time(double kn, double gamma_n, double m_eff);
/* The time-step guard for this pool: IBM_ERR_UNSTABLE (logged) or IBM_OK. */
IBM_API ibm_result ibm_dem_check_dt(const ibm_dem *dem, const ibm_pool *pool);

/* ---- 5-7. Stepping ------------------------------------------------------------ */

/* Forces of the current state into pool->fx.. (builds the list; does not
   re-sort the pool). Sets dem->virial and dem->contacts. Two agents at one
   centre: their pair is left out (it has no direction) and named in a
   warning; forces that are not finite otherwise: IBM_ERR_NOT_FINITE, the
   pool unchanged. */
IBM_API ibm_result ibm_dem_forces(ibm_dem *dem, ibm_pool *pool);
/* n velocity-Verlet steps. report may be NULL. Every call starts from the
   pool as it is (the caller may have changed it): its first force evaluation
   sees the pool's full-step velocities, where inside a call the dashpots see
   the half-step ones of velocity Verlet. So with velocity-dependent forces
   (gamma_n, gamma_t > 0) k calls of one step are not one call of k steps
   (about 5e-4 relative after 2 steps in test_relax_stops_at_first_step_below);
   without them they are, bit for bit. A run is deterministic either way: the
   same calls give the same bits, across a snapshot and restart too. */
IBM_API ibm_result ibm_dem_steps(ibm_dem *dem, ibm_pool *pool, uint64_t n, ibm_dem_report *report);
/* Steps until |P| < pressure_tol or max_steps. */
IBM_API ibm_result ibm_dem_relax(ibm_dem *dem, ibm_pool *pool, ibm_dem_report *report);
/* n backward-Euler steps of the overdamped model, implicit_dt each (see
   IMPLICIT STEPS); the dem clock moves n implicit_dt. report->steps counts
   FIRE iterations; report->stop is IBM_DEM_STEP_CAP if some step ended at
   max_steps iterations short of qs_force_tol. */
IBM_API ibm_result ibm_dem_implicit_steps(ibm_dem *dem, ibm_pool *pool, uint64_t n, ibm_dem_report *report);
/* Scheduler phase (user = the ibm_dem): sets the dem clock to the world's
   time if it is behind, then ibm_dem_relax on w->pool; if that fails
   before any step is kept in the pool, the clock is put back (steps kept,
   as a call that fails mid-way leaves them, keep their time). */
IBM_API ibm_result ibm_dem_phase(ibm_world *w, void *user);
/* Growth-induced pressure of the last force evaluation (Pa). */
IBM_API double ibm_dem_pressure(const ibm_dem *dem);
/* sum 1/2 (mass + eps_mass) v^2 (J). */
IBM_API double ibm_dem_kinetic_energy(const ibm_pool *pool);
/* Contacts (d < R) per agent counted for both partners, as LAMMPS's
   contact/atom, at the last evaluation with the virial (the last step of
   ibm_dem_steps, the pressure checks of ibm_dem_relax, ibm_dem_forces). */
IBM_API double ibm_dem_contacts_per_agent(const ibm_dem *dem);

/* ---- 8. Clusters ------------------------------------------------------------ */

/* Connected components of the current state (builds the list if needed).
   component (may be NULL, pool->count entries) gets a label per agent
   (labels are 0..n_components-1 in order of first appearance), attached
   (may be NULL) 1 when linked to the substratum. */
IBM_API ibm_result ibm_dem_clusters(ibm_dem *dem, ibm_pool *pool, uint32_t *component,
                                    unsigned char *attached, size_t *n_components);

/* An ibm_snap_fn (ibm.h section 9) for the dem's state between calls: its
   clock, step, build and detachment counters, the sorted set of detached ids
   (the attachment baseline of the next call), and the virial, biomass volume
   and contact count of the last evaluation (ibm_dem_pressure and
   ibm_dem_contacts_per_agent read them). Lists, cells and per-agent data are
   rebuilt at the start of every call, so they are not saved. Parameters are
   configuration: a caller that changed them with ibm_dem_set_params sets them
   again before loading. Save it with the world (ibm_world_snapshot) whose pool
   it relaxes. */
IBM_API ibm_result ibm_dem_snapshot(void *dem, ibm_snapshot *s);

#ifdef __cplusplus
}
#endif
#endif /* IBM_DEM_INCLUDED */

/* ======================================================================== */
/*                              IMPLEMENTATION                              */
/* ======================================================================== */
#if (defined(IBM_IMPLEMENTATION) || defined(IBM_DEM_IMPL)) && !defined(IBM__DEM_IMPL_DONE)
#define IBM__DEM_IMPL_DONE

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

#if defined(__GNUC__) || defined(__clang__)
#define IBM__DEM_INLINE static inline __attribute__((always_inline))
#else
#define IBM__DEM_INLINE static inline
#endif

#if defined(__SSE2__) || defined(_M_X64)
#include <emmintrin.h>
/* GCC and clang on x86-64 without -mavx: the SSE2 kernels get a second,
   AVX-encoded copy chosen at run time (section 6); IBM_DEM_NO_AVX disables it */
#if (defined(__GNUC__) || defined(__clang__)) && defined(__x86_64__) && !defined(__AVX__) && !defined(IBM_DEM_NO_AVX)
#define IBM__DEM_HAVE_AVX 1
#endif
/* and, chosen at run time too where the CPU has AVX-512 (also when the
   rest is compiled for AVX, -march=native), the eight-lane kernels: the
   pair kernel, the Verlet pass and the list scans (sections 5-7);
   IBM_DEM_NO_AVX512 disables them */
#if (defined(__GNUC__) || defined(__clang__)) && defined(__x86_64__) && !defined(IBM_DEM_NO_AVX) && !defined(IBM_DEM_NO_AVX512)
#define IBM__DEM_HAVE_AVX512 1
/* GCC before 13 defines _mm512_undefined_pd() and its kind, which many
   AVX-512 intrinsics use for their unused merge operand, as "__m512d __Y =
   __Y;": C takes the self-initialisation as "no warning wanted", C++ does
   not, so g++ -O2 -Wall warned (-Wmaybe-uninitialized) at every intrinsic
   inlined here (about 1500; GCC PR 105593). The warnings are located in
   the intrinsics' header, so silencing them for its lines alone covers
   them and nothing of this file's own code; it does not change the code. */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#include <immintrin.h>
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#endif
#endif
#if defined(IBM__DEM_HAVE_AVX) || defined(IBM__DEM_HAVE_AVX512)
#include <cpuid.h>   /* GCC's and clang's: inline functions and macros, no library */
#endif
/* list entries past the last one that the scans may write (and drop) */
#define IBM__DEM_NB_SLACK 8
/* 1.0 if a < b else 0.0, without a branch (cmpltsd + andpd): the contact
   test of the pair loop is unpredictable, and compilers do not if-convert
   a floating-point select on their own. */
IBM__DEM_INLINE double ibm__dem_lt(double a, double b)
{
    return _mm_cvtsd_f64(_mm_and_pd(_mm_cmplt_sd(_mm_set_sd(a), _mm_set_sd(b)), _mm_set_sd(1.0)));
}
/* max(a, 0) without a branch (maxsd) */
IBM__DEM_INLINE double ibm__dem_pos(double a)
{
    return _mm_cvtsd_f64(_mm_max_sd(_mm_set_sd(a), _mm_setzero_pd()));
}
#else
IBM__DEM_INLINE double ibm__dem_lt(double a, double b) { return a < b ? 1.0 : 0.0; }
IBM__DEM_INLINE double ibm__dem_pos(double a) { return a > 0 ? a : 0.0; }
#endif

#define IBM__DEM_PI 3.14159265358979323846
#define IBM__DEM_JMASK 0x0FFFFFFFu       /* j in the low 28 bits of a list entry */
#define IBM__DEM_NOSHIFT 4u              /* image code (sx+1) + 3 (sy+1) with no shift */

#ifdef __cplusplus
extern "C" {
#endif

IBM_API const char *ibm_dem_version(void) { return "0.2.0"; }

/* ---- 1. Parameters and the desc ------------------------------------------ */

IBM_API ibm_dem_params ibm_dem_default_params(void)
{
    ibm_dem_params p;
    memset(&p, 0, sizeof p);
    p.dt = 1e-7;
    p.kn = 1e-4;
    p.gamma_n = 1e-5;
    p.gamma_t = 0;
    p.k_eps = 5e9;
    p.wall_adhesion = true;
    p.mu = 1e-3;
    p.skin = 2e-7;
    p.link_slack = 0.01;
    p.pressure_tol = 1.0;
    p.max_steps = 100000;
    p.check_every = 10;
    p.cluster_every = 0;
    p.sort_every = 20;
    p.keep_list = true;
    p.overdamped = false;
    p.od_safety = 0.9;
    p.od_stages = 1;
    p.relax_fire = false;
    p.relax_descent = false;
    p.fire_dt_max = 0.9;
    p.fire_dt_start = 0.1;
    p.fire_n_min = 5;
    p.fire_f_inc = 1.1;
    p.fire_f_dec = 0.5;
    p.fire_alpha_start = 0.1;
    p.fire_f_alpha = 0.99;
    p.quasi_static = false;
    p.qs_force_tol = 0.01;
    p.implicit_dt = 0;
    return p;
}

IBM_API ibm_dem_desc ibm_dem_default_desc(void)
{
    ibm_dem_desc d;
    memset(&d, 0, sizeof d);
    d.params = ibm_dem_default_params();
    d.eps_group = IBM_EPS;
    return d;
}

IBM_API ibm_dem_desc ibm_dem_desc_for_world(const ibm_world *w)
{
    ibm_dem_desc d = ibm_dem_default_desc();
    d.capacity = w->pool.capacity;
    d.lx = w->box.lx;
    d.ly = w->box.ly;
    d.logger = w->log;
    d.eps_group = w->kin.eps_group;
    d.alloc_ctx = NULL;
    return d;
}

/* ---- 3. Lifetime ------------------------------------------------------------ */

typedef struct ibm__dem_arena { char *base; size_t off; } ibm__dem_arena;

static void *ibm__dem_take(ibm__dem_arena *a, size_t bytes)
{
    size_t o = (a->off + 63u) & ~(size_t)63u;
    a->off = o + bytes;
    return a->base ? (void *)(a->base + o) : NULL;
}

/* The default max_neighbors: list entries per agent of capacity (a dense EPS film lists about 22) */
#define IBM__DEM_DEFAULT_NB 32u
static size_t ibm__dem_neighbors_of(const ibm_dem_desc *d)
{
    return d->max_neighbors ? d->max_neighbors : IBM__DEM_DEFAULT_NB * d->capacity;
}

/* The most agents a y-row of a strip of the cell order holds (about), the
   strips' window of P and F lines 1536 x 96 bytes: ibm__dem_strip_width */
#define IBM__DEM_STRIP_AGENTS 1536

static size_t ibm__dem_cells_of(const ibm_dem_desc *d)
{
    return d->max_cells ? d->max_cells : 2u * d->capacity + 4096u;
}

/* The descent's per-agent steps: only a dem created overdamped pays for them. */
static size_t ibm__dem_hsteps_of(const ibm_dem_desc *d)
{
    return d->params.overdamped ? d->capacity : 0;
}

/* Agents with anchors: only a dem created for implicit steps pays for them. */
static size_t ibm__dem_anchors_of(const ibm_dem_desc *d)
{
    return d->params.implicit_dt > 0 ? d->capacity : 0;
}

static void ibm__dem_layout(ibm_dem *m, ibm__dem_arena *a, size_t cap, size_t nbmax, size_t cells, size_t anch, size_t hs)
{
    size_t R = cap * sizeof(ibm_real), U = cap * sizeof(uint32_t), Q = cap * sizeof(uint64_t);
    m->x0 = (ibm_real *)ibm__dem_take(a, R);
    m->y0 = (ibm_real *)ibm__dem_take(a, R);
    m->z0 = (ibm_real *)ibm__dem_take(a, R);
    m->mt = (ibm_real *)ibm__dem_take(a, R);
    m->meps = (ibm_real *)ibm__dem_take(a, R);
    m->dfac = (ibm_real *)ibm__dem_take(a, R);
    m->ufac = (ibm_real *)ibm__dem_take(a, R);
    m->hdm = (ibm_real *)ibm__dem_take(a, R);
    m->attached = (unsigned char *)ibm__dem_take(a, cap);
    m->mark = (unsigned char *)ibm__dem_take(a, cap);
    m->held = (unsigned char *)ibm__dem_take(a, cap);
    m->cell = (uint32_t *)ibm__dem_take(a, U);
    m->ord = (uint32_t *)ibm__dem_take(a, U);
    m->nb_start = (uint32_t *)ibm__dem_take(a, U + sizeof(uint32_t));
    m->uf = (uint32_t *)ibm__dem_take(a, U + sizeof(uint32_t));
    m->nb = (uint32_t *)ibm__dem_take(a, (nbmax + IBM__DEM_NB_SLACK) * sizeof(uint32_t));
    m->cell_start = (uint32_t *)ibm__dem_take(a, (cells + 1) * sizeof(uint32_t));
    m->order = (size_t *)ibm__dem_take(a, cap * sizeof(size_t));
    m->detached_ids = (uint64_t *)ibm__dem_take(a, Q);
    m->agg_vol = (ibm_real *)ibm__dem_take(a, R + sizeof(ibm_real));
    m->agg_bio = (ibm_real *)ibm__dem_take(a, R + sizeof(ibm_real));
    m->agg_ratio = (ibm_real *)ibm__dem_take(a, R + sizeof(ibm_real));
    m->agg_count = (uint32_t *)ibm__dem_take(a, U + sizeof(uint32_t));
    m->agg_a = (uint64_t *)ibm__dem_take(a, Q + sizeof(uint64_t));
    m->agg_b = (uint64_t *)ibm__dem_take(a, Q + sizeof(uint64_t));
    m->agg_min = (uint64_t *)ibm__dem_take(a, Q + sizeof(uint64_t));
    m->agg_kind = (unsigned char *)ibm__dem_take(a, cap + 1);
    m->P = (ibm_real *)ibm__dem_take(a, 8 * R);
    m->P2 = (ibm_real *)ibm__dem_take(a, 8 * R);
    m->F = (ibm_real *)ibm__dem_take(a, 4 * R);
    m->G = (ibm_real *)ibm__dem_take(a, 4 * R);
    m->hstep = (ibm_real *)ibm__dem_take(a, hs * sizeof(ibm_real));
    m->pidx = (uint32_t *)ibm__dem_take(a, U);
    m->inv = (uint32_t *)ibm__dem_take(a, U);
    m->xa = (ibm_real *)ibm__dem_take(a, anch * sizeof(ibm_real));
    m->ya = (ibm_real *)ibm__dem_take(a, anch * sizeof(ibm_real));
    m->za = (ibm_real *)ibm__dem_take(a, anch * sizeof(ibm_real));
    m->anchor_cap = anch;
    m->hstep_cap = hs;
}

IBM_API size_t ibm_dem_mem_size(const ibm_dem_desc *d)
{
    ibm_dem m;
    ibm__dem_arena a;
    IBM_ASSERT(d);
    a.base = NULL; a.off = 0;
    ibm__dem_layout(&m, &a, d->capacity, ibm__dem_neighbors_of(d), ibm__dem_cells_of(d), ibm__dem_anchors_of(d), ibm__dem_hsteps_of(d));
    return a.off + 64u;
}

IBM_API double ibm_dem_bytes_per_agent(const ibm_dem_desc *d)
{
    return d->capacity ? (double)ibm_dem_mem_size(d) / (double)d->capacity : 0.0;
}

static bool ibm__dem_finite_pos(double v) { return v == v && v - v == 0; }

static ibm_result ibm__dem_check_desc(const ibm_dem_desc *d, const ibm_logger *log)
{
    /* a list entry holds the slot j < capacity in its low 28 bits (IBM__DEM_JMASK): slots 0..2^28 - 1 */
    if (d->capacity == 0 || d->capacity > (size_t)IBM__DEM_JMASK + 1) {
        ibm_log(log, IBM_LOG_ERROR, "dem: capacity %zu must be in 1..%zu (2^28: a neighbour-list entry holds the agent's slot in 28 bits)",
                d->capacity, (size_t)IBM__DEM_JMASK + 1);
        return IBM_ERR_INVALID;
    }
    if (ibm__dem_neighbors_of(d) > (size_t)0xFFFFFFF0u) {
        if (d->max_neighbors)
            ibm_log(log, IBM_LOG_ERROR, "dem: max_neighbors %zu is above the limit %zu", d->max_neighbors, (size_t)0xFFFFFFF0u);
        else
            ibm_log(log, IBM_LOG_ERROR, "dem: the default max_neighbors, %u per agent of capacity %zu = %zu, is above the limit %zu "
                    "list entries; set desc.max_neighbors (about 25 per agent the pool will hold)", (unsigned)IBM__DEM_DEFAULT_NB, d->capacity,
                    ibm__dem_neighbors_of(d), (size_t)0xFFFFFFF0u);
        return IBM_ERR_INVALID;
    }
    if (ibm__dem_cells_of(d) > (size_t)0x7FFFFFFFu) {
        ibm_log(log, IBM_LOG_ERROR, "dem: max_cells %zu is above the limit %zu", ibm__dem_cells_of(d), (size_t)0x7FFFFFFFu);
        return IBM_ERR_INVALID;
    }
    if ((int)d->bx < 0 || (int)d->bx > 2 || (int)d->by < 0 || (int)d->by > 2) {
        ibm_log(log, IBM_LOG_ERROR, "dem: boundary kinds %d, %d must be 0 (periodic), 1 (open) or 2 (unbounded)", (int)d->bx, (int)d->by);
        return IBM_ERR_INVALID;
    }
    if ((d->bx != IBM_DEM_UNBOUNDED && !(d->lx > 0 && ibm__dem_finite_pos(d->lx))) ||
        (d->by != IBM_DEM_UNBOUNDED && !(d->ly > 0 && ibm__dem_finite_pos(d->ly)))) {
        ibm_log(log, IBM_LOG_ERROR, "dem: box lengths lx %g m, ly %g m must be > 0 for periodic or open boundaries", d->lx, d->ly);
        return IBM_ERR_INVALID;
    }
    if (!(d->top_wall >= 0) || !ibm__dem_finite_pos(d->top_wall)) {
        ibm_log(log, IBM_LOG_ERROR, "dem: top_wall %g m must be >= 0 (0: none)", d->top_wall);
        return IBM_ERR_INVALID;
    }
    if (d->eps_group < -1 || d->eps_group >= IBM_MAX_GROUPS) {
        ibm_log(log, IBM_LOG_ERROR, "dem: eps_group %d must be in -1..%d", d->eps_group, IBM_MAX_GROUPS - 1);
        return IBM_ERR_INVALID;
    }
    return ibm_dem_check_params(&d->params, log);
}

#if defined(IBM__DEM_HAVE_AVX) || defined(IBM__DEM_HAVE_AVX512)
/* The SIMD level that the CPU and the OS allow, in the header alone:
   __builtin_cpu_supports needs libgcc's __cpu_indicator_init, and the
   library promises nothing beyond libc and libm. cpuid gives the features
   (leaf 1 ecx: POPCNT bit 23, OSXSAVE 27, AVX 28; leaf 7 ebx: AVX512F 16,
   AVX512VL 31), xgetbv(0) whether the OS saves their registers (XCR0 bits
   1 and 2: SSE and AVX state; 5, 6 and 7 as well: AVX-512's opmask and
   upper ZMM state), the tests libgcc makes. 1 SSE2 (x86-64 has it), 2 AVX,
   3 AVX-512 F and VL with POPCNT. */
static int ibm__dem_cpu_simd(void)
{
    unsigned int a, b, c, d, lo, hi, popcnt;
    unsigned long long xcr0;
    int level;
    if (!__get_cpuid(1, &a, &b, &c, &d)) return 1;
    popcnt = (c >> 23) & 1u;
    if (!((c >> 27) & 1u) || !((c >> 28) & 1u)) return 1;   /* xgetbv needs OSXSAVE */
    /* xgetbv with ecx = 0, as bytes: no -mxsave (the _xgetbv intrinsic's target) needed */
    __asm__ __volatile__(".byte 0x0f, 0x01, 0xd0" : "=a"(lo), "=d"(hi) : "c"(0u));
    xcr0 = ((unsigned long long)hi << 32) | lo;
    if ((xcr0 & 0x6u) != 0x6u) return 1;
    level = 2;
    if (__get_cpuid_count(7, 0, &a, &b, &c, &d) && ((b >> 16) & 1u) && ((b >> 31) & 1u) && popcnt && (xcr0 & 0xE6u) == 0xE6u) level = 3;
    return level;
}
#endif

IBM_API ibm_result ibm_dem_init(const ibm_dem_desc *d, void *mem, size_t bytes, ibm_dem *out)
{
    ibm__dem_arena a;
    size_t pad;
    ibm_result r;
    IBM_ASSERT(d && out);
    r = ibm__dem_check_desc(d, &d->logger);
    if (r != IBM_OK) return r;
    if (!mem || bytes < ibm_dem_mem_size(d)) {
        ibm_log(&d->logger, IBM_LOG_ERROR, "dem: the block of %zu bytes is smaller than ibm_dem_mem_size() = %zu", bytes, ibm_dem_mem_size(d));
        return IBM_ERR_NO_MEMORY;
    }
    memset(out, 0, sizeof *out);
    pad = (64u - (size_t)((uintptr_t)mem & 63u)) & 63u;
    a.base = (char *)mem + pad;
    a.off = 0;
    ibm__dem_layout(out, &a, d->capacity, ibm__dem_neighbors_of(d), ibm__dem_cells_of(d), ibm__dem_anchors_of(d), ibm__dem_hsteps_of(d));
    memset(out->held, 0, d->capacity);   /* no bed until a call under flow sets one */
    out->p = d->params;
    out->dt_step = d->params.dt;
    out->bx = d->bx; out->by = d->by;
    out->lx = d->lx; out->ly = d->ly;
    out->top_wall = d->top_wall;
    out->substratum = !d->no_substratum;
    out->eps_group = d->eps_group;
    out->capacity = d->capacity;
    out->max_neighbors = ibm__dem_neighbors_of(d);
    out->max_cells = ibm__dem_cells_of(d);
    out->log = d->logger;
    out->on_detach = d->on_detach;
    out->on_leave = d->on_leave;
    out->user = d->user;
    out->alloc_ctx = d->alloc_ctx;
    out->prefetch = 1;
    out->trim = 1;
    out->strip_agents = IBM__DEM_STRIP_AGENTS;
#if defined(__SSE2__) || defined(_M_X64)
    out->simd = 1;
#endif
    /* the CPU's level (ibm__dem_cpu_simd), as far as this build has the kernels;
       the caller may lower dem->simd after init (the same bits at every level) */
#if defined(IBM__DEM_HAVE_AVX) || defined(IBM__DEM_HAVE_AVX512)
    {
        const int cpu = ibm__dem_cpu_simd();
        if (cpu >= 2) out->simd = 2;
#ifdef IBM__DEM_HAVE_AVX512
        if (cpu >= 3) out->simd = 3;
#endif
    }
#endif
    return IBM_OK;
}

IBM_API ibm_result ibm_dem_create(const ibm_dem_desc *d, ibm_dem **out)
{
    size_t head = (sizeof(ibm_dem) + 63u) & ~(size_t)63u, bytes;
    char *mem;
    ibm_result r;
    IBM_ASSERT(d && out);
    *out = NULL;
    r = ibm__dem_check_desc(d, &d->logger);
    if (r != IBM_OK) return r;
    bytes = head + ibm_dem_mem_size(d);
    mem = (char *)IBM_MALLOC(bytes, d->alloc_ctx);
    if (!mem) {
        ibm_log(&d->logger, IBM_LOG_ERROR, "dem: could not allocate %zu bytes", bytes);
        return IBM_ERR_NO_MEMORY;
    }
    r = ibm_dem_init(d, mem + head, bytes - head, (ibm_dem *)(void *)mem);
    if (r != IBM_OK) { IBM_FREE(mem, d->alloc_ctx); return r; }
    ((ibm_dem *)(void *)mem)->owned = mem;
    *out = (ibm_dem *)(void *)mem;
    return IBM_OK;
}

IBM_API void ibm_dem_destroy(ibm_dem *dem)
{
    if (dem && dem->owned) {
        void *ctx = dem->alloc_ctx;
        IBM_FREE(dem->owned, ctx);
        (void)ctx;
    }
}

/* ---- 4. Checks ---------------------------------------------------------------- */

#define IBM__DEM_NONNEG(field, name) \
    if (!(p->field >= 0) || !ibm__dem_finite_pos((double)p->field)) { \
        ibm_log(log, IBM_LOG_ERROR, "dem: " name " %g must be finite and >= 0", (double)p->field); \
        return IBM_ERR_INVALID; }
#define IBM__DEM_POS(field, name) \
    if (!(p->field > 0) || !ibm__dem_finite_pos((double)p->field)) { \
        ibm_log(log, IBM_LOG_ERROR, "dem: " name " %g must be finite and > 0", (double)p->field); \
        return IBM_ERR_INVALID; }

IBM_API ibm_result ibm_dem_check_params(const ibm_dem_params *p, const ibm_logger *log)
{
    IBM_ASSERT(p);
    IBM__DEM_POS(dt, "dt (s)")
    IBM__DEM_NONNEG(kn, "kn (N/m)")
    IBM__DEM_NONNEG(gamma_n, "gamma_n (1/s)")
    IBM__DEM_NONNEG(gamma_t, "gamma_t (1/s)")
    IBM__DEM_NONNEG(k_eps, "k_eps (1/s^2)")
    IBM__DEM_NONNEG(mu, "mu (Pa s)")
    IBM__DEM_NONNEG(viscous, "viscous (kg/s)")
    IBM__DEM_NONNEG(max_disp, "max_disp (m)")
    IBM__DEM_POS(skin, "skin (m)")
    IBM__DEM_POS(pressure_tol, "pressure_tol (Pa)")
    if (!ibm__dem_finite_pos(p->shear_z0)) {
        ibm_log(log, IBM_LOG_ERROR, "dem: shear_z0 %g m must be finite", p->shear_z0);
        return IBM_ERR_INVALID;
    }
    if (!ibm__dem_finite_pos(p->shear_rate)) {
        ibm_log(log, IBM_LOG_ERROR, "dem: shear_rate %g 1/s must be finite", p->shear_rate);
        return IBM_ERR_INVALID;
    }
    if (!(p->link_slack >= 0 && p->link_slack < 1)) {
        ibm_log(log, IBM_LOG_ERROR, "dem: link_slack %g must be in [0, 1)", p->link_slack);
        return IBM_ERR_INVALID;
    }
    if (p->max_steps == 0) {
        ibm_log(log, IBM_LOG_ERROR, "dem: max_steps 0 must be >= 1");
        return IBM_ERR_INVALID;
    }
    if (p->check_every == 0) {
        ibm_log(log, IBM_LOG_ERROR, "dem: check_every 0 must be >= 1");
        return IBM_ERR_INVALID;
    }
    if (p->overdamped && !(p->od_safety > 0 && p->od_safety <= 1)) {
        ibm_log(log, IBM_LOG_ERROR, "dem: od_safety %g must be in (0, 1] (the fraction of the stability bound)", (double)p->od_safety);
        return IBM_ERR_INVALID;
    }
    if (!(p->od_stages >= 1 && p->od_stages <= IBM_DEM_MAX_STAGES)) {
        ibm_log(log, IBM_LOG_ERROR, "dem: od_stages %u must be in [1, %d] (1: explicit Euler)", (unsigned)p->od_stages, IBM_DEM_MAX_STAGES);
        return IBM_ERR_INVALID;
    }
    if (p->od_stages > 1 && (!p->overdamped || p->max_disp > 0 || p->od_fixed_step || p->relax_descent || p->relax_fire)) {
        ibm_log(log, IBM_LOG_ERROR, "dem: od_stages %u (Runge-Kutta-Chebyshev steps of the overdamped relaxation) needs overdamped = true (it is %s), "
                "no displacement cap (max_disp %g m; a cap is not a linear stage), od_fixed_step = false (it is %s) and neither relax_descent (%s) "
                "nor relax_fire (%s): choose one relaxation", (unsigned)p->od_stages, p->overdamped ? "true" : "false", (double)p->max_disp,
                p->od_fixed_step ? "true" : "false", p->relax_descent ? "true" : "false", p->relax_fire ? "true" : "false");
        return IBM_ERR_INVALID;
    }
    if (p->quasi_static && !(p->qs_force_tol > 0 && p->qs_force_tol <= 1)) {
        ibm_log(log, IBM_LOG_ERROR, "dem: qs_force_tol %g must be in (0, 1] (a fraction of the largest drag load)", (double)p->qs_force_tol);
        return IBM_ERR_INVALID;
    }
    if (!(p->anchor_height >= 0)) {
        ibm_log(log, IBM_LOG_ERROR, "dem: anchor_height %g m must be >= 0", (double)p->anchor_height);
        return IBM_ERR_INVALID;
    }
    if (p->anchor_height > 0 && !p->overdamped && !p->quasi_static) {
        ibm_log(log, IBM_LOG_ERROR, "dem: anchor_height %g m (a held bed) needs the overdamped integrator or quasi_static; "
                "velocity Verlet does not hold agents", (double)p->anchor_height);
        return IBM_ERR_INVALID;
    }
    if (p->quasi_static && p->shear_rate != 0 && !(p->mu > 0)) {
        ibm_log(log, IBM_LOG_ERROR, "dem: quasi_static with shear_rate %g 1/s needs a fluid viscosity mu > 0 (the load is its drag), not %g Pa s",
                (double)p->shear_rate, (double)p->mu);
        return IBM_ERR_INVALID;
    }
    if (!(p->implicit_dt >= 0) || !ibm__dem_finite_pos(p->implicit_dt)) {
        ibm_log(log, IBM_LOG_ERROR, "dem: implicit_dt %g s must be >= 0 and finite (0: no implicit steps)", (double)p->implicit_dt);
        return IBM_ERR_INVALID;
    }
    if (p->implicit_dt > 0 && !(p->overdamped && p->mu > 0)) {
        ibm_log(log, IBM_LOG_ERROR, "dem: implicit_dt %g s (backward-Euler steps of the overdamped model) needs overdamped = true "
                "(it is %s) and a fluid viscosity mu > 0 (it is %g Pa s)", (double)p->implicit_dt, p->overdamped ? "true" : "false", (double)p->mu);
        return IBM_ERR_INVALID;
    }
    if (p->implicit_dt > 0 && !(p->qs_force_tol > 0 && p->qs_force_tol <= 1)) {
        ibm_log(log, IBM_LOG_ERROR, "dem: qs_force_tol %g must be in (0, 1] (implicit steps: a fraction of the largest force or drag)", (double)p->qs_force_tol);
        return IBM_ERR_INVALID;
    }
    if (p->od_fixed_step && !(p->overdamped && p->max_disp > 0 && !p->relax_descent && !p->relax_fire)) {
        ibm_log(log, IBM_LOG_ERROR, "dem: od_fixed_step (overdamped steps of dt whatever the stability bound) needs overdamped = true "
                "(it is %s), a displacement cap max_disp > 0 (it is %g m: without one the steps diverge) and neither relax_descent nor relax_fire",
                p->overdamped ? "true" : "false", (double)p->max_disp);
        return IBM_ERR_INVALID;
    }
    if (p->relax_descent && (!p->overdamped || p->relax_fire)) {
        ibm_log(log, IBM_LOG_ERROR, "dem: relax_descent (preconditioned steepest descent) needs overdamped = true (it is %s) and relax_fire = false (it is %s): "
                "choose one relaxation", p->overdamped ? "true" : "false", p->relax_fire ? "true" : "false");
        return IBM_ERR_INVALID;
    }
    if (p->relax_fire || p->quasi_static || p->implicit_dt > 0) {
        if (!(p->fire_dt_max > 0 && p->fire_dt_max <= 1) || !(p->fire_dt_start > 0 && p->fire_dt_start <= 1)) {
            ibm_log(log, IBM_LOG_ERROR, "dem: fire_dt_max %g and fire_dt_start %g must be in (0, 1] (fractions of the stability bound and of fire_dt_max)",
                    (double)p->fire_dt_max, (double)p->fire_dt_start);
            return IBM_ERR_INVALID;
        }
        if (!(p->fire_f_inc >= 1 && p->fire_f_inc < 2) || !(p->fire_f_dec > 0 && p->fire_f_dec < 1) ||
            !(p->fire_alpha_start > 0 && p->fire_alpha_start < 1) || !(p->fire_f_alpha > 0 && p->fire_f_alpha <= 1)) {
            ibm_log(log, IBM_LOG_ERROR, "dem: FIRE constants f_inc %g (must be in [1, 2)), f_dec %g ((0, 1)), alpha_start %g ((0, 1)), "
                    "f_alpha %g ((0, 1]) out of range", (double)p->fire_f_inc, (double)p->fire_f_dec,
                    (double)p->fire_alpha_start, (double)p->fire_f_alpha);
            return IBM_ERR_INVALID;
        }
    }
    if (p->overdamped && !(p->mu > 0 || p->viscous > 0)) {
        ibm_log(log, IBM_LOG_ERROR, "dem: overdamped dynamics needs a friction: mu %g Pa s and viscous %g kg/s are both 0",
                (double)p->mu, (double)p->viscous);
        return IBM_ERR_INVALID;
    }
    return IBM_OK;
}
#undef IBM__DEM_NONNEG
#undef IBM__DEM_POS

IBM_API ibm_result ibm_dem_set_params(ibm_dem *dem, const ibm_dem_params *p)
{
    ibm_result r;
    IBM_ASSERT(dem && p);
    r = ibm_dem_check_params(p, &dem->log);
    if (r != IBM_OK) return r;
    if (p->implicit_dt > 0 && dem->anchor_cap < dem->capacity) {
        ibm_log(&dem->log, IBM_LOG_ERROR, "dem: implicit_dt %g s set after create: the dem was created with implicit_dt 0, "
                "so it has no room for the steps' anchors; set implicit_dt > 0 in the desc's params at create", (double)p->implicit_dt);
        return IBM_ERR_INVALID;
    }
    if (p->relax_descent && dem->hstep_cap < dem->capacity) {
        ibm_log(&dem->log, IBM_LOG_ERROR, "dem: relax_descent set after create on a dem created with overdamped = false, "
                "which has no room for the per-agent steps; create it with overdamped = true");
        return IBM_ERR_INVALID;
    }
    dem->p = *p;
    dem->dt_step = p->dt;
    dem->list_valid = false;
    return IBM_OK;
}

IBM_API double ibm_dem_contact_time(double kn, double gamma_n, double m_eff)
{
    double w2 = kn / m_eff - 0.25 * gamma_n * gamma_n;
    if (!(w2 > 0)) w2 = kn / m_eff;
    return IBM__DEM_PI / sqrt(w2);
}

static bool ibm__dem_damped(const ibm_dem *dem)
{
    return dem->p.mu > 0 || dem->p.viscous > 0 || dem->p.max_disp > 0;
}

/* The guards need every dynamic mass m = mass + eps_mass > 0 and finite
   (a NaN passed the minimum's comparisons unless it came first). */
static ibm_result ibm__dem_bad_mass(const ibm_dem *dem, const ibm_pool *pool, size_t i)
{
    ibm_log(&dem->log, IBM_LOG_ERROR, "dem: agent %llu (index %zu) has mass %g kg + eps_mass %g kg = %g kg; the dynamic mass must be > 0 and finite",
            (unsigned long long)pool->id[i], i, pool->mass[i], pool->eps_mass[i], pool->mass[i] + pool->eps_mass[i]);
    return IBM_ERR_INVALID;
}

/* Overdamped: the dashpots act through the velocities of the last step,
   v = F / zeta, so each is a delayed feedback of gain m_eff gamma / zeta
   per step; below 1/2 it cannot amplify (for the paper's cells the gain is
   about 1e-13: inertia is negligible, which is why the first-order model
   is the physical one). The elastic part is bounded at every list build. */
static ibm_result ibm__dem_check_od(const ibm_dem *dem, const ibm_pool *pool)
{
    size_t i;
    for (i = 0; i < pool->count; i++) {
        const double m = pool->mass[i] + pool->eps_mass[i];
        const double zeta = 6.0 * IBM__DEM_PI * dem->p.mu * pool->outer_radius[i] + dem->p.viscous;
        const double gain = m * (dem->p.gamma_n + dem->p.gamma_t) / zeta;
        if (!(m > 0) || !ibm__dem_finite_pos(m)) return ibm__dem_bad_mass(dem, pool, i);
        if (!(gain < 0.5)) {
            ibm_log(&dem->log, IBM_LOG_ERROR,
                    "dem: overdamped dynamics needs m (gamma_n + gamma_t) / zeta < 0.5, but agent %llu has %g "
                    "(m %g kg, zeta %g kg/s): its inertia is not negligible; use the Verlet integrator",
                    (unsigned long long)pool->id[i], gain, m, zeta);
            return IBM_ERR_UNSTABLE;
        }
    }
    return IBM_OK;
}

IBM_API ibm_result ibm_dem_check_dt(const ibm_dem *dem, const ibm_pool *pool)
{
    size_t i;
    double mmin = 0, tc;
    double qmax = 0;
    size_t iq = 0;
    IBM_ASSERT(dem && pool);
    if (dem->p.overdamped) return ibm__dem_check_od(dem, pool);
    if (pool->count == 0) return IBM_OK;
    for (i = 0; i < pool->count; i++) {
        double m = pool->mass[i] + pool->eps_mass[i];
        double me = pool->eps_mass[i] + (pool->group[i] == dem->eps_group ? pool->mass[i] : 0);
        if (!(m > 0) || !ibm__dem_finite_pos(m)) return ibm__dem_bad_mass(dem, pool, i);
        if (i == 0 || m < mmin) mmin = m;
        if (me / m > qmax) { qmax = me / m; iq = i; }
    }
    /* Drag and dashpots do not save velocity Verlet from a spring it cannot
       follow: a pair of frequency omega diverges for omega dt >= 2, whatever
       the damping. So, unless a displacement cap bounds the motion, a dt at
       or above 2 / omega of a contact of the two lightest agents (Hookean,
       omega^2 = kn / m_eff, m_eff = m_min / 2) or of an EPS bond between two
       agents like the most EPS-laden one (omega^2 = k_eps (m_eps_i + m_eps_j)
       / m_eff = 4 k_eps m_eps / m) is refused. */
    if (dem->p.max_disp <= 0) {
        if (!dem->p.hertz && dem->p.kn > 0 && dem->p.dt >= 2 * sqrt(0.5 * mmin / dem->p.kn)) {
            ibm_log(&dem->log, IBM_LOG_ERROR,
                    "dem: dt %g s is at or above the stability limit 2 sqrt(m_eff / kn) = %g s of a contact of the lightest agents "
                    "(m_eff %g kg, kn %g N/m): velocity Verlet diverges there whatever the drag; lower dt or kn, or use overdamped dynamics",
                    dem->p.dt, 2 * sqrt(0.5 * mmin / dem->p.kn), 0.5 * mmin, dem->p.kn);
            return IBM_ERR_UNSTABLE;
        }
        if (dem->p.k_eps > 0 && qmax > 0 && dem->p.dt >= 1.0 / sqrt(dem->p.k_eps * qmax)) {
            ibm_log(&dem->log, IBM_LOG_ERROR,
                    "dem: dt %g s is at or above the stability limit 1 / sqrt(k_eps m_eps / m) = %g s of an EPS bond between two agents "
                    "like agent %llu (k_eps %g 1/s^2, m_eps / m = %g): velocity Verlet diverges there whatever the drag; lower dt or k_eps, "
                    "or use overdamped dynamics", dem->p.dt, 1.0 / sqrt(dem->p.k_eps * qmax), (unsigned long long)pool->id[iq],
                    dem->p.k_eps, qmax);
            return IBM_ERR_UNSTABLE;
        }
    }
    if (ibm__dem_damped(dem) || dem->p.kn <= 0) return IBM_OK;
    /* the lightest pair, two agents of the smallest mass: m_eff = m / 2 */
    tc = ibm_dem_contact_time(dem->p.kn, dem->p.gamma_n, 0.5 * mmin);
    if (dem->p.dt > tc / 10) {
        ibm_log(&dem->log, IBM_LOG_ERROR,
                "dem: dt %g s is above tc/10 = %g s (tc = pi/sqrt(kn/m_eff - gamma_n^2/4), m_eff %g kg); "
                "lower dt or add drag, viscous damping or a displacement cap", dem->p.dt, tc / 10, 0.5 * mmin);
        return IBM_ERR_UNSTABLE;
    }
    return IBM_OK;
}

/* ---- 5. Neighbour search --------------------------------------------------- */

/* Per-agent data the kernels need, from the pool's masses and radii. */
static void ibm__dem_agent_data(ibm_dem *dem, const ibm_pool *pool)
{
    size_t i, n = pool->count;
    double vol = 0;
    const double half = 0.5 * dem->p.dt;
    for (i = 0; i < n; i++) {
        ibm_real m = pool->mass[i] + pool->eps_mass[i], r = pool->outer_radius[i];
        ibm_real me = pool->eps_mass[i] + (pool->group[i] == dem->eps_group ? pool->mass[i] : 0);
        double c = 6.0 * IBM__DEM_PI * dem->p.mu * r, ctot = c + dem->p.viscous;
        dem->mt[i] = m;
        dem->hdm[i] = half / m;
        dem->meps[i] = dem->p.k_eps > 0 ? me : 0;
        /* Verlet: the drag's decay factor over half a step; overdamped: the
           mobility 1 / (6 pi mu r + viscous) (the slot is shared) */
        dem->dfac[i] = dem->p.overdamped ? 1.0 / ctot : ctot > 0 ? exp(-half * ctot / m) : 1.0;
        dem->ufac[i] = ctot > 0 ? c / ctot : 0.0;
        vol += 4.0 / 3.0 * IBM__DEM_PI * r * r * r;
    }
    dem->bio_volume = vol;
}

static ibm_result ibm__dem_validate_pool(const ibm_dem *dem, const ibm_pool *pool)
{
    size_t i;
    if (pool->count > dem->capacity) {
        ibm_log(&dem->log, IBM_LOG_ERROR, "dem: the pool holds %zu agents, more than the dem capacity %zu", pool->count, dem->capacity);
        return IBM_ERR_CAPACITY;
    }
    for (i = 0; i < pool->count; i++) {
        if (!ibm__dem_finite_pos(pool->x[i] + pool->y[i] + pool->z[i] + pool->vx[i] + pool->vy[i] + pool->vz[i] +
                                 pool->outer_radius[i] + pool->mass[i] + pool->eps_mass[i])) {
            /* which one: named for the message */
            const ibm_real v[9] = { pool->x[i], pool->y[i], pool->z[i], pool->vx[i], pool->vy[i], pool->vz[i],
                                    pool->outer_radius[i], pool->mass[i], pool->eps_mass[i] };
            static const char *const name[9] = { "x", "y", "z", "vx", "vy", "vz", "outer_radius", "mass", "eps_mass" };
            int k;
            for (k = 0; k < 9 && ibm__dem_finite_pos(v[k]); k++) {}
            if (k < 9) {            /* else all finite, only their sum overflowed */
                ibm_log(&dem->log, IBM_LOG_ERROR, "dem: agent %llu has %s = %g, not finite", (unsigned long long)pool->id[i], name[k], v[k]);
                return IBM_ERR_NOT_FINITE;
            }
        }
        if (!(pool->mass[i] + pool->eps_mass[i] > 0)) return ibm__dem_bad_mass(dem, pool, i);   /* the guards' message */
        if (!(pool->outer_radius[i] > 0)) {
            ibm_log(&dem->log, IBM_LOG_ERROR, "dem: agent %llu (index %zu) has outer radius %g m; it must be > 0",
                    (unsigned long long)pool->id[i], i, pool->outer_radius[i]);
            return IBM_ERR_INVALID;
        }
    }
    return IBM_OK;
}

/* Packed state. During a call the positions, velocities and forces live in
   dem-owned arrays in list order: slot p is row p of the neighbour list and
   holds pool agent pidx[p]. P = (x, y, z, r, vx, vy, vz, m) is one 64-byte
   line per agent, F = (fx, fy, fz, dt / 2m), G = (m_eps, drag decay, drag u
   weight). The pair kernel then walks i sequentially and finds everything
   of a j in one cache line (eleven arrays in the pool), and the list build
   reads the candidates of a cell contiguously. Every operation is the one
   of the pool version, in the same order (rows in cell order, j in list
   order, sums over agents that reach a result in pool order), so the bits
   are the same. The pool is written back (unpack) before anything reads it:
   the end of each call, open-boundary leavers, cluster checks, the sort. */

static void ibm__dem_walls_now(ibm_dem *dem, size_t n);

static void ibm__dem_writeback(ibm_dem *dem, ibm_pool *pool)
{
    size_t p, n = pool->count;
    ibm__dem_walls_now(dem, n);
    for (p = 0; p < n; p++) {
        const size_t i = dem->pidx[p];
        const ibm_real *P = dem->P + 8 * p, *F = dem->F + 4 * p;
        pool->x[i] = P[0]; pool->y[i] = P[1]; pool->z[i] = P[2];
        pool->vx[i] = P[4]; pool->vy[i] = P[5]; pool->vz[i] = P[6];
        pool->fx[i] = F[0]; pool->fy[i] = F[1]; pool->fz[i] = F[2];
    }
    dem->writebacks++;
    dem->wb_time = dem->time;
    dem->wb_steps = dem->steps_total;
}

/* Drops the packed state without writing it back: the pool is the state
   again (a failed call that must not leave NaN, or half a build, in it). */
static void ibm__dem_discard(ibm_dem *dem)
{
    dem->packed = false;
    dem->nb_slot = false;
    dem->list_valid = false;
    dem->walls_due = false;
    dem->bound_due = false;
}

/* a[] from slot order to pool order (to != 0) or back, through P2 */
static void ibm__dem_remap(ibm_dem *dem, ibm_real *a, size_t n, int to_pool)
{
    size_t p;
    ibm_real *t = dem->P2;
    if (to_pool) for (p = 0; p < n; p++) t[dem->pidx[p]] = a[p];
    else for (p = 0; p < n; p++) t[p] = a[dem->pidx[p]];
    memcpy(a, t, n * sizeof(ibm_real));
}

/* The neighbour list and the list-build positions x0, y0, z0 from pool
   indices to packed slots (to_pool = 0) or back (to_pool = 1). */
static void ibm__dem_relabel(ibm_dem *dem, size_t n, int to_pool)
{
    const uint32_t *map = to_pool ? dem->pidx : dem->inv;
    size_t e;
    for (e = 0; e < dem->n_pairs; e++) {
        const uint32_t w = dem->nb[e];
        dem->nb[e] = map[w & IBM__DEM_JMASK] | (w & ~IBM__DEM_JMASK);
    }
    ibm__dem_remap(dem, dem->x0, n, to_pool);
    ibm__dem_remap(dem, dem->y0, n, to_pool);
    ibm__dem_remap(dem, dem->z0, n, to_pool);
}

/* Into the packed state: in list order when the list is valid (the list
   and x0 are translated to slots), else in pool order (a build follows). */
static void ibm__dem_pack(ibm_dem *dem, const ibm_pool *pool)
{
    size_t p, n = pool->count;
    const bool keep = dem->list_valid && dem->n == n && !dem->nb_slot;
    for (p = 0; p < n; p++) {
        const size_t i = keep ? dem->ord[p] : p;
        ibm_real *P = dem->P + 8 * p, *F = dem->F + 4 * p, *G = dem->G + 4 * p;
        P[0] = pool->x[i]; P[1] = pool->y[i]; P[2] = pool->z[i]; P[3] = pool->outer_radius[i];
        P[4] = pool->vx[i]; P[5] = pool->vy[i]; P[6] = pool->vz[i]; P[7] = dem->mt[i];
        F[0] = pool->fx[i]; F[1] = pool->fy[i]; F[2] = pool->fz[i]; F[3] = dem->hdm[i];
        G[0] = dem->meps[i]; G[1] = dem->dfac[i]; G[2] = dem->ufac[i]; G[3] = dem->bed_on && dem->held[i] ? 1 : 0;
        dem->pidx[p] = (uint32_t)i;
        dem->inv[i] = (uint32_t)p;
    }
    if (keep) {
        ibm__dem_relabel(dem, n, 0);
        dem->nb_slot = true;
    } else {
        dem->list_valid = false;
        dem->nb_slot = false;
    }
    dem->packed = true;
    dem->walls_due = false;   /* the pool's forces are complete */
}

/* Back to the pool: state, list entries and x0 in pool indices. */
static void ibm__dem_unpack(ibm_dem *dem, ibm_pool *pool)
{
    if (!dem->packed) return;
    ibm__dem_writeback(dem, pool);
    if (dem->nb_slot && dem->list_valid) ibm__dem_relabel(dem, pool->count, 1);
    dem->nb_slot = false;
    dem->packed = false;
}

static ibm_real ibm__dem_wrap(ibm_real x, ibm_real L)
{
    if (x < 0 || x >= L) {
        x -= L * floor(x / L);
        if (x >= L || x < 0) x = 0;
    }
    return x;
}

static int ibm__dem_ci(ibm_real x, ibm_real o, ibm_real inv, int n)
{
    double c = (x - o) * inv;
    if (!(c >= 0)) return 0;
    if (c >= n) return n - 1;
    return (int)c;   /* c >= 0: the truncation is the floor */
}

/* The column (cx, cy)'s place in the cell order: x cut into strips of
   strip_w cells, each strip's columns y-row by y-row (x fastest); the cell
   (cx, cy, cz) is cz + ncz col (z fastest). With one strip this is
   cx + ncx cy. */
static uint32_t ibm__dem_col(const ibm_dem *dem, int cx, int cy)
{
    int x0, ws;
    if (dem->strip_w >= dem->ncx) return (uint32_t)cx + (uint32_t)dem->ncx * (uint32_t)cy;   /* one strip: no division */
    x0 = cx - cx % dem->strip_w;
    ws = dem->ncx - x0 < dem->strip_w ? dem->ncx - x0 : dem->strip_w;
    return (uint32_t)x0 * (uint32_t)dem->ncy + (uint32_t)cy * (uint32_t)ws + (uint32_t)(cx - x0);
}

/* The same for a stencil neighbour of a cell of the strip that starts at
   sx0 and is ws cells wide: no division where it lies in that strip */
static uint32_t ibm__dem_col_near(const ibm_dem *dem, int nx, int ny, int sx0, int ws)
{
    if (nx >= sx0 && nx < sx0 + ws) return (uint32_t)sx0 * (uint32_t)dem->ncy + (uint32_t)ny * (uint32_t)ws + (uint32_t)(nx - sx0);
    return ibm__dem_col(dem, nx, ny);
}

/* The cell order in strips of x (ibm__dem_col). The pair kernel reads, for
   the rows of a y-row of cells, the P and F lines of the next y-row (the
   dy = +1 neighbours): a window of a whole y-row, which in the 1M LAMMPS
   scene (283 x 177 x 7 cells, 5,650 agents a y-row) is 540 kB of P and F
   lines, about half of a 1 MB L2 (Zen 4 and 5; this guest does not report
   its caches), and the pass's other streams evict some of it before the
   rows after reach it. In strips of W cells in x, taken one after the
   other, the window is a strip's y-row. Strips as wide as they can be with
   at most strip_agents agents in a y-row (on average): the LAMMPS scene's
   10k and 100k boxes (588 and 1,428 agents a y-row) keep one strip (and
   their bits), 1M has four of 71 cells (the last 70), a window of 136 kB.
   The price: the agents of a strip's first and last columns also pair with
   the neighbouring strip's, whose lines are then far from the window (2 / W
   of the agents). Measured at 1M (alternating runs): strips of 48 and 71
   cells 1.06x faster than none, as fast as each other; at 100k two strips
   of 35 no faster than one. Dense cells (cell_m 2: the biofilms) keep one
   strip. */
static int ibm__dem_strip_width(const ibm_dem *dem, size_t n)
{
    const double per_row = (double)n / dem->ncy;
    const double strips = ceil(per_row / (double)(dem->strip_agents > 0 ? dem->strip_agents : 1));
    const double w = ceil(dem->ncx / (strips > 1 ? strips : 1));
    return w < 1 ? 1 : (int)w;
}

/* Largest pair range: contacts R (1 + slack), EPS bonds 2 R; the largest
   radius, and whether some agent carries EPS (the factor is then 2: the
   slack is below 1). */
static ibm_real ibm__dem_range(const ibm_dem *dem, const ibm_pool *pool, ibm_real *rmax_out, bool *eps_out)
{
    size_t i;
    ibm_real rmax = 0;
    bool eps = false;
    for (i = 0; i < pool->count; i++) {
        if (pool->outer_radius[i] > rmax) rmax = pool->outer_radius[i];
        if (dem->meps[i] > 0) eps = true;
    }
    *rmax_out = rmax;
    *eps_out = eps;
    return 2 * rmax * (eps ? 2.0 : 1.0 + dem->p.link_slack);
}

/* The binning's cell widths in x and y: the periodic length over the cells,
   else the cell size (ibm__dem_bin; the trimmed columns' extents) */
static void ibm__dem_cell_widths(const ibm_dem *dem, ibm_real *wx, ibm_real *wy)
{
    *wx = dem->bx == IBM_DEM_PERIODIC ? dem->lx / dem->ncx : dem->cell_size;
    *wy = dem->by == IBM_DEM_PERIODIC ? dem->ly / dem->ncy : dem->cell_size;
}

/* Chooses the cell grid; false if a periodic length is too short. */
static ibm_result ibm__dem_grid(ibm_dem *dem, const ibm_pool *pool, ibm_real cut)
{
    size_t i, n = pool->count;
    ibm_real lo[3], hi[3], cs = cut;
    double total;
    int k;
    lo[0] = lo[1] = lo[2] = 0; hi[0] = hi[1] = hi[2] = 0;
    for (i = 0; i < n; i++) {
        /* pool order, as the pool version (which NaN shows depends on it) */
        const ibm_real *c = dem->P + 8 * (size_t)dem->inv[i];
        for (k = 0; k < 3; k++) {
            if (i == 0 || c[k] < lo[k]) lo[k] = c[k];
            if (i == 0 || c[k] > hi[k]) hi[k] = c[k];
        }
    }
    if (!ibm__dem_finite_pos(lo[0] + lo[1] + lo[2] + hi[0] + hi[1] + hi[2]) || !ibm__dem_finite_pos(cut) || !(cut > 0)) {
        ibm_log(&dem->log, IBM_LOG_ERROR, "dem: a position or radius is NaN/Inf (bounding box %g..%g, %g..%g, %g..%g m); dt %g s too large?",
                lo[0], hi[0], lo[1], hi[1], lo[2], hi[2], dem->p.dt);
        return IBM_ERR_NOT_FINITE;
    }
    for (;;) {
        double nx, ny, nz;
        if (dem->bx == IBM_DEM_PERIODIC) { nx = floor(dem->lx / cs); dem->ox = 0; }
        else { nx = floor((hi[0] - lo[0]) / cs) + 1; dem->ox = lo[0]; }
        if (dem->by == IBM_DEM_PERIODIC) { ny = floor(dem->ly / cs); dem->oy = 0; }
        else { ny = floor((hi[1] - lo[1]) / cs) + 1; dem->oy = lo[1]; }
        nz = floor((hi[2] - lo[2]) / cs) + 1; dem->oz = lo[2];
        if ((dem->bx == IBM_DEM_PERIODIC && nx < 3) || (dem->by == IBM_DEM_PERIODIC && ny < 3)) {
            ibm_log(&dem->log, IBM_LOG_ERROR, "dem: periodic box %g x %g m is shorter than 3 cells of %g m (the interaction range plus skin)",
                    dem->lx, dem->ly, cs);
            return IBM_ERR_INVALID;
        }
        total = nx * ny * nz;
        if (total <= (double)dem->max_cells) {
            dem->ncx = (int)nx; dem->ncy = (int)ny; dem->ncz = (int)nz;
            dem->cell_size = cs;
            dem->cell_m = 1;
            dem->strip_w = ibm__dem_strip_width(dem, n);
            /* Dense cells (8 agents or more on average, as in an EPS-rich
               biofilm, whose cells are 2 x 2 r_max + skin for the bonds
               while most pairs reach much less): cells of half the width
               and a stencil of +-2 cells. The half stencil then covers
               (5/2)^3 / 3^3 = 58 % of the volume, so of the candidates,
               in 13 ranges as before (columns in z, ibm__dem_build). Not
               for sparse cells (the LAMMPS scene has 3 agents per cell):
               there it would change the list order (and so the bits) for
               little (the build is a few % of its steps). Measured on
               scenes/fig4_delta_low_kappa_low.ini at 4 days: 365 -> 228
               candidates per agent and build. */
            if ((double)n >= 8.0 * total) {
                const double fx = dem->bx == IBM_DEM_PERIODIC ? floor(2 * dem->lx / cs) : floor(2 * (hi[0] - lo[0]) / cs) + 1;
                const double fy = dem->by == IBM_DEM_PERIODIC ? floor(2 * dem->ly / cs) : floor(2 * (hi[1] - lo[1]) / cs) + 1;
                const double fz = floor(2 * (hi[2] - lo[2]) / cs) + 1;
                if (fx * fy * fz <= (double)dem->max_cells) {
                    dem->ncx = (int)fx; dem->ncy = (int)fy; dem->ncz = (int)fz;
                    dem->cell_size = cs / 2;
                    dem->cell_m = 2;
                    dem->strip_w = dem->ncx;
                }
            }
            return IBM_OK;
        }
        cs *= 1.01 * cbrt(total / (double)dem->max_cells);
    }
}

/* Cell of every agent and the counting sort: ord[] lists agents by cell,
   cell_start[c] .. cell_start[c+1] the agents of cell c. */
static void ibm__dem_bin(ibm_dem *dem, const ibm_pool *pool)
{
    size_t i, n = pool->count, nc = (size_t)dem->ncx * (size_t)dem->ncy * (size_t)dem->ncz, c;
    ibm_real wx, wy, ix, iy, iz = 1 / dem->cell_size;
    uint32_t *start = dem->cell_start, sum = 0;
    ibm__dem_cell_widths(dem, &wx, &wy);
    ix = 1 / wx; iy = 1 / wy;
    for (c = 0; c <= nc; c++) start[c] = 0;
    for (i = 0; i < n; i++) {
        /* pool order: within a cell the agents stay in pool order.
           z fastest: the film is thin in z, so x neighbours stay close in memory */
        const ibm_real *q = dem->P + 8 * (size_t)dem->inv[i];
        int cx = ibm__dem_ci(q[0], dem->ox, ix, dem->ncx);
        int cy = ibm__dem_ci(q[1], dem->oy, iy, dem->ncy);
        int cz = ibm__dem_ci(q[2], dem->oz, iz, dem->ncz);
        uint32_t cc = (uint32_t)cz + (uint32_t)dem->ncz * ibm__dem_col(dem, cx, cy);
        dem->cell[i] = cc;
        start[cc]++;
    }
    for (c = 0; c < nc; c++) { uint32_t k = start[c]; start[c] = sum; sum += k; }
    start[nc] = sum;
    for (i = 0; i < n; i++) dem->ord[start[dem->cell[i]]++] = (uint32_t)i;
    for (c = nc; c > 0; c--) start[c] = start[c - 1];
    start[0] = 0;
}

static void ibm__dem_permute_real(ibm_real *a, const size_t *order, size_t n, ibm_real *tmp)
{
    size_t i;
    for (i = 0; i < n; i++) tmp[i] = a[order[i]];
    memcpy(a, tmp, n * sizeof(ibm_real));
}

/* Re-orders the pool (and the dem's per-agent data) by cell. */
static ibm_result ibm__dem_sort(ibm_dem *dem, ibm_pool *pool)
{
    size_t i, n = pool->count;
    ibm_result r;
    unsigned char *ta = dem->mark;
    for (i = 0; i < n; i++) dem->order[i] = dem->ord[i];
    r = ibm_pool_permute(pool, dem->order);
    if (r != IBM_OK) return r;
    ibm__dem_permute_real(dem->mt, dem->order, n, dem->x0);
    ibm__dem_permute_real(dem->meps, dem->order, n, dem->x0);
    ibm__dem_permute_real(dem->dfac, dem->order, n, dem->x0);
    ibm__dem_permute_real(dem->ufac, dem->order, n, dem->x0);
    ibm__dem_permute_real(dem->hdm, dem->order, n, dem->x0);
    if (dem->anchors_on) {
        ibm__dem_permute_real(dem->xa, dem->order, n, dem->x0);
        ibm__dem_permute_real(dem->ya, dem->order, n, dem->x0);
        ibm__dem_permute_real(dem->za, dem->order, n, dem->x0);
    }
    for (i = 0; i < n; i++) ta[i] = dem->attached[dem->order[i]];
    memcpy(dem->attached, ta, n);
    for (i = 0; i < n; i++) ta[i] = dem->held[dem->order[i]];
    memcpy(dem->held, ta, n);
    return IBM_OK;
}

/* Undoes the last sort (dem->order): the pool and the per-agent data back
   in the order they had, through ord (free: the list is dropped first). */
static void ibm__dem_unsort(ibm_dem *dem, ibm_pool *pool)
{
    size_t i, n = pool->count;
    for (i = 0; i < n; i++) dem->ord[dem->order[i]] = (uint32_t)i;
    (void)ibm__dem_sort(dem, pool);   /* a permutation: cannot be refused */
}

#if defined(__SSE2__) || defined(_M_X64)
/* The list scans' two-lane step: candidates q and q + 1 (lanes 0, 1) at
   (ddx, ddy, ddz) appended where d^2 < rng^2, branch-free (written always,
   advanced when in range), lane 0 first: the scalar loop's test and order. */
IBM__DEM_INLINE size_t ibm__dem_append2(uint32_t *nb, size_t e, uint32_t q, uint32_t tag, __m128d ddx, __m128d ddy, __m128d ddz, __m128d rng)
{
    const __m128d d2 = _mm_add_pd(_mm_add_pd(_mm_mul_pd(ddx, ddx), _mm_mul_pd(ddy, ddy)), _mm_mul_pd(ddz, ddz));
    const int m = _mm_movemask_pd(_mm_cmplt_pd(d2, _mm_mul_pd(rng, rng)));
    nb[e] = q | tag;
    e += (size_t)(m & 1);
    nb[e] = (q + 1) | tag;
    e += (size_t)(m >> 1);
    return e;
}
#endif

/* Dense cells (cell_m 2): the list build's copy of the candidates' data,
   one array per quantity (slot order, in P2 during the scan): x, y, z, the
   outer radius, and the range factor f = 2 for an EPS carrier, else
   1 + link_slack. Contiguous candidates load without shuffles, 40 bytes
   each instead of a 64-byte line of P and half a line of G (the columns of
   a cell then stay in L1). Not for sparse cells (3 agents per cell in the
   LAMMPS scene): there the five arrays cost five lines per cell where P
   costs one per candidate, 3-5 % slower in all (measured). */
typedef struct ibm__dem_cand { const ibm_real *x, *y, *z, *r, *f; } ibm__dem_cand;

/* As ibm__dem_scan_eps below, from the arrays: the entries in range,
   appended at e with branch-free compaction (written always, advanced when
   in range). The range is 2 R when i (ei) or the candidate carries EPS, else
   R (1 + slack): fac = ei ? 2 : f_j, the value of the test
   (e_i || e_j ? 2 : 1 + slack) the list was first built with. With SSE2 two
   candidates at a time, each lane doing the scalar operations in the same
   order, so the same list. */
IBM__DEM_INLINE size_t ibm__dem_scan_cols(const ibm__dem_cand *C, uint32_t q, uint32_t qe, ibm_real xi, ibm_real yi, ibm_real zi,
                                     ibm_real ri, bool ei, ibm_real shx, ibm_real shy, ibm_real skin,
                                     uint32_t tag, uint32_t *nb, size_t e)
{
#if defined(__SSE2__) || defined(_M_X64)
    const __m128d X = _mm_set1_pd(xi), Y = _mm_set1_pd(yi), Z = _mm_set1_pd(zi), RI = _mm_set1_pd(ri);
    const __m128d SX = _mm_set1_pd(shx), SY = _mm_set1_pd(shy), SK = _mm_set1_pd(skin);
    const __m128d EI = ei ? _mm_castsi128_pd(_mm_set1_epi32(-1)) : _mm_setzero_pd(), TWO = _mm_set1_pd(2.0);
    for (; q + 1 < qe; q += 2) {
        const __m128d ddx = _mm_add_pd(_mm_sub_pd(X, _mm_loadu_pd(C->x + q)), SX);
        const __m128d ddy = _mm_add_pd(_mm_sub_pd(Y, _mm_loadu_pd(C->y + q)), SY);
        const __m128d ddz = _mm_sub_pd(Z, _mm_loadu_pd(C->z + q));
        const __m128d R = _mm_add_pd(RI, _mm_loadu_pd(C->r + q));
        const __m128d fac = _mm_or_pd(_mm_and_pd(EI, TWO), _mm_andnot_pd(EI, _mm_loadu_pd(C->f + q)));
        const __m128d rng = _mm_add_pd(_mm_mul_pd(fac, R), SK);
        e = ibm__dem_append2(nb, e, q, tag, ddx, ddy, ddz, rng);
    }
#endif
    for (; q < qe; q++) {
        ibm_real ddx = xi - C->x[q] + shx, ddy = yi - C->y[q] + shy, ddz = zi - C->z[q];
        ibm_real R = ri + C->r[q];
        ibm_real rng = (ei ? 2 : C->f[q]) * R + skin;
        nb[e] = q | tag;
        e += (size_t)(ddx * ddx + ddy * ddy + ddz * ddz < rng * rng);
    }
    return e;
}

/* Agent i's columns a = 0..ns-1 (candidates tq[a]..tqe[a]) scanned as by
   ibm__dem_scan_cols. */
IBM__DEM_INLINE size_t ibm__dem_scan_agent(const ibm__dem_cand *C, const uint32_t *tq, const uint32_t *tqe, int ns, ibm_real xi, ibm_real yi,
                                           ibm_real zi, ibm_real ri, bool ei, const ibm_real *shx, const ibm_real *shy, ibm_real skin,
                                           const uint32_t *tag, uint32_t *nb, size_t e)
{
    int a;
    for (a = 0; a < ns; a++) e = ibm__dem_scan_cols(C, tq[a], tqe[a], xi, yi, zi, ri, ei, shx[a], shy[a], skin, tag[a], nb, e);
    return e;
}

#ifdef IBM__DEM_HAVE_AVX512
/* ibm__dem_scan_agent eight candidates at a time with AVX-512 (simd 3):
   each lane does the two-lane scan's operations in the same order, and the
   entries in range are compressed in slot order and stored eight at a time
   (the unused ones beyond e are overwritten later or dropped: the list has
   IBM__DEM_NB_SLACK entries to spare), so the same list. */
__attribute__((target("avx512f,avx512vl,popcnt"))) static size_t
ibm__dem_scan_agent512(const ibm__dem_cand *C, const uint32_t *tq, const uint32_t *tqe, int ns, ibm_real xi, ibm_real yi,
                       ibm_real zi, ibm_real ri, bool ei, const ibm_real *shx, const ibm_real *shy, ibm_real skin,
                       const uint32_t *tag, uint32_t *nb, size_t e)
{
    const __m512d X = _mm512_set1_pd(xi), Y = _mm512_set1_pd(yi), Z = _mm512_set1_pd(zi), RI = _mm512_set1_pd(ri);
    const __m512d SK = _mm512_set1_pd(skin), TWO = _mm512_set1_pd(2.0);
    const __m256i iota = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    /* the arrays in locals: the list's stores (intrinsics, which may alias
       anything) would otherwise reload C's pointers every iteration */
    const ibm_real *const cx = C->x, *const cy = C->y, *const cz = C->z, *const cr = C->r, *const cf = C->f;
    int a;
    for (a = 0; a < ns; a++) {
        const __m512d SX = _mm512_set1_pd(shx[a]), SY = _mm512_set1_pd(shy[a]);
        const __m256i TAG = _mm256_set1_epi32((int)tag[a]);
        uint32_t q = tq[a];
        const uint32_t qe = tqe[a];
        for (; q < qe; q += 8) {
            const __mmask8 live = (__mmask8)(qe - q >= 8 ? 0xFF : (1u << (qe - q)) - 1);
            const __m512d ddx = _mm512_add_pd(_mm512_sub_pd(X, _mm512_maskz_loadu_pd(live, cx + q)), SX);
            const __m512d ddy = _mm512_add_pd(_mm512_sub_pd(Y, _mm512_maskz_loadu_pd(live, cy + q)), SY);
            const __m512d ddz = _mm512_sub_pd(Z, _mm512_maskz_loadu_pd(live, cz + q));
            const __m512d R = _mm512_add_pd(RI, _mm512_maskz_loadu_pd(live, cr + q));
            const __m512d fac = ei ? TWO : _mm512_maskz_loadu_pd(live, cf + q);
            const __m512d rng = _mm512_add_pd(_mm512_mul_pd(fac, R), SK);
            const __m512d d2 = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(ddx, ddx), _mm512_mul_pd(ddy, ddy)), _mm512_mul_pd(ddz, ddz));
            const __mmask8 in = _mm512_mask_cmp_pd_mask(live, d2, _mm512_mul_pd(rng, rng), _CMP_LT_OS);
            const __m256i qs = _mm256_or_si256(_mm256_add_epi32(_mm256_set1_epi32((int)q), iota), TAG);
            _mm256_storeu_si256((__m256i *)(nb + e), _mm256_maskz_compress_epi32(in, qs));
            e += (size_t)__builtin_popcount((unsigned)in);
        }
    }
    return e;
}
#endif

/* Sparse cells (cell_m 1) with AVX-512 (simd 3): a cell's candidates, the
   own cell's and then those of its forward cells in stencil order, copied
   once per cell into arrays (in P2): x, y, z, the outer radius, the range
   factor f (as ibm__dem_cand's), the stencil cell's shift, and the list
   entry (slot | tag). Each agent of the cell then scans them from the slot
   after its own to the end, eight at a time, instead of 14 cells of about 3
   candidates each (the LAMMPS scene) two at a time. */
#ifdef IBM__DEM_HAVE_AVX512
typedef struct ibm__dem_sbuf { ibm_real *x, *y, *z, *r, *f, *sx, *sy; uint32_t *ent; size_t cap; } ibm__dem_sbuf;

/* Entries q..qe-1 of a cell's copy (ibm__dem_sbuf) scanned for agent i:
   each lane the operations of ibm__dem_scan and ibm__dem_scan_eps (ddx =
   (x_i - x_j) + shift, the range f R + skin with f = 2 when i carries EPS),
   the entries in range compressed in order and stored eight at a time (as
   ibm__dem_scan_agent512 does), so the same list. A plain copy
   (ibm__dem_sbuf_fill512) has no shifts and no factors: every candidate's
   factor is then fc (no agent carries EPS) and every shift 0, and
   (x_i - x_j) + 0 squares to what x_i - x_j squares to (-0 + 0 = +0 is the
   only difference), so the same list from three arrays fewer. */
__attribute__((target("avx512f,avx512vl,popcnt"))) IBM__DEM_INLINE size_t
ibm__dem_scan_sbuf512(const ibm__dem_sbuf *B, uint32_t q, uint32_t qe, ibm_real xi, ibm_real yi, ibm_real zi, ibm_real ri, bool ei,
                      ibm_real skin, bool plain, ibm_real fc, uint32_t *nb, size_t e)
{
    const __m512d X = _mm512_set1_pd(xi), Y = _mm512_set1_pd(yi), Z = _mm512_set1_pd(zi), RI = _mm512_set1_pd(ri);
    const __m512d SK = _mm512_set1_pd(skin), TWO = _mm512_set1_pd(2.0), FC = _mm512_set1_pd(fc);
    /* the arrays in locals: the list's stores (intrinsics, which may alias
       anything) would otherwise reload B's pointers every iteration */
    const ibm_real *const bx = B->x, *const by = B->y, *const bz = B->z, *const br = B->r, *const bf = B->f;
    const ibm_real *const bsx = B->sx, *const bsy = B->sy;
    const uint32_t *const bent = B->ent;
    for (; q < qe; q += 8) {
        const __mmask8 live = (__mmask8)(qe - q >= 8 ? 0xFF : (1u << (qe - q)) - 1);
        __m512d ddx = _mm512_sub_pd(X, _mm512_maskz_loadu_pd(live, bx + q)), ddy = _mm512_sub_pd(Y, _mm512_maskz_loadu_pd(live, by + q));
        const __m512d ddz = _mm512_sub_pd(Z, _mm512_maskz_loadu_pd(live, bz + q));
        const __m512d R = _mm512_add_pd(RI, _mm512_maskz_loadu_pd(live, br + q));
        const __m512d fac = plain ? FC : ei ? TWO : _mm512_maskz_loadu_pd(live, bf + q);
        __m512d rng, d2;
        __mmask8 in;
        if (!plain) {
            ddx = _mm512_add_pd(ddx, _mm512_maskz_loadu_pd(live, bsx + q));
            ddy = _mm512_add_pd(ddy, _mm512_maskz_loadu_pd(live, bsy + q));
        }
        rng = _mm512_add_pd(_mm512_mul_pd(fac, R), SK);
        d2 = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(ddx, ddx), _mm512_mul_pd(ddy, ddy)), _mm512_mul_pd(ddz, ddz));
        in = _mm512_mask_cmp_pd_mask(live, d2, _mm512_mul_pd(rng, rng), _CMP_LT_OS);
        _mm256_storeu_si256((__m256i *)(nb + e), _mm256_maskz_compress_epi32(in, _mm256_maskz_loadu_epi32(live, bent + q)));
        e += (size_t)__builtin_popcount((unsigned)in);
    }
    return e;
}

/* The agents of a sparse cell, slots q0..p1-1, each scanned over the
   cell's copy (len entries, the own cell's first: slot q0) as the
   build's loop over agents does it, in one call a cell instead of one an
   agent: nb_start, the capacity check (fwd: the copy's entries past the
   own cell), the scan. The list's end, or (size_t)-1 with *fail the slot
   whose entries may not fit (the list then ends at *fail_e). */
__attribute__((target("avx512f,avx512vl,popcnt"))) static size_t
ibm__dem_scan_cell512(const ibm__dem_sbuf *B, uint32_t len, bool plain, ibm_real fc, ibm_real skin, const ibm_real *P, const ibm_real *G,
                      uint32_t q0, uint32_t p1, size_t fwd, size_t max_neighbors, uint32_t *nb, uint32_t *nb_start,
                      size_t e, uint32_t *fail, size_t *fail_e)
{
    uint32_t p;
    for (p = q0; p < p1; p++) {
        const ibm_real *Pi = P + 8 * (size_t)p;
        nb_start[p] = (uint32_t)e;
        if (e + fwd + (p1 - p - 1) > max_neighbors) { *fail = p; *fail_e = e; return (size_t)-1; }
        e = ibm__dem_scan_sbuf512(B, p + 1 - q0, len, Pi[0], Pi[1], Pi[2], Pi[3], G[4 * (size_t)p] > 0, skin, plain, fc, nb, e);
    }
    return e;
}

/* A cell's copy (ibm__dem_sbuf) from the candidate arrays C (ibm__dem_cand):
   the ns stencil cells' ranges qs[a]..qe[a] in order, eight at a time; the
   number of entries, or 0 if they do not fit (the cell then scans as
   without the copy). Plain (no agent carries EPS and no stencil cell is a
   periodic image): only x, y, z, r and the entries (the scan's plain
   form), which is most cells of a granular scene. */
__attribute__((target("avx512f,avx512vl"))) static size_t
ibm__dem_sbuf_fill512(const ibm__dem_sbuf *B, const ibm__dem_cand *C, const uint32_t *qs, const uint32_t *qe, const ibm_real *shx,
                      const ibm_real *shy, const uint32_t *tag, int ns, bool plain)
{
    const __m256i iota = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    /* the arrays in locals: the stores (intrinsics, which may alias
       anything) would otherwise reload the pointers every iteration */
    const ibm_real *const cx = C->x, *const cy = C->y, *const cz = C->z, *const cr = C->r, *const cf = C->f;
    ibm_real *const bx = B->x, *const by = B->y, *const bz = B->z, *const br = B->r, *const bf = B->f, *const bsx = B->sx, *const bsy = B->sy;
    uint32_t *const bent = B->ent;
    size_t len = 0;
    int a;
    for (a = 0; a < ns; a++) len += qe[a] - qs[a];
    if (len > B->cap) return 0;
    len = 0;
    for (a = 0; a < ns; a++) {
        const uint32_t q0 = qs[a], q1 = qe[a];
        const __m512d SX = _mm512_set1_pd(shx[a]), SY = _mm512_set1_pd(shy[a]);
        const __m256i TAG = _mm256_set1_epi32((int)tag[a]);
        uint32_t q;
        for (q = q0; q < q1; q += 8) {
            const size_t o = len + (q - q0);
            const __mmask8 live = (__mmask8)(q1 - q >= 8 ? 0xFF : (1u << (q1 - q)) - 1);
            _mm512_mask_storeu_pd(bx + o, live, _mm512_maskz_loadu_pd(live, cx + q));
            _mm512_mask_storeu_pd(by + o, live, _mm512_maskz_loadu_pd(live, cy + q));
            _mm512_mask_storeu_pd(bz + o, live, _mm512_maskz_loadu_pd(live, cz + q));
            _mm512_mask_storeu_pd(br + o, live, _mm512_maskz_loadu_pd(live, cr + q));
            if (!plain) {
                _mm512_mask_storeu_pd(bf + o, live, _mm512_maskz_loadu_pd(live, cf + q));
                _mm512_mask_storeu_pd(bsx + o, live, SX);
                _mm512_mask_storeu_pd(bsy + o, live, SY);
            }
            _mm256_mask_storeu_epi32(bent + o, live, _mm256_or_si256(_mm256_add_epi32(_mm256_set1_epi32((int)q), iota), TAG));
        }
        len += q1 - q0;
    }
    return len;
}
#endif

#ifdef IBM__DEM_HAVE_AVX512
/* The trimmed columns' ranges of ibm__dem_build (its loop "Dense cells:
   each column trimmed") for columns a = 0..ns-1 (ns <= 16), eight at a
   time: each lane the scalar loop's operations in order (the nearest
   horizontal distance by the same selects, the z window by
   ibm__dem_ci's range checks and truncation, the cell starts gathered), so
   the same tq, tqe. Column 0 is the own column from slot p + 1. */
__attribute__((target("avx512f,avx512vl"))) static void
ibm__dem_trim_ranges512(const ibm_real *bxl, const ibm_real *bxr, const ibm_real *byl, const ibm_real *byr, const uint32_t *col, int ns,
                        ibm_real xi, ibm_real yi, ibm_real zi, ibm_real rb2, uint32_t p, int zlo, int zhi,
                        ibm_real oz, ibm_real izc, int ncz, const uint32_t *cell_start, uint32_t *tq, uint32_t *tqe)
{
    const __m512d X = _mm512_set1_pd(xi), Y = _mm512_set1_pd(yi), Z = _mm512_set1_pd(zi), RB2 = _mm512_set1_pd(rb2);
    const __m512d OZ = _mm512_set1_pd(oz), IZC = _mm512_set1_pd(izc), NCZ = _mm512_set1_pd((double)ncz), ZERO = _mm512_setzero_pd();
    const __m256i ZLO = _mm256_set1_epi32(zlo), ZHI = _mm256_set1_epi32(zhi), TOP = _mm256_set1_epi32(ncz - 1), ONE = _mm256_set1_epi32(1);
    int a0;
    for (a0 = 0; a0 < ns; a0 += 8) {
        const __mmask8 live = (__mmask8)(ns - a0 >= 8 ? 0xFF : (1u << (ns - a0)) - 1);
        const __m512d dxl = _mm512_sub_pd(_mm512_maskz_loadu_pd(live, bxl + a0), X), dxr = _mm512_sub_pd(X, _mm512_maskz_loadu_pd(live, bxr + a0));
        const __m512d dyl = _mm512_sub_pd(_mm512_maskz_loadu_pd(live, byl + a0), Y), dyr = _mm512_sub_pd(Y, _mm512_maskz_loadu_pd(live, byr + a0));
        /* dl > 0 ? dl : dr > 0 ? dr : 0 */
        const __m512d dxm = _mm512_mask_blend_pd(_mm512_cmp_pd_mask(dxl, ZERO, _CMP_GT_OQ),
                                                 _mm512_maskz_mov_pd(_mm512_cmp_pd_mask(dxr, ZERO, _CMP_GT_OQ), dxr), dxl);
        const __m512d dym = _mm512_mask_blend_pd(_mm512_cmp_pd_mask(dyl, ZERO, _CMP_GT_OQ),
                                                 _mm512_maskz_mov_pd(_mm512_cmp_pd_mask(dyr, ZERO, _CMP_GT_OQ), dyr), dyl);
        const __m512d h2 = _mm512_sub_pd(RB2, _mm512_add_pd(_mm512_mul_pd(dxm, dxm), _mm512_mul_pd(dym, dym)));
        const __mmask8 pos = _mm512_cmp_pd_mask(h2, ZERO, _CMP_GT_OQ);
        const __m512d h = _mm512_sqrt_pd(_mm512_maskz_mov_pd(pos, h2));
        /* ibm__dem_ci: c = (x - o) inv; 0 unless c >= 0, ncz - 1 if c >= ncz, else c truncated */
        const __m512d cl = _mm512_mul_pd(_mm512_sub_pd(_mm512_sub_pd(Z, h), OZ), IZC), ch = _mm512_mul_pd(_mm512_sub_pd(_mm512_add_pd(Z, h), OZ), IZC);
        __m256i zl = _mm256_maskz_mov_epi32(_mm512_cmp_pd_mask(cl, ZERO, _CMP_GE_OQ),
                                            _mm256_mask_blend_epi32(_mm512_cmp_pd_mask(cl, NCZ, _CMP_GE_OQ), _mm512_cvttpd_epi32(cl), TOP));
        __m256i zh = _mm256_maskz_mov_epi32(_mm512_cmp_pd_mask(ch, ZERO, _CMP_GE_OQ),
                                            _mm256_mask_blend_epi32(_mm512_cmp_pd_mask(ch, NCZ, _CMP_GE_OQ), _mm512_cvttpd_epi32(ch), TOP));
        const __m256i c = _mm256_maskz_loadu_epi32(live, col + a0);
        __m256i lo, up;
        zl = _mm256_max_epi32(zl, ZLO);
        zh = _mm256_min_epi32(zh, ZHI);
        lo = _mm256_mmask_i32gather_epi32(_mm256_setzero_si256(), live, _mm256_add_epi32(c, zl), (const int *)cell_start, 4);
        up = _mm256_mmask_i32gather_epi32(_mm256_setzero_si256(), live, _mm256_add_epi32(_mm256_add_epi32(c, zh), ONE), (const int *)cell_start, 4);
        if (a0 == 0) lo = _mm256_mask_blend_epi32(1, lo, _mm256_set1_epi32((int)(p + 1)));
        _mm256_mask_storeu_epi32(tq + a0, live, lo);
        _mm256_mask_storeu_epi32(tqe + a0, live, _mm256_mask_blend_epi32(pos & _mm256_cmpgt_epu32_mask(up, lo), lo, up));
    }
}
#endif

/* The candidates q..qe (one cell, contiguous slots) of agent i without EPS:
   the entries in range, appended at e with branch-free compaction (written
   always, advanced when in range). With SSE2 two candidates at a time, each
   lane doing the scalar operations in the same order, so the same list. */
IBM__DEM_INLINE size_t ibm__dem_scan(const ibm_real *P, uint32_t q, uint32_t qe, ibm_real xi, ibm_real yi, ibm_real zi,
                                     ibm_real ri, ibm_real shx, ibm_real shy, ibm_real cslack, ibm_real skin,
                                     uint32_t tag, uint32_t *nb, size_t e)
{
#if defined(__SSE2__) || defined(_M_X64)
    const __m128d X = _mm_set1_pd(xi), Y = _mm_set1_pd(yi), Z = _mm_set1_pd(zi), RI = _mm_set1_pd(ri);
    const __m128d SX = _mm_set1_pd(shx), SY = _mm_set1_pd(shy), CS = _mm_set1_pd(cslack), SK = _mm_set1_pd(skin);
    for (; q + 1 < qe; q += 2) {
        const ibm_real *A = P + 8 * (size_t)q;   /* q and q + 1: consecutive lines */
        const __m128d a0 = _mm_load_pd(A), a1 = _mm_load_pd(A + 8), b0 = _mm_load_pd(A + 2), b1 = _mm_load_pd(A + 10);
        const __m128d ddx = _mm_add_pd(_mm_sub_pd(X, _mm_unpacklo_pd(a0, a1)), SX);
        const __m128d ddy = _mm_add_pd(_mm_sub_pd(Y, _mm_unpackhi_pd(a0, a1)), SY);
        const __m128d ddz = _mm_sub_pd(Z, _mm_unpacklo_pd(b0, b1));
        const __m128d rng = _mm_add_pd(_mm_mul_pd(CS, _mm_add_pd(RI, _mm_unpackhi_pd(b0, b1))), SK);
        e = ibm__dem_append2(nb, e, q, tag, ddx, ddy, ddz, rng);
    }
#endif
    for (; q < qe; q++) {
        const ibm_real *Pj = P + 8 * (size_t)q;
        ibm_real ddx = xi - Pj[0] + shx, ddy = yi - Pj[1] + shy, ddz = zi - Pj[2];
        ibm_real rng = cslack * (ri + Pj[3]) + skin;
        nb[e] = q | tag;
        e += (size_t)(ddx * ddx + ddy * ddy + ddz * ddz < rng * rng);
    }
    return e;
}

/* As ibm__dem_scan with EPS in the scene: the range is 2 R when i (ei) or
   the candidate carries EPS (G[4 q] > 0), else R (1 + slack); the same
   operations per candidate as the scalar loop, so the same list. */
IBM__DEM_INLINE size_t ibm__dem_scan_eps(const ibm_real *P, const ibm_real *G, uint32_t q, uint32_t qe, ibm_real xi, ibm_real yi,
                                         ibm_real zi, ibm_real ri, bool ei, ibm_real shx, ibm_real shy, ibm_real cslack,
                                         ibm_real skin, uint32_t tag, uint32_t *nb, size_t e)
{
#if defined(__SSE2__) || defined(_M_X64)
    const __m128d X = _mm_set1_pd(xi), Y = _mm_set1_pd(yi), Z = _mm_set1_pd(zi), RI = _mm_set1_pd(ri);
    const __m128d SX = _mm_set1_pd(shx), SY = _mm_set1_pd(shy), CS = _mm_set1_pd(cslack), SK = _mm_set1_pd(skin);
    const __m128d TWO = _mm_set1_pd(2.0), ZERO = _mm_setzero_pd();
    const __m128d EI = ei ? _mm_castsi128_pd(_mm_set1_epi32(-1)) : _mm_setzero_pd();
    for (; q + 1 < qe; q += 2) {
        const ibm_real *A = P + 8 * (size_t)q;
        const __m128d a0 = _mm_load_pd(A), a1 = _mm_load_pd(A + 8), b0 = _mm_load_pd(A + 2), b1 = _mm_load_pd(A + 10);
        const __m128d g = _mm_set_pd(G[4 * (size_t)q + 4], G[4 * (size_t)q]);
        const __m128d ddx = _mm_add_pd(_mm_sub_pd(X, _mm_unpacklo_pd(a0, a1)), SX);
        const __m128d ddy = _mm_add_pd(_mm_sub_pd(Y, _mm_unpackhi_pd(a0, a1)), SY);
        const __m128d ddz = _mm_sub_pd(Z, _mm_unpacklo_pd(b0, b1));
        const __m128d R = _mm_add_pd(RI, _mm_unpackhi_pd(b0, b1));
        const __m128d eq = _mm_or_pd(EI, _mm_cmpgt_pd(g, ZERO));
        const __m128d fac = _mm_or_pd(_mm_and_pd(eq, TWO), _mm_andnot_pd(eq, CS));
        const __m128d rng = _mm_add_pd(_mm_mul_pd(fac, R), SK);
        e = ibm__dem_append2(nb, e, q, tag, ddx, ddy, ddz, rng);
    }
#endif
    for (; q < qe; q++) {
        const ibm_real *Pj = P + 8 * (size_t)q;
        ibm_real ddx = xi - Pj[0] + shx, ddy = yi - Pj[1] + shy, ddz = zi - Pj[2];
        ibm_real R = ri + Pj[3];
        ibm_real rng = (ei || G[4 * (size_t)q] > 0 ? 2 * R : cslack * R) + skin;
        nb[e] = q | tag;
        e += (size_t)(ddx * ddx + ddy * ddy + ddz * ddz < rng * rng);
    }
    return e;
}

/* Builds the half Verlet list: pairs closer than range + skin, where range is
   R (1 + slack), or 2 R when one of the two carries EPS. */
static void ibm__dem_od_bound(ibm_dem *dem);

/* the candidates per agent of a cell's untrimmed stencil above which its
   columns are trimmed (ibm__dem_build) */
#ifndef IBM__DEM_TRIM_MIN
#define IBM__DEM_TRIM_MIN 200
#endif

static void ibm__dem_od_bound(ibm_dem *dem);
/* Whether the evaluation after a build runs the SSE2 kernel (no Hertz, no
   tangential damping, simd > 0), which then sums the step bound too. */
/* od_adaptive: the overdamped step from each step's own state (see
   DYNAMICS), for the integrator's steps; the descent and FIRE keep the
   bound until the next build (their steps come from its K_i). */
static bool ibm__dem_adaptive(const ibm_dem *dem)
{
    return dem->p.overdamped && dem->p.od_adaptive && !dem->p.od_fixed_step && !dem->fire_on && !dem->descent_on;
}

/* The overlap growth the step bound allows for: the skin (every pair that
   can touch before the next build), or none with od_adaptive (the links
   of the state the step starts from). */
static ibm_real ibm__dem_bound_skin(const ibm_dem *dem)
{
    return ibm__dem_adaptive(dem) ? 0 : dem->p.skin;
}

static bool ibm__dem_bound_fusable(const ibm_dem *dem)
{
#if defined(__SSE2__) || defined(_M_X64)
    return dem->simd > 0 && !dem->p.hertz && !(dem->p.gamma_t > 0);
#else
    (void)dem;
    return false;
#endif
}

/* The list build's refusal when slot p's entries may not fit: e entries
   so far (n agents), up to `more` to come for p. The list is invalid. */
static ibm_result ibm__dem_list_full(ibm_dem *dem, size_t n, size_t e, size_t p, size_t more)
{
    ibm_log(&dem->log, IBM_LOG_ERROR, "dem: the neighbour list may need more than max_neighbors = %zu entries (%zu agents: %zu entries "
            "for the first %zu, and the next may add up to %zu); raise max_neighbors", dem->max_neighbors, n, e, p, more);
    dem->list_valid = false;
    return IBM_ERR_CAPACITY;
}

IBM__DEM_INLINE ibm_result ibm__dem_build_body(ibm_dem *dem, ibm_pool *pool, bool sort)
{
    size_t n = pool->count, k, e = 0;
    const ibm_real *P;
    const ibm_real skin = dem->p.skin, cslack = 1 + dem->p.link_slack;
    /* cell_m 1: the own cell first (a == 0 below), then dz = +1 (9), dy = +1 at dz = 0 (3), dx = +1 */
    static const int stx[14] = { 0, -1, 0, 1, -1, 0, 1, -1, 0, 1, -1, 0, 1, 1 };
    static const int sty[14] = { 0, -1, -1, -1, 0, 0, 0, 1, 1, 1, 1, 1, 1, 0 };
    static const int stz[14] = { 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0 };
    int cx, cy, cz, m, sx0, sw, inner_sw = -1;
    uint32_t inner_off[14];   /* an inner cell's stencil as offsets from its own cell, for strips inner_sw wide */
    size_t zahead = 0, zreach = 0;
    bool any_eps;
    ibm_real cut, wx, wy, izc, fmax_all, rmax_all;
    ibm__dem_cand cand;
#ifdef IBM__DEM_HAVE_AVX512
    ibm__dem_sbuf sb;
#endif
    /* the pool holds the state (a call's first build): the sort below need not write it back */
    const bool pool_current = !dem->packed;
    if (!dem->packed) { dem->list_valid = false; ibm__dem_pack(dem, pool); }
    if (dem->bx == IBM_DEM_PERIODIC) for (k = 0; k < n; k++) dem->P[8 * k] = ibm__dem_wrap(dem->P[8 * k], dem->lx);
    if (dem->by == IBM_DEM_PERIODIC) for (k = 0; k < n; k++) dem->P[8 * k + 1] = ibm__dem_wrap(dem->P[8 * k + 1], dem->ly);
    dem->list_reach = ibm__dem_range(dem, pool, &rmax_all, &any_eps);
    cut = dem->list_reach + skin;
    {
        ibm_result rg = ibm__dem_grid(dem, pool, cut);
        if (rg != IBM_OK) { dem->list_valid = false; return rg; }
    }
    m = dem->cell_m;
    ibm__dem_bin(dem, pool);
    {
        /* the state into list order: slot p takes pool agent ord[p] (the F
           copy goes through P2 after the swap, which is free again) */
        size_t p;
        ibm_real *np = dem->P2, *t;
        ibm__dem_walls_now(dem, n);
        for (p = 0; p < n; p++) memcpy(np + 8 * p, dem->P + 8 * (size_t)dem->inv[dem->ord[p]], 8 * sizeof(ibm_real));
        t = dem->P; dem->P = np; dem->P2 = t;
        for (p = 0; p < n; p++) memcpy(t + 4 * p, dem->F + 4 * (size_t)dem->inv[dem->ord[p]], 4 * sizeof(ibm_real));
        memcpy(dem->F, t, 4 * n * sizeof(ibm_real));
        for (p = 0; p < n; p++) {
            const uint32_t i = dem->ord[p];
            ibm_real *G = dem->G + 4 * p;
            G[0] = dem->meps[i]; G[1] = dem->dfac[i]; G[2] = dem->ufac[i]; G[3] = dem->bed_on && dem->held[i] ? 1 : 0;
            dem->pidx[p] = i;
            dem->inv[i] = (uint32_t)p;
        }
    }
    P = dem->P;
    /* for the trimmed columns of dense cells: the binning's cell widths, and
       the largest pair range factor (rb below) */
    ibm__dem_cell_widths(dem, &wx, &wy);
    izc = 1 / dem->cell_size;
    fmax_all = any_eps ? 2 : cslack;
    memset(&cand, 0, sizeof cand);
    if (m == 2 || (m == 1 && dem->simd > 2)) {
        ibm_real *c = dem->P2;
        for (k = 0; k < n; k++) {
            c[k] = P[8 * k]; c[n + k] = P[8 * k + 1]; c[2 * n + k] = P[8 * k + 2]; c[3 * n + k] = P[8 * k + 3];
            c[4 * n + k] = dem->G[4 * k] > 0 ? 2 : cslack;
        }
        cand.x = c; cand.y = c + n; cand.z = c + 2 * n; cand.r = c + 3 * n; cand.f = c + 4 * n;
    }
#ifdef IBM__DEM_HAVE_AVX512
    memset(&sb, 0, sizeof sb);
    if (m == 1 && dem->simd > 2) {
        /* P2 holds 8 n reals: the candidate arrays take 5 n, the copy's
           seven arrays of cap and its entries the other 3 n */
        ibm_real *c = dem->P2 + 5 * n;
        sb.cap = 2 * n / 5;
        sb.x = c; sb.y = c + sb.cap; sb.z = c + 2 * sb.cap; sb.r = c + 3 * sb.cap; sb.f = c + 4 * sb.cap;
        sb.sx = c + 5 * sb.cap; sb.sy = c + 6 * sb.cap;
        sb.ent = (uint32_t *)(c + 7 * sb.cap);
    }
#endif
    for (sx0 = 0, sw = dem->ncx < dem->strip_w ? dem->ncx : dem->strip_w; sx0 < dem->ncx;
         sx0 += dem->strip_w, sw = dem->ncx - sx0 < dem->strip_w ? dem->ncx - sx0 : dem->strip_w)
    for (cy = 0; cy < dem->ncy; cy++)
    for (cx = sx0; cx < sx0 + sw; cx++)
    for (cz = 0; cz < dem->ncz; cz++) {
        bool near[14];
        uint32_t code[14], qs[14], qe[14], tag[14], own_end, fwd = 0, hi = 0, hi0 = 0, col[14], tq[14], tqe[14];
        ibm_real shx[14], shy[14], bxl[14], bxr[14], byl[14], byr[14];
        int ns = 0, a, t, zlo = 0, zhi = 0;
#ifdef IBM__DEM_HAVE_AVX512
        size_t sb_len = 0;   /* the cell's candidates in sb (cell_m 1, AVX-512), else 0 */
        bool sb_plain = false;   /* sb without factors and shifts (ibm__dem_sbuf_fill512) */
#endif
        bool trim_cell;
        const bool inner = m == 1 && cz + 1 < dem->ncz && cx > sx0 && cx + 1 < sx0 + sw && cy > 0 && cy + 1 < dem->ncy;
        uint32_t p;
        qs[0] = qe[0] = 0;   /* always set below (the own cell is stencil cell 0); for the compiler */
        if (inner) {
            /* an inner cell, whose stencil lies in the grid and the strip
               and holds no periodic image: the 14 cells at fixed offsets
               from the own cell, the empty ones kept (they add no
               candidate, so the same list), without the branches below */
            const uint32_t own = (uint32_t)cz + (uint32_t)dem->ncz * ibm__dem_col_near(dem, cx, cy, sx0, sw);
            if (sw != inner_sw) {
                for (t = 0; t < 14; t++) inner_off[t] = (uint32_t)(stz[t] + dem->ncz * (sty[t] * sw + stx[t]));   /* mod 2^32 */
                inner_sw = sw;
            }
            for (t = 0; t < 14; t++) {
                const uint32_t sc = own + inner_off[t];
                qs[t] = dem->cell_start[sc]; qe[t] = dem->cell_start[sc + 1];
                code[t] = IBM__DEM_NOSHIFT;
                near[t] = true;
            }
            ns = 14;
            own_end = qe[0];
        } else if (m == 1) {
            /* half stencil: the own cell, then the 13 "forward" neighbours */
            for (t = 0; t < 14; t++) {
                int nx = cx + stx[t], ny = cy + sty[t], nz = cz + stz[t], sx = 0, sy = 0;
                uint32_t sc;
                if (nz < 0 || nz >= dem->ncz) continue;
                if (nx < 0 || nx >= dem->ncx) {
                    if (dem->bx != IBM_DEM_PERIODIC) continue;
                    if (nx < 0) { nx += dem->ncx; sx = 1; } else { nx -= dem->ncx; sx = -1; }
                }
                if (ny < 0 || ny >= dem->ncy) {
                    if (dem->by != IBM_DEM_PERIODIC) continue;
                    if (ny < 0) { ny += dem->ncy; sy = 1; } else { ny -= dem->ncy; sy = -1; }
                }
                sc = (uint32_t)nz + (uint32_t)dem->ncz * ibm__dem_col_near(dem, nx, ny, sx0, sw);
                qs[ns] = dem->cell_start[sc]; qe[ns] = dem->cell_start[sc + 1];
                /* empty neighbour cells are left out (the own cell stays first) */
                if (t > 0 && qs[ns] == qe[ns]) continue;
                code[ns] = (uint32_t)((sx + 1) + 3 * (sy + 1));
                near[ns] = nx >= sx0 && nx < sx0 + sw;
                ns++;
            }
            own_end = qe[0];
        } else {
            /* cell_m 2: columns of cells, dz from -2 to 2, which are
               contiguous slots (z runs fastest in the cell order), so 13
               ranges as for cell_m 1: the own column from the own cell up
               (a == 0), then the half (dy, dx) > 0 in lexicographic order:
               dx = 1, 2 at dy = 0, all dx at dy = 1, 2. */
            const uint32_t own = (uint32_t)cz + (uint32_t)dem->ncz * ibm__dem_col(dem, cx, cy);
            int ddx, ddy;
            zlo = cz - m < 0 ? 0 : cz - m; zhi = cz + m >= dem->ncz ? dem->ncz - 1 : cz + m;
            qs[0] = dem->cell_start[own];
            own_end = dem->cell_start[own + 1];
            qe[0] = dem->cell_start[own + (uint32_t)(zhi - cz) + 1];
            code[0] = IBM__DEM_NOSHIFT;
            near[0] = true;
            col[0] = own - (uint32_t)cz;
            bxl[0] = byl[0] = -HUGE_VAL; bxr[0] = byr[0] = HUGE_VAL;   /* the own column: no horizontal distance */
            ns = 1;
            for (ddy = 0; ddy <= m; ddy++)
            for (ddx = ddy == 0 ? 1 : -m; ddx <= m; ddx++) {
                int nx = cx + ddx, ny = cy + ddy, sx = 0, sy = 0;
                uint32_t c0;
                if (nx < 0 || nx >= dem->ncx) {
                    if (dem->bx != IBM_DEM_PERIODIC) continue;
                    if (nx < 0) { nx += dem->ncx; sx = 1; } else { nx -= dem->ncx; sx = -1; }
                }
                if (ny >= dem->ncy) {
                    if (dem->by != IBM_DEM_PERIODIC) continue;
                    ny -= dem->ncy; sy = -1;
                }
                c0 = (uint32_t)dem->ncz * ibm__dem_col(dem, nx, ny);
                qs[ns] = dem->cell_start[c0 + (uint32_t)zlo]; qe[ns] = dem->cell_start[c0 + (uint32_t)zhi + 1];
                if (qs[ns] == qe[ns]) continue;
                code[ns] = (uint32_t)((sx + 1) + 3 * (sy + 1));
                col[ns] = c0;
                near[ns] = true;
                /* the column's x and y extent as the images its agents are
                   seen at (x_j - shift), widened by 1e-6 of a cell for the
                   rounding of the binning's cell index (a few ulps of the
                   index, below 1e-8 of a cell for any grid that fits in memory) */
                bxl[ns] = dem->ox + nx * wx - sx * dem->lx - 1e-6 * wx; bxr[ns] = dem->ox + (nx + 1) * wx - sx * dem->lx + 1e-6 * wx;
                byl[ns] = dem->oy + ny * wy - sy * dem->ly - 1e-6 * wy; byr[ns] = dem->oy + (ny + 1) * wy - sy * dem->ly + 1e-6 * wy;
                ns++;
            }
        }
        /* per stencil cell: the candidate range, the tag and the shift (the
           own cell's range starts after p, below) */
        for (a = 0; a < ns; a++) {
            if (code[a] == IBM__DEM_NOSHIFT && near[a] && qe[a] > qs[a] && qe[a] - 1 > hi0) hi0 = qe[a] - 1;
            tag[a] = code[a] << 28;
            shx[a] = code[a] % 3 == 0 ? -dem->lx : code[a] % 3 == 2 ? dem->lx : 0;
            shy[a] = code[a] / 3 == 0 ? -dem->ly : code[a] / 3 == 2 ? dem->ly : 0;
            if (a > 0) fwd += qe[a] - qs[a];
            if (qe[a] > qs[a] && qe[a] - 1 > hi) hi = qe[a] - 1;
        }
#ifdef IBM__DEM_HAVE_AVX512
        /* the cell's candidates into the copy (ibm__dem_sbuf), if they fit */
        if (m == 1 && sb.cap && qe[0] > qs[0]) {
            sb_plain = !any_eps;
            for (a = 0; a < ns; a++) sb_plain = sb_plain && code[a] == IBM__DEM_NOSHIFT;
            sb_len = ibm__dem_sbuf_fill512(&sb, &cand, qs, qe, shx, shy, tag, ns, sb_plain);
        }
#endif
        /* the trim below pays where the columns are long; in a film a few
           cells thick the reach spans the whole column anyway. make run's
           thin film (84-152 candidates per agent, of which the trim left
           out 32-71) ran 4 % slower with the trim in every cell, Fig.
           4(b)'s list build at 9 days (364 -> 155) 1.45x faster. So (trim 1)
           only cells whose columns span 4 or 5 cells in z and whose stencil
           holds more than IBM__DEM_TRIM_MIN candidates per agent */
        trim_cell = m == 2 && (dem->trim == 2 || (dem->trim == 1 && zhi - zlo >= 2 * m - 1 && fwd + (qe[0] - qs[0]) / 2 > IBM__DEM_TRIM_MIN));
        if (qe[0] > qs[0] && hi > qs[0] && hi - qs[0] > zahead) zahead = hi - qs[0];
        if (qe[0] > qs[0] && hi0 > qs[0] && hi0 - qs[0] > zreach) zreach = hi0 - qs[0];
#ifdef IBM__DEM_HAVE_AVX512
        if (sb_len) {
            uint32_t fail = 0;
            size_t fail_e = 0;
            e = ibm__dem_scan_cell512(&sb, (uint32_t)sb_len, sb_plain, cslack, skin, P, dem->G, qs[0], own_end, fwd,
                                      dem->max_neighbors, dem->nb, dem->nb_start, e, &fail, &fail_e);
            if (e == (size_t)-1) return ibm__dem_list_full(dem, n, fail_e, fail, fwd + (qe[0] - fail - 1));
            continue;
        }
#endif
        for (p = qs[0]; p < own_end; p++) {
            /* slot p is agent ord[p]: i and the candidates j are slots */
            const ibm_real *Pi = P + 8 * (size_t)p;
            ibm_real xi = Pi[0], yi = Pi[1], zi = Pi[2], ri = Pi[3];
            const bool ei = dem->G[4 * (size_t)p] > 0;
            dem->nb_start[p] = (uint32_t)e;
            if (e + fwd + (qe[0] - p - 1) > dem->max_neighbors) return ibm__dem_list_full(dem, n, e, p, fwd + (qe[0] - p - 1));
            /* Dense cells: each column trimmed to where agent i can reach
               (rb: its range to the largest agent). A column out of rb
               horizontally is left out, and of the others only the z cells
               within sqrt(rb^2 - dh^2) of z_i are scanned (the binning's cell
               index is monotone in z, so no candidate in range is left out).
               The same entries in the same order, from 155 instead of 364
               candidates per agent in Fig. 4(b) (docs/dem.md, "Trimmed
               columns"). The ranges first, without branches, then the scans. */
            if (m == 2) {
                if (trim_cell) {
                    const ibm_real rb = (fmax_all * (ri + rmax_all) + skin) * (1 + 1e-9), rb2 = rb * rb;
#ifdef IBM__DEM_HAVE_AVX512
                    if (dem->simd > 2) ibm__dem_trim_ranges512(bxl, bxr, byl, byr, col, ns, xi, yi, zi, rb2, (uint32_t)p, zlo, zhi, dem->oz, izc, dem->ncz, dem->cell_start, tq, tqe);
                    else
#endif
                    for (a = 0; a < ns; a++) {
                        const ibm_real dxl = bxl[a] - xi, dxr = xi - bxr[a], dyl = byl[a] - yi, dyr = yi - byr[a];
                        const ibm_real dxm = dxl > 0 ? dxl : dxr > 0 ? dxr : 0, dym = dyl > 0 ? dyl : dyr > 0 ? dyr : 0;
                        const ibm_real h2 = rb2 - (dxm * dxm + dym * dym);
                        const ibm_real h = sqrt(h2 > 0 ? h2 : 0);
                        int zl = ibm__dem_ci(zi - h, dem->oz, izc, dem->ncz), zh = ibm__dem_ci(zi + h, dem->oz, izc, dem->ncz);
                        uint32_t lo, up;
                        zl = zl < zlo ? zlo : zl;
                        zh = zh > zhi ? zhi : zh;
                        lo = a == 0 ? p + 1 : dem->cell_start[col[a] + (uint32_t)zl];
                        up = dem->cell_start[col[a] + (uint32_t)zh + 1];
                        tq[a] = lo;
                        tqe[a] = h2 > 0 && up > lo ? up : lo;
                    }
                } else {
                    for (a = 0; a < ns; a++) { tq[a] = a == 0 ? p + 1 : qs[a]; tqe[a] = qe[a]; }
                }
#ifdef IBM__DEM_HAVE_AVX512
                if (dem->simd > 2) e = ibm__dem_scan_agent512(&cand, tq, tqe, ns, xi, yi, zi, ri, ei, shx, shy, skin, tag, dem->nb, e);
                else
#endif
                e = ibm__dem_scan_agent(&cand, tq, tqe, ns, xi, yi, zi, ri, ei, shx, shy, skin, tag, dem->nb, e);
            } else {
                for (a = 0; a < ns; a++) {
                    uint32_t q = a == 0 ? p + 1 : qs[a];
                    if (any_eps) {
                        e = ibm__dem_scan_eps(P, dem->G, q, qe[a], xi, yi, zi, ri, ei, shx[a], shy[a], cslack, skin, tag[a], dem->nb, e);
                    } else {
                        e = ibm__dem_scan(P, q, qe[a], xi, yi, zi, ri, shx[a], shy[a], cslack, skin, tag[a], dem->nb, e);
                    }
                }
            }
        }
    }
    dem->nb_start[n] = (uint32_t)e;
    dem->n_pairs = e;
    dem->zahead = zahead;
    dem->zreach = zreach;
    dem->n = n;
    if (sort) {
        /* The pool into the cell order, now that the list is built: a build
           that fails (the list's capacity, above) leaves the pool in the
           order it had. The slots are the same either way (slot p is the
           p-th agent in cell order, and within a cell the agents keep their
           pool order, so sorting first would give the same slots, list and
           bits): only the pool indices change, to pidx[p] = p. At a call's
           first build the pool holds the state (but wrapped positions), so
           it is not written back here: a call refused after this build
           finds the pool's values as they were (ibm__dem_unsort). */
        ibm_result rs;
        if (!pool_current) ibm__dem_writeback(dem, pool);
        rs = ibm__dem_sort(dem, pool);   /* x0 is its scratch: filled below */
        if (rs != IBM_OK) { dem->list_valid = false; return rs; }
        for (k = 0; k < n; k++) { dem->pidx[k] = (uint32_t)k; dem->inv[k] = (uint32_t)k; dem->ord[k] = (uint32_t)k; }
        dem->builds_since_sort = 0;
    }
    for (k = 0; k < n; k++) { dem->x0[k] = P[8 * k]; dem->y0[k] = P[8 * k + 1]; dem->z0[k] = P[8 * k + 2]; }
    dem->list_valid = true;
    dem->nb_slot = true;
    dem->list_builds_total++;
    dem->builds_since_sort++;
    /* the step bound: in the next evaluation's SSE2 kernel where it runs
       (ibm__dem_pairs_sse2's BOUND; ibm__dem_bound_now before anything else
       reads it), else now */
    if (dem->p.overdamped || dem->fire_on) {
        /* od_adaptive: the evaluation after the build computes it anyway (by
           the separate pass where the kernel does not fuse it), at these
           positions: once */
        if (ibm__dem_bound_fusable(dem) || ibm__dem_adaptive(dem)) dem->bound_due = true;
        else { dem->bound_due = false; ibm__dem_od_bound(dem); }
    }
    return IBM_OK;
}

/* The list build, like the pair kernels, compiled a second time in AVX
   encoding and chosen at run time (simd >= 2): its SSE2 scans are the same
   128-bit operations, and its scalar code the same IEEE operations (no FMA
   under target "avx"), so the list and the bits are the same; the
   three-operand forms drop the register copies of the two-lane scans. */
static ibm_result ibm__dem_build_plain(ibm_dem *dem, ibm_pool *pool, bool sort)
{
    return ibm__dem_build_body(dem, pool, sort);
}
#ifdef IBM__DEM_HAVE_AVX
__attribute__((target("avx"))) static ibm_result ibm__dem_build_avx(ibm_dem *dem, ibm_pool *pool, bool sort)
{
    return ibm__dem_build_body(dem, pool, sort);
}
#endif
static ibm_result ibm__dem_build(ibm_dem *dem, ibm_pool *pool, bool sort)
{
#ifdef IBM__DEM_HAVE_AVX
    if (dem->simd > 1) return ibm__dem_build_avx(dem, pool, sort);
#endif
    return ibm__dem_build_plain(dem, pool, sort);
}

/* ---- 6. Forces ------------------------------------------------------------- */

enum { IBM__DEM_F_HERTZ = 1, IBM__DEM_F_CLAMP = 2, IBM__DEM_F_TANG = 4, IBM__DEM_F_EPS = 8, IBM__DEM_F_VIR = 16,
       IBM__DEM_F_BOUND = 32 /* the SSE2 kernel only: the step bound's pair sums too (bound_due) */ };

typedef struct ibm__dem_sums { double virial; size_t contacts; int bound_bad; } ibm__dem_sums;

/* The periodic images' shifts by image code (sx + 1) + 3 (sy + 1): x - shift is the image's x */
static void ibm__dem_shifts(const ibm_dem *dem, ibm_real shx[9], ibm_real shy[9])
{
    int c;
    for (c = 0; c < 9; c++) {
        shx[c] = c % 3 == 0 ? -dem->lx : c % 3 == 2 ? dem->lx : 0;
        shy[c] = c / 3 == 0 ? -dem->ly : c / 3 == 2 ? dem->ly : 0;
    }
}

/* The kernels zero F as they go instead of in a pass of their own: before
   row k, the slots up to k + zahead (the furthest candidate of any row lies
   at most zahead slots after it, periodic images included). Every write to
   F[j] comes from a row at most zahead slots before j, so each F[j] is
   zeroed once before its first write, as by a memset beforehand. */
/* K3: the fourth slot too, where the fused step bound sums K_i
   (ibm__dem_pairs_sse2 with BOUND): every K[j] it adds to is zeroed first,
   by the same argument. */
IBM__DEM_INLINE size_t ibm__dem_zero_ahead(size_t zahead, ibm_real *F, size_t k, size_t n, size_t zf, const int K3)
{
    const size_t lim = k + zahead < n ? k + zahead + 1 : n;
    for (; zf < lim; zf++) {
        F[4 * zf] = 0; F[4 * zf + 1] = 0; F[4 * zf + 2] = 0;
        if (K3) F[4 * zf + 3] = 0;
    }
    return zf;
}

/* Software prefetch, per row k, of slot k + zreach + IBM__DEM_PREFETCH_AHEAD
   (its 64-byte line of P and its F). zreach is the furthest candidate of a
   row without a periodic image, so that slot is about where the rows first
   read a slot in the pass. Beyond the caches (the 1M benchmark) those first
   reads, a plane of cells ahead of the row, missed: a third of the
   kernel's samples were on the two loads of P[j], 5 % with the prefetch.
   A hint only: the same bits (dem->prefetch = 0 switches it off). */
#define IBM__DEM_PREFETCH_AHEAD 16
#if defined(__GNUC__) || defined(__clang__)
#define IBM__DEM_PREFETCH_ROW(k) do { \
        if ((k) + pf_reach < n) { __builtin_prefetch(P + 8 * ((k) + pf_reach), 0, 3); __builtin_prefetch(F + 4 * ((k) + pf_reach), 1, 3); } \
    } while (0)
#else
#define IBM__DEM_PREFETCH_ROW(k) ((void)pf_reach)
#endif
/* the distance, set once per pass; off: beyond every slot */
#define IBM__DEM_PREFETCH_REACH(dem) ((dem)->prefetch ? (dem)->zreach + IBM__DEM_PREFETCH_AHEAD : (size_t)-1 / 2)

/* The pair loop, specialised at compile time on the switched-on terms
   (called with constant flags from the dispatcher below, so each variant is
   a loop without the terms it does not need). */
/* SAFE (only ibm__dem_eval_safe; 0 everywhere else, so compiled out):
   pairs at one centre (d = 0, whose force has no direction: 0 / 0 in every
   kernel) are left out. */
IBM__DEM_INLINE void ibm__dem_pairs(ibm_dem *dem, ibm__dem_sums *s,
                                    const int HERTZ, const int CLAMP, const int TANG, const int EPS, const int VIR,
                                    const int SAFE)
{
    const ibm_real *P = dem->P, *G = dem->G;
    ibm_real *F = dem->F;
    const uint32_t *nb = dem->nb, *st = dem->nb_start;
    const ibm_real kn = dem->p.kn, gn = dem->p.gamma_n, gt = dem->p.gamma_t, ke = dem->p.k_eps;
    ibm_real shx[9], shy[9];
    size_t k, n = dem->n, contacts = 0, zf = 0;
    const size_t pf_reach = IBM__DEM_PREFETCH_REACH(dem), zahead = dem->zahead;   /* in locals: the stores may alias dem */
    double vir = 0;
    ibm__dem_shifts(dem, shx, shy);
    /* row k is slot k (packed state): i = k, j a slot; F zeroed ahead of the rows */
    for (k = 0, zf = ibm__dem_zero_ahead(zahead, F, 0, n, 0, 0); k < n; k++, zf = ibm__dem_zero_ahead(zahead, F, k, n, zf, 0)) {
        IBM__DEM_PREFETCH_ROW(k);
        const ibm_real *Pi = P + 8 * k;
        const ibm_real xi = Pi[0], yi = Pi[1], zi = Pi[2], vxi = Pi[4], vyi = Pi[5], vzi = Pi[6];
        const ibm_real ri = Pi[3], mi = Pi[7];
        const ibm_real mei = EPS ? G[4 * k] : 0;
        ibm_real fxi = 0, fyi = 0, fzi = 0;
        uint32_t e, ee = st[k + 1];
        for (e = st[k]; e < ee; e++) {
            const uint32_t w = nb[e], j = w & IBM__DEM_JMASK, code = w >> 28;
            const ibm_real *Pj = P + 8 * (size_t)j;
            ibm_real *Fj = F + 4 * (size_t)j;
            ibm_real delx = xi - Pj[0], dely = yi - Pj[1], delz = zi - Pj[2], rsq, R, ccel, fxx, fyy, fzz;
            if (code != IBM__DEM_NOSHIFT) { delx += shx[code]; dely += shy[code]; }
            rsq = delx * delx + dely * dely + delz * delz;
            if (SAFE && rsq == 0) continue;
            R = ri + Pj[3];
            {
                /* Branch-free over the list: a pair out of contact gets the
                   mask in = 0 and adds exact zeros, which costs less than the
                   mispredicted branches (a quarter of the list is not in
                   contact). Eq. 4: F = (kn delta - m_eff gamma_n v_n) n with
                   n = del / d, so ccel = F / d
                       = (kn delta d (m_i + m_j) - m_i m_j gamma_n (v_r . del)) / (d^2 (m_i + m_j)):
                   one sqrt and one division per pair. */
                const ibm_real in = ibm__dem_lt(rsq, R * R);
                const ibm_real rr = sqrt(rsq), mj = Pj[7], msum = mi + mj;
                const ibm_real vr1 = vxi - Pj[4], vr2 = vyi - Pj[5], vr3 = vzi - Pj[6];
                const ibm_real vnnr = vr1 * delx + vr2 * dely + vr3 * delz;
                const ibm_real inv = 1 / (rsq * msum);
                const ibm_real delta = (R - rr) * in;
                ibm_real poly = 1;
                ccel = (kn * delta * rr * msum - in * mi * mj * gn * vnnr) * inv;
                if (HERTZ) { poly = sqrt(delta * ri * Pj[3] / R); ccel *= poly; }
                if (CLAMP) ccel = ibm__dem_pos(ccel);
                fxx = delx * ccel; fyy = dely * ccel; fzz = delz * ccel;
                if (TANG) {
                    const ibm_real vn = vnnr * msum * inv;   /* (v_r . del) / d^2 */
                    const ibm_real vt1 = vr1 - delx * vn, vt2 = vr2 - dely * vn, vt3 = vr3 - delz * vn;
                    const ibm_real g = in * mi * mj / msum * gt * poly;
                    fxx -= g * vt1; fyy -= g * vt2; fzz -= g * vt3;
                }
                if (VIR) contacts += (size_t)in;
                if (EPS) {
                    /* Eq. 5: k_eps (m_eps_i + m_eps_j) (d - d0) for d0 < d < 2 d0, d0 = R */
                    const ibm_real ine = ibm__dem_lt(rsq, 4 * R * R) - in;
                    const ibm_real ce = -ke * (mei + G[4 * (size_t)j]) * (rr - R) * ine / rr;
                    fxx += delx * ce; fyy += dely * ce; fzz += delz * ce;
                    ccel += ce;
                }
                if (VIR) vir += ccel * rsq;
            }
            fxi += fxx; fyi += fyy; fzi += fzz;
            Fj[0] -= fxx; Fj[1] -= fyy; Fj[2] -= fzz;
        }
        F[4 * k] += fxi; F[4 * k + 1] += fyi; F[4 * k + 2] += fzi;
    }
    if (VIR) s->contacts = contacts;
    s->virial += vir;
}

#if defined(__SSE2__) || defined(_M_X64)
/* The Hookean kernel without Hertz or tangential damping (the LAMMPS
   benchmark, and with EPS adhesion the biofilm scenes) two list entries at
   a time with SSE2, which every x86-64 has. Each lane does the operations
   of the scalar kernel in the same order, and the sums are added in list
   order, so the result has the same bits as the scalar kernel.
   BOUND (the evaluation right after an overdamped or FIRE list build): the
   step bound's sums K_i over the list as well, in F's fourth slot, each lane
   the operations of ibm__dem_od_bound_body's two-lane loop on the same d
   and R and the additions in its order (K[k], K[j0], K[k], K[j1]), so the
   same K and the same step as its separate pass, without a second pass over
   the list. A coincident pair (d = 0, which that loop leaves to its scalar
   code) sets bound_bad, and the separate pass runs instead. */
IBM__DEM_INLINE void ibm__dem_pairs_sse2(ibm_dem *dem, ibm__dem_sums *s, const int CLAMP, const int VIR, const int EPS, const int BOUND)
{
    const ibm_real *P = dem->P, *G = dem->G;
    ibm_real *F = dem->F;
    const uint32_t *nb = dem->nb, *st = dem->nb_start;
    const __m128d kn = _mm_set1_pd(dem->p.kn), gn = _mm_set1_pd(dem->p.gamma_n), one = _mm_set1_pd(1.0);
    const __m128d mke = _mm_set1_pd(-dem->p.k_eps), four = _mm_set1_pd(4.0);
    const __m128d skin = _mm_set1_pd(ibm__dem_bound_skin(dem)), keb = _mm_set1_pd(dem->p.k_eps), twov = _mm_set1_pd(2.0), zero = _mm_setzero_pd();
    ibm_real shx[9], shy[9];
    size_t k, n = dem->n, zf = 0;
    const size_t pf_reach = IBM__DEM_PREFETCH_REACH(dem), zahead = dem->zahead;   /* in locals: the stores may alias dem */
    double vir = 0, cnt = 0;
    int bad = 0;
    ibm__dem_shifts(dem, shx, shy);
    /* F zeroed ahead of the rows (ibm__dem_zero_ahead; with BOUND its K slot too) */
    for (k = 0, zf = ibm__dem_zero_ahead(zahead, F, 0, n, 0, BOUND); k < n; k++, zf = ibm__dem_zero_ahead(zahead, F, k, n, zf, BOUND)) {
        IBM__DEM_PREFETCH_ROW(k);
        const ibm_real *Pi = P + 8 * k;
        const __m128d xi = _mm_set1_pd(Pi[0]), yi = _mm_set1_pd(Pi[1]), zi = _mm_set1_pd(Pi[2]);
        const __m128d vxi = _mm_set1_pd(Pi[4]), vyi = _mm_set1_pd(Pi[5]), vzi = _mm_set1_pd(Pi[6]);
        const __m128d ri = _mm_set1_pd(Pi[3]), mi = _mm_set1_pd(Pi[7]);
        const __m128d mei = _mm_set1_pd(EPS ? G[4 * k] : 0);
        /* (fx_i, fy_i) in one register: each lane gets the scalar kernel's
           additions in the same order */
        __m128d fxyi = _mm_setzero_pd();
        ibm_real fzi = 0, Krow = 0;   /* Krow: the row's K_ij in list order, added to K_i at its end */
        uint32_t e, ee = st[k + 1];
        for (e = st[k]; e < ee; e += 2) {
            /* an odd last entry runs in both lanes; the second lane is dropped */
            const int two = e + 1 < ee;
            const uint32_t w0 = nb[e], w1 = nb[two ? e + 1 : e];
            const ibm_real *A = P + 8 * (size_t)(w0 & IBM__DEM_JMASK), *B = P + 8 * (size_t)(w1 & IBM__DEM_JMASK);
            /* a j is one 64-byte line: (x, y), (z, r), (vx, vy), (vz, m);
               unpacking two of them gives the lanes */
            const __m128d a0 = _mm_load_pd(A), a1 = _mm_load_pd(B), b0 = _mm_load_pd(A + 2), b1 = _mm_load_pd(B + 2);
            __m128d delx = _mm_sub_pd(xi, _mm_unpacklo_pd(a0, a1));
            __m128d dely = _mm_sub_pd(yi, _mm_unpackhi_pd(a0, a1));
            const __m128d delz = _mm_sub_pd(zi, _mm_unpacklo_pd(b0, b1));
            __m128d rsq, R, in, rr, mj, msum, vnnr, inv, delta, ccel, fxx, fyy, fzz;
            if ((w0 >> 28) != IBM__DEM_NOSHIFT || (w1 >> 28) != IBM__DEM_NOSHIFT) {
                /* adding 0.0 to the unshifted lane leaves it as it is */
                delx = _mm_add_pd(delx, _mm_setr_pd(shx[w0 >> 28], shx[w1 >> 28]));
                dely = _mm_add_pd(dely, _mm_setr_pd(shy[w0 >> 28], shy[w1 >> 28]));
            }
            rsq = _mm_add_pd(_mm_add_pd(_mm_mul_pd(delx, delx), _mm_mul_pd(dely, dely)), _mm_mul_pd(delz, delz));
            R = _mm_add_pd(ri, _mm_unpackhi_pd(b0, b1));
            in = _mm_and_pd(_mm_cmplt_pd(rsq, _mm_mul_pd(R, R)), one);
            rr = _mm_sqrt_pd(rsq);
            if (BOUND) {
                /* ibm__dem_od_bound_body's kij: the larger of kn max(1, delta+ / d) if
                   delta+ > 0 and k_eps (m_eps_i + m_eps_j) where a bond can form, delta+ = R - d + skin */
                const __m128d dplus = _mm_add_pd(_mm_sub_pd(R, rr), skin);
                __m128d kij = _mm_mul_pd(_mm_mul_pd(kn, _mm_max_pd(one, _mm_div_pd(dplus, rr))), _mm_and_pd(_mm_cmplt_pd(zero, dplus), one));
                double kk[2];
                if (EPS) {
                    const __m128d gsum = _mm_add_pd(mei, _mm_setr_pd(G[4 * (size_t)(w0 & IBM__DEM_JMASK)], G[4 * (size_t)(w1 & IBM__DEM_JMASK)]));
                    const __m128d inb = _mm_and_pd(_mm_cmplt_pd(rr, _mm_add_pd(_mm_mul_pd(twov, R), skin)), one);
                    kij = _mm_max_pd(kij, _mm_mul_pd(_mm_mul_pd(keb, gsum), inb));
                }
                bad |= _mm_movemask_pd(_mm_cmpeq_pd(rr, zero));
                _mm_storeu_pd(kk, kij);
                Krow += kk[0]; F[4 * (size_t)(w0 & IBM__DEM_JMASK) + 3] += kk[0];
                if (two) { Krow += kk[1]; F[4 * (size_t)(w1 & IBM__DEM_JMASK) + 3] += kk[1]; }
            }
            {
                const __m128d c0 = _mm_load_pd(A + 4), c1 = _mm_load_pd(B + 4), d0 = _mm_load_pd(A + 6), d1 = _mm_load_pd(B + 6);
                const __m128d vr1 = _mm_sub_pd(vxi, _mm_unpacklo_pd(c0, c1));
                const __m128d vr2 = _mm_sub_pd(vyi, _mm_unpackhi_pd(c0, c1));
                const __m128d vr3 = _mm_sub_pd(vzi, _mm_unpacklo_pd(d0, d1));
                mj = _mm_unpackhi_pd(d0, d1);
                vnnr = _mm_add_pd(_mm_add_pd(_mm_mul_pd(vr1, delx), _mm_mul_pd(vr2, dely)), _mm_mul_pd(vr3, delz));
            }
            msum = _mm_add_pd(mi, mj);
            inv = _mm_div_pd(one, _mm_mul_pd(rsq, msum));
            delta = _mm_mul_pd(_mm_sub_pd(R, rr), in);
            /* (kn * delta * rr * msum - in * mi * mj * gn * vnnr) * inv, left to right */
            ccel = _mm_mul_pd(_mm_sub_pd(_mm_mul_pd(_mm_mul_pd(_mm_mul_pd(kn, delta), rr), msum),
                                         _mm_mul_pd(_mm_mul_pd(_mm_mul_pd(_mm_mul_pd(in, mi), mj), gn), vnnr)), inv);
            if (CLAMP) ccel = _mm_max_pd(ccel, _mm_setzero_pd());
            fxx = _mm_mul_pd(delx, ccel); fyy = _mm_mul_pd(dely, ccel); fzz = _mm_mul_pd(delz, ccel);
            if (EPS) {
                /* Eq. 5 as in the scalar kernel: ce = -k_eps (m_eps_i + m_eps_j) (d - R) ine / d, left to right */
                const __m128d mej = _mm_setr_pd(G[4 * (size_t)(w0 & IBM__DEM_JMASK)], G[4 * (size_t)(w1 & IBM__DEM_JMASK)]);
                const __m128d ine = _mm_sub_pd(_mm_and_pd(_mm_cmplt_pd(rsq, _mm_mul_pd(_mm_mul_pd(four, R), R)), one), in);
                const __m128d ce = _mm_div_pd(_mm_mul_pd(_mm_mul_pd(_mm_mul_pd(mke, _mm_add_pd(mei, mej)), _mm_sub_pd(rr, R)), ine), rr);
                fxx = _mm_add_pd(fxx, _mm_mul_pd(delx, ce));
                fyy = _mm_add_pd(fyy, _mm_mul_pd(dely, ce));
                fzz = _mm_add_pd(fzz, _mm_mul_pd(delz, ce));
                ccel = _mm_add_pd(ccel, ce);
            }
            {
                /* lane 0: (fx, fy) of the pair as one vector, to i and from j */
                ibm_real *Fj = F + 4 * (size_t)(w0 & IBM__DEM_JMASK);
                const __m128d f0 = _mm_unpacklo_pd(fxx, fyy);
                const double z0 = _mm_cvtsd_f64(fzz);
                fxyi = _mm_add_pd(fxyi, f0); fzi += z0;
                _mm_store_pd(Fj, _mm_sub_pd(_mm_load_pd(Fj), f0)); Fj[2] -= z0;
                if (VIR) {
                    const __m128d t = _mm_mul_pd(ccel, rsq);
                    vir += _mm_cvtsd_f64(t); cnt += _mm_cvtsd_f64(in);
                    if (two) { vir += _mm_cvtsd_f64(_mm_unpackhi_pd(t, t)); cnt += _mm_cvtsd_f64(_mm_unpackhi_pd(in, in)); }
                }
            }
            if (two) {
                ibm_real *Fj = F + 4 * (size_t)(w1 & IBM__DEM_JMASK);
                const __m128d f1 = _mm_unpackhi_pd(fxx, fyy);
                const double z1 = _mm_cvtsd_f64(_mm_unpackhi_pd(fzz, fzz));
                fxyi = _mm_add_pd(fxyi, f1); fzi += z1;
                _mm_store_pd(Fj, _mm_sub_pd(_mm_load_pd(Fj), f1)); Fj[2] -= z1;
            }
        }
        _mm_store_pd(F + 4 * k, _mm_add_pd(_mm_load_pd(F + 4 * k), fxyi));
        F[4 * k + 2] += fzi;
        if (BOUND) F[4 * k + 3] += Krow;
    }
    if (VIR) s->contacts = (size_t)cnt;
    s->virial += vir;
    if (BOUND) s->bound_bad = bad;
}
#define IBM__DEM_HAVE_SSE2 1

#ifdef IBM__DEM_HAVE_AVX512
/* out[c][l] = in[l][c] for the eight rows in[0..7]: its own inverse
   (unrolled, so that the arrays stay in registers) */
__attribute__((target("avx512f"))) IBM__DEM_INLINE void ibm__dem_t8x8(const __m512d in[8], __m512d out[8])
{
    /* columns (0, 2, 4, 6) and (1, 3, 5, 7) of row pairs */
    const __m512d t0 = _mm512_unpacklo_pd(in[0], in[1]), t1 = _mm512_unpackhi_pd(in[0], in[1]);
    const __m512d t2 = _mm512_unpacklo_pd(in[2], in[3]), t3 = _mm512_unpackhi_pd(in[2], in[3]);
    const __m512d t4 = _mm512_unpacklo_pd(in[4], in[5]), t5 = _mm512_unpackhi_pd(in[4], in[5]);
    const __m512d t6 = _mm512_unpacklo_pd(in[6], in[7]), t7 = _mm512_unpackhi_pd(in[6], in[7]);
    /* 128-bit lanes: rows 0..3 (4..7), columns (0, 4), (2, 6), (1, 5), (3, 7) */
    const __m512d u0 = _mm512_shuffle_f64x2(t0, t2, 0x88), u1 = _mm512_shuffle_f64x2(t0, t2, 0xDD);
    const __m512d u2 = _mm512_shuffle_f64x2(t1, t3, 0x88), u3 = _mm512_shuffle_f64x2(t1, t3, 0xDD);
    const __m512d u4 = _mm512_shuffle_f64x2(t4, t6, 0x88), u5 = _mm512_shuffle_f64x2(t4, t6, 0xDD);
    const __m512d u6 = _mm512_shuffle_f64x2(t5, t7, 0x88), u7 = _mm512_shuffle_f64x2(t5, t7, 0xDD);
    out[0] = _mm512_shuffle_f64x2(u0, u4, 0x88); out[4] = _mm512_shuffle_f64x2(u0, u4, 0xDD);
    out[2] = _mm512_shuffle_f64x2(u1, u5, 0x88); out[6] = _mm512_shuffle_f64x2(u1, u5, 0xDD);
    out[1] = _mm512_shuffle_f64x2(u2, u6, 0x88); out[5] = _mm512_shuffle_f64x2(u2, u6, 0xDD);
    out[3] = _mm512_shuffle_f64x2(u3, u7, 0x88); out[7] = _mm512_shuffle_f64x2(u3, u7, 0xDD);
}

/* ibm__dem_pairs8's lanes from the distances on: rsq, the contact mask in,
   the step bound's K_ij (BOUND: nkk = -K_ij, which the scatter adds to
   acc's fourth slot lane by lane, so the row's sum in list order is -acc[3]
   exactly), the force factor ccel and the forces fxx, fyy, fzz (EPS: Eq.
   5's bond), and the virial's sums in lane order. The dead lanes add +0.0
   to the virial's sums instead of being branched around: those sums start
   at +0.0, so they are never -0.0 and s + 0.0 = s. The same operations at either width
   (V the intrinsics' prefix _mm512 or _mm256, T its vector type, N its
   lanes, C the kernel's 512-bit constants at that width). */
#define IBM__DEM_PAIR_LANES(V, C, T, N) do { \
    rsq = V##_add_pd(V##_add_pd(V##_mul_pd(delx, delx), V##_mul_pd(dely, dely)), V##_mul_pd(delz, delz)); \
    R = V##_add_pd(C(ri), cj[3]); \
    in = V##_maskz_mov_pd(V##_cmp_pd_mask(rsq, V##_mul_pd(R, R), _CMP_LT_OS), C(one)); \
    rr = V##_sqrt_pd(rsq); \
    if (BOUND) { \
        /* ibm__dem_od_bound_body's kij: the larger of kn max(1, delta+ / d) if delta+ > 0 \
           and k_eps (m_eps_i + m_eps_j) where a bond can form, delta+ = R - d + skin */ \
        const T dplus = V##_add_pd(V##_sub_pd(R, rr), C(skin)); \
        /* max(1, delta+ / d) is 1 wherever delta+ <= d (the rounded quotient \
           of x <= y is <= 1): the division only when a lane is deeper (or \
           NaN, which max passes on), for the same bits */ \
        T kij = C(one); \
        if (V##_cmp_pd_mask(dplus, rr, _CMP_NLE_UQ)) kij = V##_max_pd(C(one), V##_div_pd(dplus, rr)); \
        kij = V##_mul_pd(V##_mul_pd(C(kn), kij), V##_maskz_mov_pd(V##_cmp_pd_mask(C(zero), dplus, _CMP_LT_OS), C(one))); \
        if (EPS) { \
            const T inb = V##_maskz_mov_pd(V##_cmp_pd_mask(rr, V##_add_pd(V##_mul_pd(C(twov), R), C(skin)), _CMP_LT_OS), C(one)); \
            kij = V##_max_pd(kij, V##_mul_pd(V##_mul_pd(C(keb), V##_add_pd(C(mei), mej)), inb)); \
        } \
        bad |= (int)(V##_cmp_pd_mask(rr, C(zero), _CMP_EQ_OQ) & live); \
        nkk = V##_sub_pd(C(zero), kij);   /* -K_ij: F_j - (-K_ij) = F_j + K_ij; i's sum in acc's fourth slot */ \
    } \
    { \
        const T vr1 = V##_sub_pd(C(vxi), cj[4]), vr2 = V##_sub_pd(C(vyi), cj[5]), vr3 = V##_sub_pd(C(vzi), cj[6]); \
        vnnr = V##_add_pd(V##_add_pd(V##_mul_pd(vr1, delx), V##_mul_pd(vr2, dely)), V##_mul_pd(vr3, delz)); \
    } \
    msum = V##_add_pd(C(mi), cj[7]); \
    inv = V##_div_pd(C(one), V##_mul_pd(rsq, msum)); \
    delta = V##_mul_pd(V##_sub_pd(R, rr), in); \
    ccel = V##_mul_pd(V##_sub_pd(V##_mul_pd(V##_mul_pd(V##_mul_pd(C(kn), delta), rr), msum), \
                                       V##_mul_pd(V##_mul_pd(V##_mul_pd(V##_mul_pd(in, C(mi)), cj[7]), C(gn)), vnnr)), inv); \
    if (CLAMP) ccel = V##_max_pd(ccel, C(zero)); \
    fxx = V##_mul_pd(delx, ccel); fyy = V##_mul_pd(dely, ccel); fzz = V##_mul_pd(delz, ccel); \
    if (EPS) { \
        /* Eq. 5: ce = -k_eps (m_eps_i + m_eps_j) (d - R) ine / d, left to right */ \
        const T ine = V##_sub_pd(V##_maskz_mov_pd(V##_cmp_pd_mask(rsq, V##_mul_pd(V##_mul_pd(C(four), R), R), _CMP_LT_OS), C(one)), in); \
        const T ce = V##_div_pd(V##_mul_pd(V##_mul_pd(V##_mul_pd(C(mke), V##_add_pd(C(mei), mej)), V##_sub_pd(rr, R)), ine), rr); \
        fxx = V##_add_pd(fxx, V##_mul_pd(delx, ce)); \
        fyy = V##_add_pd(fyy, V##_mul_pd(dely, ce)); \
        fzz = V##_add_pd(fzz, V##_mul_pd(delz, ce)); \
        ccel = V##_add_pd(ccel, ce); \
    } \
    if (VIR) { \
        double t[N], c8[N]; \
        V##_storeu_pd(t, V##_maskz_mov_pd((__mmask8)live, V##_mul_pd(ccel, rsq)));   /* +0.0 in the dead lanes, as for Ki */ \
        V##_storeu_pd(c8, V##_maskz_mov_pd((__mmask8)live, in)); \
        for (l = 0; l < N; l++) { vir += t[l]; cnt += c8[l]; } \
    } \
} while (0)
#define IBM__DEM_W512(x) (x)
#define IBM__DEM_W256(x) _mm512_castpd512_pd256(x)

/* The SSE2 kernel eight list entries at a time with AVX-512 (simd 3):
   the P lines transposed 8 x 8 (ibm__dem_t8x8), each lane the two-lane
   kernel's operations in its order (a shift where any lane has one, 0.0 in
   the others, as there), the pair forces transposed back to (fx, fy, fz,
   -K_ij) lines and, lane by lane in list order, added to i's sums and
   subtracted from F_j (F_j's fourth slot: + K_ij exactly, the BOUND sums);
   i's K and the virial's sums lane by lane too. So the same bits. A row's
   last entries beyond its end run as copies of its first, their lines
   zeroed before the transpose back: they add +0.0 to i's sums (which start
   at +0.0, so they are never -0.0, and s + 0.0 = s) and subtract +0.0 from
   the first entry's F_j (f - (+0.0) = f for every f, -0.0 included), so
   every lane runs the same instructions and the scatter has no branch
   (the branches on the dead lanes cost 10k 1.03x, 100k 1.05x). A chunk of
   four entries or fewer (a short row, or a row's tail: 38 % of the chunks
   in the LAMMPS scene, whose rows hold 1 to 13 entries) runs the same
   operations on 256-bit vectors (10k about 1.03x). */
__attribute__((target("avx512f,avx512vl"))) IBM__DEM_INLINE void ibm__dem_pairs8(ibm_dem *dem, ibm__dem_sums *s, const int CLAMP, const int VIR,
                                                                              const int EPS, const int BOUND)
{
    const ibm_real *P = dem->P, *G = dem->G;
    ibm_real *F = dem->F;
    const uint32_t *nb = dem->nb, *st = dem->nb_start;
    const __m512d kn = _mm512_set1_pd(dem->p.kn), gn = _mm512_set1_pd(dem->p.gamma_n), one = _mm512_set1_pd(1.0), zero = _mm512_setzero_pd();
    const __m512d mke = _mm512_set1_pd(-dem->p.k_eps), four = _mm512_set1_pd(4.0);
    const __m512d skin = _mm512_set1_pd(ibm__dem_bound_skin(dem)), keb = _mm512_set1_pd(dem->p.k_eps), twov = _mm512_set1_pd(2.0);
    const __m512i lo02 = _mm512_setr_epi64(0, 1, 8, 9, 2, 3, 10, 11), hi46 = _mm512_setr_epi64(4, 5, 12, 13, 6, 7, 14, 15);
    const __m256i jmask = _mm256_set1_epi32((int)IBM__DEM_JMASK), noshift = _mm256_set1_epi32((int)IBM__DEM_NOSHIFT);
    ibm_real shx[9], shy[9];
    size_t k, n = dem->n, zf = 0;
    const size_t pf_reach = IBM__DEM_PREFETCH_REACH(dem), zahead = dem->zahead;   /* in locals: the stores may alias dem */
    double vir = 0, cnt = 0;
    int bad = 0;
    ibm__dem_shifts(dem, shx, shy);
    /* lane l's line V (fx, fy, fz, -K_ij): added to i's sums and subtracted
       from F_j; a dead lane's V is +0.0 (zeroed before the transpose back) */
#define IBM__DEM_LANE8(l, V) do { \
        const __m256d vl = (V); \
        ibm_real *const Fl = (ibm_real *)(void *)((char *)F + 4 * (size_t)j8[l]); \
        acc = _mm256_add_pd(acc, vl); \
        _mm256_store_pd(Fl, _mm256_sub_pd(_mm256_load_pd(Fl), vl)); \
    } while (0)
    for (k = 0, zf = ibm__dem_zero_ahead(zahead, F, 0, n, 0, BOUND); k < n; k++, zf = ibm__dem_zero_ahead(zahead, F, k, n, zf, BOUND)) {
        IBM__DEM_PREFETCH_ROW(k);
        const ibm_real *Pi = P + 8 * k;
        const __m512d xi = _mm512_set1_pd(Pi[0]), yi = _mm512_set1_pd(Pi[1]), zi = _mm512_set1_pd(Pi[2]);
        const __m512d vxi = _mm512_set1_pd(Pi[4]), vyi = _mm512_set1_pd(Pi[5]), vzi = _mm512_set1_pd(Pi[6]);
        const __m512d ri = _mm512_set1_pd(Pi[3]), mi = _mm512_set1_pd(Pi[7]);
        const __m512d mei = _mm512_set1_pd(EPS ? G[4 * k] : 0);
        __m256d acc = _mm256_setzero_pd();   /* (fx_i, fy_i, fz_i, 0): the two-lane sums, component by component */
        uint32_t e, ee = st[k + 1];
        for (e = st[k]; e < ee; e += 8) {
            const unsigned live = ee - e >= 8 ? 0xFFu : (1u << (ee - e)) - 1;
            if (ee - e <= 4) {
                /* four entries or fewer (a row's tail, or a short row): the
                   same lanes' operations at half the width (256 bits) */
                const __m128i w4 = _mm_mask_loadu_epi32(_mm_set1_epi32((int)nb[e]), (__mmask8)live, nb + e);
                const __m128i jv4 = _mm_and_si128(w4, _mm256_castsi256_si128(jmask)), code4 = _mm_srli_epi32(w4, 28);
                const __m256d zero4 = _mm256_setzero_pd();
                uint32_t j8[4];   /* 8 j (j < 2^28): P_j's line at P + j8, F_j's at 4 j8 bytes from F */
                __m512d row0, row1, row2, row3;
                __m256d cj[8], delx, dely, delz, rsq, R, in, rr, vnnr, msum, inv, delta, ccel, fxx, fyy, fzz, mej = zero4, nkk = zero4;
                int l;
                _mm_storeu_si128((__m128i *)j8, _mm_slli_epi32(jv4, 3));
                row0 = _mm512_load_pd(P + j8[0]); row1 = _mm512_load_pd(P + j8[1]);
                row2 = _mm512_load_pd(P + j8[2]); row3 = _mm512_load_pd(P + j8[3]);
                {
                    /* cj[q] = (row0[q], row1[q], row2[q], row3[q]) */
                    const __m512d t0 = _mm512_unpacklo_pd(row0, row1), t1 = _mm512_unpackhi_pd(row0, row1);
                    const __m512d t2 = _mm512_unpacklo_pd(row2, row3), t3 = _mm512_unpackhi_pd(row2, row3);
                    const __m512d u02 = _mm512_permutex2var_pd(t0, lo02, t2), u46 = _mm512_permutex2var_pd(t0, hi46, t2);
                    const __m512d u13 = _mm512_permutex2var_pd(t1, lo02, t3), u57 = _mm512_permutex2var_pd(t1, hi46, t3);
                    cj[0] = _mm512_castpd512_pd256(u02); cj[2] = _mm512_extractf64x4_pd(u02, 1);
                    cj[4] = _mm512_castpd512_pd256(u46); cj[6] = _mm512_extractf64x4_pd(u46, 1);
                    cj[1] = _mm512_castpd512_pd256(u13); cj[3] = _mm512_extractf64x4_pd(u13, 1);
                    cj[5] = _mm512_castpd512_pd256(u57); cj[7] = _mm512_extractf64x4_pd(u57, 1);
                }
                if (EPS) mej = _mm256_i32gather_pd(G, _mm_slli_epi32(jv4, 2), 8);   /* G[4 j]: m_eps_j */
                delx = _mm256_sub_pd(_mm512_castpd512_pd256(xi), cj[0]);
                dely = _mm256_sub_pd(_mm512_castpd512_pd256(yi), cj[1]);
                delz = _mm256_sub_pd(_mm512_castpd512_pd256(zi), cj[2]);
                if (_mm_cmpneq_epi32_mask(code4, _mm256_castsi256_si128(noshift)) & live) {
                    delx = _mm256_add_pd(delx, _mm256_i32gather_pd(shx, code4, 8));
                    dely = _mm256_add_pd(dely, _mm256_i32gather_pd(shy, code4, 8));
                }
                IBM__DEM_PAIR_LANES(_mm256, IBM__DEM_W256, __m256d, 4);
                {
                    /* lane l's (fx, fy, fz, -K_ij), +0.0 in the dead lanes */
                    const __m256d mx = _mm256_maskz_mov_pd((__mmask8)live, fxx), my = _mm256_maskz_mov_pd((__mmask8)live, fyy);
                    const __m256d mz = _mm256_maskz_mov_pd((__mmask8)live, fzz), mk = _mm256_maskz_mov_pd((__mmask8)live, nkk);
                    const __m256d t0 = _mm256_unpacklo_pd(mx, my), t1 = _mm256_unpackhi_pd(mx, my);
                    const __m256d t2 = _mm256_unpacklo_pd(mz, mk), t3 = _mm256_unpackhi_pd(mz, mk);
                    IBM__DEM_LANE8(0, _mm256_permute2f128_pd(t0, t2, 0x20)); IBM__DEM_LANE8(1, _mm256_permute2f128_pd(t1, t3, 0x20));
                    IBM__DEM_LANE8(2, _mm256_permute2f128_pd(t0, t2, 0x31)); IBM__DEM_LANE8(3, _mm256_permute2f128_pd(t1, t3, 0x31));
                }
            } else {
                /* dead lanes: copies of the first entry */
                const __m256i w = _mm256_mask_loadu_epi32(_mm256_set1_epi32((int)nb[e]), (__mmask8)live, nb + e);
                const __m256i jv = _mm256_and_si256(w, jmask), code = _mm256_srli_epi32(w, 28);
                uint32_t j8[8];   /* 8 j, as above */
                __m512d row[8], cj[8], delx, dely, delz, rsq, R, in, rr, vnnr, msum, inv, delta, ccel, fxx, fyy, fzz, mej = zero, nkk = zero;
                int l;
                _mm256_storeu_si256((__m256i *)j8, _mm256_slli_epi32(jv, 3));
                row[0] = _mm512_load_pd(P + j8[0]); row[1] = _mm512_load_pd(P + j8[1]);
                row[2] = _mm512_load_pd(P + j8[2]); row[3] = _mm512_load_pd(P + j8[3]);
                row[4] = _mm512_load_pd(P + j8[4]); row[5] = _mm512_load_pd(P + j8[5]);
                row[6] = _mm512_load_pd(P + j8[6]); row[7] = _mm512_load_pd(P + j8[7]);
                ibm__dem_t8x8(row, cj);
                if (EPS) mej = _mm512_i32gather_pd(_mm256_slli_epi32(jv, 2), G, 8);   /* G[4 j]: m_eps_j */
                delx = _mm512_sub_pd(xi, cj[0]);
                dely = _mm512_sub_pd(yi, cj[1]);
                delz = _mm512_sub_pd(zi, cj[2]);
                if (_mm256_cmpneq_epi32_mask(code, noshift) & live) {
                    delx = _mm512_add_pd(delx, _mm512_i32gather_pd(code, shx, 8));
                    dely = _mm512_add_pd(dely, _mm512_i32gather_pd(code, shy, 8));
                }
                IBM__DEM_PAIR_LANES(_mm512, IBM__DEM_W512, __m512d, 8);
                {
                    /* lane l's (fx, fy, fz, -K_ij) (0 in the fourth without BOUND: F_j's stays as it is),
                       +0.0 in the dead lanes */
                    const __m512d mx = _mm512_maskz_mov_pd((__mmask8)live, fxx), my = _mm512_maskz_mov_pd((__mmask8)live, fyy);
                    const __m512d mz = _mm512_maskz_mov_pd((__mmask8)live, fzz), mk = _mm512_maskz_mov_pd((__mmask8)live, nkk);
                    const __m512d t0 = _mm512_unpacklo_pd(mx, my), t1 = _mm512_unpackhi_pd(mx, my);
                    const __m512d t2 = _mm512_unpacklo_pd(mz, mk), t3 = _mm512_unpackhi_pd(mz, mk);
                    const __m512d v02 = _mm512_permutex2var_pd(t0, lo02, t2), v46 = _mm512_permutex2var_pd(t0, hi46, t2);
                    const __m512d v13 = _mm512_permutex2var_pd(t1, lo02, t3), v57 = _mm512_permutex2var_pd(t1, hi46, t3);
                    /* (acc's fourth slot, -sum K_ij, is never stored) */
                    IBM__DEM_LANE8(0, _mm512_castpd512_pd256(v02)); IBM__DEM_LANE8(1, _mm512_castpd512_pd256(v13));
                    IBM__DEM_LANE8(2, _mm512_extractf64x4_pd(v02, 1)); IBM__DEM_LANE8(3, _mm512_extractf64x4_pd(v13, 1));
                    IBM__DEM_LANE8(4, _mm512_castpd512_pd256(v46)); IBM__DEM_LANE8(5, _mm512_castpd512_pd256(v57));
                    IBM__DEM_LANE8(6, _mm512_extractf64x4_pd(v46, 1)); IBM__DEM_LANE8(7, _mm512_extractf64x4_pd(v57, 1));
                }
            }
        }
        _mm256_mask_storeu_pd(F + 4 * k, 0x7, _mm256_add_pd(_mm256_load_pd(F + 4 * k), acc));
        /* K_i: the row's sum (acc's fourth slot holds its negation, in list
           order, as the two-lane kernel's Krow) added to what earlier rows gave */
        if (BOUND) F[4 * k + 3] -= _mm_cvtsd_f64(_mm_unpackhi_pd(_mm256_extractf128_pd(acc, 1), _mm256_extractf128_pd(acc, 1)));
    }
#undef IBM__DEM_LANE8
    if (VIR) s->contacts = (size_t)cnt;
    s->virial += vir;
    if (BOUND) s->bound_bad = bad;
}
#endif

/* The SSE2 kernel's variants (CLAMP, VIR, EPS; no HERTZ, no TANG) by flags:
   one switch for both encodings (inlined into the AVX-encoded copy below)
   and for the eight-lane kernel. */
#define IBM__DEM_SSE2_FLAGS (IBM__DEM_F_CLAMP | IBM__DEM_F_VIR | IBM__DEM_F_EPS | IBM__DEM_F_BOUND)
/* a switch over the variants, each case a call of the kernel K with constant flags */
#define IBM__DEM_VCASE(K, m) case m: K(dem, s, ((m) & IBM__DEM_F_CLAMP) != 0, ((m) & IBM__DEM_F_VIR) != 0, \
                                       ((m) & IBM__DEM_F_EPS) != 0, ((m) & IBM__DEM_F_BOUND) != 0); break;
#define IBM__DEM_VARIANTS(K) switch (flags & IBM__DEM_SSE2_FLAGS) { \
    IBM__DEM_VCASE(K, 0) IBM__DEM_VCASE(K, 2) IBM__DEM_VCASE(K, 8) IBM__DEM_VCASE(K, 10) \
    IBM__DEM_VCASE(K, 16) IBM__DEM_VCASE(K, 18) IBM__DEM_VCASE(K, 24) IBM__DEM_VCASE(K, 26) \
    IBM__DEM_VCASE(K, 32) IBM__DEM_VCASE(K, 34) IBM__DEM_VCASE(K, 40) IBM__DEM_VCASE(K, 42) \
    IBM__DEM_VCASE(K, 48) IBM__DEM_VCASE(K, 50) IBM__DEM_VCASE(K, 56) \
    default: K(dem, s, 1, 1, 1, 1); break; }
IBM__DEM_INLINE void ibm__dem_pairs_sse2_flags(ibm_dem *dem, ibm__dem_sums *s, int flags)
{
    /* constant flags in each case, so that each variant is a loop without the
       terms it does not need and without the flags' registers */
    IBM__DEM_VARIANTS(ibm__dem_pairs_sse2)
}

#ifdef IBM__DEM_HAVE_AVX
/* The same two-lane kernels compiled with the VEX (AVX) encoding: the
   three-operand forms drop the register copies that two-operand SSE2 needs
   (about one instruction in six of the loop). The operations are the same
   128-bit ones in the same order (no FMA, no wider vectors), so the bits
   are the same; chosen at run time (simd = 2) where the CPU has AVX. */
__attribute__((target("avx"))) static void ibm__dem_pairs_avx(ibm_dem *dem, ibm__dem_sums *s, int flags)
{
    ibm__dem_pairs_sse2_flags(dem, s, flags);
}
#endif
#ifdef IBM__DEM_HAVE_AVX512
__attribute__((target("avx512f,avx512vl"))) static void ibm__dem_pairs512(ibm_dem *dem, ibm__dem_sums *s, int flags)
{
    const int clamp = (flags & IBM__DEM_F_CLAMP) != 0, vir = (flags & IBM__DEM_F_VIR) != 0;
    /* the LAMMPS scene's variants by ifs: in the switch below they ran 1.08x
       slower (the same instructions, as far as we could see; gcc 12) */
    if ((flags & (IBM__DEM_F_EPS | IBM__DEM_F_BOUND)) == 0) {
        if (clamp && vir) ibm__dem_pairs8(dem, s, 1, 1, 0, 0);
        else if (clamp) ibm__dem_pairs8(dem, s, 1, 0, 0, 0);
        else if (vir) ibm__dem_pairs8(dem, s, 0, 1, 0, 0);
        else ibm__dem_pairs8(dem, s, 0, 0, 0, 0);
        return;
    }
    IBM__DEM_VARIANTS(ibm__dem_pairs8)   /* as for the two-lane kernel */
}
#endif
#undef IBM__DEM_VARIANTS
#undef IBM__DEM_VCASE
#endif

#define IBM__DEM_CASE(m) case m: ibm__dem_pairs(dem, s, (m) & 1, ((m) >> 1) & 1, ((m) >> 2) & 1, ((m) >> 3) & 1, ((m) >> 4) & 1, 0); break;
static void ibm__dem_pairs_dispatch(ibm_dem *dem, ibm__dem_sums *s, int flags)
{
#ifdef IBM__DEM_HAVE_SSE2
    if (dem->simd > 0 && (flags & ~IBM__DEM_SSE2_FLAGS) == 0) {
#ifdef IBM__DEM_HAVE_AVX512
        if (dem->simd > 2) { ibm__dem_pairs512(dem, s, flags); return; }
#endif
#ifdef IBM__DEM_HAVE_AVX
        if (dem->simd > 1) { ibm__dem_pairs_avx(dem, s, flags); return; }
#endif
        ibm__dem_pairs_sse2_flags(dem, s, flags);
        return;
    }
#endif
    switch (flags) {
    IBM__DEM_CASE(0) IBM__DEM_CASE(1) IBM__DEM_CASE(2) IBM__DEM_CASE(3) IBM__DEM_CASE(4) IBM__DEM_CASE(5)
    IBM__DEM_CASE(6) IBM__DEM_CASE(7) IBM__DEM_CASE(8) IBM__DEM_CASE(9) IBM__DEM_CASE(10) IBM__DEM_CASE(11)
    IBM__DEM_CASE(12) IBM__DEM_CASE(13) IBM__DEM_CASE(14) IBM__DEM_CASE(15) IBM__DEM_CASE(16) IBM__DEM_CASE(17)
    IBM__DEM_CASE(18) IBM__DEM_CASE(19) IBM__DEM_CASE(20) IBM__DEM_CASE(21) IBM__DEM_CASE(22) IBM__DEM_CASE(23)
    IBM__DEM_CASE(24) IBM__DEM_CASE(25) IBM__DEM_CASE(26) IBM__DEM_CASE(27) IBM__DEM_CASE(28) IBM__DEM_CASE(29)
    IBM__DEM_CASE(30) IBM__DEM_CASE(31)
    default: IBM_ASSERT(0); break;
    }
}
#undef IBM__DEM_CASE

/* One plane wall on one agent (P, F, G its packed lines): h is the distance
   of the centre from the plane, sgn the direction of the plane's normal (+1
   for the substratum, -1 for the top); h F goes to *vir. */
IBM__DEM_INLINE void ibm__dem_wall1(const ibm_dem *dem, const ibm_real *P, ibm_real *Fi, const ibm_real *G,
                                    ibm_real zw, ibm_real sgn, const int ADH, double *vir)
{
    const ibm_real kn = dem->p.kn, gn = dem->p.gamma_n, gt = dem->p.gamma_t, ke = dem->p.k_eps;
    const ibm_real h = sgn * (P[2] - zw), ri = P[3];
    if (h < ri) {
        const ibm_real m = P[7], vn = sgn * P[6], delta = ri - h;
        const ibm_real poly = dem->p.hertz ? sqrt(delta * ri) : 1;
        ibm_real F = (kn * delta - m * gn * vn) * poly;
        if (dem->p.wall_limit_damping && F < 0) F = 0;
        Fi[2] += sgn * F;
        if (gt > 0) { Fi[0] -= m * gt * poly * P[4]; Fi[1] -= m * gt * poly * P[5]; }
        *vir += h * F;
    } else if (ADH && h < 2 * ri && G[0] > 0) {
        const ibm_real F = -ke * G[0] * (h - ri);
        Fi[2] += sgn * F;
        *vir += h * F;
    }
}

/* Both walls on slot i, the substratum first: each agent's wall forces are
   its own and come after all its pair forces, so this per-agent form gives
   the bits of one pass per wall over all agents. */
IBM__DEM_INLINE void ibm__dem_walls1(const ibm_dem *dem, size_t i, double *vs, double *vt)
{
    const ibm_real *P = dem->P + 8 * i, *G = dem->G + 4 * i;
    ibm_real *Fi = dem->F + 4 * i;
    if (dem->substratum) {
        if (dem->p.wall_adhesion && dem->p.k_eps > 0) ibm__dem_wall1(dem, P, Fi, G, 0, 1, 1, vs);
        else ibm__dem_wall1(dem, P, Fi, G, 0, 1, 0, vs);
    }
    if (dem->top_wall > 0) ibm__dem_wall1(dem, P, Fi, G, dem->top_wall, -1, 0, vt);
}

/* The wall forces of all agents. The virial is a sum over agents, one per
   wall: with map = inv they run in pool order (the pool version's order). */
static void ibm__dem_walls(ibm_dem *dem, size_t n, ibm__dem_sums *s, const uint32_t *map)
{
    size_t t;
    double vs = 0, vt = 0;
    for (t = 0; t < n; t++) ibm__dem_walls1(dem, map ? map[t] : t, &vs, &vt);
    if (dem->substratum) s->virial += vs;
    if (dem->top_wall > 0) s->virial += vt;
    dem->walls_due = false;
}

/* The wall forces that an evaluation without virial left out, before
   anything but the fused kick (ibm__dem_advance) reads F. */
static void ibm__dem_walls_now(ibm_dem *dem, size_t n)
{
    if (dem->walls_due) {
        ibm__dem_sums s;
        s.virial = 0; s.contacts = 0;
        ibm__dem_walls(dem, n, &s, NULL);
    }
}

static void ibm__dem_od_bound(ibm_dem *dem);
static void ibm__dem_od_bound_fused(ibm_dem *dem);

/* All forces of the current positions and velocities. */
static void ibm__dem_eval(ibm_dem *dem, ibm_pool *pool, bool virial)
{
    ibm__dem_sums s;
    int flags = 0;
    size_t n = pool->count;
    IBM_ASSERT(dem->packed && dem->list_valid && dem->n == n);
    s.virial = 0; s.contacts = 0;   /* the kernels zero F (ibm__dem_zero_ahead) */
    if (dem->p.hertz) flags |= IBM__DEM_F_HERTZ;
    if (dem->p.limit_damping) flags |= IBM__DEM_F_CLAMP;
    if (dem->p.gamma_t > 0) flags |= IBM__DEM_F_TANG;
    if (dem->p.k_eps > 0) flags |= IBM__DEM_F_EPS;
    if (virial) flags |= IBM__DEM_F_VIR;
    /* od_adaptive: the step bound of this state, for the next step */
    if (ibm__dem_adaptive(dem) && ibm__dem_bound_fusable(dem)) dem->bound_due = true;
    if (dem->bound_due && ibm__dem_bound_fusable(dem)) flags |= IBM__DEM_F_BOUND;
    s.bound_bad = 0;
    ibm__dem_pairs_dispatch(dem, &s, flags);
    if (flags & IBM__DEM_F_BOUND) {
        /* the kernel summed K_i in F's fourth slot; a coincident pair: the separate pass */
        if (s.bound_bad) ibm__dem_od_bound(dem); else ibm__dem_od_bound_fused(dem);
        dem->bound_due = false;
    } else if (ibm__dem_adaptive(dem)) {
        ibm__dem_od_bound(dem);   /* no fused sums here (Hertz, tangential damping, simd 0) */
        dem->bound_due = false;
    }
    /* without the virial, the walls are left to the next step's kick pass,
       which reads the same z, v and F lines anyway (one pass less) */
    if (virial) ibm__dem_walls(dem, n, &s, dem->inv);
    else dem->walls_due = dem->substratum || dem->top_wall > 0;
    if (virial) { dem->virial = s.virial; dem->contacts = s.contacts; }
}

/* Two agents at one centre: their contact force has no direction, and
   every kernel computes it as 0 / 0 = NaN (the Hookean SSE2 kernel's step
   bound flags it as bound_bad). No kernel tests for it (it would cost
   every pair): an evaluation with the virial shows it for free, the NaN
   reaching the virial sum, and the pair is then looked for here (packed
   state, a fresh list in slots): the first such listed pair, as slots. */
static bool ibm__dem_find_coincident(const ibm_dem *dem, size_t *ka, size_t *kb)
{
    ibm_real shx[9], shy[9];
    size_t k;
    IBM_ASSERT(dem->packed && dem->nb_slot && dem->list_valid);
    ibm__dem_shifts(dem, shx, shy);
    for (k = 0; k < dem->n; k++) {
        const ibm_real *Pi = dem->P + 8 * k;
        uint32_t e;
        for (e = dem->nb_start[k]; e < dem->nb_start[k + 1]; e++) {
            /* the kernels' d^2, the same operations */
            const uint32_t w = dem->nb[e], j = w & IBM__DEM_JMASK, code = w >> 28;
            const ibm_real *Pj = dem->P + 8 * (size_t)j;
            ibm_real dx = Pi[0] - Pj[0], dy = Pi[1] - Pj[1], dz = Pi[2] - Pj[2];
            if (code != IBM__DEM_NOSHIFT) { dx += shx[code]; dy += shy[code]; }
            if (dx * dx + dy * dy + dz * dz == 0) { *ka = k; *kb = j; return true; }
        }
    }
    return false;
}

/* ibm__dem_find_coincident, and the pair it finds named by id at level,
   with what the caller does about it (consequence); whether there is one. */
static bool ibm__dem_report_coincident(ibm_dem *dem, const ibm_pool *pool, ibm_log_level level, const char *consequence)
{
    size_t ka, kb;
    const ibm_real *P;
    if (!ibm__dem_find_coincident(dem, &ka, &kb)) return false;
    P = dem->P + 8 * ka;
    ibm_log(&dem->log, level, "dem: agents %llu and %llu have the same centre (%g, %g, %g) m: the force between them has no "
            "direction; %s", (unsigned long long)pool->id[dem->pidx[ka]], (unsigned long long)pool->id[dem->pidx[kb]],
            P[0], P[1], P[2], consequence);
    return true;
}

/* The forces again without the pairs at one centre (the scalar kernel,
   whose other pairs' bits are those of every kernel), the walls and the
   virial; the step bound of the evaluation before stays. */
static void ibm__dem_eval_safe(ibm_dem *dem, size_t n)
{
    ibm__dem_sums s;
    s.virial = 0; s.contacts = 0; s.bound_bad = 0;
    ibm__dem_pairs(dem, &s, dem->p.hertz, dem->p.limit_damping, dem->p.gamma_t > 0, dem->p.k_eps > 0, 1, 1);
    ibm__dem_walls(dem, n, &s, dem->inv);
    dem->virial = s.virial;
    dem->contacts = s.contacts;
}

/* ---- 7. Integration, relaxation, the phase ----------------------------------- */

static void ibm__dem_remove(ibm_dem *dem, ibm_pool *pool, size_t i)
{
    size_t last = pool->count - 1;
    if (i != last) {
        dem->mt[i] = dem->mt[last]; dem->meps[i] = dem->meps[last];
        dem->dfac[i] = dem->dfac[last]; dem->ufac[i] = dem->ufac[last]; dem->hdm[i] = dem->hdm[last];
        dem->attached[i] = dem->attached[last]; dem->mark[i] = dem->mark[last]; dem->held[i] = dem->held[last];
        if (dem->anchors_on) { dem->xa[i] = dem->xa[last]; dem->ya[i] = dem->ya[last]; dem->za[i] = dem->za[last]; }
    }
    ibm_pool_remove(pool, i);
    dem->list_valid = false;
}

/* Agents whose centre is outside an open boundary: reported and removed. */
static size_t ibm__dem_leavers(ibm_dem *dem, ibm_pool *pool)
{
    size_t i, left = 0;
    bool ox = dem->bx == IBM_DEM_OPEN, oy = dem->by == IBM_DEM_OPEN;
    if (!ox && !oy) return 0;
    for (i = pool->count; i-- > 0;) {
        if ((ox && (pool->x[i] < 0 || pool->x[i] >= dem->lx)) || (oy && (pool->y[i] < 0 || pool->y[i] >= dem->ly))) {
            if (dem->on_leave) { ibm_agent a = ibm_pool_get(pool, i); dem->on_leave(dem->user, &a); }
            ibm__dem_remove(dem, pool, i);
            left++;
        }
    }
    return left;
}

static bool ibm__dem_moved(const ibm_dem *dem, const ibm_pool *pool)
{
    size_t i, n = pool->count;
    const ibm_real lim = 0.25 * dem->p.skin * dem->p.skin;
    if (!dem->list_valid || dem->n != n) return true;
    for (i = 0; i < n; i++) {
        ibm_real dx = pool->x[i] - dem->x0[i], dy = pool->y[i] - dem->y0[i], dz = pool->z[i] - dem->z0[i];
        if (dx * dx + dy * dy + dz * dz > lim) return true;
    }
    return false;
}

/* The nearest periodic image of a separation dx, for |dx| < 1.5 L: in
   ibm__dem_list_holds every mover is within L / 4 of [0, L) and every other
   agent within skin / 2 of its place in [0, L) at the build (the skin is
   below the cell, itself at most L / 3). */
IBM__DEM_INLINE ibm_real ibm__dem_nearest(ibm_real dx, ibm_real L)
{
    return dx > 0.5 * L ? dx - L : dx < -0.5 * L ? dx + L : dx;
}

/* Keeping the list past skin / 2 (keep_list; packed state, x0 in slots,
   the cells of the last build).
   The skin / 2 rule is a way to guarantee that no pair has closed by more
   than the skin since the build: a pair that was not listed (farther than
   its range + skin) is still out of range, and a listed pair's overlap is at
   most the skin deeper than at the build, which the step bound allows for.
   After a biological step a few agents (new daughters and EPS particles
   pushed out of their overlaps) cross skin / 2 while the rest have hardly
   moved, and each such crossing rebuilt everyone's list. This test asks for
   the guarantee itself: the list is kept if every pair that involves an
   agent beyond skin / 2 (a mover) and is within its range now has closed by
   at most the skin, |x_m - x_j| >= |x0_m - x0_j| - skin, and no mover has
   come nearer a wall by more than the skin (the walls' terms of the bound)
   or gone farther than L / 4 out of the periodic box (within it, the list's
   image codes still hold, the positions having moved continuously since
   the build; ibm__dem_end wraps the pool's).
   With od_adaptive the step bound is taken from each step's own links and
   walls, so only the list needs the guarantee: a mover's pair within range
   now must have been within range + skin at the build (listed), however far
   it has closed since, and the walls do not count. In a biofilm the pairs
   that close by more than the skin within a relaxation are almost all
   listed ones (a daughter pushed into its neighbours).
   The pairs of two other agents have closed by less than skin / 2 + skin / 2.
   So the forces, the links and the step bound are what a fresh list would
   give (not its bits: a build re-orders the list). It runs at every step
   while some agent is beyond skin / 2. The partners of a mover m that are
   not movers have moved less than skin / 2, so they sat within reach +
   skin / 2 (less than the cut) of m's place now at the build: they are in
   the cells of the last build around it (their slots, cell by cell, are
   still cell_start's). Movers among themselves: every pair. A build
   follows (false) when more than IBM__DEM_KEEP_MAX agents are movers. */
#define IBM__DEM_KEEP_MAX 1024
/* Whether the pair of slots m (a mover) and j is as the kept list needs it.
   listed_only (od_adaptive, whose step bound comes from each step's own
   links, walls included, not from the build's): only that a pair within
   range now was within range + skin at the build (so it is listed), however
   much it has closed since. */
IBM__DEM_INLINE bool ibm__dem_pair_holds(const ibm_dem *dem, size_t m, size_t j, ibm_real slack, bool listed_only)
{
    const ibm_real *Pm = dem->P + 8 * m, *Pj = dem->P + 8 * j;
    const ibm_real reach = dem->list_reach;
    const bool px = dem->bx == IBM_DEM_PERIODIC, py = dem->by == IBM_DEM_PERIODIC;
    ibm_real ax, ay, az = Pm[2] - Pj[2], bx, by, bz, rng, dn2, db2, c;
    if (!(fabs(az) < reach) || m == j) return true;
    ax = px ? ibm__dem_nearest(Pm[0] - Pj[0], dem->lx) : Pm[0] - Pj[0];
    if (!(fabs(ax) < reach)) return true;
    ay = py ? ibm__dem_nearest(Pm[1] - Pj[1], dem->ly) : Pm[1] - Pj[1];
    if (!(fabs(ay) < reach)) return true;
    /* the range of the build's test: 2 R with an EPS carrier, else R (1 + slack) */
    rng = (dem->G[4 * m] > 0 || dem->G[4 * j] > 0 ? 2 : 1 + dem->p.link_slack) * (Pm[3] + Pj[3]);
    dn2 = ax * ax + ay * ay + az * az;
    if (!(dn2 < rng * rng)) return true;
    bx = px ? ibm__dem_nearest(dem->x0[m] - dem->x0[j], dem->lx) : dem->x0[m] - dem->x0[j];
    by = py ? ibm__dem_nearest(dem->y0[m] - dem->y0[j], dem->ly) : dem->y0[m] - dem->y0[j];
    bz = dem->z0[m] - dem->z0[j];
    db2 = bx * bx + by * by + bz * bz;
    if (listed_only) return db2 < (rng + slack) * (rng + slack);   /* the build's test, d < range + skin (slack: its rounding) */
    if (!(db2 > slack * slack)) return true;   /* within the skin at the build: it cannot have closed by more */
    c = sqrt(db2) - slack;
    return !(c * c > dn2);
}

/* The cells [lo, hi] of the last build along one axis that hold every build
   position in [x - w, x + w] (clamped: the build puts agents beyond the grid
   into its edge cells; periodic: possibly beyond 0..n-1, wrapped by the
   caller, at most n of them). */
static void ibm__dem_cell_span(ibm_real x, ibm_real w, ibm_real o, ibm_real cw, int n, bool periodic, int *lo, int *hi)
{
    const double a = floor((x - w - o) / cw), b = floor((x + w - o) / cw);
    if (periodic) {
        *lo = (int)a; *hi = (int)b;
        if (*hi - *lo >= n) *hi = *lo + n - 1;   /* each column once */
        return;
    }
    *lo = !(a >= 0) ? 0 : a >= n ? n - 1 : (int)a;
    *hi = !(b >= 0) ? 0 : b >= n ? n - 1 : (int)b;
}

static bool ibm__dem_list_holds(const ibm_dem *dem)
{
    const size_t n = dem->n;
    const ibm_real *P = dem->P, *x0 = dem->x0, *y0 = dem->y0, *z0 = dem->z0;
    const ibm_real skin = dem->p.skin, half2 = 0.25 * skin * skin;
    /* a closure within 1e-9 skin of the limit counts as beyond it: the
       build's "d < range + skin" and this test round differently */
    const ibm_real slack = skin * (1 - 1e-9), w = dem->list_reach + 0.75 * skin;   /* + skin / 4: the binning rounds (x - o) / w otherwise */
    const bool px = dem->bx == IBM_DEM_PERIODIC, py = dem->by == IBM_DEM_PERIODIC, listed_only = ibm__dem_adaptive(dem);
    ibm_real wx, wy;
    uint32_t mv[IBM__DEM_KEEP_MAX];
    size_t j, k, nm = 0;
    for (k = 0; k < n; k++) {
        const ibm_real dx = P[8 * k] - x0[k], dy = P[8 * k + 1] - y0[k], dz = P[8 * k + 2] - z0[k];
        const ibm_real d2 = dx * dx + dy * dy + dz * dz;
        if (d2 <= half2) continue;
        if (!(d2 == d2) || nm == IBM__DEM_KEEP_MAX) return false;   /* NaN: the build reports it */
        if (!listed_only && dem->substratum && z0[k] - P[8 * k + 2] > slack) return false;
        if (!listed_only && dem->top_wall > 0 && P[8 * k + 2] - z0[k] > slack) return false;
        /* out of the periodic box: the list's image codes still hold (the
           positions move continuously since the build, and ibm__dem_end
           wraps the pool's), and so do ibm__dem_nearest's images while every
           mover is within L / 4 of the box (every other agent is within
           skin / 2 of its place in [0, L) at the build): farther, a build */
        if ((px && !(P[8 * k] >= -0.25 * dem->lx && P[8 * k] < 1.25 * dem->lx)) ||
            (py && !(P[8 * k + 1] >= -0.25 * dem->ly && P[8 * k + 1] < 1.25 * dem->ly))) return false;
        mv[nm++] = (uint32_t)k;
    }
    for (k = 0; k < nm; k++)
        for (j = k + 1; j < nm; j++)
            if (!ibm__dem_pair_holds(dem, mv[k], mv[j], slack, listed_only)) return false;
    ibm__dem_cell_widths(dem, &wx, &wy);
    for (k = 0; k < nm; k++) {
        const ibm_real *Pm = P + 8 * (size_t)mv[k];
        int xl, xh, yl, yh, zl, zh, cx, cy;
        ibm__dem_cell_span(Pm[0], w, dem->ox, wx, dem->ncx, px, &xl, &xh);
        ibm__dem_cell_span(Pm[1], w, dem->oy, wy, dem->ncy, py, &yl, &yh);
        ibm__dem_cell_span(Pm[2], w, dem->oz, dem->cell_size, dem->ncz, false, &zl, &zh);
        for (cy = yl; cy <= yh; cy++)
            for (cx = xl; cx <= xh; cx++) {
                /* z fastest: the column's cells zl..zh are one run of slots */
                const uint32_t col = (uint32_t)dem->ncz * ibm__dem_col(dem, (cx % dem->ncx + dem->ncx) % dem->ncx,
                                                                       (cy % dem->ncy + dem->ncy) % dem->ncy);
                const uint32_t s0 = dem->cell_start[col + (uint32_t)zl], s1 = dem->cell_start[col + (uint32_t)zh + 1];
                for (j = s0; j < s1; j++)
                    if (!ibm__dem_pair_holds(dem, mv[k], j, slack, listed_only)) return false;
            }
    }
    return true;
}

/* Whether the list of the last build still serves the packed state although
   some agent is beyond skin / 2 (keep_list and ibm__dem_list_holds). */
static bool ibm__dem_list_kept(const ibm_dem *dem, const ibm_pool *pool)
{
    return dem->p.keep_list && dem->list_valid && dem->nb_slot && dem->n == pool->count && ibm__dem_list_holds(dem);
}

/* Drag and viscous damping over half a step, exactly:
   v -> v_inf + (v - v_inf) e^(-c dt / 2m), v_inf = (6 pi mu r u(z) / c, 0, 0).
   P, F, G: one agent's packed lines. */
IBM__DEM_INLINE void ibm__dem_drag1(const ibm_dem *dem, ibm_real *P, const ibm_real *G)
{
    const ibm_real d = G[1], ux = G[2] * dem->p.shear_rate * (P[2] - dem->p.shear_z0);
    P[4] = ux + (P[4] - ux) * d;
    P[5] *= d;
    P[6] *= d;
}

/* v += dt/2 f/m, then the nve/limit cap |v| dt <= max_disp */
IBM__DEM_INLINE void ibm__dem_kick1(ibm_real *P, const ibm_real *F, const int CAP, ibm_real vmax)
{
    const ibm_real dtfm = F[3];
    P[4] += dtfm * F[0];
    P[5] += dtfm * F[1];
    P[6] += dtfm * F[2];
    if (CAP) {
        ibm_real v2 = P[4] * P[4] + P[5] * P[5] + P[6] * P[6];
        if (v2 > vmax * vmax) {
            ibm_real sc = vmax / sqrt(v2);
            P[4] *= sc; P[5] *= sc; P[6] *= sc;
        }
    }
}

#ifdef IBM__DEM_HAVE_AVX512
/* ---- Eight agents at a time (AVX-512, simd 3) -------------------------------
   The integrators' passes read and write each agent's own lines only, so
   eight agents go at once: their P lines (one 64-byte line each) transposed
   8 x 8 into x, y, z, r, vx, vy, vz, m (and back), their F or G lines
   4 x 8. Each lane does the scalar pass's operations in its order (no FMA),
   so the same bits; the last n % 8 agents take the scalar pass. */

/* The four quantities of eight 4-real lines (F or G) from L: out[c][l] = L[4 l + c] */
__attribute__((target("avx512f"))) IBM__DEM_INLINE void ibm__dem_t4x8(const ibm_real *L, __m512d out[4])
{
    const __m512d f01 = _mm512_loadu_pd(L), f23 = _mm512_loadu_pd(L + 8), f45 = _mm512_loadu_pd(L + 16), f67 = _mm512_loadu_pd(L + 24);
    const __m512d a = _mm512_unpacklo_pd(f01, f23), b = _mm512_unpackhi_pd(f01, f23);
    const __m512d c = _mm512_unpacklo_pd(f45, f67), d = _mm512_unpackhi_pd(f45, f67);
    const __m512i lo = _mm512_setr_epi64(0, 4, 1, 5, 8, 12, 9, 13), hi = _mm512_setr_epi64(2, 6, 3, 7, 10, 14, 11, 15);
    out[0] = _mm512_permutex2var_pd(a, lo, c);
    out[1] = _mm512_permutex2var_pd(b, lo, d);
    out[2] = _mm512_permutex2var_pd(a, hi, c);
    out[3] = _mm512_permutex2var_pd(b, hi, d);
}

/* L[4 l + 2] = fz[l] for the eight lines at L (the walls' part of F) */
__attribute__((target("avx512f"))) IBM__DEM_INLINE void ibm__dem_put_z8(ibm_real *L, __m512d fz)
{
    int k;
    for (k = 0; k < 4; k++) {
        /* lanes 2 and 6 of line pair k take fz[2k], fz[2k+1] */
        const __m512i idx = _mm512_add_epi64(_mm512_set1_epi64(2 * k), _mm512_setr_epi64(0, 0, 0, 0, 1, 1, 1, 1));
        _mm512_mask_storeu_pd(L + 8 * k, 0x44, _mm512_permutexvar_pd(idx, fz));
    }
}

/* ibm__dem_walls8's parameters, read once a pass (the pass's stores, by
   intrinsics, may alias anything, so read from dem they were reloaded for
   every eight agents) */
typedef struct ibm__dem_walls8_par { ibm_real kn, gamma_n, k_eps, top_wall; bool clamp, substratum, top, adhesion; } ibm__dem_walls8_par;
static ibm__dem_walls8_par ibm__dem_walls8_params(const ibm_dem *dem)
{
    ibm__dem_walls8_par w;
    w.kn = dem->p.kn; w.gamma_n = dem->p.gamma_n; w.k_eps = dem->p.k_eps; w.top_wall = dem->top_wall;
    w.clamp = dem->p.wall_limit_damping; w.substratum = dem->substratum; w.top = dem->top_wall > 0;
    w.adhesion = dem->p.wall_adhesion && dem->p.k_eps > 0;
    return w;
}

/* ibm__dem_walls1 on eight agents (the substratum, then the top wall):
   without Hertz or tangential damping (ibm__dem_vec_walls), with the
   substratum's adhesion where ADH; fz takes the walls' forces, and the
   lanes any wall touches are returned. */
__attribute__((target("avx512f"))) IBM__DEM_INLINE __mmask8 ibm__dem_walls8(const ibm__dem_walls8_par *wp, const __m512d *c, __m512d *fz, __m512d meps)
{
    const __m512d kn = _mm512_set1_pd(wp->kn), gn = _mm512_set1_pd(wp->gamma_n), zero = _mm512_setzero_pd();
    const bool clamp = wp->clamp;
    __mmask8 any = 0;
    int w;
    for (w = 0; w < 2; w++) {
        const ibm_real zwall = w == 0 ? 0 : wp->top_wall, sg = w == 0 ? 1 : -1;
        const __m512d zw = _mm512_set1_pd(zwall), sgn = _mm512_set1_pd(sg);
        __m512d h, F;
        __mmask8 in;
        if (w == 0 ? !wp->substratum : !wp->top) continue;
        /* ibm__dem_wall1: h = sgn (z - zw); in contact if h < r: F = kn delta - m gamma_n vn */
        h = _mm512_mul_pd(sgn, _mm512_sub_pd(c[2], zw));
        in = _mm512_cmp_pd_mask(h, c[3], _CMP_LT_OQ);
        F = _mm512_sub_pd(_mm512_mul_pd(kn, _mm512_sub_pd(c[3], h)), _mm512_mul_pd(_mm512_mul_pd(c[7], gn), _mm512_mul_pd(sgn, c[6])));
        if (clamp) F = _mm512_mask_mov_pd(F, _mm512_cmp_pd_mask(F, zero, _CMP_LT_OQ), zero);
        if (w == 0 && wp->adhesion) {
            /* else if h < 2 r and m_eps > 0: F = -k_eps m_eps (h - r) */
            const __mmask8 adh = _mm512_kandn(in, _mm512_cmp_pd_mask(h, _mm512_add_pd(c[3], c[3]), _CMP_LT_OQ) &
                                                  _mm512_cmp_pd_mask(meps, zero, _CMP_GT_OQ));
            const __m512d Fa = _mm512_mul_pd(_mm512_mul_pd(_mm512_set1_pd(-wp->k_eps), meps), _mm512_sub_pd(h, c[3]));
            F = _mm512_mask_mov_pd(F, adh, Fa);
            in |= adh;
        }
        *fz = _mm512_mask_add_pd(*fz, in, *fz, _mm512_mul_pd(sgn, F));
        any |= in;
    }
    return any;
}
#endif

/* The eight-agent Verlet pass's software prefetch, in blocks of eight
   agents ahead: at 1M agents (beyond the caches) its five streams (P, F,
   x0, y0, z0) ran 35.2-35.4 -> 32.4-32.7 ns per particle-step with 8
   (4 and 16 about the same); a hint only, the same bits. */
#define IBM__DEM_ADV_AHEAD 8

#ifdef IBM__DEM_HAVE_AVX512
/* Whether the eight-agent pass applies: the walls without Hertz or
   tangential damping (the rest is the same in every scene). */
static bool ibm__dem_vec_walls(const ibm_dem *dem)
{
    return dem->simd > 2 && !dem->p.hertz && !(dem->p.gamma_t > 0);
}

/* ibm__dem_advance_k without drag or the cap, agents 0..n8-1 (n8 a
   multiple of 8), eight at a time: whether one moved beyond skin / 2. */
__attribute__((target("avx512f"))) static bool ibm__dem_advance8(ibm_dem *dem, size_t n8, const int PEND, const int WALLS)
{
    const __m512d dt = _mm512_set1_pd(dem->p.dt), lim = _mm512_set1_pd(0.25 * dem->p.skin * dem->p.skin);
    /* the arrays and the walls' parameters in locals: the stores below (by
       intrinsics, which may alias anything) would otherwise reload them
       from dem for every eight agents */
    ibm_real *const P0 = dem->P, *const F0 = dem->F;
    const ibm_real *const G0 = dem->G, *const x0 = dem->x0, *const y0 = dem->y0, *const z0 = dem->z0;
    const ibm__dem_walls8_par wp = ibm__dem_walls8_params(dem);
    __mmask8 moved = 0;
    size_t i;
    for (i = 0; i < n8; i += 8) {
        ibm_real *P = P0 + 8 * i;
        ibm_real *F = F0 + 4 * i;
        __m512d row[8], c[8], f[4], g[4], dx, dy, dz;
        if (i + 8 * IBM__DEM_ADV_AHEAD < n8) {
            /* the streams' lines IBM__DEM_ADV_AHEAD blocks ahead */
            const size_t a = i + 8 * IBM__DEM_ADV_AHEAD;
            int q;
            for (q = 0; q < 8; q++) __builtin_prefetch(P0 + 8 * (a + (size_t)q), 1, 3);
            __builtin_prefetch(F0 + 4 * a, 1, 3); __builtin_prefetch(F0 + 4 * a + 8, 1, 3);
            __builtin_prefetch(F0 + 4 * a + 16, 1, 3); __builtin_prefetch(F0 + 4 * a + 24, 1, 3);
            __builtin_prefetch(x0 + a, 0, 3); __builtin_prefetch(y0 + a, 0, 3); __builtin_prefetch(z0 + a, 0, 3);
        }
        row[0] = _mm512_load_pd(P); row[1] = _mm512_load_pd(P + 8); row[2] = _mm512_load_pd(P + 16); row[3] = _mm512_load_pd(P + 24);
        row[4] = _mm512_load_pd(P + 32); row[5] = _mm512_load_pd(P + 40); row[6] = _mm512_load_pd(P + 48); row[7] = _mm512_load_pd(P + 56);
        ibm__dem_t8x8(row, c);
        ibm__dem_t4x8(F, f);
        if (PEND) {
            if (WALLS) {
                if (wp.adhesion) ibm__dem_t4x8(G0 + 4 * i, g); else g[0] = _mm512_setzero_pd();
                if (ibm__dem_walls8(&wp, c, &f[2], g[0])) ibm__dem_put_z8(F, f[2]);
            }
            /* ibm__dem_kick1: v += dt/2 f/m (F[3] holds dt / 2m) */
            c[4] = _mm512_add_pd(c[4], _mm512_mul_pd(f[3], f[0]));
            c[5] = _mm512_add_pd(c[5], _mm512_mul_pd(f[3], f[1]));
            c[6] = _mm512_add_pd(c[6], _mm512_mul_pd(f[3], f[2]));
        }
        c[4] = _mm512_add_pd(c[4], _mm512_mul_pd(f[3], f[0]));
        c[5] = _mm512_add_pd(c[5], _mm512_mul_pd(f[3], f[1]));
        c[6] = _mm512_add_pd(c[6], _mm512_mul_pd(f[3], f[2]));
        c[0] = _mm512_add_pd(c[0], _mm512_mul_pd(dt, c[4]));
        c[1] = _mm512_add_pd(c[1], _mm512_mul_pd(dt, c[5]));
        c[2] = _mm512_add_pd(c[2], _mm512_mul_pd(dt, c[6]));
        dx = _mm512_sub_pd(c[0], _mm512_loadu_pd(x0 + i));
        dy = _mm512_sub_pd(c[1], _mm512_loadu_pd(y0 + i));
        dz = _mm512_sub_pd(c[2], _mm512_loadu_pd(z0 + i));
        /* !(d^2 <= lim): NaN counts as moved */
        moved |= _mm512_cmp_pd_mask(_mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy)), _mm512_mul_pd(dz, dz)), lim, _CMP_NLE_UQ);
        ibm__dem_t8x8(c, row);
        _mm512_store_pd(P, row[0]); _mm512_store_pd(P + 8, row[1]); _mm512_store_pd(P + 16, row[2]); _mm512_store_pd(P + 24, row[3]);
        _mm512_store_pd(P + 32, row[4]); _mm512_store_pd(P + 40, row[5]); _mm512_store_pd(P + 48, row[6]); _mm512_store_pd(P + 56, row[7]);
    }
    return moved != 0;
}
#endif

/* One pass over the agents: the second half kick of the previous step
   (PEND), then the first half of this one and the drift, and whether some
   agent moved more than skin / 2 since the last build. The second half kick
   of step n and the first of step n+1 use the same forces, so fusing them
   gives the same bits as two passes and reads the arrays once. */
IBM__DEM_INLINE bool ibm__dem_advance_k(ibm_dem *dem, size_t n, const int PEND, const int DRAG, const int CAP, const int WALLS)
{
    size_t i = 0;
    const ibm_real dt = dem->p.dt, vmax = dem->p.max_disp / dem->p.dt, lim = 0.25 * dem->p.skin * dem->p.skin;
    const ibm_real *x0 = dem->x0, *y0 = dem->y0, *z0 = dem->z0;
    int moved = 0;
    IBM_ASSERT(dem->packed);
#ifdef IBM__DEM_HAVE_AVX512
    if (!DRAG && !CAP && ibm__dem_vec_walls(dem)) {
        i = n - n % 8;
        moved = ibm__dem_advance8(dem, i, PEND, WALLS);
    }
#endif
    for (; i < n; i++) {
        ibm_real *P = dem->P + 8 * i;
        const ibm_real *F = dem->F + 4 * i, *G = dem->G + 4 * i;
        ibm_real dx, dy, dz;
        if (PEND) {
            if (WALLS) { double vs = 0, vt = 0; ibm__dem_walls1(dem, i, &vs, &vt); }   /* walls due from the last eval */
            ibm__dem_kick1(P, F, CAP, vmax);
            if (DRAG) ibm__dem_drag1(dem, P, G);
        }
        if (DRAG) ibm__dem_drag1(dem, P, G);
        ibm__dem_kick1(P, F, CAP, vmax);
        P[0] += dt * P[4];
        P[1] += dt * P[5];
        P[2] += dt * P[6];
        dx = P[0] - x0[i]; dy = P[1] - y0[i]; dz = P[2] - z0[i];
        moved |= !(dx * dx + dy * dy + dz * dz <= lim);   /* NaN counts as moved: the build reports it */
    }
    return moved != 0;
}

/* The rest of the step bound, from the pair sums K_i in the packed F's
   fourth slot (left there by the pass below or the BOUND kernel): the walls'
   terms, and the step. */
IBM__DEM_INLINE void ibm__dem_od_bound_finish(ibm_dem *dem)
{
    ibm_real *K = dem->F + 3;
    const size_t n = dem->n;
    const ibm_real *P = dem->P, *G = dem->G;
    const ibm_real kn = dem->p.kn, ke = dem->p.k_eps, skin = ibm__dem_bound_skin(dem);
    const bool hertz = dem->p.hertz;
    const bool adh = dem->substratum && dem->p.wall_adhesion && ke > 0;
    double worst = 0, kmax = 0;
    size_t k;
    for (k = 0; k < n; k++) {
        const ibm_real *Pk = P + 8 * k;
        const ibm_real r = Pk[3];
        if (dem->substratum) {
            const ibm_real dplus = r - Pk[2] + skin;
            if (dplus > 0) K[4 * k] += hertz ? 1.5 * kn * sqrt(dplus * r) : kn;
            if (adh && Pk[2] < 2 * r + skin) K[4 * k] += ke * G[4 * k];
        }
        if (dem->top_wall > 0) {
            const ibm_real dplus = r - (dem->top_wall - Pk[2]) + skin;
            if (dplus > 0) K[4 * k] += hertz ? 1.5 * kn * sqrt(dplus * r) : kn;
        }
        /* G[1] is the mobility 1 / zeta (overdamped) */
        if (K[4 * k] * G[4 * k + 1] > worst) worst = K[4 * k] * G[4 * k + 1];
        if (dem->descent_on) dem->hstep[k] = K[4 * k] > 0 ? dem->p.od_safety / K[4 * k] : 0;   /* no link: no force, no step */
        if (K[4 * k] > kmax) kmax = K[4 * k];
    }
    dem->k_bound = kmax;   /* FIRE's step (equal fictitious masses) */
    if (!dem->p.overdamped) return;
    dem->dt_bound = worst > 0 ? 1.0 / worst : 0.0;
    dem->dt_step = worst > 0 && dem->p.od_safety / worst < dem->p.dt ? dem->p.od_safety / worst : dem->p.dt;
    if (dem->p.od_fixed_step) dem->dt_step = dem->p.dt;   /* the cap, not the bound, keeps each step bounded */
}

/* ---- Overdamped (first-order) dynamics --------------------------------------
   With Stokes drag the velocity of a cell relaxes to its terminal value in
   tau = m / (6 pi mu r), about 8 ns for the paper's cells, far below every
   other time scale (contacts relax in zeta / kn, about 0.1 ms). Dropping
   the inertia of Eq. 3 leaves
       zeta_i dx_i/dt = F_i + 6 pi mu r_i u(z_i),   zeta_i = 6 pi mu r_i + viscous,
   integrated by explicit Euler: x += dt (u_i + F_i / zeta_i) (u weighted as
   in the drag). The velocity slots hold u_i + F_i / zeta_i (the dashpots and
   the output read them).
   Step size: Euler is stable when dt lambda_max < 2 for the Jacobian
   -M H (M = diag(1/zeta), H the stiffness). By Gershgorin on its 3 x 3
   blocks, lambda_max <= max_i 2 K_i / zeta_i with K_i the sum of the block
   norms of the links of i, so dt = od_safety / max_i (K_i / zeta_i) gives
   dt lambda_max <= 2 od_safety. At a list build every pair that can touch
   before the next build is in the list (each agent moves less than
   skin / 2), and its overlap can grow by at most the skin, so K_i bounds
   the stiffness until the next build. A link's block is a nn^T + b (I -
   nn^T), normal stiffness a and transverse b = F / d (negative for a
   compressed contact), and its norm is max(|a|, |b|):
       contact: kn max(1, delta+ / d)
       Hertz:   kn sqrt(delta+ R_eff) max(3/2, delta+ / d)
       EPS bond (Eq. 5): k_eps (m_eps_i + m_eps_j)   (b = k (d - d0) / d < k / 2
                                                       below the break at 2 d0)
       a pair that can be either: the larger of the two
       walls:   kn (Hertz: 3/2 kn sqrt(delta+ r)), adhesion k_eps m_eps_i
   with delta+ = R - d + skin. Until session 20 each link's term was the sum
   of its normal and transverse bounds, kn (1 + delta+ / d), plus 2 k_eps
   (m_eps_i + m_eps_j) where a bond could form: valid, but in Fig. 4(b)'s
   film 5-23 % above the norm for the agent that sets the step
   (docs/dem.md). The step is min(dt, that): dt is the cap.
   Compiled twice, as the list build is (ibm__dem_od_bound below). Where the
   evaluation after a build runs the SSE2 kernel, that kernel sums the pair
   terms instead (its BOUND variant: the same operations on the same d, R,
   in the same order) and this pass is not run: one pass over the list per
   build less. Either way K_i ends in the packed F's fourth slot. */
IBM__DEM_INLINE void ibm__dem_od_bound_body(ibm_dem *dem)
{
    const size_t n = dem->n;
    const ibm_real *P = dem->P, *G = dem->G;
    const ibm_real kn = dem->p.kn, ke = dem->p.k_eps, skin = ibm__dem_bound_skin(dem);
    const bool hertz = dem->p.hertz;
    ibm_real *K = dem->F + 3, shx[9], shy[9];   /* K_i in F's fourth slot, as the fused kernel leaves it */
    size_t k;
    IBM_ASSERT(dem->packed && dem->nb_slot && dem->list_valid);
    ibm__dem_shifts(dem, shx, shy);
    for (k = 0; k < n; k++) K[4 * (size_t)k] = 0;
    for (k = 0; k < n; k++) {
        const ibm_real *Pi = P + 8 * k;
        uint32_t e = dem->nb_start[k];
        ibm_real Krow = 0;   /* the row's K_ij in list order */
#if defined(__SSE2__) || defined(_M_X64)
        if (!hertz) {
            /* Hookean: two entries at a time, each lane the operations of the
               scalar loop below in the same order (the shift added to every
               entry: + 0 changes no d), the sums in the list's order: the
               same bits. A coincident pair (d = 0) goes to the scalar loop. */
            const __m128d XI = _mm_set1_pd(Pi[0]), YI = _mm_set1_pd(Pi[1]), ZI = _mm_set1_pd(Pi[2]), RI = _mm_set1_pd(Pi[3]);
            const __m128d KN = _mm_set1_pd(kn), ONE = _mm_set1_pd(1.0), SKIN = _mm_set1_pd(skin), ZERO = _mm_setzero_pd();
            const __m128d KE = _mm_set1_pd(ke), GI = _mm_set1_pd(G[4 * k]), TWO = _mm_set1_pd(2.0);
            for (; e + 1 < dem->nb_start[k + 1]; e += 2) {
                const uint32_t w0 = dem->nb[e], w1 = dem->nb[e + 1];
                const uint32_t j0 = w0 & IBM__DEM_JMASK, j1 = w1 & IBM__DEM_JMASK;
                const ibm_real *P0 = P + 8 * (size_t)j0, *P1 = P + 8 * (size_t)j1;
                const __m128d dx = _mm_add_pd(_mm_sub_pd(XI, _mm_set_pd(P1[0], P0[0])), _mm_set_pd(shx[w1 >> 28], shx[w0 >> 28]));
                const __m128d dy = _mm_add_pd(_mm_sub_pd(YI, _mm_set_pd(P1[1], P0[1])), _mm_set_pd(shy[w1 >> 28], shy[w0 >> 28]));
                const __m128d dz = _mm_sub_pd(ZI, _mm_set_pd(P1[2], P0[2]));
                const __m128d d = _mm_sqrt_pd(_mm_add_pd(_mm_add_pd(_mm_mul_pd(dx, dx), _mm_mul_pd(dy, dy)), _mm_mul_pd(dz, dz)));
                const __m128d R = _mm_add_pd(RI, _mm_set_pd(P1[3], P0[3]));
                const __m128d dplus = _mm_add_pd(_mm_sub_pd(R, d), SKIN);
                __m128d kij = _mm_mul_pd(_mm_mul_pd(KN, _mm_max_pd(ONE, _mm_div_pd(dplus, d))), _mm_and_pd(_mm_cmplt_pd(ZERO, dplus), ONE));
                double kk[2];
                if (_mm_movemask_pd(_mm_cmpeq_pd(d, ZERO))) break;
                if (ke > 0) {
                    const __m128d gsum = _mm_add_pd(GI, _mm_set_pd(G[4 * (size_t)j1], G[4 * (size_t)j0]));
                    const __m128d in = _mm_and_pd(_mm_cmplt_pd(d, _mm_add_pd(_mm_mul_pd(TWO, R), SKIN)), ONE);
                    kij = _mm_max_pd(kij, _mm_mul_pd(_mm_mul_pd(KE, gsum), in));
                }
                _mm_storeu_pd(kk, kij);
                Krow += kk[0]; K[4 * (size_t)j0] += kk[0];
                Krow += kk[1]; K[4 * (size_t)j1] += kk[1];
            }
        }
#endif
        for (; e < dem->nb_start[k + 1]; e++) {
            const uint32_t w = dem->nb[e], j = w & IBM__DEM_JMASK, code = w >> 28;
            const ibm_real *Pj = P + 8 * (size_t)j;
            ibm_real dx = Pi[0] - Pj[0], dy = Pi[1] - Pj[1], dz = Pi[2] - Pj[2], d, R, dplus, kij = 0;
            if (code != IBM__DEM_NOSHIFT) { dx += shx[code]; dy += shy[code]; }
            d = sqrt(dx * dx + dy * dy + dz * dz);
            R = Pi[3] + Pj[3];
            dplus = R - d + skin;
            if (!hertz && d > 0) {
                /* branch-free (whether a listed pair can touch is unpredictable): the
                   mask multiplies kn max(1, delta+ / d) by 1 or 0, the same bits as adding it or not */
                const ibm_real q = dplus / d;
                kij = kn * (q > 1 ? q : 1) * ibm__dem_lt(0, dplus);
            } else if (dplus > 0 && d > 0) {
                const ibm_real reff = Pi[3] * Pj[3] / R;
                kij = kn * sqrt(dplus * reff) * (dplus / d > 1.5 ? dplus / d : 1.5);
            } else if (dplus > 0) {
                kij = kn * 1e300;   /* coincident centres: no finite bound (the step falls to 0 below) */
            }
            if (ke > 0) {
                const ibm_real kb = ke * (G[4 * k] + G[4 * (size_t)j]) * ibm__dem_lt(d, 2 * R + skin);
                if (kb > kij) kij = kb;   /* a pair is a contact or a bond, not both: the larger stiffness */
            }
            Krow += kij;
            K[4 * (size_t)j] += kij;
        }
        K[4 * (size_t)k] += Krow;   /* the row's own terms at its end, as the kernels add them */
    }
    ibm__dem_od_bound_finish(dem);
}

static void ibm__dem_od_bound_plain(ibm_dem *dem) { ibm__dem_od_bound_body(dem); }
#ifdef IBM__DEM_HAVE_AVX
__attribute__((target("avx"))) static void ibm__dem_od_bound_avx(ibm_dem *dem) { ibm__dem_od_bound_body(dem); }
#endif
static void ibm__dem_od_bound(ibm_dem *dem)
{
#ifdef IBM__DEM_HAVE_AVX
    if (dem->simd > 1) { ibm__dem_od_bound_avx(dem); return; }
#endif
    ibm__dem_od_bound_plain(dem);
}

/* The step bound from the sums K_i that the BOUND kernel left in F's fourth slot. */
static void ibm__dem_od_bound_fused(ibm_dem *dem) { ibm__dem_od_bound_finish(dem); }

/* A build's step bound that no evaluation has computed yet (a build without
   one after it: the clusters' fresh list), before anything reads it. */
static void ibm__dem_bound_now(ibm_dem *dem)
{
    if (dem->bound_due) { ibm__dem_od_bound(dem); dem->bound_due = false; }
}

/* f = u weight x u(z) + F / zeta: the overdamped velocity of one agent at P */
IBM__DEM_INLINE void ibm__dem_od_rate(const ibm_dem *dem, const ibm_real *P, const ibm_real *F, const ibm_real *G, ibm_real f[3])
{
    const ibm_real mob = G[1], ux = G[2] * dem->p.shear_rate * (P[2] - dem->p.shear_z0);
    f[0] = ux + mob * F[0];
    f[1] = mob * F[1];
    f[2] = mob * F[2];
}

/* v = f, cut to vmax with CAP */
IBM__DEM_INLINE void ibm__dem_od_velocity(const ibm_dem *dem, ibm_real *P, const ibm_real *F, const ibm_real *G,
                                          const int CAP, ibm_real vmax)
{
    ibm__dem_od_rate(dem, P, F, G, P + 4);
    if (CAP) {
        ibm_real v2 = P[4] * P[4] + P[5] * P[5] + P[6] * P[6];
        if (v2 > vmax * vmax) {
            ibm_real sc = vmax / sqrt(v2);
            P[4] *= sc; P[5] *= sc; P[6] *= sc;
        }
    }
}

/* One overdamped Euler step over the agents (the walls first if the last
   evaluation left them), and whether some agent moved more than skin / 2.
   RKC: one stage of a first-order Runge-Kutta-Chebyshev step (RELAXATION)
   instead,
       v_j = a_j v_(j-1) + m_j (u + F / zeta) at Y_(j-1),   Y_j = Y_(j-1) + dt_e v_j,
   the velocity slots holding v_(j-1) from the stage before (a_1 = 0: the
   first stage reads none), dt_e the Euler step frozen at the step's first
   stage (no cap: ibm_dem_check_params refuses one). */
IBM__DEM_INLINE bool ibm__dem_advance_od_k(ibm_dem *dem, size_t n, const int CAP, const int WALLS, const int HELD, const int DESC,
                                           const int RKC)
{
    size_t i;
    const ibm_real dt = RKC ? dem->rkc_dt : dem->dt_step, vmax = dem->p.max_disp / dem->dt_step, lim = 0.25 * dem->p.skin * dem->p.skin;
    const ibm_real a = dem->rkc_a, m = dem->rkc_m;
    const ibm_real *x0 = dem->x0, *y0 = dem->y0, *z0 = dem->z0, *hstep = dem->hstep;
    int moved = 0;
    IBM_ASSERT(dem->packed);
    for (i = 0; i < n; i++) {
        ibm_real *P = dem->P + 8 * i;
        const ibm_real *F = dem->F + 4 * i, *G = dem->G + 4 * i;
        ibm_real dx, dy, dz;
        if (WALLS) { double vs = 0, vt = 0; ibm__dem_walls1(dem, i, &vs, &vt); }
        if (HELD && G[3] != 0) { P[4] = 0; P[5] = 0; P[6] = 0; continue; }   /* the bed: held in place */
        if (DESC) {
            /* preconditioned steepest descent: the step od_safety / K_i along F_i;
               the velocity slots hold the step's displacement (ibm__dem_undo
               reads it; the call's end sets u + F / zeta) */
            const ibm_real h = hstep[i];
            P[4] = h * F[0]; P[5] = h * F[1]; P[6] = h * F[2];
            if (CAP) {
                ibm_real d2 = P[4] * P[4] + P[5] * P[5] + P[6] * P[6];
                if (d2 > dem->p.max_disp * dem->p.max_disp) {
                    ibm_real sc = dem->p.max_disp / sqrt(d2);
                    P[4] *= sc; P[5] *= sc; P[6] *= sc;
                }
            }
            P[0] += P[4];
            P[1] += P[5];
            P[2] += P[6];
        } else {
            if (RKC) {
                ibm_real f[3];
                ibm__dem_od_rate(dem, P, F, G, f);
                P[4] = a * P[4] + m * f[0];
                P[5] = a * P[5] + m * f[1];
                P[6] = a * P[6] + m * f[2];
            } else {
                ibm__dem_od_velocity(dem, P, F, G, CAP, vmax);
            }
            P[0] += dt * P[4];
            P[1] += dt * P[5];
            P[2] += dt * P[6];
        }
        dx = P[0] - x0[i]; dy = P[1] - y0[i]; dz = P[2] - z0[i];
        moved |= !(dx * dx + dy * dy + dz * dz <= lim);
    }
    return moved != 0;
}

static bool ibm__dem_advance(ibm_dem *dem, ibm_pool *pool, bool pending)
{
    const int drag = dem->p.mu > 0 || dem->p.viscous > 0, cap = dem->p.max_disp > 0;
    const size_t n = pool->count;
    const bool walls = dem->walls_due && pending;
    dem->dt_taken = dem->rkc_on ? dem->rkc_dt : dem->descent_on ? 1 : dem->dt_step;
    if (dem->p.overdamped) {
        const bool w = dem->walls_due;
        dem->walls_due = false;
        if (dem->rkc_on) {   /* no cap, no descent (ibm_dem_check_params) */
            if (dem->bed_on) return ibm__dem_advance_od_k(dem, n, 0, w, 1, 0, 1);
            return w ? ibm__dem_advance_od_k(dem, n, 0, 1, 0, 0, 1) : ibm__dem_advance_od_k(dem, n, 0, 0, 0, 0, 1);
        }
        if (dem->bed_on) return ibm__dem_advance_od_k(dem, n, cap, w, 1, 0, 0);   /* rare: flow with a held bed */
        switch ((dem->descent_on ? 4 : 0) | (w ? 2 : 0) | (cap ? 1 : 0)) {
        case 0: return ibm__dem_advance_od_k(dem, n, 0, 0, 0, 0, 0);
        case 1: return ibm__dem_advance_od_k(dem, n, 1, 0, 0, 0, 0);
        case 2: return ibm__dem_advance_od_k(dem, n, 0, 1, 0, 0, 0);
        case 3: return ibm__dem_advance_od_k(dem, n, 1, 1, 0, 0, 0);
        case 4: return ibm__dem_advance_od_k(dem, n, 0, 0, 0, 1, 0);
        case 5: return ibm__dem_advance_od_k(dem, n, 1, 0, 0, 1, 0);
        case 6: return ibm__dem_advance_od_k(dem, n, 0, 1, 0, 1, 0);
        default: return ibm__dem_advance_od_k(dem, n, 1, 1, 0, 1, 0);
        }
    }
    if (!pending) ibm__dem_walls_now(dem, n);
    dem->walls_due = false;
    switch ((walls ? 8 : 0) | (pending ? 4 : 0) | (drag ? 2 : 0) | (cap ? 1 : 0)) {
    case 0: return ibm__dem_advance_k(dem, n, 0, 0, 0, 0);
    case 1: return ibm__dem_advance_k(dem, n, 0, 0, 1, 0);
    case 2: return ibm__dem_advance_k(dem, n, 0, 1, 0, 0);
    case 3: return ibm__dem_advance_k(dem, n, 0, 1, 1, 0);
    case 4: return ibm__dem_advance_k(dem, n, 1, 0, 0, 0);
    case 5: return ibm__dem_advance_k(dem, n, 1, 0, 1, 0);
    case 6: return ibm__dem_advance_k(dem, n, 1, 1, 0, 0);
    case 7: return ibm__dem_advance_k(dem, n, 1, 1, 1, 0);
    case 12: return ibm__dem_advance_k(dem, n, 1, 0, 0, 1);
    case 13: return ibm__dem_advance_k(dem, n, 1, 0, 1, 1);
    case 14: return ibm__dem_advance_k(dem, n, 1, 1, 0, 1);
    default: return ibm__dem_advance_k(dem, n, 1, 1, 1, 1);
    }
}

/* The second half kick (and drag) that ends a step (packed state). */
static void ibm__dem_finish(ibm_dem *dem, ibm_pool *pool)
{
    size_t i, n = pool->count;
    const int drag = dem->p.mu > 0 || dem->p.viscous > 0, cap = dem->p.max_disp > 0;
    const ibm_real vmax = dem->p.max_disp / dem->dt_step;
    IBM_ASSERT(dem->packed);
    ibm__dem_walls_now(dem, n);
    if (dem->p.overdamped) {
        /* the velocities of the final state */
        for (i = 0; i < n; i++) {
            ibm_real *P = dem->P + 8 * i;
            if (dem->bed_on && dem->G[4 * i + 3] != 0) { P[4] = 0; P[5] = 0; P[6] = 0; continue; }   /* held */
            ibm__dem_od_velocity(dem, P, dem->F + 4 * i, dem->G + 4 * i, cap, vmax);
        }
        return;
    }
    for (i = 0; i < n; i++) {
        ibm_real *P = dem->P + 8 * i;
        const ibm_real *F = dem->F + 4 * i;
        if (cap) ibm__dem_kick1(P, F, 1, vmax); else ibm__dem_kick1(P, F, 0, vmax);
        if (drag) ibm__dem_drag1(dem, P, dem->G + 4 * i);
    }
}

/* Undoes the first half of a step (to round-off) after an error (packed state). */
static void ibm__dem_undo(ibm_dem *dem, ibm_pool *pool)
{
    size_t i, n = pool->count;
    const int drag = dem->p.mu > 0 || dem->p.viscous > 0;
    const ibm_real h = dem->dt_taken;   /* the last advance's drift (descent: 1, the slots hold the displacement) */
    if (!dem->packed) ibm__dem_pack(dem, pool);
    ibm__dem_walls_now(dem, n);
    for (i = 0; i < n; i++) {
        ibm_real *P = dem->P + 8 * i;
        const ibm_real *F = dem->F + 4 * i, *G = dem->G + 4 * i;
        P[0] -= h * P[4];
        P[1] -= h * P[5];
        P[2] -= h * P[6];
        if (dem->p.overdamped) continue;   /* v is recomputed from the forces at the next step */
        P[4] -= F[3] * F[0];
        P[5] -= F[3] * F[1];
        P[6] -= F[3] * F[2];
        if (drag) {
            const ibm_real d = G[1], ux = G[2] * dem->p.shear_rate * (P[2] - dem->p.shear_z0);
            P[4] = ux + (P[4] - ux) / d;
            P[5] /= d;
            P[6] /= d;
        }
    }
}

/* Whether some agent is outside an open boundary (packed state). */
static bool ibm__dem_any_leaver(const ibm_dem *dem, size_t n)
{
    size_t p;
    const bool ox = dem->bx == IBM_DEM_OPEN, oy = dem->by == IBM_DEM_OPEN;
    if (!ox && !oy) return false;
    for (p = 0; p < n; p++) {
        const ibm_real *P = dem->P + 8 * p;
        if ((ox && (P[0] < 0 || P[0] >= dem->lx)) || (oy && (P[1] < 0 || P[1] >= dem->ly))) return true;
    }
    return false;
}

/* ---- FIRE minimisation (ibm_dem_relax without flow) ------------------------
   Without flow only the equilibrium of a relaxation matters, not the path,
   and steepest descent (the overdamped dynamics) on a jammed packing is
   diffusive: the slowest mode of an L-agent-wide film relaxes in O(L^2)
   steps. FIRE (Bitzek, Koskinen, Gaehler, Moseler, Gumbsch, PRL 97,
   170201, 2006; LAMMPS's min_style fire) is MD with a fictitious mass and
   a velocity that is steered downhill:
       P = F . v                       (one number, over all agents)
       P > 0:  v <- (1 - alpha) v + alpha |v| F / |F|, and once P > 0 for
               more than N_min steps in a row: dt <- min(f_inc dt, dt_max),
               alpha <- f_alpha alpha
       P <= 0: v <- 0, dt <- f_dec dt, alpha <- alpha_start
   then the MD step, semi-implicit Euler (as LAMMPS's fire): v += dt F / m,
   the mixing (its |v| is the one before this kick, as LAMMPS), x += dt v.
   The first step has v = 0, hence P = 0: it is the start, not an uphill
   step, so it does not cut dt (this is FIRE 2.0's "initial delay" in its
   simplest form; Guenole et al., Comput. Mater. Sci. 175, 109584, 2020).
   Fictitious mass: the same m_f for every agent (the mean agent mass). The
   minimum does not depend on it, and with equal masses the step is set by
   the stiffest agent, not by the lightest (an inert cell near its removal
   size weighs 1/500 of a dividing one). The trajectory depends on dt^2 /
   m_f only, so m_f just makes dt a time of the size of a contact period.
   Stable step: semi-implicit Euler on m_f x'' = -H x is stable for
   dt omega_max < 2, omega_max^2 = lambda_max(H) / m_f. Gershgorin on the
   3 x 3 blocks of H, as for the overdamped bound (ibm__dem_od_bound, which
   also gives max_i K_i = k_bound at each list build): lambda_max(H) <=
   2 max_i K_i, so
       dt_max = fire_dt_max 2 / sqrt(2 k_bound / m_f) = fire_dt_max sqrt(2 m_f / k_bound)
   keeps dt omega_max <= 2 fire_dt_max for the linearised forces until the
   next build (the mixing is FIRE's own heuristic; P <= 0 undoes its
   overshoots). The first step is fire_dt_start dt_max (Bitzek's dt_max =
   10 dt_MD), and dt is cut to each new build's dt_max.
   The dashpots (gamma_n, gamma_t) and the drag act on velocities, and
   FIRE's velocities are not physical: they are off during a FIRE call (at
   rest, v = 0, they are zero anyway, so the equilibrium is the same).
   Determinism: P, |v|^2 and |F|^2 are summed in pool order (as the virial),
   so they do not depend on the slot order of the packed state. The FIRE
   state (dt, alpha, the count of P > 0 steps) lives in the call and starts
   afresh at every ibm_dem_relax (v = 0 there too), so a snapshot has none of
   it. The dem clock does not move: FIRE's time is fictitious. At the end the
   velocities are those of the integrator at rest: overdamped u + F / zeta
   (as after its own steps), Verlet 0. */
typedef struct ibm__dem_fire {
    double dt, last, alpha, mf; /* the step, the one of the last drift, the mixing, the fictitious mass */
    uint64_t positive;       /* consecutive steps with P > 0 */
    double c_load;           /* quasi-static: load_x = c_load r (z - shear_z0), c_load = 6 pi mu shear_rate; 0 none */
    double inv_dt;           /* implicit steps: 1 / implicit_dt; 0 none */
    double k_teth;           /* implicit steps: max_i zeta_i / implicit_dt, the anchors' stiffness (FIRE's step bound) */
    double scale2;           /* implicit steps: the step converged when max_i |residual_i|^2 <= qs_force_tol^2 scale2 */
} ibm__dem_fire;

/* Quasi-static shear: the drag of the flow on an agent at rest, 6 pi mu r u(z) (Eq. 6 with v = 0), along x. */
IBM__DEM_INLINE ibm_real ibm__dem_load_x(const ibm_dem *dem, const ibm__dem_fire *f, const ibm_real *P)
{
    return f->c_load * P[3] * (P[2] - dem->p.shear_z0);
}

static bool ibm__dem_quasi_static(const ibm_dem *dem)
{
    return dem->p.quasi_static && dem->p.shear_rate != 0;
}

/* Under flow: the bed, agents whose centre is below anchor_height at the
   start of the call (pool order; permuted and removed with the pool). */
static void ibm__dem_hold_bed(ibm_dem *dem, const ibm_pool *pool)
{
    size_t i;
    for (i = 0; i < pool->count; i++) dem->held[i] = (unsigned char)(dem->substratum && pool->z[i] < dem->p.anchor_height);
}

static double ibm__dem_fire_dt_max(const ibm_dem *dem, const ibm__dem_fire *f)
{
    const double k = dem->k_bound + f->k_teth;   /* k_teth is 0 but in implicit steps: the same bits */
    return k > 0 ? dem->p.fire_dt_max * sqrt(2.0 * f->mf / k) : 0.0;
}

/* Implicit steps: the backward-Euler residual of slot q (packed),
   F + zeta (ufac u(z) - (x - x_n) / dt), zeta = 1 / mobility (G[1]): it
   vanishes where (x - x_n) / dt is the overdamped velocity of Eq. 6 at the
   end of the step. x - x_n is the minimum image in periodic directions (the
   build wraps x into the box). */
IBM__DEM_INLINE void ibm__dem_implicit_residual(const ibm_dem *dem, const ibm__dem_fire *f, size_t q, ibm_real out[3])
{
    const ibm_real *P = dem->P + 8 * q, *F = dem->F + 4 * q, *G = dem->G + 4 * q;
    const uint32_t i = dem->pidx[q];
    const ibm_real zeta = 1 / G[1], ux = G[2] * dem->p.shear_rate * (P[2] - dem->p.shear_z0);
    ibm_real dx = P[0] - dem->xa[i], dy = P[1] - dem->ya[i], dz = P[2] - dem->za[i];
    if (dem->bx == IBM_DEM_PERIODIC) dx -= dem->lx * floor(dx / dem->lx + 0.5);
    if (dem->by == IBM_DEM_PERIODIC) dy -= dem->ly * floor(dy / dem->ly + 0.5);
    out[0] = F[0] + zeta * (ux - f->inv_dt * dx);
    out[1] = F[1] - zeta * f->inv_dt * dy;
    out[2] = F[2] - zeta * f->inv_dt * dz;
}

/* The force FIRE follows at slot q (packed): F, plus the drag load on an
   agent at rest (quasi-static), or the implicit step's residual. */
IBM__DEM_INLINE void ibm__dem_fire_force(const ibm_dem *dem, const ibm__dem_fire *f, size_t q, ibm_real out[3])
{
    const ibm_real *P = dem->P + 8 * q, *F = dem->F + 4 * q;
    if (f->inv_dt != 0) { ibm__dem_implicit_residual(dem, f, q, out); return; }
    out[0] = f->c_load != 0 ? F[0] + ibm__dem_load_x(dem, f, P) : F[0];
    out[1] = F[1];
    out[2] = F[2];
}

/* The start of a FIRE relaxation (packed state, list and forces of the
   current positions ready): v = 0, dt and alpha at their start values. */
static void ibm__dem_fire_start(ibm_dem *dem, ibm_pool *pool, ibm__dem_fire *f)
{
    size_t i, n = pool->count;
    double msum = 0;
    if (!dem->packed) ibm__dem_pack(dem, pool);   /* the call's start unpacks when it checks clusters */
    for (i = 0; i < n; i++) msum += dem->mt[i];   /* pool order */
    f->mf = n ? msum / (double)n : 1.0;
    f->alpha = dem->p.fire_alpha_start;
    f->positive = 0;
    f->inv_dt = 0; f->k_teth = 0; f->scale2 = 0;   /* before the step bound, which reads k_teth */
    f->dt = dem->p.fire_dt_start * ibm__dem_fire_dt_max(dem, f);
    f->last = f->dt;
    f->c_load = ibm__dem_quasi_static(dem) ? 6.0 * IBM__DEM_PI * dem->p.mu * dem->p.shear_rate : 0.0;
    for (i = 0; i < n; i++) { ibm_real *P = dem->P + 8 * i; P[4] = 0; P[5] = 0; P[6] = 0; }
}

/* One FIRE iteration from the forces of the current positions: the power
   and norms (pool order), the FIRE rules, the MD step; whether some agent
   moved more than skin / 2 since the last build. */
static bool ibm__dem_fire_advance(ibm_dem *dem, size_t n, ibm__dem_fire *f)
{
    const ibm_real lim = 0.25 * dem->p.skin * dem->p.skin;
    const ibm_real *x0 = dem->x0, *y0 = dem->y0, *z0 = dem->z0;
    const double dtmax = ibm__dem_fire_dt_max(dem, f);
    double pw = 0, vv = 0, ff = 0, s1 = 1, s2 = 0, dtm, back = 0;
    bool reset = false, mix = false;
    int moved = 0;
    size_t i;
    IBM_ASSERT(dem->packed);
    ibm__dem_walls_now(dem, n);
    for (i = 0; i < n; i++) {
        const size_t q = dem->inv[i];
        const ibm_real *P = dem->P + 8 * q;
        ibm_real Ft[3];
        if (dem->G[4 * q + 3] != 0) continue;   /* held: the bed takes its force */
        ibm__dem_fire_force(dem, f, q, Ft);      /* F, plus the load (quasi-static) or the implicit residual */
        pw += Ft[0] * P[4] + Ft[1] * P[5] + Ft[2] * P[6];
        vv += P[4] * P[4] + P[5] * P[5] + P[6] * P[6];
        ff += Ft[0] * Ft[0] + Ft[1] * Ft[1] + Ft[2] * Ft[2];
    }
    if (dtmax > 0 && f->dt > dtmax) f->dt = dtmax;   /* the bound of the list in use */
    if (pw > 0) {
        mix = true;
        s1 = 1 - f->alpha;
        s2 = ff > 0 ? f->alpha * sqrt(vv / ff) : 0;
        if (++f->positive > dem->p.fire_n_min) {
            f->dt *= dem->p.fire_f_inc;
            if (dtmax > 0 && f->dt > dtmax) f->dt = dtmax;
            f->alpha *= dem->p.fire_f_alpha;
        }
    } else {
        f->positive = 0;
        if (vv > 0) {   /* uphill (v = 0 is the start: nothing to undo) */
            reset = true;
            back = 0.5 * f->last;   /* half of the last drift back (FIRE 2.0's correction): the minimum along it is nearer its middle */
            f->dt *= dem->p.fire_f_dec;
            f->alpha = dem->p.fire_alpha_start;
        }
    }
    dtm = f->dt / f->mf;
    f->last = f->dt;
    for (i = 0; i < n; i++) {
        ibm_real *P = dem->P + 8 * i;
        ibm_real F[3], fx, dx, dy, dz;
        if (dem->G[4 * i + 3] != 0) { P[4] = 0; P[5] = 0; P[6] = 0; continue; }   /* held (it never moved: dx = 0) */
        ibm__dem_fire_force(dem, f, i, F);   /* at the positions before the drift */
        fx = F[0];
        if (reset) {
            P[0] -= back * P[4]; P[1] -= back * P[5]; P[2] -= back * P[6];
            P[4] = 0; P[5] = 0; P[6] = 0;
        }
        P[4] += dtm * fx;
        P[5] += dtm * F[1];
        P[6] += dtm * F[2];
        if (mix) {
            P[4] = s1 * P[4] + s2 * fx;
            P[5] = s1 * P[5] + s2 * F[1];
            P[6] = s1 * P[6] + s2 * F[2];
        }
        if (f->c_load != 0 && fx * P[4] + F[1] * P[5] + F[2] * P[6] < 0) {
            /* quasi-static: an agent does not coast against its own force
               (past its equilibrium it would stretch bonds beyond what the
               overdamped path reaches, and break them) */
            P[4] = 0; P[5] = 0; P[6] = 0;
        }
        P[0] += f->dt * P[4];
        P[1] += f->dt * P[5];
        P[2] += f->dt * P[6];
        dx = P[0] - x0[i]; dy = P[1] - y0[i]; dz = P[2] - z0[i];
        moved |= !(dx * dx + dy * dy + dz * dz <= lim);   /* NaN counts as moved: the build reports it */
    }
    return moved != 0;
}

/* After an error in a FIRE step: the drift back (to round-off), at rest. */
static void ibm__dem_fire_undo(ibm_dem *dem, ibm_pool *pool, const ibm__dem_fire *f)
{
    size_t i, n = pool->count;
    if (!dem->packed) ibm__dem_pack(dem, pool);
    ibm__dem_walls_now(dem, n);
    for (i = 0; i < n; i++) {
        ibm_real *P = dem->P + 8 * i;
        P[0] -= f->last * P[4]; P[1] -= f->last * P[5]; P[2] -= f->last * P[6];
        P[4] = 0; P[5] = 0; P[6] = 0;
    }
}

typedef struct ibm__dem_call {
    ibm_dem_report rep;
    bool pending;            /* the second half kick of the last step is still to do */
    ibm__dem_fire *fire;     /* FIRE's state when relax minimises (else NULL) */
    uint64_t builds0;
    size_t det0;
    /* to refuse a call with the pool as it was: */
    uint64_t wb0;            /* dem->writebacks at the start */
    double time0;            /* the clock and step count at the start */
    uint64_t steps0;
    bool sorted;             /* the first build sorted the pool (without writing it back) */
    bool dropped;            /* the call failed on NaN/Inf: its packed state was dropped, not written back */
} ibm__dem_call;

/* A call that failed on NaN/Inf: the packed state is dropped, never written
   back. With no write-back since the call's start the pool holds its state
   at the start, in the first build's order, which is undone: the pool, the
   clock and the step count are as before the call (the report's steps 0).
   Otherwise (a cluster check, a leaver or a later sort wrote the pool
   during the call) the pool keeps its last write-back, a finite state from
   within the call, and the clock and count go back to theirs. Says which,
   after what (a message naming NaN/Inf). */
static void ibm__dem_drop(ibm_dem *dem, ibm_pool *pool, ibm__dem_call *call, const char *what)
{
    ibm__dem_discard(dem);
    call->pending = false;
    call->dropped = true;
    if (dem->writebacks == call->wb0) {
        if (call->sorted) ibm__dem_unsort(dem, pool);
        ibm_log(&dem->log, IBM_LOG_ERROR, "dem: %s; the pool is as before the call (positions, velocities, forces, order), "
                "and so is the dem clock", what);
        dem->time = call->time0;
        dem->steps_total = call->steps0;
        call->rep.steps = 0;
    } else {
        ibm_log(&dem->log, IBM_LOG_ERROR, "dem: %s; the pool keeps its last write-back of the call (after %llu of its steps), "
                "and the dem clock its time then", what, (unsigned long long)(dem->wb_steps - call->steps0));
        dem->time = dem->wb_time;
        dem->steps_total = dem->wb_steps;
        call->rep.steps = dem->wb_steps - call->steps0;
    }
}

static ibm_result ibm__dem_detect(ibm_dem *dem, ibm_pool *pool, ibm__dem_call *call, bool uf_ready);
static ibm_result ibm__dem_restore_detached(ibm_dem *dem, ibm_pool *pool, bool uf_ready);
static void ibm__dem_components_packed(ibm_dem *dem);
static bool ibm__dem_moved_packed(const ibm_dem *dem);
static void ibm__dem_save_detached(ibm_dem *dem, const ibm_pool *pool);

static bool ibm__dem_detecting(const ibm_dem *dem)
{
    return dem->on_detach != NULL || dem->p.remove_detached;
}

/* The start of every call: checks, per-agent data, a sorted list and the
   forces of the current state. */
static ibm_result ibm__dem_begin(ibm_dem *dem, ibm_pool *pool, ibm__dem_call *call)
{
    ibm_result r;
    double vir0;
    size_t con0;
    memset(call, 0, sizeof *call);
    call->builds0 = dem->list_builds_total;
    call->det0 = dem->detachments_total;
    call->time0 = dem->time;
    call->steps0 = dem->steps_total;
    r = ibm__dem_validate_pool(dem, pool);
    if (r != IBM_OK) return r;
    r = ibm_dem_check_dt(dem, pool);
    if (r != IBM_OK) return r;
    ibm__dem_discard(dem);      /* between calls the pool is the state */
    ibm__dem_agent_data(dem, pool);
    /* under flow, the bed below anchor_height is held for the call (before the build packs it) */
    dem->bed_on = dem->substratum && dem->p.anchor_height > 0 && dem->p.shear_rate != 0;
    if (dem->bed_on) ibm__dem_hold_bed(dem, pool);
    dem->dt_step = dem->p.dt;   /* the overdamped step comes from each list build */
    call->wb0 = dem->writebacks;
    r = ibm__dem_build(dem, pool, dem->p.sort_every > 0);
    if (r != IBM_OK) {          /* the pool is untouched (a build sorts it only once the list is built) */
        ibm__dem_discard(dem);
        dem->bed_on = false;
        return r;
    }
    call->sorted = dem->p.sort_every > 0;
    vir0 = dem->virial; con0 = dem->contacts;
    ibm__dem_eval(dem, pool, true);
    if (!ibm__dem_finite_pos(dem->virial)) {
        /* refused before any step, the pool as it was */
        if (ibm__dem_report_coincident(dem, pool, IBM_LOG_ERROR, "move one of them (nothing was stepped, the pool is as it was)")) {
            r = IBM_ERR_INVALID;
        } else {
            ibm_log(&dem->log, IBM_LOG_ERROR, "dem: the forces of the pool are not finite (NaN/Inf; virial %g) before any step "
                    "(nothing was stepped, the pool is as it was)", dem->virial);
            r = IBM_ERR_NOT_FINITE;
        }
        ibm__dem_discard(dem);
        if (call->sorted) ibm__dem_unsort(dem, pool);
        dem->virial = vir0; dem->contacts = con0;
        dem->bed_on = false;
        return r;
    }
    if (ibm__dem_detecting(dem)) {
        /* the fresh list, in slots; uf comes out in pool indices, and the
           baseline reads the pool's ids only, so the state stays packed for
           the first step (an unpack here and the step's pack had taken
           the list to pool indices and back, for nothing) */
        ibm__dem_components_packed(dem);
        r = ibm__dem_restore_detached(dem, pool, true);
        if (r != IBM_OK) return r;
    }
    return IBM_OK;
}

/* The pool's positions into the periodic box [0, L) at the end of a call.
   A kept list lets an agent cross the box's edge without the build that
   would have wrapped it (ibm__dem_list_holds); a non-mover, within skin / 2
   of its build position, could always cross it by that much. A wrapped
   position no longer matches the list's image codes and build positions,
   so the list is dropped then (between calls the pool is the state, and
   every call builds its own list anyway). Positions in the box, and NaN,
   are left as they are. */
static bool ibm__dem_wrap_axis(ibm_real *x, size_t n, ibm_real L)
{
    size_t i;
    bool wrapped = false;
    for (i = 0; i < n; i++)
        if (!(x[i] >= 0 && x[i] < L) && x[i] == x[i]) { x[i] = ibm__dem_wrap(x[i], L); wrapped = true; }
    return wrapped;
}

static void ibm__dem_wrap_pool(ibm_dem *dem, ibm_pool *pool)
{
    bool wrapped = false;
    IBM_ASSERT(!dem->packed);
    if (dem->bx == IBM_DEM_PERIODIC) wrapped |= ibm__dem_wrap_axis(pool->x, pool->count, dem->lx);
    if (dem->by == IBM_DEM_PERIODIC) wrapped |= ibm__dem_wrap_axis(pool->y, pool->count, dem->ly);
    if (wrapped) dem->list_valid = false;
}

static void ibm__dem_end(ibm_dem *dem, ibm_pool *pool, ibm__dem_call *call, ibm_dem_report *report)
{
    if (!call->dropped) {        /* dropped: the pool is as ibm__dem_drop left it, nothing more is written */
        if (call->pending) {
            if (!dem->packed) ibm__dem_pack(dem, pool);
            if (call->fire && !dem->p.overdamped) {
                size_t i;
                ibm__dem_walls_now(dem, pool->count);
                for (i = 0; i < pool->count; i++) { ibm_real *P = dem->P + 8 * i; P[4] = 0; P[5] = 0; P[6] = 0; }
            } else {
                ibm__dem_finish(dem, pool);   /* overdamped after FIRE too: u + F / zeta */
            }
        }
        call->pending = false;
        if (!ibm__dem_detecting(dem)) {
            ibm__dem_unpack(dem, pool);
        } else if (call->rep.steps == 0) {
            /* no step: the state is the one whose components the call's start
               found (ibm__dem_begin), so a search now would find the same ones
               and no new detachment; only the record of the detached is due */
            ibm__dem_unpack(dem, pool);
            ibm__dem_save_detached(dem, pool);
        } else {
            /* the components from the packed state when its list is fresh, as
               ibm__dem_detect's ibm__dem_fresh_list would find it after the unpack */
            const bool fresh = dem->packed && dem->nb_slot && dem->list_valid && dem->n == pool->count &&
                               (!ibm__dem_moved_packed(dem) || ibm__dem_list_kept(dem, pool));
            if (fresh) ibm__dem_components_packed(dem);
            ibm__dem_unpack(dem, pool);
            ibm__dem_detect(dem, pool, call, fresh);
            ibm__dem_unpack(dem, pool);
            ibm__dem_save_detached(dem, pool);
        }
    }
    ibm__dem_wrap_pool(dem, pool);
    call->rep.list_builds = dem->list_builds_total - call->builds0;
    call->rep.detachments = dem->detachments_total - call->det0;
    if (report) *report = call->rep;
    dem->bed_on = false;
}

/* One velocity-Verlet step. */
static ibm_result ibm__dem_step(ibm_dem *dem, ibm_pool *pool, ibm__dem_call *call, bool virial)
{
    ibm_result r = IBM_OK;
    size_t left = 0;
    bool moved;
    if (!dem->packed) ibm__dem_pack(dem, pool);
    ibm__dem_bound_now(dem);
    moved = call->fire ? ibm__dem_fire_advance(dem, pool->count, call->fire) : ibm__dem_advance(dem, pool, call->pending);
    call->pending = false;
    if (ibm__dem_any_leaver(dem, pool->count)) {
        /* rare: the pool version removes them (on_leave sees the pool) */
        ibm__dem_unpack(dem, pool);
        left = ibm__dem_leavers(dem, pool);
        ibm__dem_pack(dem, pool);
    }
    call->rep.left += left;
    if (moved && ibm__dem_list_kept(dem, pool)) {
        moved = false;
        call->rep.list_kept++;
    }
    if (moved || !dem->list_valid || dem->n != pool->count)
        r = ibm__dem_build(dem, pool, dem->p.sort_every > 0 && dem->builds_since_sort >= dem->p.sort_every);
    if (r == IBM_ERR_NOT_FINITE) {   /* the build's bounding box: a position is NaN/Inf, the drift cannot be undone */
        char what[64];
        ibm_format(what, sizeof what, "a position became NaN/Inf at step %llu", (unsigned long long)dem->steps_total);
        ibm__dem_drop(dem, pool, call, what);
        return r;
    }
    if (r != IBM_OK) {
        if (call->fire) ibm__dem_fire_undo(dem, pool, call->fire); else ibm__dem_undo(dem, pool);
        return r;
    }
    ibm__dem_eval(dem, pool, virial);
    call->pending = true;
    if (pool->count && !ibm__dem_finite_pos(dem->P[8 * (size_t)dem->inv[0]] + dem->P[8 * (size_t)dem->inv[pool->count - 1] + 1] +
                                            dem->P[8 * (size_t)dem->inv[pool->count / 2] + 2])) {
        char what[96];
        ibm_format(what, sizeof what, "positions became NaN/Inf at step %llu (dt %g s too large?)",
                   (unsigned long long)dem->steps_total, dem->dt_step);
        ibm__dem_drop(dem, pool, call, what);
        return IBM_ERR_NOT_FINITE;
    }
    /* FIRE's and the descent's time are fictitious. The step taken, not
       dt_step: an evaluation under od_adaptive (or a list build) has
       already set dt_step to the next step's bound. */
    if (!call->fire && !dem->descent_on) dem->time += dem->rkc_on ? dem->rkc_dtime : dem->dt_taken;
    dem->steps_total++;
    call->rep.steps++;
    if (dem->p.cluster_every > 0 && ibm__dem_detecting(dem) && call->rep.steps % dem->p.cluster_every == 0) {
        ibm__dem_unpack(dem, pool);
        return ibm__dem_detect(dem, pool, call, false);
    }
    return IBM_OK;
}

IBM_API ibm_result ibm_dem_forces(ibm_dem *dem, ibm_pool *pool)
{
    ibm_result r;
    double vir0;
    size_t con0;
    IBM_ASSERT(dem && pool);
    r = ibm__dem_validate_pool(dem, pool);
    if (r != IBM_OK) return r;
    ibm__dem_discard(dem);      /* between calls the pool is the state */
    ibm__dem_agent_data(dem, pool);
    r = ibm__dem_build(dem, pool, false);
    if (r != IBM_OK) { ibm__dem_discard(dem); return r; }   /* the pool untouched */
    vir0 = dem->virial; con0 = dem->contacts;
    ibm__dem_eval(dem, pool, true);
    if (!ibm__dem_finite_pos(dem->virial)) {
        /* Two agents at one centre: their force has no direction. The
           forces are those of every other pair (the pair left out; the
           step bound keeps its "no finite bound" for it), and the pair is
           named; the calls that step refuse such a pool. Anything else
           that is not finite: refused, the pool as it was. */
        if (ibm__dem_report_coincident(dem, pool, IBM_LOG_WARN, "it is left out of their forces (ibm_dem_steps and ibm_dem_relax "
                                       "refuse this pool)"))
            ibm__dem_eval_safe(dem, pool->count);
        if (!ibm__dem_finite_pos(dem->virial)) {
            ibm_log(&dem->log, IBM_LOG_ERROR, "dem: the forces of the pool are not finite (NaN/Inf; virial %g); the pool is as it was",
                    dem->virial);
            ibm__dem_discard(dem);
            dem->virial = vir0; dem->contacts = con0;
            return IBM_ERR_NOT_FINITE;
        }
    }
    ibm__dem_unpack(dem, pool);
    return IBM_OK;
}

IBM_API ibm_result ibm_dem_steps(ibm_dem *dem, ibm_pool *pool, uint64_t n, ibm_dem_report *report)
{
    ibm__dem_call call;
    ibm_result r;
    uint64_t s;
    IBM_ASSERT(dem && pool);
    r = ibm__dem_begin(dem, pool, &call);
    if (r != IBM_OK) return r;
    for (s = 0; s < n; s++) {
        r = ibm__dem_step(dem, pool, &call, s + 1 == n);
        if (r != IBM_OK) break;
    }
    call.rep.stop = IBM_DEM_DONE;
    call.rep.pressure = ibm_dem_pressure(dem);
    ibm__dem_end(dem, pool, &call, report);
    return r;
}

/* FIRE when asked for and there is no flow; with flow the path matters
   (drag, detachment), so the integrator runs, unless quasi-static. */

static bool ibm__dem_use_fire(const ibm_dem *dem)
{
    return (dem->p.relax_fire && dem->p.shear_rate == 0) || ibm__dem_quasi_static(dem);
}

/* Quasi-static: whether max_i |F_i + load_i| <= qs_force_tol max_i |load_i|
   for the forces of the current positions (packed, or in the pool after a
   cluster check). A maximum: the same in any order. */
static bool ibm__dem_qs_balanced(ibm_dem *dem, const ibm_pool *pool, const ibm__dem_fire *f)
{
    double r2 = 0, l2 = 0;
    size_t i, n = pool->count;
    if (dem->packed) ibm__dem_walls_now(dem, n);
    for (i = 0; i < n; i++) {
        ibm_real P[4], F[3], lx, fx;
        double a;
        if (dem->packed) {
            const ibm_real *Pp = dem->P + 8 * i, *Fp = dem->F + 4 * i;
            if (dem->G[4 * i + 3] != 0) continue;   /* held */
            P[2] = Pp[2]; P[3] = Pp[3]; F[0] = Fp[0]; F[1] = Fp[1]; F[2] = Fp[2];
        } else {
            if (dem->bed_on && dem->held[i]) continue;   /* held is set for calls with a bed only */
            P[2] = pool->z[i]; P[3] = pool->outer_radius[i]; F[0] = pool->fx[i]; F[1] = pool->fy[i]; F[2] = pool->fz[i];
        }
        lx = ibm__dem_load_x(dem, f, P);
        fx = F[0] + lx;
        a = fx * fx + F[1] * F[1] + F[2] * F[2];
        if (a > r2) r2 = a;
        if (lx * lx > l2) l2 = lx * lx;
    }
    return r2 <= dem->p.qs_force_tol * dem->p.qs_force_tol * l2;
}

/* Quasi-static: the bed, agents whose centre is below anchor_height at the
   start of the call (pool order; permuter the load. */
static bool ibm__dem_relaxed(ibm_dem *dem, const ibm_pool *pool, const ibm__dem_call *call, double P)
{
    if (call->fire && call->fire->c_load != 0) return ibm__dem_qs_balanced(dem, pool, call->fire);
    return fabs(P) < dem->p.pressure_tol;
}

/* First-order Runge-Kutta-Chebyshev steps (van der Houwen and Sommeijer,
   ZAMM 60, 479, 1980; Verwer, Hundsdorfer and Sommeijer, Numer. Math. 57,
   157, 1990), see RELAXATION. With w0 = 1 + eps / s^2, T_j the Chebyshev
   polynomials, w1 = T_s(w0) / T_s'(w0) and b_j = 1 / T_j(w0), the stages
       Y_1 = Y_0 + (w1 / w0) h f(Y_0)
       Y_j = Y_(j-1) + (b_j / b_(j-2)) (Y_(j-1) - Y_(j-2)) + 2 w1 (b_j / b_(j-1)) h f(Y_(j-1))
   give Y_j = b_j T_j(w0 + w1 h lambda) Y_0 on y' = lambda y: Y_s is
   first-order accurate (Y_s = exp(h lambda) Y_0 + O(h^2)) and |Y_s| <=
   |Y_0| / T_s(w0) for h lambda in [-beta, 0], beta = (1 + w0) / w1 (about
   1.93 s^2 at eps = 0.05), against Euler's [-2, 0]: one step of s
   evaluations spans beta / 2 Euler steps. Y_j approximates y at c_j h,
   c_j = w1 T_j'(w0) / T_j(w0) (c_s = 1). In the velocity form of the
   advance (h = dt_e beta / 2): v_j = a_j v_(j-1) + m_j f, a_j = T_(j-2) /
   T_j, m_j = 2 w1 (T_(j-1) / T_j) beta / 2 (m_1 = (w1 / w0) beta / 2). */
#define IBM__DEM_RKC_DAMPING 0.05
typedef struct ibm__dem_rkc {
    uint32_t s;
    double beta;
    double a[IBM_DEM_MAX_STAGES + 1], m[IBM_DEM_MAX_STAGES + 1], c[IBM_DEM_MAX_STAGES + 1];
} ibm__dem_rkc;

static void ibm__dem_rkc_init(ibm__dem_rkc *k, uint32_t s)
{
    const double w0 = 1 + IBM__DEM_RKC_DAMPING / ((double)s * s);
    double T[IBM_DEM_MAX_STAGES + 1], dT[IBM_DEM_MAX_STAGES + 1], w1;
    uint32_t j;
    IBM_ASSERT(s >= 1 && s <= IBM_DEM_MAX_STAGES);
    T[0] = 1; T[1] = w0; dT[0] = 0; dT[1] = 1;
    for (j = 2; j <= s; j++) {
        T[j] = 2 * w0 * T[j - 1] - T[j - 2];
        dT[j] = 2 * T[j - 1] + 2 * w0 * dT[j - 1] - dT[j - 2];
    }
    w1 = T[s] / dT[s];
    k->s = s;
    k->beta = (1 + w0) / w1;
    k->a[0] = 0; k->m[0] = 0; k->c[0] = 0;
    k->a[1] = 0; k->m[1] = w1 / w0 * 0.5 * k->beta;
    for (j = 2; j <= s; j++) { k->a[j] = T[j - 2] / T[j]; k->m[j] = 2 * w1 * T[j - 1] / T[j] * 0.5 * k->beta; }
    for (j = 1; j <= s; j++) k->c[j] = w1 * dT[j] / T[j];
}

/* Whether ibm_dem_relax takes Runge-Kutta-Chebyshev steps (od_stages > 1;
   ibm_dem_check_params has refused it with a cap, fixed steps, FIRE or the
   descent). */
static bool ibm__dem_rkc_applies(const ibm_dem *dem)
{
    return dem->p.overdamped && dem->p.od_stages > 1 && !dem->fire_on && !dem->descent_on;
}

/* The Runge-Kutta-Chebyshev steps of a relaxation: the pressure checked
   after each step's last stage. A stage counts as a step (a force
   evaluation) for max_steps and the report. A step ends early, its stage
   kept as the state the next step starts from, when the state's step bound
   falls below the one it was taken with (a contact formed, or a list build
   counted new pairs): Y_j is itself a first-order approximation (at c_j h),
   and |b_j T_j| <= 1 on the interval, so every stage stays within the
   stability bound of the state it starts a step from. */
static ibm_result ibm__dem_relax_rkc(ibm_dem *dem, ibm_pool *pool, ibm__dem_call *call, double *P)
{
    ibm__dem_rkc k;
    ibm_result r = IBM_OK;
    uint32_t j = 1;
    ibm__dem_rkc_init(&k, dem->p.od_stages);
    dem->rkc_on = true;
    while (call->rep.stop != IBM_DEM_CONVERGED && call->rep.steps < dem->p.max_steps) {
        bool last;
        if (j == 1) dem->rkc_dt = dem->dt_step;   /* the state's bound: every build here is followed by an evaluation, which set it */
        dem->rkc_a = k.a[j];
        dem->rkc_m = k.m[j];
        dem->rkc_dtime = (k.c[j] - k.c[j - 1]) * 0.5 * k.beta * dem->rkc_dt;
        last = j == k.s || call->rep.steps + 1 == dem->p.max_steps;
        r = ibm__dem_step(dem, pool, call, last);
        if (r != IBM_OK) break;
        if (last) {
            *P = ibm_dem_pressure(dem);
            if (ibm__dem_relaxed(dem, pool, call, *P)) call->rep.stop = IBM_DEM_CONVERGED;
            j = 1;
        } else {
            /* the evaluation has set dt_step to this state's bound */
            j = dem->dt_step < dem->rkc_dt ? 1 : j + 1;   /* the bound fell: a new step from this stage */
        }
    }
    dem->rkc_on = false;
    return r;
}

static ibm_result ibm__dem_relax_run(ibm_dem *dem, ibm_pool *pool, ibm_dem_report *report, ibm__dem_fire *fire)
{
    ibm__dem_call call;
    ibm_result r;
    double P;
    r = ibm__dem_begin(dem, pool, &call);
    if (r != IBM_OK) return r;
    if (fire) {
        call.fire = fire;
        ibm__dem_fire_start(dem, pool, fire);
        call.rep.fire = true;
    }
    P = ibm_dem_pressure(dem);
    call.rep.stop = IBM_DEM_STEP_CAP;
    if (ibm__dem_relaxed(dem, pool, &call, P)) call.rep.stop = IBM_DEM_CONVERGED;
    if (!fire && ibm__dem_rkc_applies(dem)) r = ibm__dem_relax_rkc(dem, pool, &call, &P);
    while (r == IBM_OK && call.rep.stop != IBM_DEM_CONVERGED && call.rep.steps < dem->p.max_steps) {
        bool check = (call.rep.steps + 1) % dem->p.check_every == 0 || call.rep.steps + 1 == dem->p.max_steps;
        r = ibm__dem_step(dem, pool, &call, check);
        if (r != IBM_OK) break;
        if (check) {
            P = ibm_dem_pressure(dem);
            if (ibm__dem_relaxed(dem, pool, &call, P)) call.rep.stop = IBM_DEM_CONVERGED;
        }
    }
    call.rep.pressure = P;
    ibm__dem_end(dem, pool, &call, report);
    return r;
}

IBM_API ibm_result ibm_dem_relax(ibm_dem *dem, ibm_pool *pool, ibm_dem_report *report)
{
    ibm__dem_fire fire;
    ibm_result r;
    ibm_real gn, gt;
    IBM_ASSERT(dem && pool);
    bool rd;
    uint32_t ce;
    const bool descent = dem->p.relax_descent && dem->p.shear_rate == 0 && dem->p.overdamped;
    if (descent || (!ibm__dem_use_fire(dem) && dem->p.overdamped && dem->p.od_stages > 1)) {
        /* the descent, or Runge-Kutta-Chebyshev steps: the dashpots off for
           the call. They act on the velocity slots, which hold the descent's
           displacements or the stages' combinations of the forces, not
           velocities (at rest they vanish: the same equilibria; in the
           overdamped model they are a correction of m gamma_n / zeta). */
        gn = dem->p.gamma_n; gt = dem->p.gamma_t;
        dem->p.gamma_n = 0; dem->p.gamma_t = 0;
        dem->descent_on = descent;
        r = ibm__dem_relax_run(dem, pool, report, NULL);
        dem->p.gamma_n = gn; dem->p.gamma_t = gt;
        dem->descent_on = false;
        return r;
    }
    if (!ibm__dem_use_fire(dem)) return ibm__dem_relax_run(dem, pool, report, NULL);
    /* the dashpots off for the call (see "FIRE minimisation"), the FIRE list builds with the stiffness bound */
    gn = dem->p.gamma_n; gt = dem->p.gamma_t;
    rd = dem->p.remove_detached; ce = dem->p.cluster_every;
    dem->p.gamma_n = 0; dem->p.gamma_t = 0;
    if (ibm__dem_quasi_static(dem)) {
        /* a detached cluster has no equilibrium under the load: removed at
           once, checked every cluster_every steps (0: every 10; a component
           search costs about a list build) */
        dem->p.remove_detached = true;
        if (dem->p.cluster_every == 0) dem->p.cluster_every = 10;
    }
    dem->fire_on = true;
    r = ibm__dem_relax_run(dem, pool, report, &fire);
    dem->p.gamma_n = gn; dem->p.gamma_t = gt;
    dem->p.remove_detached = rd; dem->p.cluster_every = ce;
    dem->fire_on = false;
    return r;
}

/* The start of an implicit step (packed, forces of the current state
   ready): FIRE at rest, the anchors x_n at the current positions, and the
   scale of the convergence test: the largest drag on an agent at rest,
   zeta_i |u(z_i)|, the flow's force scale (without flow, the largest |F_i|
   at the start). Not the largest |F_i| under flow: after growth the
   overlaps' forces are 1000 times the drag, and a tolerance on them would
   leave the step far from its solution. */
static void ibm__dem_implicit_start(ibm_dem *dem, ibm_pool *pool, ibm__dem_fire *f)
{
    size_t q, n = pool->count;
    double s2 = 0, d2 = 0, kt = 0;
    ibm__dem_fire_start(dem, pool, f);
    f->c_load = 0;
    ibm__dem_walls_now(dem, n);
    for (q = 0; q < n; q++) {
        const ibm_real *P = dem->P + 8 * q, *F = dem->F + 4 * q, *G = dem->G + 4 * q;
        const uint32_t i = dem->pidx[q];
        const double zeta = 1 / G[1], du = zeta * G[2] * dem->p.shear_rate * (P[2] - dem->p.shear_z0);
        const double f2 = F[0] * F[0] + F[1] * F[1] + F[2] * F[2];
        dem->xa[i] = P[0]; dem->ya[i] = P[1]; dem->za[i] = P[2];
        if (G[3] != 0) continue;   /* held */
        if (f2 > s2) s2 = f2;
        if (du * du > d2) d2 = du * du;
        if (zeta > kt) kt = zeta;
    }
    f->inv_dt = 1.0 / dem->p.implicit_dt;
    f->k_teth = kt * f->inv_dt;
    f->scale2 = d2 > 0 ? d2 : s2;
    f->dt = dem->p.fire_dt_start * ibm__dem_fire_dt_max(dem, f);   /* the bound with the anchors' stiffness */
    f->last = f->dt;
}

/* Implicit steps: whether max_i |residual_i| <= qs_force_tol sqrt(scale2)
   (packed; a maximum, the same in any order). */
static bool ibm__dem_implicit_converged(ibm_dem *dem, const ibm_pool *pool, const ibm__dem_fire *f)
{
    size_t q, n = pool->count;
    double r2 = 0;
    ibm__dem_walls_now(dem, n);
    for (q = 0; q < n; q++) {
        ibm_real R[3];
        double a;
        if (dem->G[4 * q + 3] != 0) continue;   /* held */
        ibm__dem_implicit_residual(dem, f, q, R);
        a = R[0] * R[0] + R[1] * R[1] + R[2] * R[2];
        if (!(a <= r2)) r2 = a;   /* NaN propagates: never converged */
    }
    return r2 <= dem->p.qs_force_tol * dem->p.qs_force_tol * f->scale2;
}

IBM_API ibm_result ibm_dem_implicit_steps(ibm_dem *dem, ibm_pool *pool, uint64_t n, ibm_dem_report *report)
{
    ibm__dem_fire fire;
    ibm__dem_call call;
    ibm_result r;
    ibm_real gn, gt;
    uint32_t ce;
    uint64_t s;
    IBM_ASSERT(dem && pool);
    if (!(dem->p.implicit_dt > 0) || dem->anchor_cap < dem->capacity) {
        ibm_log(&dem->log, IBM_LOG_ERROR, "dem: implicit steps need implicit_dt > 0 at create (it is %g s%s)", (double)dem->p.implicit_dt,
                dem->anchor_cap < dem->capacity ? ", and was 0 at create" : "");
        return IBM_ERR_INVALID;
    }
    if (dem->bx == IBM_DEM_PERIODIC && pool->count) {
        /* the anchors are compared by minimum image: a step must move no
           agent near half the periodic length */
        size_t i;
        double umax = 0;
        for (i = 0; i < pool->count; i++) {
            const double u = fabs(dem->p.shear_rate * (pool->z[i] - dem->p.shear_z0));
            if (u > umax) umax = u;
        }
        if (umax * dem->p.implicit_dt > 0.25 * dem->lx) {
            ibm_log(&dem->log, IBM_LOG_ERROR, "dem: implicit_dt %g s carries the fastest agent %g m in one step (flow %g m/s), "
                    "more than a quarter of the periodic length lx = %g m; take implicit steps of at most %g s",
                    (double)dem->p.implicit_dt, umax * dem->p.implicit_dt, umax, (double)dem->lx, 0.25 * dem->lx / umax);
            return IBM_ERR_INVALID;
        }
    }
    /* FIRE's conventions (see RELAXATION): no dashpots (the velocities are
       fictitious); clusters are checked at the end of each step */
    gn = dem->p.gamma_n; gt = dem->p.gamma_t; ce = dem->p.cluster_every;
    dem->p.gamma_n = 0; dem->p.gamma_t = 0; dem->p.cluster_every = 0;
    dem->fire_on = true;
    dem->anchors_on = true;
    r = ibm__dem_begin(dem, pool, &call);
    if (r == IBM_OK) {
        call.fire = &fire;
        call.rep.fire = true;
        call.rep.stop = IBM_DEM_CONVERGED;
        for (s = 0; s < n && r == IBM_OK; s++) {
            uint64_t it = 0;
            bool done;
            if (!dem->packed) ibm__dem_pack(dem, pool);
            ibm__dem_implicit_start(dem, pool, &fire);
            done = ibm__dem_implicit_converged(dem, pool, &fire);
            while (!done && it < dem->p.max_steps) {
                bool check = (it + 1) % dem->p.check_every == 0 || it + 1 == dem->p.max_steps;
                r = ibm__dem_step(dem, pool, &call, check);
                if (r != IBM_OK) break;
                it++;
                if (check) {
                    if (!dem->packed) ibm__dem_pack(dem, pool);
                    done = ibm__dem_implicit_converged(dem, pool, &fire);
                }
            }
            if (r != IBM_OK) break;
            if (!done) call.rep.stop = IBM_DEM_STEP_CAP;
            dem->time += dem->p.implicit_dt;   /* events of this step carry its end time */
            if (ibm__dem_detecting(dem)) {
                ibm__dem_unpack(dem, pool);
                r = ibm__dem_detect(dem, pool, &call, false);
            }
        }
        call.rep.pressure = ibm_dem_pressure(dem);
        ibm__dem_end(dem, pool, &call, report);
    }
    dem->p.gamma_n = gn; dem->p.gamma_t = gt; dem->p.cluster_every = ce;
    dem->fire_on = false;
    dem->anchors_on = false;
    return r;
}

IBM_API ibm_result ibm_dem_phase(ibm_world *w, void *user)
{
    ibm_dem *dem = (ibm_dem *)user;
    ibm_dem_report rep;
    ibm_result r;
    double t0;
    uint64_t s0;
    IBM_ASSERT(w && dem);
    t0 = dem->time;
    s0 = dem->steps_total;
    if (dem->time < w->time) dem->time = w->time;
    r = ibm_dem_relax(dem, &w->pool, &rep);
    /* a phase that failed before keeping a step does not move the clock;
       one that kept steps (the pool holds their state) keeps their time */
    if (r != IBM_OK && dem->steps_total == s0) dem->time = t0;
    if (r == IBM_OK && rep.stop == IBM_DEM_STEP_CAP)
        ibm_log(&w->log, IBM_LOG_WARN, "mechanics: step cap %llu reached at pressure %g Pa (tolerance %g Pa)",
                (unsigned long long)dem->p.max_steps, rep.pressure, dem->p.pressure_tol);
    return r;
}

IBM_API double ibm_dem_pressure(const ibm_dem *dem)
{
    return dem->bio_volume > 0 ? dem->virial / (3.0 * dem->bio_volume) : 0.0;
}

IBM_API double ibm_dem_kinetic_energy(const ibm_pool *pool)
{
    size_t i;
    double ke = 0;
    for (i = 0; i < pool->count; i++)
        ke += 0.5 * (pool->mass[i] + pool->eps_mass[i]) *
              (pool->vx[i] * pool->vx[i] + pool->vy[i] * pool->vy[i] + pool->vz[i] * pool->vz[i]);
    return ke;
}

IBM_API double ibm_dem_contacts_per_agent(const ibm_dem *dem)
{
    return dem->n ? 2.0 * (double)dem->contacts / (double)dem->n : 0.0;
}

/* ---- 8. Clusters and detachment ---------------------------------------------- */

static uint32_t ibm__dem_find(uint32_t *uf, uint32_t a)
{
    while (uf[a] != a) { uf[a] = uf[uf[a]]; a = uf[a]; }
    return a;
}

static void ibm__dem_union(uint32_t *uf, uint32_t a, uint32_t b)
{
    a = ibm__dem_find(uf, a);
    b = ibm__dem_find(uf, b);
    if (a == b) return;
    /* the smaller index becomes the root: the result does not depend on the order of unions */
    if (a < b) uf[b] = a; else uf[a] = b;
}

/* Range of the link between i and j (0: no link possible) and its kind. */
IBM__DEM_INLINE ibm_real ibm__dem_link_range(const ibm_dem *dem, const ibm_pool *pool, uint32_t i, uint32_t j, ibm_dem_link *kind)
{
    ibm_real R = pool->outer_radius[i] + pool->outer_radius[j];
    if (dem->meps[i] + dem->meps[j] > 0) { *kind = IBM_DEM_LINK_EPS; return 2 * R; }
    *kind = IBM_DEM_LINK_CONTACT;
    return R * (1 + dem->p.link_slack);
}

IBM__DEM_INLINE ibm_real ibm__dem_wall_range(const ibm_dem *dem, const ibm_pool *pool, size_t i, ibm_dem_link *kind)
{
    ibm_real r = pool->outer_radius[i];
    if (dem->p.wall_adhesion && dem->meps[i] > 0) { *kind = IBM_DEM_LINK_WALL_EPS; return 2 * r; }
    *kind = IBM_DEM_LINK_WALL;
    return r * (1 + dem->p.link_slack);
}

/* Union-find over the current links (the list must be valid). The wall is
   node n. */
static void ibm__dem_components(ibm_dem *dem, const ibm_pool *pool)
{
    size_t k, n = pool->count;
    uint32_t *uf = dem->uf;
    for (k = 0; k <= n; k++) uf[k] = (uint32_t)k;
    for (k = 0; k < n; k++) {
        uint32_t i = dem->ord[k], e;
        for (e = dem->nb_start[k]; e < dem->nb_start[k + 1]; e++) {
            uint32_t w = dem->nb[e], j = w & IBM__DEM_JMASK, code = w >> 28;
            ibm_real dx = pool->x[i] - pool->x[j], dy = pool->y[i] - pool->y[j], dz = pool->z[i] - pool->z[j], rng;
            ibm_dem_link kind;
            if (code % 3 == 0) dx -= dem->lx; else if (code % 3 == 2) dx += dem->lx;
            if (code / 3 == 0) dy -= dem->ly; else if (code / 3 == 2) dy += dem->ly;
            rng = ibm__dem_link_range(dem, pool, i, j, &kind);
            if (dx * dx + dy * dy + dz * dz < rng * rng) ibm__dem_union(uf, i, j);
        }
    }
    if (dem->substratum) {
        for (k = 0; k < n; k++) {
            ibm_dem_link kind;
            if (pool->z[k] < ibm__dem_wall_range(dem, pool, k, &kind) || (dem->bed_on && dem->held[k]))   /* the held bed is attached */
                ibm__dem_union(uf, (uint32_t)k, (uint32_t)n);
        }
    }
}

#ifdef IBM__DEM_HAVE_AVX512
/* ibm__dem_components_packed's row k, eight list entries at a time: the
   same link test in the same operations (dx = x_i - x_j, then the shift;
   (dx^2 + dy^2) + dz^2 < rng^2), then the unions lane by lane in list order.
   The lanes whose j shares k's parent are left out as the one-at-a-time
   loop leaves them out, but with k's parent read once a chunk, so the
   forest may take another shape; the components, and so the roots after
   the final finds, are the same. The (x, y, z, r) halves of the eight P
   lines transposed as ibm__dem_t4x8 does. */
__attribute__((target("avx512f,avx512vl"))) static void ibm__dem_links512(const ibm_dem *dem, uint32_t *us, size_t k,
                                                                        const ibm_real *shx, const ibm_real *shy, ibm_real cs)
{
    const ibm_real *P = dem->P, *G = dem->G, *Pi = P + 8 * k;
    const uint32_t *nb = dem->nb;
    const uint32_t ee = dem->nb_start[k + 1];
    const __m512d xi = _mm512_set1_pd(Pi[0]), yi = _mm512_set1_pd(Pi[1]), zi = _mm512_set1_pd(Pi[2]), ri = _mm512_set1_pd(Pi[3]);
    const __m512d mei = _mm512_set1_pd(G[4 * k]), csv = _mm512_set1_pd(cs), two = _mm512_set1_pd(2.0), zero = _mm512_setzero_pd();
    const __m512i lo = _mm512_setr_epi64(0, 4, 1, 5, 8, 12, 9, 13), hi = _mm512_setr_epi64(2, 6, 3, 7, 10, 14, 11, 15);
    const __m256i jmask = _mm256_set1_epi32((int)IBM__DEM_JMASK), noshift = _mm256_set1_epi32((int)IBM__DEM_NOSHIFT);
    uint32_t e;
    for (e = dem->nb_start[k]; e < ee; e += 8) {
        const unsigned live = ee - e >= 8 ? 0xFFu : (1u << (ee - e)) - 1;
        /* dead lanes: copies of the first entry, masked out of the unions */
        const __m256i w = _mm256_mask_loadu_epi32(_mm256_set1_epi32((int)nb[e]), (__mmask8)live, nb + e);
        const __m256i jv = _mm256_and_si256(w, jmask), code = _mm256_srli_epi32(w, 28);
        /* the lanes whose j has another parent than k: the others are in k's
           component already (a union there changes nothing), so a chunk
           without such a lane needs no link test */
        const unsigned open = live & _mm256_cmpneq_epi32_mask(_mm256_i32gather_epi32((const int *)us, jv, 4),
                                                              _mm256_set1_epi32((int)us[k]));
        uint32_t j[8];
        __m512d l01, l23, l45, l67, a, b, c, d, dx, dy, dz, rng, mej;
        unsigned linked;
        if (!open) continue;
        _mm256_storeu_si256((__m256i *)j, jv);
#define IBM__DEM_TWO_LINES(p, q) _mm512_insertf64x4(_mm512_castpd256_pd512(_mm256_loadu_pd(P + 8 * (size_t)(p))), _mm256_loadu_pd(P + 8 * (size_t)(q)), 1)
        l01 = IBM__DEM_TWO_LINES(j[0], j[1]); l23 = IBM__DEM_TWO_LINES(j[2], j[3]);
        l45 = IBM__DEM_TWO_LINES(j[4], j[5]); l67 = IBM__DEM_TWO_LINES(j[6], j[7]);
#undef IBM__DEM_TWO_LINES
        a = _mm512_unpacklo_pd(l01, l23); b = _mm512_unpackhi_pd(l01, l23);
        c = _mm512_unpacklo_pd(l45, l67); d = _mm512_unpackhi_pd(l45, l67);
        dx = _mm512_sub_pd(xi, _mm512_permutex2var_pd(a, lo, c));
        dy = _mm512_sub_pd(yi, _mm512_permutex2var_pd(b, lo, d));
        dz = _mm512_sub_pd(zi, _mm512_permutex2var_pd(a, hi, c));
        if (_mm256_cmpneq_epi32_mask(code, noshift) & live) {
            /* 0.0 where a lane has no shift: x + 0.0 is x, or +0.0 for a -0.0, whose square is the same */
            dx = _mm512_add_pd(dx, _mm512_i32gather_pd(code, shx, 8));
            dy = _mm512_add_pd(dy, _mm512_i32gather_pd(code, shy, 8));
        }
        mej = _mm512_i32gather_pd(_mm256_slli_epi32(jv, 2), G, 8);   /* G[4 j]: m_eps_j */
        rng = _mm512_mul_pd(_mm512_mask_blend_pd(_mm512_cmp_pd_mask(_mm512_add_pd(mei, mej), zero, _CMP_GT_OQ), csv, two),
                            _mm512_add_pd(ri, _mm512_permutex2var_pd(b, hi, d)));
        linked = open & _mm512_cmp_pd_mask(_mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy)), _mm512_mul_pd(dz, dz)),
                                          _mm512_mul_pd(rng, rng), _CMP_LT_OQ);
        while (linked) {
            const int l = __builtin_ctz(linked);
            linked &= linked - 1;
            if (us[k] != us[j[l]]) ibm__dem_union(us, (uint32_t)k, j[l]);
        }
    }
}
#endif

/* ibm__dem_components from the packed state (a valid list in slots): the
   same links (ibm__dem_link_range and ibm__dem_wall_range on the P and G
   lines, which hold the pool's outer radii and EPS masses) and the same
   roots, each component's smallest pool index (the wall is node n), with uf
   flat in pool indices. The pairs are read in slot order, one P line and
   one G line per j, instead of five pool arrays at random j. agg_count holds
   the slots' forest (scratch: its users set it after the components). */
static void ibm__dem_components_packed(ibm_dem *dem)
{
    const size_t n = dem->n;
    const ibm_real *P = dem->P, *G = dem->G;
    const ibm_real cs = 1 + dem->p.link_slack;
    const uint32_t label = 0x80000000u;   /* a root's entry once labelled (slots < 2^28) */
    uint32_t *us = dem->agg_count, *uf = dem->uf;
    size_t k, i;
    IBM_ASSERT(dem->packed && dem->nb_slot && dem->list_valid);
    const uint32_t *nb = dem->nb, *st = dem->nb_start;
    ibm_real shx[9], shy[9];
    /* the shifts of ibm__dem_components: -lx, 0, +lx by code % 3 (subtracting lx is adding -lx, exactly) */
    ibm__dem_shifts(dem, shx, shy);
    const size_t pf_reach = IBM__DEM_PREFETCH_REACH(dem);
    for (k = 0; k <= n; k++) us[k] = (uint32_t)k;
    for (k = 0; k < n; k++) {
        const ibm_real *Pi = P + 8 * k;
        const ibm_real mei = G[4 * k];
        const uint32_t ee = st[k + 1];
#if defined(__GNUC__) || defined(__clang__)
        /* the P and G lines the rows first read about here (as the pair kernels' IBM__DEM_PREFETCH_ROW) */
        if (k + pf_reach < n) { __builtin_prefetch(P + 8 * (k + pf_reach), 0, 3); __builtin_prefetch(G + 4 * (k + pf_reach), 0, 3); }
#endif
        uint32_t e;
#ifdef IBM__DEM_HAVE_AVX512
        if (dem->simd > 2) { ibm__dem_links512(dem, us, k, shx, shy, cs); continue; }
#endif
        for (e = st[k]; e < ee; e++) {
            const uint32_t w = nb[e], j = w & IBM__DEM_JMASK, code = w >> 28;
            const ibm_real *Pj = P + 8 * (size_t)j;
            ibm_real dx, dy, dz, rng;
            /* k and j with one parent are in one component already: a union
               would change nothing, so the link is not tested (the test
               first, then the parents, read every P line of the row) */
            if (us[k] == us[j]) continue;
            dx = Pi[0] - Pj[0]; dy = Pi[1] - Pj[1]; dz = Pi[2] - Pj[2];
            rng = (mei + G[4 * (size_t)j] > 0 ? 2 : cs) * (Pi[3] + Pj[3]);   /* ibm__dem_link_range */
            if (code != IBM__DEM_NOSHIFT) { dx += shx[code]; dy += shy[code]; }
            if (dx * dx + dy * dy + dz * dz < rng * rng) ibm__dem_union(us, (uint32_t)k, j);
        }
    }
    if (dem->substratum) {
        for (k = 0; k < n; k++) {
            const ibm_real r = P[8 * k + 3];
            const ibm_real rng = dem->p.wall_adhesion && G[4 * k] > 0 ? 2 * r : r * cs;
            if (P[8 * k + 2] < rng || G[4 * k + 3] != 0) ibm__dem_union(us, (uint32_t)k, (uint32_t)n);   /* G[3]: held */
        }
    }
    for (k = 0; k <= n; k++) us[k] = ibm__dem_find(us, (uint32_t)k);   /* flat: each slot's root */
    /* visited in pool order, a component's first agent is its smallest pool index */
    for (i = 0; i <= n; i++) {
        const uint32_t p = i < n ? dem->inv[i] : (uint32_t)n, v = us[p];
        uint32_t lab;
        if (v & label) lab = v & ~label;                 /* p: a root already labelled */
        else if (us[v] & label) lab = us[v] & ~label;    /* its root: labelled */
        else { us[v] = label | (uint32_t)i; lab = (uint32_t)i; }
        uf[i] = lab;
    }
}

static bool ibm__dem_moved_packed(const ibm_dem *dem)
{
    size_t p;
    const ibm_real lim = 0.25 * dem->p.skin * dem->p.skin;
    for (p = 0; p < dem->n; p++) {
        const ibm_real *P = dem->P + 8 * p;
        ibm_real dx = P[0] - dem->x0[p], dy = P[1] - dem->y0[p], dz = P[2] - dem->z0[p];
        if (dx * dx + dy * dy + dz * dz > lim) return true;
    }
    return false;
}

static ibm_result ibm__dem_fresh_list(ibm_dem *dem, ibm_pool *pool)
{
    ibm_result r;
    if (dem->list_valid && dem->n == pool->count && !ibm__dem_moved(dem, pool)) return IBM_OK;
    ibm__dem_agent_data(dem, pool);
    r = ibm__dem_build(dem, pool, false);
    if (r == IBM_OK) ibm__dem_bound_now(dem);
    ibm__dem_unpack(dem, pool);
    return r;
}

IBM_API ibm_result ibm_dem_clusters(ibm_dem *dem, ibm_pool *pool, uint32_t *component,
                                    unsigned char *attached, size_t *n_components)
{
    size_t i, n = pool->count, nc = 0;
    uint32_t wall;
    ibm_result r;
    IBM_ASSERT(dem && pool);
    r = ibm__dem_validate_pool(dem, pool);
    if (r != IBM_OK) return r;
    ibm__dem_agent_data(dem, pool);
    r = ibm__dem_build(dem, pool, false);
    if (r == IBM_OK) ibm__dem_bound_now(dem);
    ibm__dem_unpack(dem, pool);
    if (r != IBM_OK) return r;
    ibm__dem_components(dem, pool);
    wall = ibm__dem_find(dem->uf, (uint32_t)n);
    for (i = 0; i <= n; i++) dem->agg_count[i] = 0xFFFFFFFFu;
    for (i = 0; i < n; i++) {
        uint32_t root = ibm__dem_find(dem->uf, (uint32_t)i);
        if (dem->agg_count[root] == 0xFFFFFFFFu) dem->agg_count[root] = (uint32_t)nc++;
        if (component) component[i] = dem->agg_count[root];
        if (attached) attached[i] = (unsigned char)(dem->substratum && root == wall);
    }
    if (n_components) *n_components = nc;
    return IBM_OK;
}

static int ibm__dem_cmp_u64(uint64_t a, uint64_t b) { return a < b ? -1 : a > b ? 1 : 0; }

static bool ibm__dem_has_id(const ibm_dem *dem, uint64_t id)
{
    size_t lo = 0, hi = dem->n_detached_ids;
    while (lo < hi) {
        size_t mid = lo + (hi - lo) / 2;
        int c = ibm__dem_cmp_u64(dem->detached_ids[mid], id);
        if (c == 0) return true;
        if (c < 0) lo = mid + 1; else hi = mid;
    }
    return false;
}

/* The attachment baseline of a call: as now, except agents remembered as
   detached (or whose parent was). */
static ibm_result ibm__dem_restore_detached(ibm_dem *dem, ibm_pool *pool, bool uf_ready)
{
    size_t i, n = pool->count;
    uint32_t wall;
    if (!uf_ready) ibm__dem_components(dem, pool);
    wall = ibm__dem_find(dem->uf, (uint32_t)n);
    for (i = 0; i < n; i++) {
        bool att = dem->substratum && ibm__dem_find(dem->uf, (uint32_t)i) == wall;
        if (att && dem->n_detached_ids && (ibm__dem_has_id(dem, pool->id[i]) || ibm__dem_has_id(dem, pool->parent[i]))) att = false;
        dem->attached[i] = (unsigned char)att;
    }
    return IBM_OK;
}

static void ibm__dem_sift(uint64_t *a, size_t root, size_t n)
{
    for (;;) {
        size_t c = 2 * root + 1;
        uint64_t t;
        if (c >= n) return;
        if (c + 1 < n && a[c + 1] > a[c]) c++;
        if (a[root] >= a[c]) return;
        t = a[root]; a[root] = a[c]; a[c] = t;
        root = c;
    }
}

static void ibm__dem_save_detached(ibm_dem *dem, const ibm_pool *pool)
{
    size_t i, n = 0, k;
    uint64_t *a = dem->detached_ids;
    for (i = 0; i < pool->count; i++) if (!dem->attached[i]) a[n++] = pool->id[i];
    for (k = n / 2; k-- > 0;) ibm__dem_sift(a, k, n);
    for (k = n; k-- > 1;) { uint64_t t = a[0]; a[0] = a[k]; a[k] = t; ibm__dem_sift(a, 0, k); }
    dem->n_detached_ids = n;
}

/* Finds components that lost their link to the substratum since the last
   check, reports them (and removes them if asked). */
/* uf_ready: the caller has computed the components of the current, fresh
   list (ibm__dem_components_packed before the unpack). */
static ibm_result ibm__dem_detect(ibm_dem *dem, ibm_pool *pool, ibm__dem_call *call, bool uf_ready)
{
    size_t i, k, n = pool->count, events = 0;
    uint32_t wall;
    ibm_result r;
    if (!uf_ready) {
        r = ibm__dem_fresh_list(dem, pool);
        if (r != IBM_OK) return r;
        ibm__dem_components(dem, pool);
    }
    wall = ibm__dem_find(dem->uf, (uint32_t)n);
    /* a root is "new" when its component is unattached and held an attached agent */
    for (i = 0; i <= n; i++) { dem->agg_count[i] = 0; dem->agg_kind[i] = 0; }
    for (i = 0; i < n; i++) {
        uint32_t root = ibm__dem_find(dem->uf, (uint32_t)i);
        bool att = dem->substratum && root == wall;
        if (!att && dem->attached[i]) dem->agg_kind[root] = 1;
        dem->attached[i] = (unsigned char)att;
        dem->uf[i] = root;   /* flatten: uf[i] is the root from here on */
    }
    for (i = 0; i < n; i++) {
        uint32_t root = dem->uf[i];
        dem->mark[i] = dem->agg_kind[root];
        if (!dem->mark[i]) continue;
        if (dem->agg_count[root] == 0) {
            dem->agg_vol[root] = 0; dem->agg_bio[root] = 0; dem->agg_ratio[root] = HUGE_VAL;
            dem->agg_a[root] = 0; dem->agg_b[root] = 0; dem->agg_min[root] = pool->id[i];
            events++;
        }
        dem->agg_count[root]++;
        dem->agg_vol[root] += 4.0 / 3.0 * IBM__DEM_PI * pool->outer_radius[i] * pool->outer_radius[i] * pool->outer_radius[i];
        dem->agg_bio[root] += dem->mt[i];
        if (pool->id[i] < dem->agg_min[root]) dem->agg_min[root] = pool->id[i];
        if (dem->substratum) {
            ibm_dem_link kind;
            ibm_real ratio = pool->z[i] / ibm__dem_wall_range(dem, pool, i, &kind);
            if (ratio < dem->agg_ratio[root]) {
                dem->agg_ratio[root] = ratio; dem->agg_a[root] = pool->id[i]; dem->agg_b[root] = 0;
                dem->agg_kind[root] = (unsigned char)(16 + kind);
            }
        }
    }
    if (events == 0) return IBM_OK;
    /* the broken link closest to its range, over list pairs that leave a new cluster */
    for (k = 0; k < n; k++) {
        uint32_t ii = dem->ord[k], e;
        for (e = dem->nb_start[k]; e < dem->nb_start[k + 1]; e++) {
            uint32_t w = dem->nb[e], j = w & IBM__DEM_JMASK, code = w >> 28, a, b, root;
            ibm_real dx, dy, dz, ratio;
            ibm_dem_link kind;
            if (dem->uf[ii] == dem->uf[j] || (!dem->mark[ii] && !dem->mark[j])) continue;
            dx = pool->x[ii] - pool->x[j]; dy = pool->y[ii] - pool->y[j]; dz = pool->z[ii] - pool->z[j];
            if (code % 3 == 0) dx -= dem->lx; else if (code % 3 == 2) dx += dem->lx;
            if (code / 3 == 0) dy -= dem->ly; else if (code / 3 == 2) dy += dem->ly;
            ratio = sqrt(dx * dx + dy * dy + dz * dz) / ibm__dem_link_range(dem, pool, ii, j, &kind);
            /* a link between two new clusters counts for both */
            for (a = 0; a < 2; a++) {
                uint32_t in = a ? j : ii, out = a ? ii : j;
                if (!dem->mark[in]) continue;
                root = dem->uf[in];
                b = (uint32_t)kind;
                if (ratio < dem->agg_ratio[root]) {
                    dem->agg_ratio[root] = ratio; dem->agg_a[root] = pool->id[in]; dem->agg_b[root] = pool->id[out];
                    dem->agg_kind[root] = (unsigned char)(16 + b);
                }
            }
        }
    }
    for (i = 0; i < n; i++) {
        uint32_t root = dem->uf[i];
        ibm_dem_detachment ev;
        if (!dem->mark[i] || root != (uint32_t)i) continue;   /* once per cluster, at its root */
        memset(&ev, 0, sizeof ev);
        ev.time = dem->time;
        ev.agents = dem->agg_count[root];
        ev.volume = dem->agg_vol[root];
        ev.biomass = dem->agg_bio[root];
        ev.id = dem->agg_min[root];
        ev.last_link = dem->agg_kind[root] >= 16 ? (ibm_dem_link)(dem->agg_kind[root] - 16) : IBM_DEM_LINK_NONE;
        ev.link_a = dem->agg_a[root];
        ev.link_b = dem->agg_b[root];
        ev.link_ratio = dem->agg_ratio[root];
        ev.removed = dem->p.remove_detached;
        dem->detachments_total++;
        if (dem->on_detach) dem->on_detach(dem->user, &ev);
    }
    if (dem->p.remove_detached) {
        for (i = n; i-- > 0;) {
            if (dem->mark[i]) {
                ibm__dem_remove(dem, pool, i);
                call->rep.removed_detached++;
            }
        }
        r = ibm__dem_build(dem, pool, false);
        if (r != IBM_OK) return r;
        ibm__dem_eval(dem, pool, false);
    }
    return IBM_OK;
}

/* ---- Snapshot (see the declaration) ------------------------------------------ */

IBM_API ibm_result ibm_dem_snapshot(void *object, ibm_snapshot *s)
{
    ibm_dem *dem = (ibm_dem *)object;
    double clock[3];                 /* time, virial, bio_volume */
    uint64_t count[6];               /* steps, list builds, detachments, contacts, detached ids, list agents */
    uint32_t since_sort;
    size_t k;
    clock[0] = dem->time; clock[1] = dem->virial; clock[2] = dem->bio_volume;
    count[0] = dem->steps_total; count[1] = dem->list_builds_total; count[2] = (uint64_t)dem->detachments_total;
    count[3] = (uint64_t)dem->contacts; count[4] = (uint64_t)dem->n_detached_ids;
    count[5] = (uint64_t)dem->n;
    since_sort = dem->builds_since_sort;
    ibm_snap_begin_section(s, "DEM ", 1);
    if (ibm_snap_writing(s)) {
        ibm_snap_put(s, clock, sizeof clock);
        ibm_snap_put(s, count, sizeof count);
        ibm_snap_put(s, &since_sort, sizeof since_sort);
    } else {
        ibm_snap_get(s, clock, sizeof clock);
        ibm_snap_get(s, count, sizeof count);
        ibm_snap_get(s, &since_sort, sizeof since_sort);
        if (s->err != IBM_OK) return s->err;
        if (count[4] > (uint64_t)dem->capacity || count[5] > (uint64_t)dem->capacity) {
            char msg[160];
            ibm_format(msg, sizeof msg, "the dem snapshot holds %llu detached ids of %llu agents; this dem has capacity %zu",
                       (unsigned long long)count[4], (unsigned long long)count[5], dem->capacity);
            ibm_snap_error(s, IBM_ERR_INVALID, msg);
            return s->err;
        }
        if (count[4] * sizeof(uint64_t) > s->cap - s->pos) { ibm_snap_error(s, IBM_ERR_FORMAT, "truncated"); return s->err; }
        /* the look-up is a binary search: the set must be strictly increasing */
        for (k = 1; k < (size_t)count[4]; k++) {
            uint64_t a, b;
            memcpy(&a, s->buf + s->pos + 8 * (k - 1), 8);
            memcpy(&b, s->buf + s->pos + 8 * k, 8);
            if (a >= b) { ibm_snap_error(s, IBM_ERR_FORMAT, "the detached ids are not sorted"); return s->err; }
        }
        if (!(clock[0] == clock[0] && clock[0] - clock[0] == 0)) {
            ibm_snap_error(s, IBM_ERR_FORMAT, "the dem clock is not finite");
            return s->err;
        }
    }
    ibm_snap_array(s, dem->detached_ids, (size_t)count[4] * sizeof(uint64_t));
    ibm_snap_end_section(s);
    if (s->mode == IBM_SNAP_LOAD && s->err == IBM_OK) {
        dem->time = clock[0]; dem->virial = clock[1]; dem->bio_volume = clock[2];
        dem->steps_total = count[0]; dem->list_builds_total = count[1];
        dem->detachments_total = (size_t)count[2]; dem->contacts = (size_t)count[3];
        dem->n_detached_ids = (size_t)count[4];
        dem->builds_since_sort = since_sort;
        /* the pool was replaced: nothing of the last list applies */
        dem->list_valid = false;
        dem->packed = false;
        dem->nb_slot = false;
        dem->walls_due = false;
        dem->n = (size_t)count[5];
    }
    return s->err;
}

#ifdef __cplusplus
}
#endif
#endif /* IBM_DEM_IMPL */
