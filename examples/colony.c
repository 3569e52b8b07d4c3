/* colony: a few HET cells on the substratum grow at a fixed bulk substrate
   concentration (no grid, no mechanics) and the program prints what they did:
   the smallest program on the core header alone (`make run` runs the scene
   runner, examples/ibm.c). */
#define IBM_IMPLEMENTATION
#include "ibm.h"
#include <stdio.h>

static void print_log(void *user, ibm_log_level level, const char *msg)
{
    (void)user;
    fprintf(stderr, "%s: %s\n", level == IBM_LOG_ERROR ? "error" : "note", msg);
}

static ibm_result report(ibm_world *w, void *user)
{
    ibm_stats s;
    (void)user;
    ibm_world_stats(w, &s);
    printf("%6.2f h %7zu agents: %5zu HET %5zu EPS %4zu inert  biomass %.3e kg  height %5.1f um  volume %.4f %%\n",
           w->time / 3600.0, s.agents, s.agents_group[IBM_HET], s.agents_group[IBM_EPS],
           s.agents_group[IBM_INERT], s.biomass_group[IBM_HET], s.mean_height * 1e6,
           100 * s.biofilm_volume_fraction);
    return IBM_OK;
}

int main(void)
{
    ibm_world_desc d = ibm_world_default_desc();   /* Table 1 of the paper */
    ibm_world *w = NULL;
    ibm_real bulk[1] = { 1e-4 };                    /* S_S (kg/m^3), Table 1 */
    ibm_stop stop;
    ibm_stop_reason why;
    ibm_result r;
    int i;
    d.capacity = 200000;
    d.logger.fn = print_log;
    if (ibm_world_create(&d, &w) != IBM_OK) return 1;
    for (i = 0; i < 4; i++)
        ibm_world_add_agent(w, IBM_HET, (12.5 + 25.0 * i) * 1e-6, 20e-6, 0.5e-6, 0, NULL);
    ibm_pool_fill_conc(&w->pool, bulk);
    if (ibm_world_add_phase(w, "biology", ibm_bio_phase, NULL, 1, 0) != IBM_OK ||
        ibm_world_add_phase(w, "report", report, NULL, 18, 30) != IBM_OK) return 1;   /* report: every 5 h */
    memset(&stop, 0, sizeof stop);
    stop.time = 20 * 3600.0;
    stop.agents = 150000;
    r = ibm_run(w, &stop, &why);
    report(w, NULL);
    printf("stopped: %s after %llu steps; %llu divisions, %llu EPS excretions, %llu deaths\n",
           why == IBM_STOPPED_TIME ? "end time" : why == IBM_STOPPED_AGENTS ? "agent limit" : ibm_result_string(r),
           (unsigned long long)w->step, (unsigned long long)w->total.divisions,
           (unsigned long long)w->total.excretions, (unsigned long long)w->total.deaths);
    ibm_world_destroy(w);
    return r == IBM_OK ? 0 : 1;
}
