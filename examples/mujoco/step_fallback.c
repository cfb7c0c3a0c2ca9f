/* swarmshape_step on an export that has only swarmshape_control: the sampled-control contract
 * (K nearest neighbours, saturation to the force limit, theta_hat <- clamp(theta_hat + dt theta_hat_dot)).
 *
 * The harness compiles this file only when the exported header does not declare swarmshape_step.
 * The limits come as macros: MJ_FORCE_KIND (0 none, 1 norm, 2 per axis), MJ_FORCE = {limits},
 * MJ_LO = {...}, MJ_HI = {...} (one per parameter; +-HUGE_VAL where unbounded). */
#include <math.h>
#include "swarmshape_controller.h"

int swarmshape_step(double t, double dt, const double x[SS_DIM], const double v[SS_DIM], double theta_hat[SS_NPARAM],
                    double alpha, int count, const double neighbour_x[][SS_DIM], const double neighbour_v[][SS_DIM],
                    double u[SS_DIM], int *saturated);

static const double mj_force[SS_DIM] = MJ_FORCE;
static const double mj_lo[SS_NPARAM] = MJ_LO;
static const double mj_hi[SS_NPARAM] = MJ_HI;

static double sq_distance(const double a[SS_DIM], const double b[SS_DIM]) {
  double s = 0.0;
  int d;
  for (d = 0; d < SS_DIM; ++d) s += (a[d] - b[d]) * (a[d] - b[d]);
  return s;
}

int swarmshape_step(double t, double dt, const double x[SS_DIM], const double v[SS_DIM], double theta_hat[SS_NPARAM],
                    double alpha, int count, const double neighbour_x[][SS_DIM], const double neighbour_v[][SS_DIM],
                    double u[SS_DIM], int *saturated) {
  double kx[SS_MAX_NEIGHBOURS][SS_DIM], kv[SS_MAX_NEIGHBOURS][SS_DIM], kd[SS_MAX_NEIGHBOURS], thd[SS_NPARAM], norm = 0.0;
  int k, d, used = count, code = 0, flag;
  if (count < 0) return -1;
  if (count > SS_MAX_NEIGHBOURS) { /* keep the K nearest: insertion into a sorted list of K */
    used = 0;
    for (k = 0; k < count; ++k) {
      const double dk = sq_distance(x, neighbour_x[k]);
      int at = used < SS_MAX_NEIGHBOURS ? used : SS_MAX_NEIGHBOURS - 1;
      if (used == SS_MAX_NEIGHBOURS && dk >= kd[at]) continue;
      while (at > 0 && kd[at - 1] > dk) {
        kd[at] = kd[at - 1];
        for (d = 0; d < SS_DIM; ++d) {
          kx[at][d] = kx[at - 1][d];
          kv[at][d] = kv[at - 1][d];
        }
        --at;
      }
      kd[at] = dk;
      for (d = 0; d < SS_DIM; ++d) {
        kx[at][d] = neighbour_x[k][d];
        kv[at][d] = neighbour_v[k][d];
      }
      if (used < SS_MAX_NEIGHBOURS) ++used;
    }
    code = 1;
    flag = swarmshape_control(t, x, v, theta_hat, alpha, used, (const double (*)[SS_DIM])kx, (const double (*)[SS_DIM])kv, u, thd);
  } else {
    flag = swarmshape_control(t, x, v, theta_hat, alpha, count, neighbour_x, neighbour_v, u, thd);
  }
  if (flag) return flag;
  *saturated = 0;
  for (d = 0; d < SS_DIM; ++d) norm += u[d] * u[d];
  norm = sqrt(norm);
  if (MJ_FORCE_KIND == 1 && norm > mj_force[0]) {
    for (d = 0; d < SS_DIM; ++d) u[d] *= mj_force[0] / norm;
    *saturated = 1;
  } else if (MJ_FORCE_KIND == 2) {
    for (d = 0; d < SS_DIM; ++d) {
      if (fabs(u[d]) > mj_force[d]) {
        u[d] = u[d] > 0 ? mj_force[d] : -mj_force[d];
        *saturated = 1;
      }
    }
  }
  for (k = 0; k < SS_NPARAM; ++k) {
    const double next = theta_hat[k] + dt * thd[k];
    theta_hat[k] = next < mj_lo[k] ? mj_lo[k] : (next > mj_hi[k] ? mj_hi[k] : next);
  }
  return code;
}
