/* Compile check: IBM_STATIC, a private copy of the kernel in each of two units. */
#define IBM_STATIC
#define IBM_IMPLEMENTATION
#include "ibm.h"
#include "ibm_grid.h"
#include "ibm_dem.h"

int static_b_agents(void);

int main(void)
{
    ibm_world_desc d = ibm_world_default_desc();
    ibm_world *w = NULL;
    d.capacity = 16;
    if (ibm_world_create(&d, &w) != IBM_OK) return 1;
    ibm_world_destroy(w);
    return static_b_agents() == 1 ? 0 : 1;
}
