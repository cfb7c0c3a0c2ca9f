/* One control sample of the whole swarm: swarmshape_step for every robot, from a CSR neighbour list
 * (swarm_step), and every robot's swarmshape_lyapunov_share for monitoring (swarm_share).
 *
 * Compiled against the exported header (swarmshape_controller.h) into a shared library that the
 * MuJoCo harness (examples/mujoco/harness.py) loads with ctypes.  The step is passed as a pointer:
 * the harness loads the export's libswarmshape_controller.so by its path, so exports of two scenarios
 * in one process never share a library by name.  Robot i's neighbours are
 * index[start[i]] .. index[start[i + 1] - 1] (every robot within r_N, any order): swarmshape_step
 * itself keeps the K nearest when there are more.  Nothing is allocated: the caller passes
 * scratch rows for the largest neighbour count. */
#include "swarmshape_controller.h"

typedef int (*step_fn)(double t, double dt, const double x[SS_DIM], const double v[SS_DIM], double theta_hat[SS_NPARAM],
                       double alpha, int count, const double neighbour_x[][SS_DIM], const double neighbour_v[][SS_DIM],
                       double u[SS_DIM], int *saturated);

/* Robot i's neighbours (CSR rows start[i] .. start[i + 1] of index) copied into the scratch rows; their count. */
static long long gather(int i, const double *X, const double *V, const long long *start, const long long *index,
                        double (*scratch_x)[SS_DIM], double (*scratch_v)[SS_DIM]) {
  const long long first = start[i], count = start[i + 1] - start[i];
  long long k;
  int d;
  for (k = 0; k < count; ++k) {
    const long long j = index[first + k];
    for (d = 0; d < SS_DIM; ++d) {
      scratch_x[k][d] = X[j * SS_DIM + d];
      scratch_v[k][d] = V[j * SS_DIM + d];
    }
  }
  return count;
}

int swarm_step(step_fn step, int robots, double t, double dt, const double *X, const double *V, double *H, const double *alpha,
               const long long *start, const long long *index, double (*scratch_x)[SS_DIM], double (*scratch_v)[SS_DIM],
               double *U, int *codes, int *saturated) {
  int i, failed = 0;
  for (i = 0; i < robots; ++i) {
    const long long count = gather(i, X, V, start, index, scratch_x, scratch_v);
    codes[i] = step(t, dt, &X[i * SS_DIM], &V[i * SS_DIM], &H[i * SS_NPARAM], alpha[i], (int)count,
                               (const double (*)[SS_DIM])scratch_x, (const double (*)[SS_DIM])scratch_v, &U[i * SS_DIM],
                               &saturated[i]);
    if (codes[i] < 0) ++failed;
  }
  return failed;
}

typedef int (*share_fn)(double t, const double x[SS_DIM], const double v[SS_DIM], const double theta_hat[SS_NPARAM],
                        double alpha, int count, const double neighbour_x[][SS_DIM], const double neighbour_v[][SS_DIM],
                        double *share);

/* Every robot's swarmshape_lyapunov_share at time t, from the same CSR list; returns the negative codes' count. */
int swarm_share(share_fn share, int robots, double t, const double *X, const double *V, const double *H,
                const double *alpha, const long long *start, const long long *index, double (*scratch_x)[SS_DIM],
                double (*scratch_v)[SS_DIM], double *shares, int *codes) {
  int i, failed = 0;
  for (i = 0; i < robots; ++i) {
    const long long count = gather(i, X, V, start, index, scratch_x, scratch_v);
    codes[i] = share(t, &X[i * SS_DIM], &V[i * SS_DIM], &H[i * SS_NPARAM], alpha[i], (int)count,
                     (const double (*)[SS_DIM])scratch_x, (const double (*)[SS_DIM])scratch_v, &shares[i]);
    if (codes[i] < 0) ++failed;
  }
  return failed;
}
