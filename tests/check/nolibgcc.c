/* Link check: the implementations need libc and libm only. make check
   links this with -nodefaultlibs -lc -lm (no libgcc: the CPU dispatch of
   ibm_dem.h must not call __builtin_cpu_supports, whose
   __cpu_indicator_init lives there) and runs it: a world, a grid and the
   mechanics, a few steps of each, every kernel the CPU allows. */
#define IBM_IMPLEMENTATION
#include "ibm.h"
#include "ibm_grid.h"
#include "ibm_dem.h"

int main(void)
{
    ibm_world_desc d = ibm_world_default_desc();
    ibm_world *w = NULL;
    ibm_grid *g = NULL;
    ibm_dem *dem = NULL;
    ibm_grid_desc gd;
    ibm_dem_desc dd;
    int i, ok;
    d.capacity = 256;
    if (ibm_world_create(&d, &w) != IBM_OK) return 1;
    for (i = 0; i < 40; i++)
        if (ibm_world_add_agent(w, IBM_HET, (5.0 + 2.1 * (i % 8)) * 1e-6, (5.0 + 2.1 * (i / 8)) * 1e-6, 0.5e-6, 0, NULL) != IBM_OK) return 1;
    gd = ibm_grid_desc_of_world(w);
    if (ibm_grid_create(&gd, &g) != IBM_OK) return 1;
    if (ibm_grid_fill(g, IBM_SUB, gd.params.bulk[IBM_SUB]) != IBM_OK) return 1;
    dd = ibm_dem_desc_for_world(w);
    if (ibm_dem_create(&dd, &dem) != IBM_OK) return 1;
    if (ibm_world_add_phase(w, "biology", ibm_bio_phase, NULL, 1, 0) != IBM_OK) return 1;
    if (ibm_world_add_phase(w, "chemistry", ibm_grid_phase, g, 1, 10) != IBM_OK) return 1;
    if (ibm_world_add_phase(w, "mechanics", ibm_dem_phase, dem, 1, 20) != IBM_OK) return 1;
    ok = ibm_grid_phase(w, g) == IBM_OK;
    for (i = 0; i < 3 && ok; i++) ok = ibm_world_step(w) == IBM_OK;
    ok = ok && dem->simd >= 0 && dem->simd <= 3;
    ibm_dem_destroy(dem);
    ibm_grid_destroy(g);
    ibm_world_destroy(w);
    return ok ? 0 : 1;
}
