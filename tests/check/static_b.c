/* The second unit of the IBM_STATIC check. */
#define IBM_STATIC
#define IBM_IMPLEMENTATION
#include "ibm.h"
#include "ibm_grid.h"
#include "ibm_dem.h"

int static_b_agents(void);
int static_b_agents(void)
{
    ibm_world_desc d = ibm_world_default_desc();
    ibm_world *w = NULL;
    int n;
    d.capacity = 4;
    if (ibm_world_create(&d, &w) != IBM_OK) return -1;
    ibm_world_add_agent(w, IBM_HET, 1e-6, 1e-6, 1e-6, 0, NULL);
    n = (int)w->pool.count;
    ibm_world_destroy(w);
    return n;
}
