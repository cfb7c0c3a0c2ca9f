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

/* The K = @MACRO@_MAX_NEIGHBOURS nearest of count > K neighbours by squared distance to x (NaN last), ties
 * by the lower index, written to chosen[] in increasing index order.  A partial insertion sort over one
 * pass: O(count K), on the stack. */
static void @prefix@_nearest(const double x[@MACRO@_DIM], int count, const double neighbour_x[][@MACRO@_DIM],
                               int chosen[@MACRO@_MAX_NEIGHBOURS]) {
  double best[@MACRO@_MAX_NEIGHBOURS];
  int kept = 0, k, j, d, index;
  for (k = 0; k < count; ++k) {
    double dist = 0.0;
    for (d = 0; d < @MACRO@_DIM; ++d) {
      const double e = neighbour_x[k][d] - x[d];
      dist += e * e;
    }
    if (isnan(dist)) dist = HUGE_VAL;
    if (kept == @MACRO@_MAX_NEIGHBOURS && !(dist < best[kept - 1])) continue;
    j = kept < @MACRO@_MAX_NEIGHBOURS ? kept++ : kept - 1;
    /* strictly nearer ones move up: an equal distance keeps the lower index first */
    for (; j > 0 && dist < best[j - 1]; --j) {
      best[j] = best[j - 1];
      chosen[j] = chosen[j - 1];
    }
    best[j] = dist;
    chosen[j] = k;
  }
  for (k = 1; k < kept; ++k) {
    index = chosen[k];
    for (j = k; j > 0 && chosen[j - 1] > index; --j) chosen[j] = chosen[j - 1];
    chosen[j] = index;
  }
}

/* Delta rho_i (12), its time derivative and (share != 0) gamma k_p 1/2 sum_j Q_ij from the neighbours
 * @prefix@_step uses: all of them, or the K nearest when count > K.  Returns 0, @MACRO@_MORE_NEIGHBOURS or -2. */
static int @prefix@_neighbours(const double x[@MACRO@_DIM], const double v[@MACRO@_DIM], int count,
                                 const double neighbour_x[][@MACRO@_DIM], const double neighbour_v[][@MACRO@_DIM],
                                 double rho[@MACRO@_DIM], double rhod[@MACRO@_DIM], double* share) {
  const casadi_real* arg[@MACRO@_SZ_ARG];
  casadi_real* res[@MACRO@_SZ_RES];
  casadi_int iw[@MACRO@_SZ_IW];
  casadi_real w[@MACRO@_SZ_W];
  int chosen[@MACRO@_MAX_NEIGHBOURS] = {0}; /* filled by the selection; initialised for gcc's -Wmaybe-uninitialized at K = 1 */
  double f[@MACRO@_DIM], fd[@MACRO@_DIM], q;
  const int more = count > @MACRO@_MAX_NEIGHBOURS;
  const int used = more ? @MACRO@_MAX_NEIGHBOURS : count;
  int k, d, j;
  if (more) @prefix@_nearest(x, count, neighbour_x, chosen);
  for (d = 0; d < @MACRO@_DIM; ++d) {
    rho[d] = 0.0;
    rhod[d] = 0.0;
  }
  if (share) *share = 0.0;
  for (k = 0; k < used; ++k) {
    j = more ? chosen[k] : k;
    arg[0] = x; arg[1] = neighbour_x[j]; arg[2] = v; arg[3] = neighbour_v[j];
    res[0] = f; res[1] = fd; res[2] = 0;
    if (ss_pair(arg, res, iw, w, 0)) return -2;
    for (d = 0; d < @MACRO@_DIM; ++d) {
      rho[d] += f[d];
      rhod[d] += fd[d];
    }
    if (share) {
      arg[0] = x; arg[1] = neighbour_x[j];
      res[0] = &q;
      if (ss_pair_share(arg, res, iw, w, 0)) return -2;
      *share += q;
    }
  }
  return more ? @MACRO@_MORE_NEIGHBOURS : 0;
}

static int @prefix@_finite(const double* a, int len) {
  int k;
  for (k = 0; k < len; ++k) if (!isfinite(a[k])) return 0;
  return 1;
}

int @prefix@_step(double t, double dt, const double x[@MACRO@_DIM], const double v[@MACRO@_DIM], double theta_hat[@MACRO@_NPARAM],
                    double alpha, int count, const double neighbour_x[][@MACRO@_DIM], const double neighbour_v[][@MACRO@_DIM],
                    double u[@MACRO@_DIM], int *saturated) {
  static const double max_force[] = @MACRO@_MAX_FORCE;
  static const int bounded[@MACRO@_NPARAM] = @MACRO@_THETA_BOUNDED;
  static const double lo[@MACRO@_NPARAM] = @MACRO@_THETA_LO, hi[@MACRO@_NPARAM] = @MACRO@_THETA_HI;
  const casadi_real* arg[@MACRO@_SZ_ARG];
  casadi_real* res[@MACRO@_SZ_RES];
  casadi_int iw[@MACRO@_SZ_IW];
  casadi_real w[@MACRO@_SZ_W];
  double rho[@MACRO@_DIM], rhod[@MACRO@_DIM], raw[@MACRO@_DIM], thd[@MACRO@_NPARAM], next[@MACRO@_NPARAM];
  double norm = 0.0, scale = 1.0;
  int code, d, k, sane, clipped = 0;
  if (!x || !v || !theta_hat || !u || !saturated || count < 0 || !(dt > 0.0) || !isfinite(dt)) return -1;
  if (count > 0 && (!neighbour_x || !neighbour_v)) return -1;
  code = @prefix@_neighbours(x, v, count, neighbour_x, neighbour_v, rho, rhod, 0);
  if (code < 0) return code;
  arg[0] = &t; arg[1] = x; arg[2] = v; arg[3] = theta_hat; arg[4] = rho; arg[5] = rhod; arg[6] = &alpha;
  res[0] = raw; res[1] = thd;
  if (ss_control(arg, res, iw, w, 0)) return -2;
  for (d = 0; d < @MACRO@_DIM; ++d) norm += raw[d] * raw[d];
  norm = sqrt(norm);
  (void)max_force;
  for (d = 0; d < @MACRO@_DIM; ++d) {
    u[d] = raw[d];
#if @MACRO@_FORCE_LIMIT == @MACRO@_FORCE_LIMIT_AXIS
    if (u[d] > max_force[d]) {
      u[d] = max_force[d];
      clipped = 1;
    } else if (u[d] < -max_force[d]) {
      u[d] = -max_force[d];
      clipped = 1;
    }
#endif
  }
#if @MACRO@_FORCE_LIMIT == @MACRO@_FORCE_LIMIT_NORM
  if (norm > max_force[0]) {
    scale = max_force[0] / norm;
    for (d = 0; d < @MACRO@_DIM; ++d) u[d] = raw[d] * scale;
    clipped = 1;
  }
#endif
  (void)scale;
  *saturated = clipped;
  sane = @prefix@_finite(raw, @MACRO@_DIM) && @prefix@_finite(thd, @MACRO@_NPARAM) && norm <= @MACRO@_U_SANE;
  for (k = 0; k < @MACRO@_NPARAM; ++k) {
    next[k] = theta_hat[k] + dt * thd[k];
    if (bounded[k]) { /* comparisons keep a NaN (fmin and fmax would replace it by a bound) */
      if (next[k] < lo[k]) next[k] = lo[k];
      if (next[k] > hi[k]) next[k] = hi[k];
    }
    if (!isfinite(next[k]) || fabs(next[k]) > @MACRO@_THETA_SANE) sane = 0;
  }
  if (!sane) return -2;
  for (k = 0; k < @MACRO@_NPARAM; ++k) theta_hat[k] = next[k];
  return code;
}

int @prefix@_sliding(double t, const double x[@MACRO@_DIM], const double v[@MACRO@_DIM], double alpha, int count,
                       const double neighbour_x[][@MACRO@_DIM], const double neighbour_v[][@MACRO@_DIM], double s[@MACRO@_DIM]) {
  const casadi_real* arg[@MACRO@_SZ_ARG];
  casadi_real* res[@MACRO@_SZ_RES];
  casadi_int iw[@MACRO@_SZ_IW];
  casadi_real w[@MACRO@_SZ_W];
  double rho[@MACRO@_DIM], rhod[@MACRO@_DIM];
  int code;
  if (!x || !v || !s || count < 0 || (count > 0 && (!neighbour_x || !neighbour_v))) return -1;
  code = @prefix@_neighbours(x, v, count, neighbour_x, neighbour_v, rho, rhod, 0);
  if (code < 0) return code;
  arg[0] = &t; arg[1] = x; arg[2] = v; arg[3] = rho; arg[4] = rhod; arg[5] = &alpha;
  res[0] = s;
  if (ss_sliding(arg, res, iw, w, 0) || !@prefix@_finite(s, @MACRO@_DIM)) return -2;
  return code;
}

int @prefix@_lyapunov_share(double t, const double x[@MACRO@_DIM], const double v[@MACRO@_DIM], const double theta_hat[@MACRO@_NPARAM],
                              double alpha, int count, const double neighbour_x[][@MACRO@_DIM],
                              const double neighbour_v[][@MACRO@_DIM], double *share) {
  const casadi_real* arg[@MACRO@_SZ_ARG];
  casadi_real* res[@MACRO@_SZ_RES];
  casadi_int iw[@MACRO@_SZ_IW];
  casadi_real w[@MACRO@_SZ_W];
  double rho[@MACRO@_DIM], rhod[@MACRO@_DIM], own, pairs;
  int code;
  if (!x || !v || !theta_hat || !share || count < 0 || (count > 0 && (!neighbour_x || !neighbour_v))) return -1;
  code = @prefix@_neighbours(x, v, count, neighbour_x, neighbour_v, rho, rhod, &pairs);
  if (code < 0) return code;
  arg[0] = &t; arg[1] = x; arg[2] = v; arg[3] = theta_hat; arg[4] = rho; arg[5] = rhod; arg[6] = &alpha;
  res[0] = &own;
  if (ss_share(arg, res, iw, w, 0)) return -2;
  *share = own + pairs;
  if (!isfinite(*share)) return -2;
  return code;
}
