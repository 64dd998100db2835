/* bench_side.c -- one binary, interleaved rounds: the generated controller step in the
 * default (bitwise, -O2) and the fast (-O3) build, the hand-written step of
 * chain_controller.c compiled at -O2 and at -O3, and a memory-streaming kernel over an
 * array of the size of all Theta_i (read + write: the floor of the Theta pass).
 * Built and run by bench/bench_embedded.py, which compiles each object with its flags:
 *   -DSIDE_BIT=<prefix>_controller_eval -DSIDE_FAST=<prefix>_controller_eval
 *   -DSIDE_N=n -DSIDE_M=m -DSIDE_NZ=len(z) -DSIDE_THETA=m*3^n
 *
 *   ./bench_side STATE.bin OUT.bin ROUNDS [MS]
 * STATE.bin: x, xr, z (doubles); OUT.bin: u, S, z_next of the bitwise build at k = 0
 * (bench_embedded.py compares them with the CasADi VM). Each round runs every kernel in
 * turn for about MS milliseconds of CPU (default 4). Prints, per kernel, the median and
 * fastest CPU ns per call, the medians over rounds of the per-round ratios bit/hand_o2
 * and fast/hand_o3, and the largest relative difference of the four steps.
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

int SIDE_BIT(const double* x, const double* xr, const double* z, double k, double* u,
             double* S, double* z_next);
int SIDE_FAST(const double* x, const double* xr, const double* z, double k, double* u,
              double* S, double* z_next);
void hand_o2(const double* x, const double* xr, const double* z, double k, double* u,
             double* S, double* z_next);
void hand_o3(const double* x, const double* xr, const double* z, double k, double* u,
             double* S, double* z_next);

#define NK 5
#define MAXR 256
static const char* NAMES[NK] = {"bit", "fast", "hand_o2", "hand_o3", "stream"};
/* z and z_next in one pool, z_next placed half a page (mod 4096 bytes) after z: with the
 * two at nearly the same address mod 4096, loads of z wait on stores to z_next (4K
 * aliasing) and every step here measured up to 2x slower, generated and hand-written
 * alike. All kernels write the same output buffers, so they see the same placement. */
static double pool[2 * SIDE_NZ + 1024], src[SIDE_THETA + 512], dst[SIDE_THETA];
static double x[SIDE_N], xr[SIDE_N], *z, *zout, *sp, uo[SIDE_M], So[SIDE_M];
static double u[NK][SIDE_M], S[NK][SIDE_M], zn[NK][SIDE_NZ];

static double now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);   /* CPU time: the machine is shared */
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static int cmp(const void* a, const void* b) {
  const double p = *(const double*)a, q = *(const double*)b;
  return p < q ? -1 : p > q;
}

static double* half_page_after(double* base, double* from) {
  /* the first double at or after `from` that lies 2048 bytes (mod 4096) after `base` */
  while ((((size_t)from - (size_t)base) & 4095u) != 2048u) ++from;
  return from;
}

static void run(int which, long reps) {
  long r;
  double* s = sp;
  for (r = 0; r < reps; ++r) {
    const double k = (double)(r % 1000);
    switch (which) {
      case 0: SIDE_BIT(x, xr, z, k, uo, So, zout); break;
      case 1: SIDE_FAST(x, xr, z, k, uo, So, zout); break;
      case 2: hand_o2(x, xr, z, k, uo, So, zout); break;
      case 3: hand_o3(x, xr, z, k, uo, So, zout); break;
      default:   /* read + write every Theta entry once: libc's streaming copy */
        memcpy(dst, s, sizeof dst);
        s[r % SIDE_THETA] = dst[(r + 1) % SIDE_THETA];
    }
  }
}

static void keep(int w) {
  memcpy(u[w], uo, sizeof uo);
  memcpy(S[w], So, sizeof So);
  memcpy(zn[w], zout, sizeof zn[w]);
}

static double maxrel(int a, int b) {
  double num = 0.0, den = 0.0;
  int i;
  for (i = 0; i < SIDE_M; ++i) {
    num = fmax(num, fmax(fabs(u[a][i] - u[b][i]), fabs(S[a][i] - S[b][i])));
    den = fmax(den, fmax(fabs(u[a][i]), fabs(S[a][i])));
  }
  for (i = 0; i < SIDE_NZ; ++i) {
    num = fmax(num, fabs(zn[a][i] - zn[b][i]));
    den = fmax(den, fabs(zn[a][i]));
  }
  return num / (den > 0 ? den : 1.0);
}

int main(int argc, char** argv) {
  int rounds = argc > 3 ? atoi(argv[3]) : 9, j, w, i;
  const double per = 1e-3 * (argc > 4 ? atof(argv[4]) : 4.0);
  long reps[NK];
  static double t[NK][MAXR], rb[MAXR], rf[MAXR];
  double check = 0.0;
  FILE* f;
  if (argc < 3) return 2;
  if (rounds > MAXR) rounds = MAXR;
  if (rounds < 1) rounds = 1;
  z = pool;
  zout = half_page_after(z, z + SIDE_NZ);
  f = fopen(argv[1], "rb");
  if (!f || fread(x, sizeof x, 1, f) != 1 || fread(xr, sizeof xr, 1, f) != 1 ||
      fread(z, sizeof(double) * SIDE_NZ, 1, f) != 1)
    return 3;
  fclose(f);
  sp = half_page_after(dst, src);                     /* the copy: the same placement */
  for (i = 0; i < SIDE_THETA; ++i) sp[i] = z[i % SIDE_NZ];
  for (w = 0; w < 4; ++w) {                           /* all four at k = 0: compare */
    run(w, 1);
    keep(w);
  }
  for (w = 1; w < 4; ++w) check = fmax(check, maxrel(0, w));
  f = fopen(argv[2], "wb");
  if (!f) return 3;
  fwrite(u[0], sizeof u[0], 1, f);
  fwrite(S[0], sizeof S[0], 1, f);
  fwrite(zn[0], sizeof zn[0], 1, f);
  fclose(f);
  for (w = 0; w < NK; ++w) {                          /* about `per` s of CPU per round */
    double t0 = now(), dt;
    long n = 1;
    do {
      run(w, n);
      dt = now() - t0;
      n *= 2;
    } while (dt < 1e-3);
    reps[w] = (long)(per * (double)n / (2.0 * dt)) + 1;
  }
  for (j = 0; j < rounds; ++j) {                      /* interleaved rounds: the same load */
    for (w = 0; w < NK; ++w) {
      const double t0 = now();
      run(w, reps[w]);
      t[w][j] = 1e9 * (now() - t0) / (double)reps[w];
    }
    rb[j] = t[0][j] / t[2][j];
    rf[j] = t[1][j] / t[3][j];
  }
  qsort(rb, (size_t)rounds, sizeof(double), cmp);
  qsort(rf, (size_t)rounds, sizeof(double), cmp);
  for (w = 0; w < NK; ++w) {
    qsort(t[w], (size_t)rounds, sizeof(double), cmp);
    printf("%s_ns=%.6g %s_min=%.6g ", NAMES[w], t[w][rounds / 2], NAMES[w], t[w][0]);
  }
  printf("round_ratio_bit=%.6g round_ratio_fast=%.6g check_max_rel=%.3g rounds=%d\n", rb[rounds / 2],
         rf[rounds / 2], check, rounds);
  return 0;
}
