/* The single-track Kalman filter of vvenv.estimation.kalman, in C99 (double), for whole logs.
 *
 * The same algorithm, step for step, as the numpy reference ``SingleTrackKF`` (its docstring holds the
 * equations): state x = (vy, r, b) [m/s, rad/s, m/s^2], input the road-wheel angle, scalar measurement updates
 * of the yaw rate, the lateral acceleration (optional) and, below v_min, the kinematic vy = l_r r. Built by
 * vvenv.compiler with -ffp-contract=off so that it rounds as numpy does.
 */
#include <math.h>
#include <string.h>

#define NX 3

/* The car and the tuning, in this order (kalman.py: CAR_FIELDS, TUNING_FIELDS). */
typedef struct {
    double mass, yaw_inertia, lf, lr, steering_ratio, tire_radius, c_front, c_rear;
} vv_car;
typedef struct {
    double q_vy, q_r, q_bias, r_std, ay_std, v_min, v_floor, kinematic_std, vy0_std, bias0_std, gate;
} vv_tuning;
typedef struct {
    double x[NX], P[NX * NX];
    long k;
} vv_kf;

static void matmul(int n, const double *A, const double *B, double *C) {
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            double a = 0.0;
            for (int l = 0; l < n; l++) a += A[i * n + l] * B[l * n + j];
            C[i * n + j] = a;
        }
}

/* e^M of a 3x3 matrix: scaling and squaring of its Taylor series to order 8 (kalman.expm3). */
static void expm3(const double *M, double *E) {
    double norm = 0.0, scale = 1.0, A[9], T[9], U[9];
    int squarings = 0;
    for (int i = 0; i < 9; i++) norm = fmax(norm, fabs(M[i]));
    while (norm * 3.0 * scale > 0.25) {
        scale *= 0.5;
        squarings++;
    }
    for (int i = 0; i < 9; i++) {
        A[i] = M[i] * scale;
        E[i] = (i % 4 == 0) ? 1.0 : 0.0;
        T[i] = E[i];
    }
    for (int k = 1; k <= 8; k++) {
        matmul(3, T, A, U);
        for (int i = 0; i < 9; i++) {
            T[i] = U[i] / k;
            E[i] += T[i];
        }
    }
    for (int q = 0; q < squarings; q++) {
        matmul(3, E, E, U);
        memcpy(E, U, sizeof U);
    }
}

/* One scalar update z = h x + v, var(v) = var; skipped (returns 0) when the innovation e is beyond gate
 * standard deviations (gate <= 0: never). */
static int update(vv_kf *f, const double *h, double e, double var, double gate) {
    double Ph[NX], S = var;
    for (int i = 0; i < NX; i++) {
        double a = 0.0;
        for (int j = 0; j < NX; j++) a += f->P[i * NX + j] * h[j];
        Ph[i] = a;
        S += h[i] * a;
    }
    if (gate > 0.0 && e * e > gate * gate * S) return 0;
    for (int i = 0; i < NX; i++) f->x[i] += Ph[i] / S * e;
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++) f->P[i * NX + j] -= Ph[i] * Ph[j] / S;
    return 1;
}

void vv_kf_reset(vv_kf *f, const vv_tuning *t, double r0) {
    memset(f, 0, sizeof *f);
    f->x[1] = r0;
    f->P[0] = t->vy0_std * t->vy0_std;
    f->P[4] = t->r_std * t->r_std;
    f->P[8] = t->bias0_std * t->bias0_std;
}

/* One sample: vx [m/s], steering-wheel angle [rad], r [rad/s], a_y [m/s^2], dt [s]; out: vy, its std. */
void vv_kf_step(vv_kf *f, const vv_car *c, const vv_tuning *t, double vx, double swa, double r, double ay,
                double dt, double *out) {
    double m = c->mass, iz = c->yaw_inertia, lf = c->lf, lr = c->lr, cf = c->c_front, cr = c->c_rear;
    double delta = swa / c->steering_ratio, v = fmax(vx, t->v_floor);
    double a00 = -(cf + cr) / (m * v), a01 = -(lf * cf - lr * cr) / (m * v) - v;
    double a10 = -(lf * cf - lr * cr) / (iz * v), a11 = -(lf * lf * cf + lr * lr * cr) / (iz * v);
    double b0 = cf / m, b1 = lf * cf / iz;
    /* predict: zero-order hold of the input, Phi and Gamma from e^([A B; 0 0] dt) */
    double M[9] = {a00 * dt, a01 * dt, b0 * dt, a10 * dt, a11 * dt, b1 * dt, 0.0, 0.0, 0.0}, E[9];
    expm3(M, E);
    double vy = E[0] * f->x[0] + E[1] * f->x[1] + E[2] * delta;
    double rr = E[3] * f->x[0] + E[4] * f->x[1] + E[5] * delta;
    f->x[0] = vy;
    f->x[1] = rr;
    double F[9] = {E[0], E[1], 0.0, E[3], E[4], 0.0, 0.0, 0.0, 1.0}, Ft[9], FP[9];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) Ft[i * 3 + j] = F[j * 3 + i];
    matmul(3, F, f->P, FP);
    matmul(3, FP, Ft, f->P);
    f->P[0] += t->q_vy * t->q_vy * dt;
    f->P[4] += t->q_r * t->q_r * dt;
    f->P[8] += t->q_bias * t->q_bias * dt;
    /* update: the gyro */
    double h_r[NX] = {0.0, 1.0, 0.0};
    update(f, h_r, r - f->x[1], t->r_std * t->r_std, 0.0);
    /* the accelerometer: a_y = (F_yf + F_yr) / m + b of the linear axles, gated (saturated tires) */
    if (t->ay_std > 0.0) {
        double h_a[NX] = {a00, a01 + v, 1.0};
        double predicted = a00 * f->x[0] + (a01 + v) * f->x[1] + b0 * delta + f->x[2];
        update(f, h_a, ay - predicted, t->ay_std * t->ay_std, t->gate);
    }
    /* below v_min the kinematic single-track model: vy = l_r r, trusted more the slower */
    if (vx < t->v_min) {
        double w = fmax(vx, 0.0) / t->v_min;
        double sd = t->kinematic_std * w / (1.0 - w + 1e-9) + 1e-3;
        double h_k[NX] = {1.0, -lr, 0.0};
        update(f, h_k, -(f->x[0] - lr * f->x[1]), sd * sd, 0.0);
    }
    f->k++;
    out[0] = f->x[0];
    out[1] = sqrt(fmax(f->P[0], 0.0));
}

/* n samples of (vx, swa, r, a_y) rows into (vy, vy_std) rows; continues from the filter's state. */
void vv_kf_run(vv_kf *f, const vv_car *c, const vv_tuning *t, long n, const double *in, double dt, double *out) {
    for (long k = 0; k < n; k++) vv_kf_step(f, c, t, in[4 * k], in[4 * k + 1], in[4 * k + 2], in[4 * k + 3], dt, out + 2 * k);
}

unsigned long vv_kf_size(void) { return sizeof(vv_kf); }
