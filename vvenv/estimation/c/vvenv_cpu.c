/* The widest x86 vector extension this CPU runs (vvenv.estimation.batch builds its kernel for it): 2 AVX-512F,
   1 AVX2, 0 neither, or not x86-64, or a compiler without __builtin_cpu_supports (the baseline build then). */
int vvenv_vector_level(void)
{
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
    __builtin_cpu_init();
    if (__builtin_cpu_supports("avx512f")) return 2;
    if (__builtin_cpu_supports("avx2")) return 1;
#endif
    return 0;
}
