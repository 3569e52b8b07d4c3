/* ibm_dem.h - mechanics: DEM relaxation, adhesion, shear, detachment for ibm.h.   v0.1.0

   Include ibm.h first. Define IBM_IMPLEMENTATION (or IBM_DEM_IMPL) in one
   file before including it to compile the implementation.
   (This module is being filled in; see the issue tracker.)
*/
#ifndef IBM_DEM_INCLUDED
#define IBM_DEM_INCLUDED
#ifndef IBM_INCLUDED
#error "include ibm.h before ibm_dem.h"
#endif

#define IBM_DEM_VERSION_MAJOR 0
#define IBM_DEM_VERSION_MINOR 1
#define IBM_DEM_VERSION_PATCH 0

#ifdef __cplusplus
extern "C" {
#endif

IBM_API const char *ibm_dem_version(void);

#ifdef __cplusplus
}
#endif
#endif /* IBM_DEM_INCLUDED */

#if (defined(IBM_IMPLEMENTATION) || defined(IBM_DEM_IMPL)) && !defined(IBM__DEM_IMPL_DONE)
#define IBM__DEM_IMPL_DONE
IBM_API const char *ibm_dem_version(void) { return "0.1.0"; }
#endif
