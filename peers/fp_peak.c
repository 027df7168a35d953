/* The machine's no-FMA floating-point peak on one core, for the "fraction of the limit" of
 * BENCHMARKS.md: 16 independent chains of 512-bit vmulpd/vaddpd (throughput-bound on the FP
 * ports), a dependent imul chain (3 cycles each) as a clock estimate, alone and interleaved with
 * the vector work (the clock while 512-bit instructions run, which may be lower). No hardware
 * counters needed.
 *
 *     gcc -O2 -mavx512f -o /tmp/fp_peak peers/fp_peak.c && /tmp/fp_peak
 */
#include <stdio.h>
#include <time.h>

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + t.tv_nsec * 1e-9;
}

int main(void) {
    for (int r = 0; r < 5; r++) {
        long n = 300000000L, x = 3;
        double t = now();
        __asm__ volatile("mov %1, %%rcx\n1:\n imul %0, %0\n imul %0, %0\n imul %0, %0\n imul %0, %0\n"
                         " dec %%rcx\n jnz 1b\n" : "+r"(x) : "r"(n / 4) : "rcx");
        t = now() - t;
        double ghz = 3.0 * n / t / 1e9;
        n = 400000000L;
        t = now();
        __asm__ volatile(
            "vbroadcastsd %%xmm0, %%zmm31\n mov %0, %%rcx\n"
            "2:\n"
            "vmulpd %%zmm31, %%zmm0, %%zmm0\n vmulpd %%zmm31, %%zmm1, %%zmm1\n"
            "vmulpd %%zmm31, %%zmm2, %%zmm2\n vmulpd %%zmm31, %%zmm3, %%zmm3\n"
            "vmulpd %%zmm31, %%zmm4, %%zmm4\n vmulpd %%zmm31, %%zmm5, %%zmm5\n"
            "vmulpd %%zmm31, %%zmm6, %%zmm6\n vmulpd %%zmm31, %%zmm7, %%zmm7\n"
            "vaddpd %%zmm31, %%zmm8, %%zmm8\n vaddpd %%zmm31, %%zmm9, %%zmm9\n"
            "vaddpd %%zmm31, %%zmm10, %%zmm10\n vaddpd %%zmm31, %%zmm11, %%zmm11\n"
            "vaddpd %%zmm31, %%zmm12, %%zmm12\n vaddpd %%zmm31, %%zmm13, %%zmm13\n"
            "vaddpd %%zmm31, %%zmm14, %%zmm14\n vaddpd %%zmm31, %%zmm15, %%zmm15\n"
            "dec %%rcx\n jnz 2b\n"
            : : "r"(n / 16)
            : "rcx", "xmm0", "xmm1", "xmm2", "xmm3", "xmm4", "xmm5", "xmm6", "xmm7", "xmm8", "xmm9", "xmm10",
              "xmm11", "xmm12", "xmm13", "xmm14", "xmm15", "xmm31");
        t = now() - t;
        double rate = n / t / 1e9;
        /* The same 16 vector ops per iteration with a chain of 6 imuls (18 cycles, more than the
         * vector ops need on 2 ports or on 1): the iteration takes 18 cycles at the clock of
         * 512-bit code. */
        long it = 50000000L;
        x = 3;
        t = now();
        __asm__ volatile(
            "vbroadcastsd %%xmm0, %%zmm31\n mov %1, %%rcx\n"
            "3:\n"
            "vmulpd %%zmm31, %%zmm0, %%zmm0\n vmulpd %%zmm31, %%zmm1, %%zmm1\n imul %0, %0\n"
            "vmulpd %%zmm31, %%zmm2, %%zmm2\n vmulpd %%zmm31, %%zmm3, %%zmm3\n"
            "vmulpd %%zmm31, %%zmm4, %%zmm4\n vmulpd %%zmm31, %%zmm5, %%zmm5\n imul %0, %0\n"
            "vmulpd %%zmm31, %%zmm6, %%zmm6\n vmulpd %%zmm31, %%zmm7, %%zmm7\n"
            "vaddpd %%zmm31, %%zmm8, %%zmm8\n vaddpd %%zmm31, %%zmm9, %%zmm9\n imul %0, %0\n"
            "vaddpd %%zmm31, %%zmm10, %%zmm10\n vaddpd %%zmm31, %%zmm11, %%zmm11\n imul %0, %0\n"
            "vaddpd %%zmm31, %%zmm12, %%zmm12\n vaddpd %%zmm31, %%zmm13, %%zmm13\n imul %0, %0\n"
            "vaddpd %%zmm31, %%zmm14, %%zmm14\n vaddpd %%zmm31, %%zmm15, %%zmm15\n imul %0, %0\n"
            "dec %%rcx\n jnz 3b\n"
            : "+r"(x) : "r"(it)
            : "rcx", "xmm0", "xmm1", "xmm2", "xmm3", "xmm4", "xmm5", "xmm6", "xmm7", "xmm8", "xmm9", "xmm10",
              "xmm11", "xmm12", "xmm13", "xmm14", "xmm15", "xmm31");
        t = now() - t;
        double ghz512 = 18.0 * it / t / 1e9;
        printf("clock ~%.2f GHz scalar, ~%.2f GHz with zmm; zmm mul/add %.2f per ns = %.1f GFLOP/s per core "
               "= %.2f per cycle at the zmm clock\n", ghz, ghz512, rate, 8.0 * rate, rate / ghz512);
    }
    return 0;
}
