/* fmi3_api.h: the standard's fmi3Functions.h as the FMI 3.0 layer and its test host include it.
 *
 * fmpy's copy of the FMI 3.0.0 headers declares the preemption callbacks as "void f()" (3.0.1 says
 * "(void)"): the only lines of a standard header that -Werror refuses, so -Wstrict-prototypes is
 * off for this one include. */
#ifndef MRCOSIM_FMI3_API_H
#define MRCOSIM_FMI3_API_H

#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wstrict-prototypes"
#endif
#include "fmi3Functions.h"
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif

#endif
