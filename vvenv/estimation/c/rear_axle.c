/* The rear-axle filter of vvenv.estimation.rear_axle, in C99 (double).
 *
 * The same operations, in the same order, as the reference ``RearAxleFilter.step`` (its module docstring holds
 * the equations): the lateral mode's lag of l_r r and m_r vx^2 r, the high-passed integral of a_y - r vx, the
 * information-form identification of theta = 1 / C_r and vy, vy_std. Built by vvenv.compiler with
 * -ffp-contract=off so that it rounds as Python's floats do. The car and the state are arrays of doubles in the
 * order of rear_axle.CAR_FIELDS and rear_axle.STATE_FIELDS.
 */
#include <math.h>

enum { LR, REAR_MASS, TAU_PER_SPEED, THETA0, P0, B0, B1, B2, A1, A2, START_SAMPLES, V_MIN, BOUND, FLOOR_VAR,
       SLIP_STD, DT, LEARN };
enum { LAG_KIN, LAG_SLIP, INTEGRAL, HP0, HP1, HP2, HP3, HP4, HP5, SXX, SXY, SEE, LEARNT, SAMPLES, THETA, PV,
       R_VAR };

static double highpass(const double *c, double *s, int k, double u) {
    double y = c[B0] * u + s[k]; /* transposed direct form II */
    s[k] = c[B1] * u - c[A1] * y + s[k + 1];
    s[k + 1] = c[B2] * u - c[A2] * y;
    return y;
}

void vv_ra_step(double *s, const double *c, double vx, double r, double ay, double *out) {
    double dt = c[DT];
    double alpha = dt / (c[TAU_PER_SPEED] * fmax(vx, 0.5) + dt);
    s[LAG_KIN] += alpha * (c[LR] * r - s[LAG_KIN]);
    s[LAG_SLIP] += alpha * (c[REAR_MASS] * vx * vx * r - s[LAG_SLIP]);
    s[INTEGRAL] += (ay - r * vx) * dt;
    double z = highpass(c, s, HP0, s[INTEGRAL]);
    double a = highpass(c, s, HP2, s[LAG_KIN]);
    double x = highpass(c, s, HP4, s[LAG_SLIP]);
    s[SAMPLES] += 1.0;
    if (c[LEARN] != 0.0 && vx > c[V_MIN] && s[SAMPLES] > c[START_SAMPLES]) {
        double y = a - z;
        double innovation = y - s[THETA] * x;
        s[SEE] += innovation * innovation;
        s[SXX] += x * x;
        s[SXY] += x * y;
        s[LEARNT] += 1.0;
        if (s[LEARNT] > 100.0) {
            s[R_VAR] = s[SEE] / s[LEARNT];
            s[PV] = 1.0 / (1.0 / c[P0] + s[SXX] / s[R_VAR]);
            s[THETA] = s[PV] * (c[THETA0] / c[P0] + s[SXY] / s[R_VAR]);
        }
    }
    double theta = fmin(fmax(s[THETA], c[THETA0] / c[BOUND]), c[THETA0] * c[BOUND]);
    double slip = theta * s[LAG_SLIP];
    double share = c[SLIP_STD] * slip;
    double var = s[LAG_SLIP] * s[LAG_SLIP] * s[PV] + s[R_VAR] + c[FLOOR_VAR] + share * share;
    out[0] = s[LAG_KIN] - slip;
    out[1] = sqrt(var);
}

void vv_ra_run(double *s, const double *c, long n, const double *in, double *out) {
    for (long i = 0; i < n; i++) vv_ra_step(s, c, in[3 * i], in[3 * i + 1], in[3 * i + 2], out + 2 * i);
}
