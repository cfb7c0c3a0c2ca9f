/* ---- swarmshape: fmax and fmin inline (prepended to a design's generated source) ----
   CasADi writes max(0, g) as casadi_fmax, which calls libm's fmax: at -O3 without
   -ffinite-math-only GCC keeps that a call through the PLT, once for every pair within r
   and every robot at every evaluation.  These give the same values as glibc's fmax and
   fmin (tested against them, tests/test_codegen.py): the larger (smaller) of two numbers,
   the second operand when they compare equal (so fmax(0.0, -0.0) is -0.0), the number
   when one operand is NaN, and the first when both are. */
#include <math.h>
static inline double ss_fmax(double x, double y) { return (x > y || y != y) ? x : y; }
static inline double ss_fmin(double x, double y) { return (x < y || y != y) ? x : y; }
#define fmax(x, y) ss_fmax(x, y)
#define fmin(x, y) ss_fmin(x, y)
