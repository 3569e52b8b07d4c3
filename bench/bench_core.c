/* Benchmark of the core (ibm.h): the biological step, the kinetics
   evaluation, the diagnostics and a snapshot's save and load, per agent. Prints a table,
   asserts nothing. Best of 5 runs of each; times from clock_gettime. */
#define _POSIX_C_SOURCE 200809L
#define IBM_IMPLEMENTATION
#include "ibm.h"
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* n agents of the Table 1 preset spread over the paper's box. */
static ibm_world *colony(size_t n, int nitrifier)
{
    ibm_world_desc d = ibm_world_default_desc();
    ibm_world *w = NULL;
    ibm_rng r = ibm_rng_make(1, 0, 0, IBM_RNG_USER);
    ibm_real conc[5] = { 1e-4, 1e-3, 1e-3, 1e-4, 1e-4 };
    size_t i;
    if (nitrifier) ibm_kinetics_preset_nitrifier(&d.kinetics);
    d.capacity = 3 * n;
    if (ibm_world_create(&d, &w) != IBM_OK) exit(1);
    for (i = 0; i < n; i++) {
        int g = nitrifier ? (int)(i % 3) : IBM_HET;
        ibm_real m = ibm_world_mass_of_diameter(w, g, 0.9e-6 + 0.4e-6 * ibm_rng_uniform(&r));
        ibm_world_add_agent(w, g, 100e-6 * ibm_rng_uniform(&r), 40e-6 * ibm_rng_uniform(&r),
                            30e-6 * ibm_rng_uniform(&r), m, NULL);
    }
    ibm_pool_fill_conc(&w->pool, conc);
    return w;
}

int main(void)
{
    size_t sizes[2] = { 10000, 100000 };
    int k, rep, nit;
    printf("ibm.h %s core benchmark; compiled with the Makefile's flags (-O2 -g -ffp-contract=off)\n", IBM_VERSION_STRING);
    printf("best of 5; one biological step (1000 s) of cells of 0.9-1.3 um at fixed concentrations\n\n");
    printf("| kinetics | agents | divisions + excretions in the step | bio step (ns/agent) | kinetics eval (ns/call) | diagnostics (ns/agent) | snapshot save (ns/agent) | snapshot load (ns/agent) |\n");
    printf("|---|---|---|---|---|---|---|---|\n");
    for (nit = 0; nit < 2; nit++)
    for (k = 0; k < 2; k++) {
        size_t n = sizes[k];
        double best_bio = 1e30, best_eval = 1e30, best_diag = 1e30, best_snap = 1e30, best_load = 1e30;
        unsigned long long events = 0;
        for (rep = 0; rep < 5; rep++) {
            ibm_world *w = colony(n, nit);
            ibm_stats st;
            ibm_rates rt;
            ibm_real c[5] = { 1e-4, 1e-3, 1e-3, 1e-4, 1e-4 }, sink = 0;
            ibm_snap_fn fns[1] = { ibm_world_snapshot };
            void *objs[1];
            size_t bytes, i;
            unsigned char *buf;
            double t0 = now();
            if (ibm_bio_step(w) != IBM_OK) return 1;
            if (now() - t0 < best_bio) best_bio = now() - t0;
            events = (unsigned long long)(w->ledger.divisions + w->ledger.excretions);
            t0 = now();
            for (i = 0; i < 100000; i++) {
                c[0] = 1e-4 * (double)(i & 15);
                ibm_kinetics_eval(&w->kin, c, -1, &rt);
                sink += rt.q[0][0];
            }
            if ((now() - t0) / 1e5 < best_eval) best_eval = (now() - t0) / 1e5;
            t0 = now();
            ibm_world_stats(w, &st);
            if (now() - t0 < best_diag) best_diag = now() - t0;
            objs[0] = w;
            bytes = ibm_snapshot_size(fns, objs, 1);
            buf = (unsigned char *)malloc(bytes);
            t0 = now();
            if (ibm_snapshot_save(fns, objs, 1, buf, bytes, NULL, NULL) != IBM_OK) return 1;
            if (now() - t0 < best_snap) best_snap = now() - t0;
            /* the load checks every section, then applies it (the same world: its state comes back as it was) */
            t0 = now();
            if (ibm_snapshot_load(fns, objs, 1, buf, bytes, NULL) != IBM_OK) return 1;
            if (now() - t0 < best_load) best_load = now() - t0;
            free(buf);
            if (sink == 12345) printf("?");
            ibm_world_destroy(w);
        }
        printf("| %s | %zu | %llu | %.1f | %.1f | %.1f | %.1f | %.1f |\n", nit ? "nitrifier (5 solutes, 17 processes)" : "Table 1 (1 solute, 4 processes)",
               n, events, 1e9 * best_bio / (double)n, 1e9 * best_eval, 1e9 * best_diag / (double)n, 1e9 * best_snap / (double)n,
               1e9 * best_load / (double)n);
    }
    return 0;
}
