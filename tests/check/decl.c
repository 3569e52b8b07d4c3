/* Compile check: declarations only; the implementation is in impl.c. */
#include "ibm.h"
#include "ibm_grid.h"
#include "ibm_dem.h"

int main(void)
{
    ibm_world_desc d = ibm_world_default_desc();
    ibm_world *w = NULL;
    d.capacity = 16;
    if (ibm_world_create(&d, &w) != IBM_OK) return 1;
    ibm_world_destroy(w);
    return ibm_grid_version()[0] && ibm_dem_version()[0] ? 0 : 1;
}
