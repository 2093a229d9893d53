// Host ceiling probe: what the virtual machine's two CPUs give right now, to read a two-thread
// engine speed-up against. Prints the effective clock of one thread (a chain of dependent FMAs,
// 4 cycles each on Zen 2/3) and, in alternating blocks of BLOCK seconds, the rate of two
// threads over one for that chain (latency-bound: below 2 when the host time-shares the
// virtual CPUs) and for eight independent chains (throughput-bound: below 2 also when another
// tenant runs on a sibling hyperthread). No memory traffic: the engine can only do worse.
//   usage: gcc -O2 -mavx2 -mfma -pthread -o /tmp/ceiling ci/bench/ceiling.c && /tmp/ceiling [ROUNDS=10] [BLOCK=0.2]
#include <immintrin.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static double now(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec + t.tv_nsec * 1e-9;
}

static volatile int stop;
static int chains;  // 1 or 8

// FMAs done until `stop` by one thread on CHAINS independent chains, in batches of 1000 per
// chain (a fixed count per function, so that the chains stay in registers).
#define SPIN(NAME, CHAINS)                                                      \
  static void *NAME(void *out) {                                               \
    __m256d a[CHAINS], m = _mm256_set1_pd(0.9999999), c = _mm256_set1_pd(1e-7); \
    for (int i = 0; i < CHAINS; i++) a[i] = _mm256_set1_pd(1.0 + i * 1e-9);    \
    long n = 0;                                                                \
    while (!stop) {                                                            \
      for (int k = 0; k < 1000; k++)                                           \
        for (int i = 0; i < CHAINS; i++) a[i] = _mm256_fmadd_pd(a[i], m, c);   \
      n += 1000L * CHAINS;                                                     \
    }                                                                          \
    double s[4], sum = 0;                                                      \
    for (int i = 0; i < CHAINS; i++) { _mm256_storeu_pd(s, a[i]); sum += s[0]; } \
    *(double *)out = n + (sum == 42.0); /* keeps the chains alive */            \
    return 0;                                                                  \
  }
SPIN(spin1, 1)
SPIN(spin8, 8)

// FMAs per second of `threads` threads over `secs` (the calling thread sleeps meanwhile).
static double rate(int threads, double secs) {
  pthread_t th[2];
  double done[2];
  stop = 0;
  double t0 = now();
  for (int i = 0; i < threads; i++) pthread_create(&th[i], 0, chains == 1 ? spin1 : spin8, &done[i]);
  struct timespec ts = {(time_t)secs, (long)((secs - (time_t)secs) * 1e9)};
  nanosleep(&ts, 0);
  stop = 1;
  double total = 0;
  for (int i = 0; i < threads; i++) { pthread_join(th[i], 0); total += done[i]; }
  return total / (now() - t0);
}

static void scaling(int n, int rounds, double block) {
  chains = n;
  double lo = 1e9, hi = 0, sum = 0;
  for (int r = 0; r < rounds; r++) {
    double one = rate(1, block), two = rate(2, block), q = two / one;
    sum += q;
    lo = q < lo ? q : lo;
    hi = q > hi ? q : hi;
  }
  printf("%d chain%s: two threads / one %.3f (min %.3f, max %.3f)\n", n, n > 1 ? "s" : " ",
         sum / rounds, lo, hi);
}

int main(int argc, char **argv) {
  int rounds = argc > 1 ? atoi(argv[1]) : 10;
  double block = argc > 2 ? atof(argv[2]) : 0.2;
  chains = 1;
  printf("clock of one thread %.2f GHz\n", rate(1, 0.5) * 4 / 1e9);
  scaling(1, rounds, block);
  scaling(8, rounds, block);
  return 0;
}
