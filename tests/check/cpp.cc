// Compile check: each header (HEADER) and the implementations as C++11.
#define IBM_IMPLEMENTATION
#include "ibm.h"
#include HEADER
#include "ibm.h"

int main()
{
    ibm_world_desc d = ibm_world_default_desc();
    ibm_world *w = 0;
    d.capacity = 16;
    if (ibm_world_create(&d, &w) != IBM_OK) return 1;
    ibm_world_destroy(w);
    return 0;
}
