/* vx from the four wheel speeds in C99 (vvenv.estimation.wheel_speed.wheel_vx, the same operations in the same
   order): each wheel's speed carried to the centre of gravity, then their median (sum - max - min) / 2, in the
   vv_real of c/rear_axle.c (included before). The one C of it: the rear-axle export's (rear_axle.c_source, the
   car's constants baked in) and the compiled online step's (c/filter_step.c, given at run time).
   wheel[6]: R_eff [m], the steering ratio, the wheelbase [m], half the front and the rear track [m], the road-wheel
   angle's limit [rad] (rear_axle.wheel_constants); in[8]: the sample (a_x, a_y, r, steering-wheel angle,
   omega_fl, omega_fr, omega_rl, omega_rr). */
static vv_real wheel_vx(const vv_real wheel[6], const vv_real in[8]) {
    vv_real delta = VV_MIN(VV_MAX(in[3] / wheel[1], -wheel[5]), wheel[5]);
    vv_real lateral = wheel[2] * in[2] * VV_SIN(delta), cosine = VV_COS(delta);
    vv_real half_front = in[2] * wheel[3], half_rear = in[2] * wheel[4];
    vv_real fl = (in[4] * wheel[0] - lateral) / cosine + half_front;
    vv_real fr = (in[5] * wheel[0] - lateral) / cosine - half_front;
    vv_real rl = in[6] * wheel[0] + half_rear, rr = in[7] * wheel[0] - half_rear;
    vv_real high = VV_MAX(VV_MAX(fl, fr), VV_MAX(rl, rr)), low = VV_MIN(VV_MIN(fl, fr), VV_MIN(rl, rr));
    return ((((fl + fr) + rl) + rr - high) - low) / VV_C(2.0);
}
