#pragma GCC diagnostic pop

/* ---- swarmshape wrappers: fixed-size work arrays on the stack, no allocation ---- */
#include <math.h>
#include "@prefix@_controller.h"

#define @MACRO@_SZ_ARG @sz_arg@
#define @MACRO@_SZ_RES @sz_res@
#define @MACRO@_SZ_IW @sz_iw@
#define @MACRO@_SZ_W @sz_w@

int @prefix@_pair(const double xi[@MACRO@_DIM], const double xj[@MACRO@_DIM], const double vi[@MACRO@_DIM], const double vj[@MACRO@_DIM],
                    double force[@MACRO@_DIM], double force_dot[@MACRO@_DIM]) {
  const casadi_real* arg[@MACRO@_SZ_ARG];
  casadi_real* res[@MACRO@_SZ_RES];
  casadi_int iw[@MACRO@_SZ_IW];
  casadi_real w[@MACRO@_SZ_W];
  arg[0] = xi; arg[1] = xj; arg[2] = vi; arg[3] = vj;
  res[0] = force; res[1] = force_dot; res[2] = 0;
  return ss_pair(arg, res, iw, w, 0);
}

int @prefix@_region(double t, const double x[@MACRO@_DIM], double f[@MACRO@_NOBJ], double xi[@MACRO@_DIM]) {
  const casadi_real* arg[@MACRO@_SZ_ARG];
  casadi_real* res[@MACRO@_SZ_RES];
  casadi_int iw[@MACRO@_SZ_IW];
  casadi_real w[@MACRO@_SZ_W];
  arg[0] = &t; arg[1] = x;
  res[0] = f; res[1] = xi;
  return ss_region(arg, res, iw, w, 0);
}

int @prefix@_control(double t, const double x[@MACRO@_DIM], const double v[@MACRO@_DIM], const double theta_hat[@MACRO@_NPARAM],
                       double alpha, int count, const double neighbour_x[][@MACRO@_DIM], const double neighbour_v[][@MACRO@_DIM],
                       double u[@MACRO@_DIM], double theta_hat_dot[@MACRO@_NPARAM]) {
  const casadi_real* arg[@MACRO@_SZ_ARG];
  casadi_real* res[@MACRO@_SZ_RES];
  casadi_int iw[@MACRO@_SZ_IW];
  casadi_real w[@MACRO@_SZ_W];
  double rho[@MACRO@_DIM], rhod[@MACRO@_DIM], f[@MACRO@_DIM], fd[@MACRO@_DIM];
  int k, d, flag;
  if (count < 0 || count > @MACRO@_MAX_NEIGHBOURS) return -1;
  for (d = 0; d < @MACRO@_DIM; ++d) {
    rho[d] = 0.0;
    rhod[d] = 0.0;
  }
  for (k = 0; k < count; ++k) {
    flag = @prefix@_pair(x, neighbour_x[k], v, neighbour_v[k], f, fd);
    if (flag) return flag;
    for (d = 0; d < @MACRO@_DIM; ++d) {
      rho[d] += f[d];
      rhod[d] += fd[d];
    }
  }
  arg[0] = &t; arg[1] = x; arg[2] = v; arg[3] = theta_hat; arg[4] = rho; arg[5] = rhod; arg[6] = &alpha;
  res[0] = u; res[1] = theta_hat_dot;
  flag = ss_control(arg, res, iw, w, 0);
  if (flag) return flag;
  for (d = 0; d < @MACRO@_DIM; ++d) if (!isfinite(u[d])) return -2;
  for (d = 0; d < @MACRO@_NPARAM; ++d) if (!isfinite(theta_hat_dot[d])) return -2;
  return 0;
}
