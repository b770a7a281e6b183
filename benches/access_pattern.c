/* The least-squares solve's memory access pattern on its own, in C, to
 * tell what a processor allows before any of photoform's code runs.
 *
 *   gcc -O2 -mavx2 -mfma -fopenmp benches/access_pattern.c -o /tmp/access_pattern
 *   OMP_NUM_THREADS=2 OMP_PROC_BIND=true /tmp/access_pattern [--thp]
 *
 * A 96 x 612 x 512 float32 stack (120 MB, image after image, as numpy's
 * (n, h, w)) is read
 *   - plainly, once, in memory order (the floor), and
 *   - as photoform's grey least squares reads it: the pixels in chunks of L,
 *     each thread its own chunks, G images' rows of a chunk at once, four
 *     f64 accumulators per pixel (b = V^T i and sum i^2: "fma"), or only
 *     the loads, the clamp and one addition ("loads"), or the four sums of
 *     a group made in f32, eight lanes, then added to the f64 accumulators
 *     ("f32": not the solve's arithmetic, whose bits it would change), with
 *     and without a software prefetch D floats ahead in every image's row
 *     (the prefetch only in the first two).
 * First it measures the arithmetic alone: eight-lane f32 FMAs on registers
 * (ten independent chains, no memory), on one thread and on two at once.
 * Two cores double the figure; two hardware threads of one core (or
 * virtual processors the host runs on one) share its FMA units and do not.
 * Each figure is the best of three; `--thp` asks for transparent huge
 * pages for the stack (madvise). Not part of the build or of CI: an x86-64
 * tool for the README's figures (Performance).
 */
#include <immintrin.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

#define N 96
#define P (612 * 512)
#define GMAX 96

static float *stack;
static double *acc;
/* Read at run time, so that the compiler keeps the multiply and the three
 * coefficient sums apart (as the solve's are). */
static volatile float factor_source = 1.0f;

static double now(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec + t.tv_nsec * 1e-9;
}

static double plain(void) {
  double s = 0;
#pragma omp parallel reduction(+ : s)
  {
    __m256 a = _mm256_setzero_ps();
#pragma omp for schedule(static)
    for (long i = 0; i < (long)N * P; i += 8) a = _mm256_add_ps(a, _mm256_loadu_ps(stack + i));
    float t[8];
    _mm256_storeu_ps(t, a);
    for (int k = 0; k < 8; k++) s += t[k];
  }
  return s;
}

/* FMAs per second on `threads` threads, registers only: ten named chains
 * (an array could live in memory at -O2, and its stores would set the
 * pace). */
static double fma_rate(int threads) {
  const long iters = 20000000;
  volatile float sink = 0;
  double t0 = now();
#pragma omp parallel num_threads(threads)
  {
    const float f = factor_source;
    __m256 a0 = _mm256_set1_ps(f * 1e-3f), a1 = _mm256_set1_ps(f * 2e-3f), a2 = _mm256_set1_ps(f * 3e-3f),
           a3 = _mm256_set1_ps(f * 4e-3f), a4 = _mm256_set1_ps(f * 5e-3f), a5 = _mm256_set1_ps(f * 6e-3f),
           a6 = _mm256_set1_ps(f * 7e-3f), a7 = _mm256_set1_ps(f * 8e-3f), a8 = _mm256_set1_ps(f * 9e-3f),
           a9 = _mm256_set1_ps(f * 1e-2f);
    const __m256 m = _mm256_set1_ps(0.9999f), c = _mm256_set1_ps(1e-4f);
    for (long it = 0; it < iters; it++) {
      a0 = _mm256_fmadd_ps(a0, m, c);
      a1 = _mm256_fmadd_ps(a1, m, c);
      a2 = _mm256_fmadd_ps(a2, m, c);
      a3 = _mm256_fmadd_ps(a3, m, c);
      a4 = _mm256_fmadd_ps(a4, m, c);
      a5 = _mm256_fmadd_ps(a5, m, c);
      a6 = _mm256_fmadd_ps(a6, m, c);
      a7 = _mm256_fmadd_ps(a7, m, c);
      a8 = _mm256_fmadd_ps(a8, m, c);
      a9 = _mm256_fmadd_ps(a9, m, c);
    }
    __m256 t = _mm256_add_ps(_mm256_add_ps(_mm256_add_ps(a0, a1), _mm256_add_ps(a2, a3)),
                             _mm256_add_ps(_mm256_add_ps(a4, a5), _mm256_add_ps(_mm256_add_ps(a6, a7),
                                                                                _mm256_add_ps(a8, a9))));
    float v[8];
    _mm256_storeu_ps(v, t);
#pragma omp atomic
    sink += v[0];
  }
  return (double)threads * iters * 10 * 8 / (now() - t0);
}

static void grouped(int L, int G, int D, int fma) {
  const float factor = factor_source;
#pragma omp parallel
  {
    int tid = omp_get_thread_num(), nt = omp_get_num_threads();
    double *a = acc + (long)tid * 4 * L;
    for (long c0 = (long)tid * L; c0 < P; c0 += (long)nt * L) {
      int len = (P - c0 < L) ? (int)(P - c0) : L;
      memset(a, 0, sizeof(double) * 4 * L);
      for (int k = 0; k < N; k += G) {
        const float *s[GMAX];
        int g = (N - k < G) ? N - k : G;
        for (int q = 0; q < g; q++) s[q] = stack + (long)(k + q) * P + c0;
        if (fma == 2) {
          for (int t = 0; t + 8 <= len; t += 8) {
            __m256 p0 = _mm256_setzero_ps(), p1 = p0, p2 = p0, p3 = p0;
            for (int q = 0; q < g; q++) {
              __m256 v = _mm256_loadu_ps(s[q] + t);
              v = _mm256_min_ps(_mm256_max_ps(_mm256_mul_ps(v, _mm256_set1_ps(factor)), _mm256_setzero_ps()), _mm256_set1_ps(1e30f));
              p0 = _mm256_fmadd_ps(_mm256_set1_ps(0.3f + q), v, p0);
              p1 = _mm256_fmadd_ps(_mm256_set1_ps(0.5f + q), v, p1);
              p2 = _mm256_fmadd_ps(_mm256_set1_ps(0.7f + q), v, p2);
              p3 = _mm256_fmadd_ps(v, v, p3);
            }
            __m256 ps[4] = {p0, p1, p2, p3};
            for (int j = 0; j < 4; j++) {
              __m256d lo = _mm256_cvtps_pd(_mm256_castps256_ps128(ps[j])), hi = _mm256_cvtps_pd(_mm256_extractf128_ps(ps[j], 1));
              _mm256_storeu_pd(a + j * L + t, _mm256_add_pd(_mm256_loadu_pd(a + j * L + t), lo));
              _mm256_storeu_pd(a + j * L + t + 4, _mm256_add_pd(_mm256_loadu_pd(a + j * L + t + 4), hi));
            }
          }
          continue;
        }
        for (int t = 0; t + 4 <= len; t += 4) {
          if (D && (t & 15) == 0)
            for (int q = 0; q < g; q++) _mm_prefetch((const char *)(s[q] + t + D), _MM_HINT_T0);
          __m256d b0 = _mm256_loadu_pd(a + t), b1 = _mm256_loadu_pd(a + L + t);
          __m256d b2 = _mm256_loadu_pd(a + 2 * L + t), b3 = _mm256_loadu_pd(a + 3 * L + t);
          for (int q = 0; q < g; q++) {
            __m128 v = _mm_loadu_ps(s[q] + t);
            v = _mm_min_ps(_mm_max_ps(_mm_mul_ps(v, _mm_set1_ps(factor)), _mm_setzero_ps()),
                           _mm_set1_ps(1e30f));
            __m256d x = _mm256_cvtps_pd(v);
            if (fma) {
              b0 = _mm256_fmadd_pd(_mm256_set1_pd(0.3 + q), x, b0);
              b1 = _mm256_fmadd_pd(_mm256_set1_pd(0.5 + q), x, b1);
              b2 = _mm256_fmadd_pd(_mm256_set1_pd(0.7 + q), x, b2);
              b3 = _mm256_fmadd_pd(x, x, b3);
            } else {
              b0 = _mm256_add_pd(x, b0);
            }
          }
          _mm256_storeu_pd(a + t, b0);
          _mm256_storeu_pd(a + L + t, b1);
          _mm256_storeu_pd(a + 2 * L + t, b2);
          _mm256_storeu_pd(a + 3 * L + t, b3);
        }
      }
    }
  }
}

static double best(int L, int G, int D, int fma) {
  double b = 1e9;
  for (int r = 0; r < 3; r++) {
    double t0 = now();
    grouped(L, G, D, fma);
    double t = now() - t0;
    if (t < b) b = t;
  }
  return b * 1e3;
}

int main(int argc, char **argv) {
  size_t bytes = (size_t)N * P * sizeof(float);
  size_t huge = (size_t)2 << 20;
  stack = aligned_alloc(huge, (bytes + huge - 1) / huge * huge);
  if (argc > 1 && strcmp(argv[1], "--thp") == 0) madvise(stack, bytes, MADV_HUGEPAGE);
  for (long i = 0; i < (long)N * P; i++) stack[i] = (float)(i % 1000) * 1e-3f;
  acc = aligned_alloc(64, sizeof(double) * 4 * 16384 * omp_get_max_threads());
  const int Ls[] = {1024, 4096, 16384}, Gs[] = {8, 16, 32, 96}, Ds[] = {0, 256, 1024};
  double b = 1e9;
  for (int r = 0; r < 3; r++) {
    double t0 = now();
    volatile double s = plain();
    (void)s;
    double t = now() - t0;
    if (t < b) b = t;
  }
  double f1 = 0, f2 = 0;
  for (int r = 0; r < 3; r++) {
    double x = fma_rate(1), y = fma_rate(2);
    if (x > f1) f1 = x;
    if (y > f2) f2 = y;
  }
  printf("f32 FMAs, registers only: 1 thread %.1f G/s, 2 threads %.1f G/s (%.2fx)\n", f1 * 1e-9, f2 * 1e-9,
         f2 / f1);
  printf("plain read, %d threads: %.2f ms\n", omp_get_max_threads(), b * 1e3);
  printf("%6s %3s %5s %9s %9s %9s\n", "L", "G", "D", "fma ms", "loads ms", "f32 ms");
  for (int li = 0; li < 3; li++)
    for (int gi = 0; gi < 4; gi++)
      for (int di = 0; di < 3; di++)
        if (Ds[di] == 0)
          printf("%6d %3d %5d %9.2f %9.2f %9.2f\n", Ls[li], Gs[gi], Ds[di], best(Ls[li], Gs[gi], 0, 1),
                 best(Ls[li], Gs[gi], 0, 0), best(Ls[li], Gs[gi], 0, 2));
        else /* the f32 variant has no prefetch */
          printf("%6d %3d %5d %9.2f %9.2f %9s\n", Ls[li], Gs[gi], Ds[di], best(Ls[li], Gs[gi], Ds[di], 1),
                 best(Ls[li], Gs[gi], Ds[di], 0), "-");
  return 0;
}
