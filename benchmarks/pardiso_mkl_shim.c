/*
 * Intel MKL's PARDISO behind the interface IPOPT loads at run time for
 * `linear_solver pardiso` (`pardisolib`), for benchmarks/bench_ipopt.py only.
 *
 * CasADi's IPOPT wheel is not linked against MKL (`pardisomkl` is not among its
 * solvers), but it can load a Pardiso library of the pardiso-project.org interface
 * (>= 4.0: `pardisoinit` and `pardiso` take a DPARM array, and the library exports
 * `pardiso_ipopt_newinterface`). MKL's PARDISO has the older signatures, so these
 * wrappers drop DPARM and clear the few IPARM entries whose meaning differs, the
 * same entries IPOPT's own MKL interface leaves unset (IPARM(3) and IPARM(30)) or
 * sets otherwise (IPARM(25), the parallel solve, and IPARM(28), MKL's precision).
 * MKL is opened privately (RTLD_LOCAL), so its BLAS never replaces the process's.
 *
 * Build and use (the `mkl` wheel from PyPI puts libmkl_rt.so.3 in the
 * environment's lib/):
 *   gcc -O2 -shared -fPIC -o libpardiso_mkl.so benchmarks/pardiso_mkl_shim.c -ldl
 *   MKL_RT_LIBRARY=VENV/lib/libmkl_rt.so.3 python -m benchmarks.bench_ipopt --out DIR \
 *     --variant 'pardiso={linear_solver: pardiso, pardisolib: ./libpardiso_mkl.so,
 *                         pardiso_order: amd,
 *                         pardiso_redo_symbolic_fact_only_if_inertia_wrong: "yes"}'
 */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>

typedef void (*mkl_pardisoinit_t)(void *, const int *, int *);
typedef void (*mkl_pardiso_t)(void *, const int *, const int *, const int *, const int *,
                              const int *, const void *, const int *, const int *, int *,
                              const int *, int *, const int *, void *, void *, int *);

static mkl_pardisoinit_t mkl_pardisoinit;
static mkl_pardiso_t mkl_pardiso;

enum { MKL_THREADING_SEQUENTIAL = 1, MKL_INTERFACE_LP64 = 0, ERROR_NO_LIBRARY = -10 };

static int load_mkl(void)
{
    if (mkl_pardiso)
        return 0;
    const char *name = getenv("MKL_RT_LIBRARY");
    void *h = dlopen(name ? name : "libmkl_rt.so.3", RTLD_NOW | RTLD_LOCAL);
    if (!h) {
        fprintf(stderr, "pardiso_mkl_shim: %s\n", dlerror());
        return -1;
    }
    /* one thread: the benchmark compares single-threaded linear solvers */
    int (*threading)(int) = (int (*)(int))dlsym(h, "MKL_Set_Threading_Layer");
    int (*interface)(int) = (int (*)(int))dlsym(h, "MKL_Set_Interface_Layer");
    if (threading)
        threading(MKL_THREADING_SEQUENTIAL);
    if (interface)
        interface(MKL_INTERFACE_LP64);
    mkl_pardisoinit = (mkl_pardisoinit_t)dlsym(h, "pardisoinit");
    mkl_pardiso = (mkl_pardiso_t)dlsym(h, "pardiso");
    return (mkl_pardisoinit && mkl_pardiso) ? 0 : -1;
}

/* IPOPT checks for these two symbols only */
void pardiso_ipopt_newinterface(void) {}
void pardiso_exist_parallel(void) {}

void pardisoinit(void *pt, const int *mtype, const int *solver, int *iparm, double *dparm,
                 int *error)
{
    (void)solver;
    (void)dparm;
    if (load_mkl()) {
        *error = ERROR_NO_LIBRARY;
        return;
    }
    mkl_pardisoinit(pt, mtype, iparm);
    *error = 0;
}

void pardiso(void *pt, const int *maxfct, const int *mnum, const int *mtype, const int *phase,
             const int *n, const double *a, const int *ia, const int *ja, int *perm,
             const int *nrhs, int *iparm, const int *msglvl, double *b, double *x, int *error,
             double *dparm)
{
    (void)dparm;
    if (load_mkl()) {
        *error = ERROR_NO_LIBRARY;
        return;
    }
    /* zero-based: IPARM(3) reserved, IPARM(25) sequential solve, IPARM(28) double
     * precision, IPARM(30) an output in MKL */
    iparm[2] = 0;
    iparm[24] = 0;
    iparm[27] = 0;
    iparm[29] = 0;
    mkl_pardiso(pt, maxfct, mnum, mtype, phase, n, a, ia, ja, perm, nrhs, iparm, msglvl, b, x,
                error);
}
