/* bench_controller.c -- times the generated controller step (<prefix>_controller_eval) and,
 * with -DWITH_HAND, the hand-written one (chain_controller.c) side by side in one process,
 * after checking that they agree along a closed-loop run. Built and run by
 * bench/bench_embedded.py (same compiler and flags for both).
 *
 *   ./bench_controller [REPS [ROUNDS]]
 * prints: check_steps=.. check_max_rel=.. gen_ns=<median> gen_min=.. hand_ns=.. hand_min=..
 *         step_ns=.. step_min=.. (the closed-loop step <prefix>_step_eval, for scale)
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "fsmc.h"

#ifdef WITH_HAND
void hand_controller(const double* x, const double* xr, const double* z, double k, double* u,
                     double* S, double* z_next);
#endif

static casadi_real w[FSMC_NW], w2[FSMC_NW], rec[FSMC_NREC];
static casadi_real ug[FSMC_M], Sg[FSMC_M], zg[FSMC_NZ];
#ifdef WITH_HAND
static double uh[FSMC_M], Sh[FSMC_M], zh[FSMC_NZ];
#endif

static double now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);   /* CPU time: the machine is shared */
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static int cmp(const void* a, const void* b) {
  const double x = *(const double*)a, y = *(const double*)b;
  return x < y ? -1 : x > y;
}

int main(int argc, char** argv) {
  long reps = argc > 1 ? atol(argv[1]) : 1000, r;
  int rounds = argc > 2 ? atoi(argv[2]) : 7, j, k, i;
  double gen[64], hand[64], step[64], maxrel = 0.0, t0;
  int check_steps = argc > 3 ? atoi(argv[3]) : 20;
  casadi_real *wa = w, *wb = w2, *tmp;
  if (rounds > 64) rounds = 64;
  for (i = 0; i < FSMC_N; ++i) w[i] = fsmc_x0[i];
  for (i = 0; i < FSMC_N; ++i) w[FSMC_N + i] = fsmc_xr0[i];
  for (i = 0; i < FSMC_NZ; ++i) w[2 * FSMC_N + i] = fsmc_z0[i];
  for (k = 0; k < check_steps; ++k) {      /* along the closed loop: Theta becomes nonzero */
    const casadi_real* x = wa;
    fsmc_controller_eval(x, x + FSMC_N, x + 2 * FSMC_N, (casadi_real)k, ug, Sg, zg);
#ifdef WITH_HAND
    {
      double num = 0.0, den = 0.0;
      hand_controller(x, x + FSMC_N, x + 2 * FSMC_N, (double)k, uh, Sh, zh);
      for (i = 0; i < FSMC_M; ++i) {
        num = fmax(num, fmax(fabs(uh[i] - ug[i]), fabs(Sh[i] - Sg[i])));
        den = fmax(den, fmax(fabs(ug[i]), fabs(Sg[i])));
      }
      for (i = 0; i < FSMC_NZ; ++i) {
        num = fmax(num, fabs(zh[i] - zg[i]));
        den = fmax(den, fabs(zg[i]));
      }
      maxrel = fmax(maxrel, num / (den > 0 ? den : 1.0));
    }
#endif
    if (fsmc_step_eval(wa, (casadi_real)k, wb, rec) != 0) return 1;
    {   /* a diverging design (the paper's): stop the check at its first exploding step */
      int bad = 0;
      for (i = 0; i < FSMC_NW; ++i) bad |= !(fabs((double)wb[i]) <= 1e3);
      if (bad) {   /* time from the initial state instead */
        for (i = 0; i < FSMC_N; ++i) wa[i] = fsmc_x0[i];
        for (i = 0; i < FSMC_N; ++i) wa[FSMC_N + i] = fsmc_xr0[i];
        for (i = 0; i < FSMC_NZ; ++i) wa[2 * FSMC_N + i] = fsmc_z0[i];
        break;
      }
    }
    tmp = wa;
    wa = wb;
    wb = tmp;
  }
  for (j = 0; j < rounds; ++j) {           /* interleaved rounds: the same machine load */
    const casadi_real* x = wa;
    t0 = now();
    for (r = 0; r < reps; ++r)
      fsmc_controller_eval(x, x + FSMC_N, x + 2 * FSMC_N, (casadi_real)(r % 1000), ug, Sg, zg);
    gen[j] = 1e9 * (now() - t0) / (double)reps;
    t0 = now();
    for (r = 0; r < reps; ++r) fsmc_step_eval(x, (casadi_real)(r % 1000), wb, rec);
    step[j] = 1e9 * (now() - t0) / (double)reps;
#ifdef WITH_HAND
    t0 = now();
    for (r = 0; r < reps; ++r)
      hand_controller(x, x + FSMC_N, x + 2 * FSMC_N, (double)(r % 1000), uh, Sh, zh);
    hand[j] = 1e9 * (now() - t0) / (double)reps;
#else
    hand[j] = 0.0;
#endif
  }
  qsort(gen, (size_t)rounds, sizeof(double), cmp);
  qsort(hand, (size_t)rounds, sizeof(double), cmp);
  qsort(step, (size_t)rounds, sizeof(double), cmp);
  check_steps = k;
  printf("check_steps=%d check_max_rel=%.3g gen_ns=%.6g gen_min=%.6g hand_ns=%.6g "
         "hand_min=%.6g step_ns=%.6g step_min=%.6g\n", check_steps, maxrel, gen[rounds / 2], gen[0],
         hand[rounds / 2], hand[0], step[rounds / 2], step[0]);
  return 0;
}
