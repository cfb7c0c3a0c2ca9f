/* One controller evaluation of robot i on fixed numbers, and one sample of @prefix@_step (dt = @dt@ s: @dt_said@)
 * from the same state, printed as "name: values". */
#include <stdio.h>
#include "@prefix@_controller.h"

static void print_vec(const char* name, const double* a, int len) {
  int k;
  printf("%s:", name);
  for (k = 0; k < len; ++k) printf(" %.17g", a[k] + 0.0); /* + 0.0: -0 printed as 0 */
  printf("\n");
}

int main(void) {
  const double t = @t@;
  const double x[@MACRO@_DIM] = {@x@};
  const double v[@MACRO@_DIM] = {@v@};
  const double theta_hat[@MACRO@_NPARAM] = {@th@};
  const double alpha = @alpha@;
  const int count = @count@;
  const double neighbour_x[@kk@][@MACRO@_DIM] = {@nx@};
  const double neighbour_v[@kk@][@MACRO@_DIM] = {@nv@};
  double u[@MACRO@_DIM], theta_hat_dot[@MACRO@_NPARAM], f[@MACRO@_NOBJ], xi[@MACRO@_DIM];
  double state[@MACRO@_NPARAM], applied[@MACRO@_DIM];
  int k, saturated, code, flag = @prefix@_control(t, x, v, theta_hat, alpha, count, neighbour_x, neighbour_v, u, theta_hat_dot);
  if (flag) {
    printf("error: %d\n", flag);
    return 1;
  }
  for (k = 0; k < @MACRO@_NPARAM; ++k) state[k] = theta_hat[k]; /* the robot's estimate, kept between samples */
  code = @prefix@_step(t, @dt@, x, v, state, alpha, count, neighbour_x, neighbour_v, applied, &saturated);
  if (code < 0) {
    printf("error: %d\n", code);
    return 1;
  }
  @prefix@_region(t, x, f, xi);
  printf("t: %.17g\n", t);
  print_vec("x", x, @MACRO@_DIM);
  print_vec("v", v, @MACRO@_DIM);
  print_vec("theta_hat", theta_hat, @MACRO@_NPARAM);
  printf("alpha: %.17g\ncount: %d\n", alpha, count);
  print_vec("neighbour_x", &neighbour_x[0][0], count * @MACRO@_DIM);
  print_vec("neighbour_v", &neighbour_v[0][0], count * @MACRO@_DIM);
  print_vec("f", f, @MACRO@_NOBJ);
  print_vec("xi", xi, @MACRO@_DIM);
  print_vec("u", u, @MACRO@_DIM);
  print_vec("theta_hat_dot", theta_hat_dot, @MACRO@_NPARAM);
  printf("step_code: %d\nstep_saturated: %d\n", code, saturated);
  print_vec("step_u", applied, @MACRO@_DIM);
  print_vec("step_theta_hat", state, @MACRO@_NPARAM);
  return 0;
}
