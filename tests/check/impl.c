/* Compile check: the implementation of every header, no main. */
#define IBM_IMPLEMENTATION
#include "ibm.h"
#include "ibm_grid.h"
#include "ibm_dem.h"
