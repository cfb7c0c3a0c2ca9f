/* ---- swarmshape whole-step RKC (see sim/rkc.py) ----
   Appended after ss_dopri5.c, whose swarm right-hand side (ss_sys, ss_sys_rhs), pause
   test and state arrays (dp[SS_DP_*], ip[SS_IP_*]) it shares: the two methods can hand
   a run over to each other between calls (sim.rkc.AutoStepper).

   The Runge-Kutta-Chebyshev method of Sommeijer, Shampine and Verwer, "RKC: an explicit
   solver for parabolic PDEs", J. Comput. Appl. Math. 88 (1998) 315-326, as their rkc.f:
   m stages of a shifted, damped Chebyshev recursion (damping eps = 2/13), second order,
   stable on the negative real axis up to beta(m) ~ 0.65 m^2 (stage count m = 1 +
   floor(sqrt(1 + 1.54 h rho)) for the spectral radius rho), the error estimate
   0.8 (y_n - y_n+1) + 0.4 h (f_n + f_n+1), the step-size controller with the previous
   step's error, and rho from a nonlinear power iteration on f (recomputed every 25
   accepted steps and after a rejection; 1.2 times the estimate), in rkc.f's root mean
   square norm, which is DOPRI5's.  Different from rkc.f: steps are not cut at output
   times, whose states come from the cubic Hermite interpolant of (y_n, f_n, y_n+1,
   f_n+1) (rkc.f's own dense output); m is at most SS_RKC_MMAX.

   K holds 7 S doubles: f_n, f_n+1, three rotating stage buffers Y_j (j mod 3; Y_0 is y
   itself), f(Y_j-1) of the stage in progress, and the power iteration's vector. */

#define SS_RKC_MMAX 256

/* The recursion's coefficients for m stages (rkc.f's subroutine step): stage j (2 <= j
   <= m) is Y_j = (1 - mu_j - nu_j) y + mu_j Y_j-1 + nu_j Y_j-2 + h mus_j f(Y_j-1)
   + h gam_j f_n, Y_1 = y + h mus_1 f_n; f(Y_j-1) is evaluated at t + c_j-1 h. */
static void ss_rkc_coefficients(int m, double* mu, double* nu, double* mus, double* gam, double* c) {
  const double w0 = 1.0 + 2.0 / (13.0 * (double)m * (double)m);
  const double t1 = w0 * w0 - 1.0, t2 = sqrt(t1), arg = (double)m * log(w0 + t2);
  const double w1 = sinh(arg) * t1 / (cosh(arg) * (double)m * t2 - w0 * sinh(arg));
  double bjm1 = 1.0 / (4.0 * w0 * w0), bjm2 = bjm1, zjm1 = w0, zjm2 = 1.0, dzjm1 = 1.0, dzjm2 = 0.0;
  double d2zjm1 = 0.0, d2zjm2 = 0.0, zj, dzj, d2zj, bj, ajm1;
  int j;
  mus[1] = w1 * bjm1;
  c[0] = 0.0;
  c[1] = mus[1];
  for (j = 2; j <= m; ++j) {
    zj = 2.0 * w0 * zjm1 - zjm2;
    dzj = 2.0 * w0 * dzjm1 - dzjm2 + 2.0 * zjm1;
    d2zj = 2.0 * w0 * d2zjm1 - d2zjm2 + 4.0 * dzjm1;
    bj = d2zj / (dzj * dzj);
    ajm1 = 1.0 - zjm1 * bjm1;
    mu[j] = 2.0 * w0 * bj / bjm1;
    nu[j] = -bj / bjm2;
    mus[j] = mu[j] * w1 / w0;
    gam[j] = -ajm1 * mus[j];
    c[j] = mu[j] * c[j - 1] + nu[j] * c[j - 2] + mus[j] * (1.0 - ajm1);
    bjm2 = bjm1; bjm1 = bj;
    zjm2 = zjm1; zjm1 = zj;
    dzjm2 = dzjm1; dzjm1 = dzj;
    d2zjm2 = d2zjm1; d2zjm1 = d2zj;
  }
}

static int ss_rkc_nonfinite(long long S, const double* v) {
  double z = 0.0;
  long long c;
  for (c = 0; c < S; ++c) z += v[c] * 0.0;
  return !(z == 0.0);
}

static double ss_rkc_norm2(long long S, const double* v) {
  double s = 0.0;
  long long c;
  for (c = 0; c < S; ++c) s += v[c] * v[c];
  return sqrt(s);
}

/* rkc.f's error: the root mean square over all S components of e/(atol + rtol max(|a|, |b|)),
   e = 0.8 (a - b) + 0.4 h (fa + fb) -- DOPRI5's norm, so that a run handed from one to the
   other is held to one tolerance (holding every robot on its own, as sim.multirate does,
   takes 1.6x the evaluations on paper-circle-outside: sim/rkc.py). */
static double ss_rkc_error(long long S, const double* a, const double* b, const double* fa, const double* fb, double h,
                           double rtol, double atol) {
  double sum = 0.0, e, sk;
  long long c;
  for (c = 0; c < S; ++c) {
    e = 0.8 * (a[c] - b[c]) + 0.4 * h * (fa[c] + fb[c]);
    sk = atol + rtol * fmax(fabs(a[c]), fabs(b[c]));
    sum += (e / sk) * (e / sk);
  }
  return sqrt(sum / (double)S);
}

/* rkc.f's rkcrho: a nonlinear power iteration on f at (t, y) (f_n = f(t, y)) from the
   direction v (the last eigenvector's, or f_n at first), in the Euclidean norm; vw: S
   doubles for f(y + dv).  1.2 times the converged estimate into *rho. */
static int ss_rkc_rho(ss_sys* s, double t, const double* y, const double* fn, double* v, double* vw, double* vw2,
                      double hmax, double* rho) {
  const long long S = s->S;
  const double uround = 2.220446049250313e-16, sqrtu = sqrt(uround), small = 1.0 / hmax, prev = *rho;
  double ynrm = ss_rkc_norm2(S, y), vnrm = ss_rkc_norm2(S, v), dynrm, dfnrm, sigma = 0.0, sigmal, scale = 1.0;
  long long c;
  int iter, code, k;
  if (vnrm == 0.0) {
    memcpy(v, fn, (size_t)S * sizeof(double));
    vnrm = ss_rkc_norm2(S, v);
  }
  if (ynrm != 0.0 && vnrm != 0.0) {
    dynrm = ynrm * sqrtu;
    for (c = 0; c < S; ++c) v[c] = y[c] + v[c] * (dynrm / vnrm);
  } else if (ynrm != 0.0) {
    dynrm = ynrm * sqrtu;
    for (c = 0; c < S; ++c) v[c] = y[c] + y[c] * sqrtu;
  } else if (vnrm != 0.0) {
    dynrm = uround;
    for (c = 0; c < S; ++c) v[c] = v[c] * (dynrm / vnrm);
  } else {
    dynrm = uround;
    for (c = 0; c < S; ++c) v[c] = dynrm;
  }
  for (iter = 1; iter <= 50; ++iter) {
    code = ss_sys_rhs(s, t, v, vw);
    if (code) {
      for (c = 0; c < S; ++c) v[c] -= y[c]; /* the direction kept for a call after a rebuild */
      return code;
    }
    for (c = 0; c < S; ++c) vw[c] -= fn[c];
    dfnrm = ss_rkc_norm2(S, vw);
    sigmal = sigma;
    sigma = dfnrm / dynrm;
    *rho = 1.2 * sigma;
    if (iter >= 2 && fabs(sigma - sigmal) <= fmax(sigma, small) * 0.01) break;
    if (dfnrm != 0.0) {
      for (c = 0; c < S; ++c) v[c] = y[c] + vw[c] * (dynrm / dfnrm);
    } else { /* f did not change: turn one component around */
      c = (2 + iter) % S;
      v[c] = y[c] - (v[c] - y[c]);
    }
  }
  for (c = 0; c < S; ++c) v[c] -= y[c]; /* the direction, for the next estimate */
  /* A jump of f within dynrm of y (Delta-rho-dot with H(g), Delta-xi-dot with H(f)) makes
     the quotient jump/dynrm, not an eigenvalue, and an m and h from it absurd (a step
     floor hit at 1e-12 s).  An estimate 100x above the last one is checked with 100x
     the perturbation, up to three times: a quotient that falls more than 10x with it
     came from a jump, a linear mode's does not change. */
  for (k = 0; k < 3 && prev > 0.0 && *rho > 100.0 * prev; ++k) {
    scale *= 100.0;
    for (c = 0; c < S; ++c) vw[c] = y[c] + v[c] * scale;
    code = ss_sys_rhs(s, t, vw, vw2);
    if (code) return code;
    for (c = 0; c < S; ++c) vw2[c] -= fn[c];
    sigmal = ss_rkc_norm2(S, vw2) / (dynrm * scale);
    if (!(sigmal < 0.1 * sigma)) break;
    sigma = sigmal;
    *rho = 1.2 * sigma;
  }
  return isfinite(*rho) ? SS_OK : SS_REFINE_NONFINITE;
}

CASADI_SYMBOL_EXPORT int ss_rkc(long long N, long long nq, const double* alpha, const double* theta, long long P,
                                long long* pairs, long long* inc_ptr, long long* inc, double* X0, double max_disp2,
                                int threads, double* y, double* y1, double* K, double* work, double T, double* yT,
                                double* dp, long long* ip, long long* where) {
  const long long S = N * (2 * SS_N + SS_P) + nq;
  double* fn = K;
  double* fn1 = K + S;
  double* buf = K + 2 * S; /* Y_j in buf + (j % 3) S, j >= 1 */
  double* fj = K + 5 * S;
  double* v = K + 6 * S;
  const double rtol = dp[SS_DP_RTOL], atol = dp[SS_DP_ATOL], tend = dp[SS_DP_TEND], min_step = dp[SS_DP_MIN_STEP];
  const double uround = 2.220446049250313e-16;
  double t = dp[SS_DP_T], h = dp[SS_DP_H], err, fac, th, est, sk, tnew;
  double mu[SS_RKC_MMAX + 1], nu[SS_RKC_MMAX + 1], mus[SS_RKC_MMAX + 1], gam[SS_RKC_MMAX + 1], cc[SS_RKC_MMAX + 1];
  long long c, budget = ip[SS_IP_CALL_STEPS];
  const clock_t c0 = clock();
  int m, j, code, last, mmax, bad;
  ss_sys s;
  ss_sys_whole_step(&s, N, nq, alpha, theta, P, pairs, inc_ptr, inc, X0, max_disp2, threads, work + 2 * S, dp, ip, where);
  mmax = (int)floor(sqrt(rtol / (10.0 * uround)) + 0.5);
  mmax = mmax < 2 ? 2 : mmax > SS_RKC_MMAX ? SS_RKC_MMAX : mmax;

#define SS_LEAVE(status)                 \
  do {                                   \
    dp[SS_DP_T] = t;                     \
    dp[SS_DP_H] = h;                     \
    ip[SS_IP_EVALS] += s.evals;          \
    ip[SS_IP_P] = s.P;                   \
    ip[SS_IP_REBUILDS] += s.rebuilds;    \
    ip[SS_IP_NEED] = s.need;             \
    return (status);                     \
  } while (0)

  for (;;) {
    if (ip[SS_IP_PENDING]) {
      tnew = t + dp[SS_DP_H_LAST];
      if (T <= tnew || tnew >= tend) {
        if (T >= tnew) {
          memcpy(yT, y1, (size_t)S * sizeof(double));
        } else { /* cubic Hermite on (y, fn, y1, fn1) */
          const double hl = dp[SS_DP_H_LAST], a = (T - t) / hl;
          for (c = 0; c < S; ++c)
            yT[c] = (1.0 - a) * y[c] + a * y1[c] +
                    a * (a - 1.0) * ((1.0 - 2.0 * a) * (y1[c] - y[c]) + (a - 1.0) * hl * fn[c] + a * hl * fn1[c]);
        }
        SS_LEAVE(SS_OK);
      }
      memcpy(y, y1, (size_t)S * sizeof(double));
      memcpy(fn, fn1, (size_t)S * sizeof(double));
      t = tnew;
      ip[SS_IP_PENDING] = 0;
      ip[SS_IP_FSAL] = 1;
    }
    if (!ip[SS_IP_FSAL]) {
      dp[SS_DP_T_FAIL] = t;
      code = ss_sys_rhs(&s, t, y, fn);
      if (code) SS_LEAVE(code);
      ip[SS_IP_FSAL] = 1;
      ip[SS_IP_RHO_AGE] = -1;
    }
    if (ip[SS_IP_RHO_AGE] < 0 || ip[SS_IP_RHO_AGE] >= 25) {
      dp[SS_DP_T_FAIL] = t;
      code = ss_rkc_rho(&s, t, y, fn, v, fj, buf, tend - t, &dp[SS_DP_RHO]);
      if (code) SS_LEAVE(code);
      ip[SS_IP_RHO_AGE] = 0;
      ip[SS_IP_RHO_COUNT]++;
    }
    if (h <= 0.0) { /* rkc.f's initial step */
      h = tend - t;
      if (dp[SS_DP_RHO] * h > 1.0) h = 1.0 / dp[SS_DP_RHO];
      for (c = 0; c < S; ++c) fj[c] = y[c] + h * fn[c];
      dp[SS_DP_T_FAIL] = t + h;
      code = ss_sys_rhs(&s, t + h, fj, fn1);
      if (code) SS_LEAVE(code);
      est = 0.0;
      for (c = 0; c < S; ++c) {
        sk = atol + rtol * fabs(y[c]);
        est += ((fn1[c] - fn[c]) / sk) * ((fn1[c] - fn[c]) / sk);
      }
      est = h * sqrt(est / (double)S);
      if (0.1 * h < (tend - t) * sqrt(est)) h = 0.1 * h / sqrt(est);
    }
    if (ip[SS_IP_STEPS] >= ip[SS_IP_MAX_STEPS]) SS_LEAVE(SS_BUDGET);
    if (ss_pause(&budget, ip[SS_IP_CALL_STEPS], c0, dp[SS_DP_CALL_SECONDS])) SS_LEAVE(SS_PAUSE);
    last = t + 1.01 * h >= tend;
    if (last) h = tend - t;
    m = 1 + (int)sqrt(1.0 + 1.54 * h * dp[SS_DP_RHO]);
    if (m < 2) m = 2;
    if (m > mmax) {
      m = mmax;
      h = ((double)m * m - 1.0) / (1.54 * dp[SS_DP_RHO]);
      last = 0;
    }
    if (!last && ss_floor(t, h, min_step, ip)) SS_LEAVE(SS_STEP_TOO_SMALL); /* ss_dopri5.c */
    ss_rkc_coefficients(m, mu, nu, mus, gam, cc);
    /* A stage that found the list stale resumes here after the rebuild (ip[STAGE]), as in
       ss_dopri5; stage m + 1 is f at the step's end. */
    j = ip[SS_IP_STAGE] ? (int)ip[SS_IP_STAGE] : 1;
    if (ip[SS_IP_STAGE] && ip[SS_IP_M] != m) j = 1; /* cannot happen: h and rho are kept across a stale return */
    ip[SS_IP_M] = m;
    bad = 0;
    for (; j <= m + 1 && !bad; ++j) {
      double* out = j <= m ? (j == m ? y1 : buf + (j % 3) * S) : fn1;
      if (j == 1) {
        for (c = 0; c < S; ++c) out[c] = y[c] + h * mus[1] * fn[c];
        continue;
      }
      {
        const double* ym1 = j - 1 == m ? y1 : buf + ((j - 1) % 3) * S; /* Y_j-1 (j - 1 >= 1) */
        const double* ym2 = j - 2 == 0 ? y : buf + ((j - 2) % 3) * S;   /* Y_j-2 */
        double* fe = j <= m ? fj : fn1;
        dp[SS_DP_T_FAIL] = t + cc[j - 1] * h;
        /* A stage that is not finite, or where f is not, is a rejected step (a spectral
           radius out of date lets the stages grow without bound): see below. */
        if (ss_rkc_nonfinite(S, j <= m ? ym1 : y1)) {
          bad = 1;
          continue;
        }
        code = ss_sys_rhs(&s, t + (j <= m ? cc[j - 1] : 1.0) * h, j <= m ? ym1 : y1, fe);
        if (code == SS_ROBOT_NONFINITE || code == SS_PAIR_NONFINITE) {
          bad = 1;
          continue;
        }
        if (code) {
          ip[SS_IP_STAGE] = code == SS_STALE ? j : 0;
          SS_LEAVE(code);
        }
        if (j <= m) {
          const double a0 = 1.0 - mu[j] - nu[j], a1 = mu[j], a2 = nu[j], b1 = h * mus[j], b0 = h * gam[j];
          for (c = 0; c < S; ++c) out[c] = a0 * y[c] + a1 * ym1[c] + a2 * ym2[c] + b1 * fj[c] + b0 * fn[c];
        }
      }
    }
    ip[SS_IP_STAGE] = 0;
    err = bad ? NAN : ss_rkc_error(S, y, y1, fn, fn1, h, rtol, atol);
    ip[SS_IP_STEPS]++;
    ip[SS_IP_STAGES] += m;
    if (!(err <= 1.0)) {
      /* rejected: a smaller step, and rho again at y.  At most 10x smaller: an error of
         1e48 is not an accuracy verdict but an instability (a new stiff mode, a robot
         crossing f = 0, that the last rho did not see), which rho again cures; half the
         step when not finite. */
      if (ip[SS_IP_ACCEPTED] >= 1) ip[SS_IP_REJECTED]++;
      ip[SS_IP_REJECT] = 1;
      h = isfinite(err) ? fmax(0.1, 0.8 / pow(err, 1.0 / 3.0)) * h : 0.5 * h;
      ip[SS_IP_RHO_AGE] = -1;
      continue;
    }
    ip[SS_IP_ACCEPTED]++;
    if (h * dp[SS_DP_RHO] > 3.3) ip[SS_IP_RKC_STIFF]++; /* beyond DOPRI5's stability on the real axis */
    ip[SS_IP_RHO_AGE]++;
    fac = 10.0;
    if (dp[SS_DP_ERR_OLD] <= 0.0) {
      th = pow(err, 1.0 / 3.0);
      if (0.8 < fac * th) fac = 0.8 / th;
    } else {
      const double a = 0.8 * h * pow(dp[SS_DP_ERR_OLD], 1.0 / 3.0), b = dp[SS_DP_H_OLD] * pow(err, 2.0 / 3.0);
      if (a < fac * b) fac = a / b;
    }
    if (ip[SS_IP_REJECT] && fac > 1.0) fac = 1.0;
    ip[SS_IP_REJECT] = 0;
    dp[SS_DP_ERR_OLD] = err;
    dp[SS_DP_H_OLD] = h;
    dp[SS_DP_H_LAST] = h;
    ip[SS_IP_PENDING] = 1;
    h = fmax(0.1, fac) * h;
  }
#undef SS_LEAVE
}
