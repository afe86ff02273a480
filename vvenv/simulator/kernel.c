/* The per-wheel physics of one VehicleSim sub-step (vvenv/simulator/sim.py, stages 1 to 6 of its module
 * docstring), compiled once per machine by vvenv/simulator/kernel.py and called through ctypes.
 *
 * This file is the one implementation of those stages; vvenv.simulator.tire's Python functions call the
 * tire functions below. The struct vv_car is generated from kernel.py's LAYOUT (all doubles; flags and body
 * ids held as doubles, exact for small integers) and prepended to this file as "vv_car.h".
 * Built with -ffp-contract=off and without -ffast-math: every operation is the IEEE double one in the order
 * written, so a run is reproducible bit for bit (libm's atan, sin, cos, tan, exp, sqrt as in Python's math).
 * Units: SI throughout (m, s, N, N m, rad, rad/s). Frames: world z up; body x forward, y left (ISO 8855);
 * wheels FL, FR, RL, RR; R[9] the body-to-world rotation by rows (pybullet's getMatrixFromQuaternion).
 */
#include <math.h>

#define HOLD_STIFFNESS 2.0e5 /* tread stiffness of the standstill hold anchor, per wheel [N/m] */
#define BUMP_TRAVEL 0.09     /* compression beyond static before the bump stop [m] */
#define CURVE_SIZE 10        /* mu, bx, cx, ex, by, cy, ey, fz0, load_sensitivity, saturation (tire.Curves) */

/* Magic Formula forces with combined slip and load sensitivity (tire.tire_forces): out = Fx, Fy, the secant
 * stiffness Fx/kappa [N], the peak force D [N]. k: one tire.Curves row. */
void vv_tire_forces(double kappa, double tan_alpha, double fz, const double *k, double *out) {
    if (fz <= 0.0) {
        out[0] = out[1] = out[2] = out[3] = 0.0;
        return;
    }
    double mu = k[0], bx = k[1], cx = k[2], ex = k[3], by = k[4], cy = k[5], ey = k[6];
    double fz0 = k[7], load_sensitivity = k[8], saturation = k[9];
    double factor = 1.0 + load_sensitivity * (fz - fz0) / fz0;
    double d = mu * (factor > 0.2 ? factor : 0.2) * fz;
    if (saturation > 0.0) {
        double x = fz / (saturation * fz0);
        by *= (1.0 + 1.0 / (saturation * saturation)) / (1.0 + x * x);
    }
    double zx = bx * kappa, zy = by * tan_alpha;
    double z = sqrt(zx * zx + zy * zy);
    double gain_x, gain_y;
    if (z < 1e-9) { /* limits of D sin(C atan(z ...))/z as z -> 0 */
        gain_x = d * cx;
        gain_y = d * cy;
    } else {
        double a = atan(z);
        gain_x = d * sin(cx * atan(z - ex * (z - a))) / z;
        gain_y = d * sin(cy * atan(z - ey * (z - a))) / z;
    }
    out[0] = gain_x * zx;
    out[1] = -gain_y * zy;
    out[2] = gain_x * bx;
    out[3] = d;
}

/* Effective rolling radius change with load [m] (tire.rolling_radius_change, MF-Swift). */
double vv_rolling_radius_change(double fz, double fz0, double cz, double b, double d, double f) {
    double rho = (0.0 > fz ? 0.0 : fz) / fz0;
    return -(fz0 / cz) * ((d * atan(b * rho) + f * rho) - (d * atan(b) + f));
}

/* Growth of the free radius with speed [-] (tire.rolling_radius_speed_factor); omega_r [m/s]. */
double vv_rolling_radius_speed_factor(double omega_r, double q_v1) {
    double u = omega_r / 16.7;
    return 1.0 + q_v1 * u * u;
}

/* Stage 1: ray_from, ray_to of one ray per wheel from its suspension mount along the body's -z axis. */
void vv_rays(vv_car *c) {
    const double *R = c->R;
    for (int i = 0; i < 4; i++) {
        double mx = c->mounts[3 * i], my = c->mounts[3 * i + 1], mz = c->mounts[3 * i + 2];
        double ax = c->pos[0] + R[0] * mx + R[1] * my + R[2] * mz;
        double ay = c->pos[1] + R[3] * mx + R[4] * my + R[5] * mz;
        double az = c->pos[2] + R[6] * mx + R[7] * my + R[8] * mz;
        double length = c->ray_length[i];
        c->ray_from[3 * i] = ax;
        c->ray_from[3 * i + 1] = ay;
        c->ray_from[3 * i + 2] = az;
        c->ray_to[3 * i] = ax - R[2] * length;
        c->ray_to[3 * i + 1] = ay - R[5] * length;
        c->ray_to[3 * i + 2] = az - R[8] * length;
    }
}

/* Stage 2: normal load [N] and compression [m] per wheel, 0 off the ground. Spring + damper (on the length
 * change since the last sub-step) + bump stop, the anti-roll bars on the left-right compression difference,
 * the pitch geometry's share of the last sub-step's longitudinal force. initialise: dampers start from the
 * current lengths. */
static void suspension_loads(vv_car *c, int initialise, double *load, double *compression) {
    int contact[4] = {0, 0, 0, 0};
    for (int i = 0; i < 4; i++) {
        load[i] = compression[i] = 0.0;
        if (c->hit_body[i] < 0.0) {
            c->s_valid[i] = 0.0;
            continue;
        }
        double s = c->hit_fraction[i] * c->ray_length[i] - c->tire_radius;
        double s_prev = (initialise || c->s_valid[i] == 0.0) ? s : c->s_prev[i];
        c->s_prev[i] = s;
        c->s_valid[i] = 1.0;
        double x = c->free_length[i] - s;
        if (x <= 0.0) continue;
        contact[i] = 1;
        compression[i] = x;
        double force = c->spring[i] * x - c->damper[i] * (s - s_prev) / c->dt;
        double bump = x - c->static_compression[i] - BUMP_TRAVEL;
        if (bump > 0.0) force += 10.0 * c->spring[i] * bump;
        load[i] = force;
    }
    for (int axle = 0; axle < 2; axle++) {
        int left = 2 * axle, right = 2 * axle + 1;
        double transfer = c->bar_rate[axle] * (compression[left] - compression[right]);
        load[left] += transfer;
        load[right] -= transfer;
    }
    for (int i = 0; i < 4; i++) {
        double l = load[i] + c->jacking[i] * c->fx_prev[i];
        load[i] = contact[i] ? (l > 0.0 ? l : 0.0) : 0.0;
    }
}

/* Stage 3: road-wheel angle per wheel [rad]; advances the rate-limited steering actuator. Ackermann split,
 * roll steer of both axles, compliance steer on the last sub-step's lateral forces (aligning torque through
 * the steering compliance, each wheel's lateral-force compliance). */
static void road_wheel_angles(vv_car *c, const double *compression, const double *load, double *delta) {
    double step_max = c->max_steer_rate * c->dt;
    double change = c->steer_target - c->steer;
    change = change < step_max ? change : step_max;
    c->steer += change > -step_max ? change : -step_max;
    double t = tan(c->steer);
    double half_track = 0.5 * c->track_front, L = c->wheelbase;
    double roll_front = (compression[1] - compression[0]) / c->track_front;
    double roll_rear = (compression[3] - compression[2]) / c->track_rear;
    const double *fy = c->fy_prev, *comp = c->compliance_fy;
    double per_newton = c->trail_per_newton, trail = c->caster_trail;
    double aligning = (per_newton * load[0] + trail) * fy[0] + (per_newton * load[1] + trail) * fy[1];
    double front_roll_steer = -c->roll_steer_front * roll_front - c->steering_compliance * aligning;
    double rear = c->roll_steer_rear * roll_rear;
    double left = 0.0, right = 0.0;
    if (!(fabs(t) < 1e-9)) {
        left = atan(L * t / (L - half_track * t));
        right = atan(L * t / (L + half_track * t));
    }
    delta[0] = left + front_roll_steer - comp[0] * fy[0];
    delta[1] = right + front_roll_steer - comp[1] * fy[1];
    delta[2] = rear + comp[2] * fy[2];
    delta[3] = rear + comp[3] * fy[3];
    c->road_wheel[0] = delta[0];
    c->road_wheel[1] = delta[1];
}

/* Standstill hold of a locked wheel barely moving: the tread anchored by a spring of HOLD_STIFFNESS at the
 * displacement hold (advanced by the contact velocity), bounded by the peak force; when the friction is
 * exceeded the tread slides, the anchor is released and the slip model's forces are kept. */
static void hold_anchor(double *hold, double *fx, double *fy, double v_long, double v_lat, double peak, double dt) {
    hold[0] += v_long * dt;
    hold[1] += v_lat * dt;
    double hx_f = *fx - HOLD_STIFFNESS * hold[0];
    double hy_f = *fy - HOLD_STIFFNESS * hold[1];
    if (hx_f * hx_f + hy_f * hy_f <= peak * peak) {
        *fx = hx_f;
        *fy = hy_f;
        return;
    }
    hold[0] = hold[1] = 0.0;
}

/* Per wheel in contact, what the wheel-spin update needs. */
typedef struct {
    double fx, k_wheel, ex, ey, ez, fz;
} spin_terms;

/* Stage 4: the ground's reaction on each loaded wheel, summed into force and torque about the CG (world).
 * Slips in the wheel frame projected on the ground plane, optionally lagged over the relaxation lengths;
 * Magic Formula forces; a locked wheel at standstill held by its tread. record: the rolling radius and the
 * per-wheel truth (out_*) of the coming sample. */
static void tire_forces(vv_car *c, const double *curves, const double *load, const double *delta, int record,
                        double *force, double *torque, spin_terms *spin) {
    const double *R = c->R;
    double px = c->pos[0], py = c->pos[1], pz = c->pos[2];
    double vx = c->vel[0], vy = c->vel[1], vz = c->vel[2];
    double wx = c->ang[0], wy = c->ang[1], wz = c->ang[2];
    double dt = c->dt;
    double fsum_x = 0.0, fsum_y = 0.0, fsum_z = 0.0, tsum_x = 0.0, tsum_y = 0.0, tsum_z = 0.0;
    for (int i = 0; i < 4; i++) {
        double fz = load[i];
        double *hold = c->hold + 2 * i, *lag = c->lag + 2 * i;
        if (fz <= 0.0) { /* airborne: no force; the wheel spins free */
            c->fx_prev[i] = c->fy_prev[i] = 0.0;
            hold[0] = hold[1] = 0.0;
            if (record) {
                c->out_kappa[i] = c->out_alpha[i] = c->out_fz[i] = c->out_fx[i] = c->out_fy[i] = 0.0;
                c->out_body[i] = -1.0;
                c->out_grade[i] = 0.0;
            }
            continue;
        }
        const double *k = curves + CURVE_SIZE * (int)c->hit_body[i];
        const double *h = c->hit_pos + 3 * i, *n = c->hit_normal + 3 * i;
        double nx = n[0], ny = n[1], nz = n[2];
        /* Wheel heading in the world, projected on the ground plane; lateral axis n x e. */
        double cd = cos(delta[i]), sd = sin(delta[i]);
        double bx = R[0] * cd + R[1] * sd, by = R[3] * cd + R[4] * sd, bz = R[6] * cd + R[7] * sd;
        double d = bx * nx + by * ny + bz * nz;
        double ex = bx - d * nx, ey = by - d * ny, ez = bz - d * nz;
        double inv = 1.0 / sqrt(ex * ex + ey * ey + ez * ez);
        ex *= inv;
        ey *= inv;
        ez *= inv;
        double lx = ny * ez - nz * ey, ly = nz * ex - nx * ez, lz = nx * ey - ny * ex;
        /* Contact point velocity v + w x r, and the slips. */
        double rx = h[0] - px, ry = h[1] - py, rz = h[2] - pz;
        double cvx = vx + wy * rz - wz * ry;
        double cvy = vy + wz * rx - wx * rz;
        double cvz = vz + wx * ry - wy * rx;
        double v_long = cvx * ex + cvy * ey + cvz * ez;
        double v_lat = cvx * lx + cvy * ly + cvz * lz;
        double denom = c->v_low > fabs(v_long) ? c->v_low : fabs(v_long);
        double omega = c->omega[i];
        if (record) { /* once per sample: the effective rolling radius (load, speed growth, offset) */
            double nominal = c->tire_radius;
            double radius = (nominal + vv_rolling_radius_change(fz, c->fz0, c->cz, c->radius_b, c->radius_d,
                                                                c->radius_f)) *
                            (1.0 + c->radius_offset[i]);
            c->radius[i] = radius * vv_rolling_radius_speed_factor(omega * nominal, c->radius_speed_coefficient);
        }
        double kappa = (omega * c->radius[i] - v_long) / denom;
        double tan_alpha = v_lat / denom;
        if (c->relax_long > 0.0) { /* first-order slip lag over the relaxation length (exact for a held input) */
            lag[0] += (1.0 - exp(-denom * dt / c->relax_long)) * (kappa - lag[0]);
            kappa = lag[0];
        }
        if (c->relax_lat > 0.0) {
            lag[1] += (1.0 - exp(-denom * dt / c->relax_lat)) * (tan_alpha - lag[1]);
            tan_alpha = lag[1];
        }
        double tf[4];
        vv_tire_forces(kappa, tan_alpha, fz, k, tf);
        double fx = tf[0], fy = tf[1];
        if (c->locked[i] != 0.0 && fabs(v_long) < c->hold_speed && fabs(v_lat) < c->hold_speed) {
            hold_anchor(hold, &fx, &fy, v_long, v_lat, tf[3], dt);
        } else {
            hold[0] = hold[1] = 0.0;
        }
        spin[i] = (spin_terms){fx, tf[2] / denom, ex, ey, ez, fz};
        c->fx_prev[i] = fx;
        c->fy_prev[i] = fy;
        /* Normal load along the ground normal, tire forces in the ground plane (every tangential force inside
         * the friction budget), and the moment about the CG. */
        double f_x = fz * nx + fx * ex + fy * lx;
        double f_y = fz * ny + fx * ey + fy * ly;
        double f_z = fz * nz + fx * ez + fy * lz;
        fsum_x += f_x;
        fsum_y += f_y;
        fsum_z += f_z;
        tsum_x += ry * f_z - rz * f_y;
        tsum_y += rz * f_x - rx * f_z;
        tsum_z += rx * f_y - ry * f_x;
        if (record) {
            c->out_kappa[i] = kappa;
            c->out_alpha[i] = atan(tan_alpha);
            c->out_fz[i] = fz;
            c->out_fx[i] = fx;
            c->out_fy[i] = fy;
            c->out_body[i] = c->hit_body[i];
            c->out_grade[i] = nz > 1e-6 ? -100.0 * (nx * ex + ny * ey) / nz : 0.0;
        }
    }
    force[0] = fsum_x;
    force[1] = fsum_y;
    force[2] = fsum_z;
    torque[0] = tsum_x;
    torque[1] = tsum_y;
    torque[2] = tsum_z;
}

/* Stage 5: the aerodynamic drag at the CG, added to the world force. */
static void aero_drag(const vv_car *c, double *force) {
    double vx = c->vel[0], vy = c->vel[1], vz = c->vel[2];
    double drag = c->drag_factor * sqrt(vx * vx + vy * vy + vz * vz);
    force[0] = force[0] - drag * vx;
    force[1] = force[1] - drag * vy;
    force[2] = force[2] - drag * vz;
}

/* Wheel spin with no ground contact. */
static void spin_free(vv_car *c, int i) {
    double drive = c->drive[i], inertia = c->wheel_inertia, omega = c->omega[i];
    if (drive * omega >= c->governor_speed * fabs(drive)) drive = 0.0;
    double omega_free = omega + c->dt * drive / inertia;
    double resist = c->dt * c->brake[i] / inertia;
    c->omega[i] = fabs(omega_free) <= resist ? 0.0 : omega_free - copysign(resist, omega_free);
    c->locked[i] = 0.0;
}

/* Stage 6: each wheel's speed omega and locked over the sub-step. In contact: linearly implicit in
 * Fx(omega) through the secant stiffness k = Fx / slip velocity, brake and rolling resistance as Coulomb
 * friction, and the ground under the wheel moving on with the chassis acceleration of this step's net force
 * (without it the stiff wheel lags an accelerating car by a dt of slip velocity). */
static void wheel_spin(vv_car *c, const double *load, const spin_terms *spin, const double *force) {
    double dt = c->dt, inv_mass = 1.0 / c->mass;
    double acc_x = force[0] * inv_mass, acc_y = force[1] * inv_mass, acc_z = force[2] * inv_mass - c->gravity;
    for (int i = 0; i < 4; i++) {
        if (load[i] <= 0.0) {
            spin_free(c, i);
            continue;
        }
        const spin_terms *s = spin + i;
        double radius = c->radius[i], k_wheel = s->k_wheel;
        double ground_change = dt * (acc_x * s->ex + acc_y * s->ey + acc_z * s->ez);
        double inertia = c->wheel_inertia + dt * radius * radius * k_wheel;
        double omega = c->omega[i], drive = c->drive[i], brake = c->brake[i];
        double torque = drive * omega < c->governor_speed * fabs(drive) ? drive : 0.0;
        double omega_free = omega + dt * (torque - radius * (s->fx - k_wheel * ground_change)) / inertia;
        double resist = dt * (brake + c->rolling_resistance * s->fz * radius) / inertia;
        if (fabs(omega_free) <= resist) {
            c->omega[i] = 0.0;
            c->locked[i] = brake > 0.0;
        } else {
            c->omega[i] = omega_free - copysign(resist, omega_free);
            c->locked[i] = 0.0;
        }
    }
}

/* Stages 2 to 6 on the hits of vv_rays' rays: force and torque (world, about the CG) to apply. curves: the
 * tire's tire.Curves row per pybullet body id (CURVE_SIZE doubles each). */
void vv_physics(vv_car *c, const double *curves, int initialise, int record) {
    double load[4], compression[4], delta[4];
    spin_terms spin[4];
    suspension_loads(c, initialise, load, compression);
    road_wheel_angles(c, compression, load, delta);
    tire_forces(c, curves, load, delta, record, c->force, c->torque, spin);
    aero_drag(c, c->force);
    wheel_spin(c, load, spin, c->force);
}

/* The ideal sensor sample at the current state (what a perfect IMU at the CG and the other sensors read):
 * specific force R^T (a - g) from the mean world acceleration of the period, (v - v_sample) / sample_dt,
 * angular rate R^T w, wheel speeds, steering-wheel angle, the applied drive and brake torques; the body-frame
 * velocity, angular velocity and mean angular acceleration; then v_sample, w_sample move to now. first (the
 * reset's sample): zero accelerations. */
void vv_sample(vv_car *c, int first) {
    const double *R = c->R, *v = c->vel, *w = c->ang;
    double dt = c->sample_dt, acc[3], alpha[3];
    for (int k = 0; k < 3; k++) {
        acc[k] = first ? 0.0 : (v[k] - c->v_sample[k]) / dt;
        alpha[k] = first ? 0.0 : (w[k] - c->w_sample[k]) / dt;
        c->v_sample[k] = v[k];
        c->w_sample[k] = w[k];
    }
    double ax = acc[0], ay = acc[1], az = acc[2] + c->gravity; /* specific force a - g */
    for (int k = 0; k < 3; k++) { /* R^T x: column k of R */
        c->body_v[k] = R[k] * v[0] + R[3 + k] * v[1] + R[6 + k] * v[2];
        c->body_w[k] = R[k] * w[0] + R[3 + k] * w[1] + R[6 + k] * w[2];
        c->body_alpha[k] = R[k] * alpha[0] + R[3 + k] * alpha[1] + R[6 + k] * alpha[2];
        c->ideal[k] = R[k] * ax + R[3 + k] * ay + R[6 + k] * az;
        c->ideal[3 + k] = c->body_w[k];
    }
    for (int i = 0; i < 4; i++) {
        c->ideal[6 + i] = c->omega[i];
        c->ideal[11 + i] = c->drive[i];
        c->ideal[15 + i] = c->brake[i];
    }
    c->ideal[10] = c->steer * c->steering_ratio;
}
