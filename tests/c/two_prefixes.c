/* Two exported controllers, prefixes "circle" and "crescent", linked into one program
 * (tests/test_export.py): one control step of each on the same numbers, printed. */
#include <stdio.h>
#include "circle_controller.h"
#include "crescent_controller.h"

static void print_vec(const char* name, const double* a, int len) {
  int k;
  printf("%s:", name);
  for (k = 0; k < len; ++k) printf(" %.17g", a[k]);
  printf("\n");
}

int main(void) {
  const double t = 0.5;
  const double x[2] = {2.1, 1.2};
  const double v[2] = {0.3, -0.4};
  const double theta_hat[2] = {0.5, 0.1};
  const double nx[1][2] = {{2.3, 1.25}};
  const double nv[1][2] = {{-0.2, 0.1}};
  double u[2], thd[2];
  if (circle_control(t, x, v, theta_hat, 70.0, 1, nx, nv, u, thd)) return 1;
  print_vec("circle_u", u, CIRCLE_DIM);
  print_vec("circle_theta_hat_dot", thd, CIRCLE_NPARAM);
  if (crescent_control(t, x, v, theta_hat, 70.0, 1, nx, nv, u, thd)) return 1;
  print_vec("crescent_u", u, CRESCENT_DIM);
  print_vec("crescent_theta_hat_dot", thd, CRESCENT_NPARAM);
  return 0;
}
