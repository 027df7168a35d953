/* The machine's two roofs, for the "fraction of the limit" figures of BENCHMARKS.md, measured on
 * whatever CPU the run has (the project's machines are not always the same one):
 *
 *   - the no-FMA floating-point peak: k independent vmulpd chains and k independent vaddpd
 *     chains in one loop, for every k the registers hold, at every vector width the CPU has
 *     (256-bit AVX, 512-bit AVX-512F). A chain covers its latency only when there are as many
 *     chains per port as the latency is long, so the peak is the best k, not a fixed count.
 *     Then the best k on every core at once (one thread each).
 *   - the divider: sigma / sqrt(x) over an array in L1 (one vsqrtpd and one vdivpd a vector, as
 *     the Cucker-Smale weight at beta = 1/2 of the pairwise kernel needs for every pair), at every
 *     vector width, on 1 thread and on every core: square root and division share one unit on
 *     today's x86-64 cores, whose throughput, not the multiply and add ports, then bounds the
 *     pairs per second.
 *   - the memory bandwidth: a STREAM-style triad a[i] = b[i] + s*c[i] over arrays far beyond the
 *     caches, on 1 thread and on every core, counted as 24 bytes per element (STREAM's count) and
 *     as 32 (with the write-allocate read of a[]).
 *
 * Wall-clock rates, no hardware counters; the clock estimate (a dependent imul chain, 3 cycles
 * each on the x86-64 CPUs of today) gives the per-cycle figure.
 *
 *     gcc -O2 -pthread -o /tmp/fp_peak peers/fp_peak.c && /tmp/fp_peak [threads]
 */
#include <immintrin.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + t.tv_nsec * 1e-9;
}

static double clock_ghz(void) {
    long n = 300000000L, x = 3;
    double t = now();
    __asm__ volatile("mov %1, %%rcx\n1:\n imul %0, %0\n imul %0, %0\n imul %0, %0\n imul %0, %0\n"
                     " dec %%rcx\n jnz 1b\n"
                     : "+r"(x) : "r"(n / 4) : "rcx");
    return 3.0 * n / (now() - t) / 1e9;
}

/* One kernel: K mul chains and K add chains, each advanced twice per iteration (by c then 1/c,
 * by +h then -h, so the values stay normal), of vector type VT. The constants go through an
 * empty asm so that the compiler cannot fold x*c*(1/c). Returns a sum of the chains, so that
 * nothing is dead. */
#define KERNEL(NAME, TGT, VT, SET1, MUL, ADD, K)                                                  \
    __attribute__((target(TGT), noinline)) static double NAME(long iters) {                     \
        VT c = SET1(1.0000001), d = SET1(1.0 / 1.0000001), h = SET1(0.5), g = SET1(-0.5);         \
        __asm__ volatile("" : "+x"(c), "+x"(d), "+x"(h), "+x"(g));                                \
        VT m[K], a[K];                                                                            \
        for (int i = 0; i < K; i++) {                                                             \
            m[i] = SET1(1.0 + i);                                                                 \
            a[i] = SET1((double)i);                                                               \
        }                                                                                         \
        for (long it = 0; it < iters; it++) {                                                     \
            _Pragma("GCC unroll 32") for (int i = 0; i < K; i++) {                                \
                m[i] = MUL(m[i], c);                                                              \
                a[i] = ADD(a[i], h);                                                              \
            }                                                                                     \
            _Pragma("GCC unroll 32") for (int i = 0; i < K; i++) {                                \
                m[i] = MUL(m[i], d);                                                              \
                a[i] = ADD(a[i], g);                                                              \
            }                                                                                     \
        }                                                                                         \
        double out[sizeof(VT) / 8], s = 0;                                                        \
        for (int i = 0; i < K; i++) {                                                             \
            memcpy(out, &m[i], sizeof out);                                                       \
            s += out[0];                                                                          \
            memcpy(out, &a[i], sizeof out);                                                       \
            s += out[0];                                                                          \
        }                                                                                         \
        return s;                                                                                 \
    }

#define Y(K) KERNEL(ymm_##K, "avx", __m256d, _mm256_set1_pd, _mm256_mul_pd, _mm256_add_pd, K)
#define Z(K) KERNEL(zmm_##K, "avx512f", __m512d, _mm512_set1_pd, _mm512_mul_pd, _mm512_add_pd, K)
/* 16 ymm registers hold 4 constants and up to 6 + 6 chains; 32 zmm registers up to 14 + 14. */
Y(1) Y(2) Y(3) Y(4) Y(5) Y(6)
Z(1) Z(2) Z(3) Z(4) Z(5) Z(6) Z(7) Z(8) Z(10) Z(12) Z(14)

/* The divider: out[j] = s / sqrt(x[j]) over DIV_N doubles in L1, `iters` times; the weights of
 * the pairwise kernel at beta = 1/2 (1 + |q_i - q_j|^2 lies in [1, 5]: so do the x here). */
#define DIV_N 512
static double div_x[DIV_N] __attribute__((aligned(64)));

#define DIVIDE(NAME, TGT, VT, W, SET1, LOAD, STORE, SQRT, DIV)                                    \
    __attribute__((target(TGT), noinline)) static double NAME(long iters) {                     \
        /* Each thread's own output (a shared one would bounce between the cores). */             \
        double div_out[DIV_N] __attribute__((aligned(64)));                                       \
        VT s = SET1(1.0);                                                                         \
        __asm__ volatile("" : "+x"(s));                                                           \
        for (long it = 0; it < iters; it++) {                                                     \
            _Pragma("GCC unroll 8") for (int j = 0; j < DIV_N; j += W)                            \
                STORE(div_out + j, DIV(s, SQRT(LOAD(div_x + j))));                                \
            __asm__ volatile("" : : "r"(div_out) : "memory");                                     \
        }                                                                                         \
        return div_out[DIV_N - 1];                                                                \
    }
DIVIDE(div_ymm, "avx", __m256d, 4, _mm256_set1_pd, _mm256_load_pd, _mm256_store_pd, _mm256_sqrt_pd,
       _mm256_div_pd)
DIVIDE(div_zmm, "avx512f", __m512d, 8, _mm512_set1_pd, _mm512_load_pd, _mm512_store_pd, _mm512_sqrt_pd,
       _mm512_div_pd)

typedef double (*kernel)(long);
struct variant {
    const char *unit;
    int doubles, k;
    kernel run;
};
static const struct variant variants[] = {
    {"avx2", 4, 1, ymm_1},      {"avx2", 4, 2, ymm_2},      {"avx2", 4, 3, ymm_3},
    {"avx2", 4, 4, ymm_4},      {"avx2", 4, 5, ymm_5},      {"avx2", 4, 6, ymm_6},
    {"avx512", 8, 1, zmm_1},    {"avx512", 8, 2, zmm_2},    {"avx512", 8, 3, zmm_3},
    {"avx512", 8, 4, zmm_4},    {"avx512", 8, 5, zmm_5},    {"avx512", 8, 6, zmm_6},
    {"avx512", 8, 7, zmm_7},    {"avx512", 8, 8, zmm_8},    {"avx512", 8, 10, zmm_10},
    {"avx512", 8, 12, zmm_12},  {"avx512", 8, 14, zmm_14},
};

/* Flops of one kernel call: 4·k vector operations per iteration; for the divider (k = 0), its
 * results (one sqrt and one division each). */
static double flops(const struct variant *v, long iters) {
    return v->k ? 4.0 * v->k * v->doubles * iters : (double)DIV_N * iters;
}

/* GFLOP/s of v on one thread, the best of 3 runs of about 0.2 s. */
static double rate(const struct variant *v) {
    long iters = 1000;
    double t;
    for (;;) { /* calibrate */
        t = now();
        v->run(iters);
        t = now() - t;
        if (t > 0.05) break;
        iters *= 4;
    }
    iters = (long)(iters * 0.2 / t);
    double best = 0;
    for (int r = 0; r < 3; r++) {
        t = now();
        v->run(iters);
        t = now() - t;
        if (flops(v, iters) / t / 1e9 > best) best = flops(v, iters) / t / 1e9;
    }
    return best;
}

/* Every thread runs the same kernel for the same count, started together. */
struct job {
    const struct variant *v;
    long iters;
    pthread_barrier_t *start;
    double seconds;
};

static void *run_job(void *p) {
    struct job *j = p;
    pthread_barrier_wait(j->start);
    double t = now();
    j->v->run(j->iters);
    j->seconds = now() - t;
    return NULL;
}

/* Total GFLOP/s of v on `threads` threads at once, the best of 3 (each thread's own time). */
static double rate_all(const struct variant *v, int threads, double one) {
    long iters = (long)(0.3e9 * one / flops(v, 1));
    double best = 0;
    for (int r = 0; r < 3; r++) {
        pthread_t tid[64];
        struct job jobs[64];
        pthread_barrier_t start;
        pthread_barrier_init(&start, NULL, threads);
        for (int i = 0; i < threads; i++) {
            jobs[i] = (struct job){v, iters, &start, 0};
            pthread_create(&tid[i], NULL, run_job, &jobs[i]);
        }
        double total = 0;
        for (int i = 0; i < threads; i++) {
            pthread_join(tid[i], NULL);
            total += flops(v, iters) / jobs[i].seconds / 1e9;
        }
        pthread_barrier_destroy(&start);
        if (total > best) best = total;
    }
    return best;
}

/* The triad over n doubles per array, split over `threads` threads: GB/s at 24 bytes/element. */
struct triad {
    double *a, *b, *c;
    long lo, hi;
    pthread_barrier_t *start;
    double seconds;
};

static void *run_triad(void *p) {
    struct triad *t = p;
    const double s = 3.0;
    pthread_barrier_wait(t->start);
    double t0 = now();
    for (long i = t->lo; i < t->hi; i++) t->a[i] = t->b[i] + s * t->c[i];
    t->seconds = now() - t0;
    return NULL;
}

static double triad_gbs(double *a, double *b, double *c, long n, int threads) {
    double best = 0;
    for (int r = 0; r < 5; r++) {
        pthread_t tid[64];
        struct triad jobs[64];
        pthread_barrier_t start;
        pthread_barrier_init(&start, NULL, threads);
        for (int i = 0; i < threads; i++) {
            jobs[i] = (struct triad){a, b, c, n * i / threads, n * (i + 1) / threads, &start, 0};
            pthread_create(&tid[i], NULL, run_triad, &jobs[i]);
        }
        double slowest = 0;
        for (int i = 0; i < threads; i++) {
            pthread_join(tid[i], NULL);
            if (jobs[i].seconds > slowest) slowest = jobs[i].seconds;
        }
        pthread_barrier_destroy(&start);
        if (24.0 * n / slowest / 1e9 > best) best = 24.0 * n / slowest / 1e9;
    }
    return best;
}

int main(int argc, char **argv) {
    int threads = argc > 1 ? atoi(argv[1]) : (int)sysconf(_SC_NPROCESSORS_ONLN);
    if (threads < 1 || threads > 64) {
        fprintf(stderr, "fp_peak: threads must be 1..64\n");
        return 2;
    }
    __builtin_cpu_init();
    int has512 = __builtin_cpu_supports("avx512f"), has256 = __builtin_cpu_supports("avx");
    double ghz = clock_ghz();
    printf("clock ~%.2f GHz (scalar imul chain); %d threads\n", ghz, threads);
    const struct variant *best = NULL;
    double best_rate = 0;
    for (size_t i = 0; i < sizeof variants / sizeof *variants; i++) {
        const struct variant *v = &variants[i];
        if ((v->doubles == 8 && !has512) || (v->doubles == 4 && !has256)) continue;
        double r = rate(v);
        printf("%-6s %2d mul + %2d add chains: %6.1f GFLOP/s on 1 thread = %5.2f vector ops per cycle\n",
               v->unit, v->k, v->k, r, r / v->doubles / ghz);
        if (r > best_rate) best_rate = r, best = v;
    }
    if (!best) {
        fprintf(stderr, "fp_peak: the CPU has no AVX\n");
        return 2;
    }
    double all = rate_all(best, threads, best_rate);
    printf("peak (no FMA): %s, %d + %d chains: %.1f GFLOP/s on 1 thread, %.1f GFLOP/s on %d threads\n",
           best->unit, best->k, best->k, best_rate, all, threads);

    for (int j = 0; j < DIV_N; j++) div_x[j] = 1.0 + 4.0 * j / DIV_N;
    static const struct variant dividers[] = {{"avx2", 4, 0, div_ymm}, {"avx512", 8, 0, div_zmm}};
    const struct variant *div_best = NULL;
    double div_rate = 0;
    for (size_t i = 0; i < sizeof dividers / sizeof *dividers; i++) {
        const struct variant *v = &dividers[i];
        if ((v->doubles == 8 && !has512) || (v->doubles == 4 && !has256)) continue;
        double r = rate(v);
        printf("%-6s divider, s / sqrt(x): %6.3f G/s on 1 thread = %5.2f cycles per vector\n", v->unit, r,
               v->doubles * ghz / r);
        if (r > div_rate) div_rate = r, div_best = v;
    }
    printf("divider: %s, %.3f G s/sqrt(x) per second on 1 thread, %.3f G on %d threads\n", div_best->unit, div_rate,
           rate_all(div_best, threads, div_rate), threads);

    long n = 40L * 1000 * 1000; /* 3 arrays of 320 MB */
    double *a = malloc(n * 8), *b = malloc(n * 8), *c = malloc(n * 8);
    if (!a || !b || !c) {
        fprintf(stderr, "fp_peak: no memory for the triad\n");
        return 2;
    }
    for (long i = 0; i < n; i++) a[i] = 0, b[i] = 1, c[i] = 2;
    double one = triad_gbs(a, b, c, n, 1), many = triad_gbs(a, b, c, n, threads);
    printf("triad: %.1f GB/s on 1 thread, %.1f GB/s on %d threads (24 B/element; with the "
           "write-allocate read of a[], x4/3: %.1f and %.1f)\n",
           one, many, threads, one * 4 / 3, many * 4 / 3);
    free(a), free(b), free(c);
    return 0;
}
