/* The plausibility gate and the channel guard in C99 (vvenv.estimation.gate.PlausibilityGate and
   vvenv.estimation.identify.IdentificationGuard, the same operations): the checks in front of every online step,
   the network export's (c/vvenv_estimator.c: vvenv export writes this file into its vvenv_estimator.c) and the
   rear-axle filter's compiled step (c/filter_step.c). The state is vvenv_checks (c/vvenv_checks.h), the limits of
   one car at one rate vvenv_limits: constants of the export (vvenv.estimation.c_export.model_header), or given at
   run time (vvenv.estimation.checks.limits_struct), both from vvenv.estimation.checks.check_limits. */

typedef struct {
    vvenv_real gate_range[8];          /* plausibility gate: largest |input| */
    vvenv_real gate_step[8];           /* ... largest change per sample */
    vvenv_real radius;                 /* IdentificationGuard: R_eff [m] */
    vvenv_real max_drop;               /* ... the car's speed falls by at most this per sample [m/s] */
    vvenv_real dropout_speed;          /* ... [m/s] */
    vvenv_real dropout_share;
    vvenv_real stuck_steer;            /* ... [rad] */
    unsigned long stuck_samples;
    unsigned long frozen_samples;
    unsigned long consistency_samples;
    vvenv_real cornering_speed;        /* ... [m/s] */
    vvenv_real cornering_ay;           /* ... [m/s^2] */
    vvenv_real ratio_low, ratio_high;  /* ... r vx / a_y */
    vvenv_real sign_yaw_rate;          /* ... [rad/s] */
} vvenv_limits;

/* Whether v is a number (not NaN nor +-inf), without libm: needs IEEE arithmetic (no -ffast-math). */
static int is_finite(vvenv_real v)
{
    vvenv_real d = v - v; /* NaN for NaN and +-inf */
    return d == d;
}

static vvenv_real absval(vvenv_real v)
{
    return v < 0 ? -v : v;
}

/* The plausibility gate: an input out of gate_range, or further than gate_step per sample masked from its last
   plausible value, is held at that value (before there is one: the plausible wheels' mean for a wheel, else 0).
   Returns how many inputs were masked. */
static int gate(vvenv_checks *s, const vvenv_limits *lim, const vvenv_real in[8], vvenv_real g[8])
{
    int i, ok[8], n = 0, wheels = 0;
    vvenv_real sum = 0, mean = 0;
    for (i = 0; i < 8; i++)
        ok[i] = absval(in[i]) <= lim->gate_range[i]
                && (!s->gate_known[i] || absval(in[i] - s->gate_last[i]) <= lim->gate_step[i] * (s->gate_since[i] + 1));
    for (i = 4; i < 8; i++)
        if (ok[i]) {
            sum += in[i];
            wheels++;
        }
    if (wheels) mean = sum / wheels;
    for (i = 0; i < 8; i++) {
        if (ok[i]) {
            g[i] = s->gate_last[i] = in[i];
            s->gate_known[i] = 1;
            s->gate_since[i] = 0;
        } else {
            g[i] = s->gate_known[i] ? s->gate_last[i] : (i >= 4 ? mean : 0);
            s->gate_since[i] += 1;
            s->masked[i]++;
            n++;
        }
    }
    return n;
}

/* One of IdentificationGuard's consistency checks (i: 0 the yaw rate's unit, 1 the steering's sign) by one sample
   that tells (contradicting or agreeing) or not; whether it reports its fault now. */
static int consistency(vvenv_checks *s, const vvenv_limits *lim, int i, int telling, int contradicts)
{
    if (telling) {
        if (contradicts) {
            if (s->guard_count[i] < lim->consistency_samples) s->guard_count[i]++;
        } else if (s->guard_count[i] > 0) {
            s->guard_count[i]--;
        }
        if (s->guard_count[i] >= lim->consistency_samples) s->guard_bad[i] = 1;
        else if (s->guard_count[i] == 0) s->guard_bad[i] = 0;
    }
    return s->guard_bad[i];
}

/* IdentificationGuard.step: the code of this sample's fault (0: none; 1 a masked input, 2 a wheel dropped out
   while the car drives, 3 a yaw rate stuck while the steering moves, 4 frozen inputs, 5 a yaw rate whose unit
   contradicts a_y / vx, 6 a steering sign opposite to the yaw rate's: vvenv.estimation.identify.GUARD_REASONS);
   g: the gated inputs, masked: how many the gate masked, first: the episode's first sample. */
static int guard(vvenv_checks *s, const vvenv_limits *lim, const vvenv_real g[8], int masked, int first)
{
    vvenv_real fastest = g[4], slowest = g[4], ratio = 1;
    int i, fault = masked > 0 ? 1 : 0, driving, cornering, telling, unit, sign, same = !first;
    for (i = 5; i < 8; i++) {
        if (g[i] > fastest) fastest = g[i];
        if (g[i] < slowest) slowest = g[i];
    }
    fastest *= lim->radius;
    if (first) s->guard_speed = 0;
    s->guard_speed = fastest > s->guard_speed - lim->max_drop ? fastest : s->guard_speed - lim->max_drop;
    driving = s->guard_speed > lim->dropout_speed;
    if (!fault && driving && slowest * lim->radius < lim->dropout_share * s->guard_speed) fault = 2;
    if (first || g[2] != s->guard_r) {
        s->guard_r = g[2];
        s->guard_unchanged = 0;
        s->guard_lo = s->guard_hi = g[3];
    } else {
        s->guard_unchanged++;
        if (g[3] < s->guard_lo) s->guard_lo = g[3];
        if (g[3] > s->guard_hi) s->guard_hi = g[3];
    }
    if (!fault && s->guard_unchanged >= lim->stuck_samples && s->guard_hi - s->guard_lo > lim->stuck_steer) fault = 3;
    for (i = 0; i < 8; i++) {
        if (g[i] != s->guard_last[i]) same = 0;
        s->guard_last[i] = g[i];
    }
    s->guard_frozen = same ? s->guard_frozen + 1 : 0;
    if (!fault && driving && s->guard_frozen >= lim->frozen_samples) fault = 4;
    cornering = s->guard_speed > lim->cornering_speed && absval(g[1]) > lim->cornering_ay
                && absval(g[2]) * s->guard_speed > lim->cornering_ay;
    if (cornering) ratio = g[2] * s->guard_speed / g[1];
    unit = consistency(s, lim, 0, cornering, !(lim->ratio_low <= ratio && ratio <= lim->ratio_high));
    telling = driving && absval(g[2]) > lim->sign_yaw_rate && absval(g[3]) > lim->stuck_steer;
    sign = consistency(s, lim, 1, telling, (g[2] > 0) != (g[3] > 0));
    if (!fault && unit) fault = 5;
    if (!fault && sign) fault = 6;
    return fault;
}
