/* The rear-axle filter of vvenv.estimation.rear_axle, in C99: double by default (what CompiledRearAxle runs), or
 * the type VV_REAL names (vvenv export writes it in float with the car's constants: rear_axle.c_source).
 *
 * The same operations, in the same order, as the reference ``RearAxleFilter.step`` (its module docstring holds
 * the equations): the lateral mode's lag of l_r r and m_r vx^2 r, the high-passed integral of a_y - r vx (one
 * biquad of a_y - r vx: no state grows with the accelerometer's offset), the
 * information-form identification of theta = 1 / C_r and vy, vy_std. Built by vvenv.compiler with
 * -ffp-contract=off so that it rounds as Python's floats do. The car and the state are arrays of vv_real in the
 * order of rear_axle.CAR_FIELDS and rear_axle.STATE_FIELDS.
 */
#include <math.h>

#ifndef VV_REAL
#define VV_REAL double
#endif
typedef VV_REAL vv_real;
#ifdef VV_FLOAT /* single-precision maths throughout (an FPU without double): no promotion to double */
#define VV_MAX fmaxf
#define VV_MIN fminf
#define VV_SQRT sqrtf
#define VV_ABS fabsf
#define VV_SIN sinf
#define VV_COS cosf
#else
#define VV_MAX fmax
#define VV_MIN fmin
#define VV_SQRT sqrt
#define VV_ABS fabs
#define VV_SIN sin
#define VV_COS cos
#endif
#define VV_C(x) ((vv_real)(x)) /* a literal in vv_real */

enum { LR, REAR_MASS, TAU_PER_SPEED, THETA0, P0, B0, B1, B2, A1, A2, START_SAMPLES, V_MIN, BOUND, FLOOR_VAR,
       SLIP_STD, DT, LEARN, SATURATION };
enum { LAG_KIN, LAG_SLIP, HP0, HP1, HP2, HP3, HP4, HP5, SXX, SXY, SEE, LEARNT, SAMPLES, THETA, PV,
       R_VAR, SYY };

/* The high-pass of the running sum of u as one biquad (rear_axle._highpass_of_sum): its states stay bounded. */
static vv_real highpass_of_sum(const vv_real *c, vv_real *s, int k, vv_real u) {
    vv_real y = c[B0] * u + s[k];
    s[k] = s[k + 1] - c[B0] * u - c[A1] * y;
    s[k + 1] = -(c[A2] * y);
    return y;
}

static vv_real highpass(const vv_real *c, vv_real *s, int k, vv_real u) {
    vv_real y = c[B0] * u + s[k]; /* transposed direct form II */
    s[k] = c[B1] * u - c[A1] * y + s[k + 1];
    s[k + 1] = c[B2] * u - c[A2] * y;
    return y;
}

/* theta held within the filter's bound (rear_axle._bounded). */
static vv_real bounded_theta(const vv_real *s, const vv_real *c) {
    return VV_MIN(VV_MAX(s[THETA], c[THETA0] / c[BOUND]), c[THETA0] * c[BOUND]);
}

void vv_ra_step(vv_real *s, const vv_real *c, vv_real vx, vv_real r, vv_real ay, vv_real *out) {
    vv_real dt = c[DT];
    vv_real alpha = dt / (c[TAU_PER_SPEED] * VV_MAX(vx, VV_C(0.5)) + dt);
    s[LAG_KIN] += alpha * (c[LR] * r - s[LAG_KIN]);
    s[LAG_SLIP] += alpha * (c[REAR_MASS] * vx * vx * r * (VV_C(1.0) + VV_ABS(r * vx) * c[SATURATION]) - s[LAG_SLIP]);
    vv_real z = highpass_of_sum(c, s, HP0, (ay - r * vx) * dt);
    vv_real a = highpass(c, s, HP2, s[LAG_KIN]);
    vv_real x = highpass(c, s, HP4, s[LAG_SLIP]);
    s[SAMPLES] += VV_C(1.0);
    if (c[LEARN] != VV_C(0.0) && vx > c[V_MIN] && s[SAMPLES] > c[START_SAMPLES]) {
        vv_real y = a - z;
        vv_real innovation = y - s[THETA] * x;
        s[SEE] += innovation * innovation;
        s[SXX] += x * x;
        s[SXY] += x * y;
        vv_real explained = s[THETA] * x;
        s[SYY] += explained * explained;
        s[LEARNT] += VV_C(1.0);
        if (s[LEARNT] > VV_C(100.0)) {
            s[R_VAR] = VV_MAX(s[SEE] / s[LEARNT], c[FLOOR_VAR]);
            s[PV] = VV_C(1.0) / (VV_C(1.0) / c[P0] + s[SXX] / s[R_VAR]);
            s[THETA] = s[PV] * (c[THETA0] / c[P0] + s[SXY] / s[R_VAR]);
        }
    }
    vv_real slip = bounded_theta(s, c) * s[LAG_SLIP];
    vv_real share = c[SLIP_STD] * slip;
    vv_real unexplained = (s[LEARNT] > VV_C(100.0) && s[SYY] > VV_C(0.0)) ? VV_MIN(s[SEE] / s[SYY], VV_C(1.0))
                                                                          : VV_C(1.0);
    vv_real var = s[LAG_SLIP] * s[LAG_SLIP] * s[PV] + s[R_VAR] + c[FLOOR_VAR] + share * share * unexplained;
    out[0] = s[LAG_KIN] - slip;
    out[1] = VV_SQRT(var);
}

/* n samples (vx, r, ay) in; per sample vy, vy_std, the bounded theta [rad/N] and its variance P out. */
void vv_ra_run(vv_real *s, const vv_real *c, long n, const vv_real *in, vv_real *out) {
    for (long i = 0; i < n; i++) {
        vv_ra_step(s, c, in[3 * i], in[3 * i + 1], in[3 * i + 2], out + 4 * i);
        out[4 * i + 2] = bounded_theta(s, c);
        out[4 * i + 3] = s[PV];
    }
}
