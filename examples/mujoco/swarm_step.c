/* One control sample of the whole swarm: swarmshape_step for every robot, from a CSR neighbour list.
 *
 * Compiled with the exported controller (swarmshape_controller.c) into one shared library that the
 * MuJoCo harness (examples/mujoco/harness.py) loads with ctypes.  Robot i's neighbours are
 * index[start[i]] .. index[start[i + 1] - 1] (every robot within r_N, any order): swarmshape_step
 * itself keeps the K nearest when there are more.  Nothing is allocated: the caller passes
 * scratch rows for the largest neighbour count. */
#include "swarmshape_controller.h"

int swarm_step(int robots, double t, double dt, const double *X, const double *V, double *H, const double *alpha,
               const long long *start, const long long *index, double (*scratch_x)[SS_DIM], double (*scratch_v)[SS_DIM],
               double *U, int *codes, int *saturated) {
  int i, d, failed = 0;
  long long k;
  for (i = 0; i < robots; ++i) {
    const long long first = start[i], count = start[i + 1] - start[i];
    for (k = 0; k < count; ++k) {
      const long long j = index[first + k];
      for (d = 0; d < SS_DIM; ++d) {
        scratch_x[k][d] = X[j * SS_DIM + d];
        scratch_v[k][d] = V[j * SS_DIM + d];
      }
    }
    codes[i] = swarmshape_step(t, dt, &X[i * SS_DIM], &V[i * SS_DIM], &H[i * SS_NPARAM], alpha[i], (int)count,
                               (const double (*)[SS_DIM])scratch_x, (const double (*)[SS_DIM])scratch_v, &U[i * SS_DIM],
                               &saturated[i]);
    if (codes[i] < 0) ++failed;
  }
  return failed;
}
