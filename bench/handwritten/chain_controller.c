/* chain_controller.c -- a hand-written C implementation of the controller step of
 * fsmc_sym for the designs of the `chain` family with one shared fuzzy basis
 * (bench/bench_embedded.py compares it side by side with the generated fast-mode code).
 *
 * Same mathematics as fsmc_sym.controller (equations.md sections 3-7):
 *   e_i = y_i - ybar_i, S_i = C_i e_i (3)-(7)
 *   u_i = bbar^-1 (-sum_j a_j ybar_{i,k+j} + r_i(k)) - ghat_i
 *         - [eps_h + (k1 + k2 bbar)|S_i|] sw(S_i)                              (15)
 *   p = kron_j q_j(x_j), q_j = normalized Gaussian memberships (N, Z, P)      (10)
 *   Theta_i <- Theta_i + substeps beta g^-1 p S_i bbar                         (17)
 *   ghat_i  <- substeps lag updates with Theta_i'p growing by beta g^-1 p'p S_i bbar
 * Written by hand the way one would for a microcontroller:
 *   - the Kronecker basis is never stored: prefix products of the first n-3 inputs
 *     times a 27-entry block of the last three inputs;
 *   - closed-form substeps (one Theta pass per step, not `substeps` passes);
 *   - one fused pass over the 3^n rules for all subsystems: Theta_i'p by partial sums
 *     (one accumulator per block entry) and the Theta_i update in the same loop;
 *   - p'p = prod_j q_j'q_j from the factors.
 * Parameters come from hand_params.h (written by bench/bench_embedded.py from the design).
 */
#include <math.h>
#include <string.h>

#include "hand_params.h"   /* HM, HR, HN, HRULES, HT_* constants (double) */

#if HN < 4
#error "the hand-written controller needs n >= 4 inputs"
#endif

#define HINNER 27                    /* 3^3: the block of the last three inputs */
#define HOUTER (HRULES / HINNER)     /* 3^(n-3) prefixes */

static double prefix_[HOUTER];

static void factor(double xj, double phi, double sigma, double q[3]) {
  const double inv = 1.0 / sigma;
  double a0 = (xj + phi) * inv, a1 = xj * inv, a2 = (xj - phi) * inv, amax, s;
  a0 = -0.5 * a0 * a0;
  a1 = -0.5 * a1 * a1;
  a2 = -0.5 * a2 * a2;
  amax = fmax(a0, fmax(a1, a2));
  q[0] = exp(a0 - amax);
  q[1] = exp(a1 - amax);
  q[2] = exp(a2 - amax);
  s = q[0] + q[1] + q[2];
  q[0] /= s;
  q[1] /= s;
  q[2] /= s;
}

static double reference(int i, double k) {
  const double t = k * HT_TS;
  switch (HT_REF_KIND[i]) {
    case 0: return HT_REF_VALUE[i];
    case 1: return HT_REF_OFFSET[i] + HT_REF_AMP[i] * (t >= HT_REF_START[i] ? 1.0 : 0.0);
    case 2: return HT_REF_AMP[i] * sin(HT_REF_OMEGA[i] * t + HT_REF_PHASE[i]) + HT_REF_OFFSET[i];
    default: return HT_REF_AMP[i] * cos(HT_REF_OMEGA[i] * t + HT_REF_PHASE[i]) + HT_REF_OFFSET[i];
  }
}

void hand_controller(const double* x, const double* xr, const double* z, double k, double* u,
                     double* S, double* z_next) {
  double q[HN][3], pp = 1.0, inner[HINNER], coef[HM], acc[HM][HINNER];
  int i, j, o, t, len;
  for (j = 0; j < HN; ++j) {
    factor(x[j], HT_PHI[j], HT_SIGMA[j], q[j]);
    pp *= q[j][0] * q[j][0] + q[j][1] * q[j][1] + q[j][2] * q[j][2];
  }
  /* prefix products of inputs 1..n-3 (input 1 slowest) */
  prefix_[0] = 1.0;
  len = 1;
  for (j = 0; j < HN - 3; ++j) {
    for (o = len - 1; o >= 0; --o) {
      const double v = prefix_[o];
      prefix_[3 * o] = v * q[j][0];
      prefix_[3 * o + 1] = v * q[j][1];
      prefix_[3 * o + 2] = v * q[j][2];
    }
    len *= 3;
  }
  for (t = 0; t < HINNER; ++t)
    inner[t] = q[HN - 3][t / 9] * q[HN - 2][(t / 3) % 3] * q[HN - 1][t % 3];
  /* sliding variables, control law, Theta step coefficient */
  for (i = 0; i < HM; ++i) {
    const double* e_x = x + i * HR;
    const double* e_r = xr + i * HR;
    double Si = 0.0, yb = reference(i, k), sw, sb;
    for (j = 0; j < HR; ++j) {
      Si += HT_C[i][j] * (e_x[j] - e_r[j]);
      yb -= HT_A[i][j] * e_r[j];
    }
    if (HT_SAT[i]) {
      sw = Si / HT_BL[i];
      sw = sw > 1 ? 1 : (sw < -1 ? -1 : sw);
    } else {
      sw = Si > 0 ? 1.0 : (Si < 0 ? -1.0 : Si);
    }
    sb = Si * HT_BBAR[i];
    S[i] = Si;
    u[i] = yb / HT_BBAR[i] - z[i * (HRULES + 1)]
           - (HT_EPS[i] + (HT_K1[i] + HT_K2[i] * HT_BBAR[i]) * fabs(Si)) * sw;
    coef[i] = HT_SUBSTEPS * (HT_BETA[i] * sb) * HT_GINV[i];
    for (t = 0; t < HINNER; ++t) acc[i][t] = 0.0;
  }
  /* one fused pass over the rules: Theta_i'p (partial sums) and Theta_i + coef_i p */
  for (o = 0; o < HOUTER; ++o) {
    double pl[HINNER];
    const double pre = prefix_[o];
    for (t = 0; t < HINNER; ++t) pl[t] = pre * inner[t];
    for (i = 0; i < HM; ++i) {
      const double* th = z + i * (HRULES + 1) + 1 + o * HINNER;
      double* thn = z_next + i * (HRULES + 1) + 1 + o * HINNER;
      const double c = coef[i];
      for (t = 0; t < HINNER; ++t) {
        acc[i][t] += th[t] * pl[t];
        thn[t] = th[t] + c * pl[t];
      }
    }
  }
  /* ghat: closed-form substeps of the lag (9)/(17) */
  for (i = 0; i < HM; ++i) {
    const double w = HT_GINV[i] * pp, sb = S[i] * HT_BBAR[i];
    const double dq = HT_BETA[i] * sb * w, drive = (HT_ALPHA[i] + HT_BETA[i] * w) * sb;
    double qsum = 0.0, g = z[i * (HRULES + 1)];
    for (t = 0; t < HINNER; ++t) qsum += acc[i][t];
    for (j = 0; j < HT_SUBSTEPS; ++j)
      g = g - (1.0 - HT_BETA[i]) * (g - (qsum + j * dq)) + drive;
    z_next[i * (HRULES + 1)] = g;
  }
}
