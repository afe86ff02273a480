/* The rear-axle filter's whole online step in C99, double (FilterEstimator with core="rear_axle", compiled): the
   non-finite check, the plausibility gate and the channel guard (vvenv_checks.c), vx from the wheels
   (wheel_vx.c) and the filter (rear_axle.c), one call per sample (vv_fs_step) or per block (vv_fs_run), the same
   operations as the Python path of FilterEstimator.step. The car's constants are given at run time (the checks'
   vvenv_limits, the wheels' six, the filter's rear_axle.CAR_FIELDS) and the filter's state is the caller's
   (CompiledRearAxle's), so the library is built once for every car. Built with -ffp-contract=off: it rounds as
   Python's floats do. */
#include <math.h>

typedef double vvenv_real;
#include "vvenv_checks.h"
#include "vvenv_checks.c"
#include "rear_axle.c"
#include "wheel_vx.c"

typedef struct {
    vvenv_checks checks;     /* the gate's and the guard's state */
    unsigned long faults[6]; /* the guard's faults per reason since the reset (identify.GUARD_REASONS' order) */
    unsigned char order[6];  /* the reasons (their codes) in the order they were first seen */
    unsigned char now[8];    /* the channels the gate masked in the last sample */
    int reasons;             /* how many of order are set */
    int started;             /* a sample was done since the reset */
} vv_fs_state;

unsigned long vv_fs_state_size(void) { return (unsigned long)sizeof(vv_fs_state); }
unsigned long vv_fs_limits_size(void) { return (unsigned long)sizeof(vvenv_limits); }

void vv_fs_reset(vv_fs_state *s) {
    unsigned char *p = (unsigned char *)s;
    unsigned long i;
    for (i = 0; i < sizeof *s; i++) p[i] = 0;
}

/* One sample: in[8] in the order of features.INPUT_SIGNALS; out[5] = vx, vy, vy_std [m/s], the filter's bounded
   theta [rad/N] and its variance P after the sample. Returns the guard's code (0: none, else GUARD_REASONS[code -
   1]), or -1 for a non-finite input (nothing changed, out untouched). ra: the filter's state, car its constants. */
int vv_fs_step(vv_fs_state *s, const vvenv_limits *lim, const double wheel[6], double *ra, const double *car,
               const double in[8], double out[5]) {
    double g[8];
    unsigned long before[8];
    int i, masked, fault;
    for (i = 0; i < 8; i++)
        if (!is_finite(in[i])) return -1;
    for (i = 0; i < 8; i++) before[i] = s->checks.masked[i];
    masked = gate(&s->checks, lim, in, g);
    for (i = 0; i < 8; i++) s->now[i] = s->checks.masked[i] != before[i];
    fault = guard(&s->checks, lim, g, masked, !s->started);
    s->started = 1;
    if (fault && s->faults[fault - 1]++ == 0) s->order[s->reasons++] = (unsigned char)fault;
    out[0] = wheel_vx(wheel, g);
    vv_ra_step(ra, car, out[0], g[2], g[1], out + 1);
    out[3] = bounded_theta(ra, car);
    out[4] = ra[PV];
    return fault;
}

/* n samples (in: n x 8, out: n x 5 as vv_fs_step's, fault: n codes); returns how many were done (< n: the next
   sample is not finite). */
long vv_fs_run(vv_fs_state *s, const vvenv_limits *lim, const double wheel[6], double *ra, const double *car, long n,
               const double *in, double *out, long *fault) {
    long k;
    for (k = 0; k < n; k++) {
        int code = vv_fs_step(s, lim, wheel, ra, car, in + 8 * k, out + 5 * k);
        if (code < 0) return k;
        fault[k] = code;
    }
    return n;
}

/* What the checks saw since the reset: out[28] = the samples masked per channel (8), whether each channel was masked
   in the last sample (8), the guard's faults per reason (6) and the reasons' codes in the order they were first
   seen (6, 0 past the last). */
void vv_fs_status(const vv_fs_state *s, unsigned long out[28]) {
    int i;
    for (i = 0; i < 8; i++) out[i] = s->checks.masked[i];
    for (i = 0; i < 8; i++) out[8 + i] = s->now[i];
    for (i = 0; i < 6; i++) out[16 + i] = s->faults[i];
    for (i = 0; i < 6; i++) out[22 + i] = i < s->reasons ? s->order[i] : 0;
}
