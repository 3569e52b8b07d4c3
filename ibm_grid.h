/* ibm_grid.h - nutrient fields and steady-state solvers for ibm.h.   v0.1.0

   Include ibm.h first. Define IBM_IMPLEMENTATION (or IBM_GRID_IMPL) in one
   file before including it to compile the implementation.
   (This module is being filled in; see the issue tracker.)
*/
#ifndef IBM_GRID_INCLUDED
#define IBM_GRID_INCLUDED
#ifndef IBM_INCLUDED
#error "include ibm.h before ibm_grid.h"
#endif

#define IBM_GRID_VERSION_MAJOR 0
#define IBM_GRID_VERSION_MINOR 1
#define IBM_GRID_VERSION_PATCH 0

#ifdef __cplusplus
extern "C" {
#endif

IBM_API const char *ibm_grid_version(void);

#ifdef __cplusplus
}
#endif
#endif /* IBM_GRID_INCLUDED */

#if (defined(IBM_IMPLEMENTATION) || defined(IBM_GRID_IMPL)) && !defined(IBM__GRID_IMPL_DONE)
#define IBM__GRID_IMPL_DONE
IBM_API const char *ibm_grid_version(void) { return "0.1.0"; }
#endif
