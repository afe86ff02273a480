$comment
#ifndef VVENV_ESTIMATOR_H
#define VVENV_ESTIMATOR_H

#ifdef __cplusplus
extern "C" {
#endif

typedef $real vvenv_real;

#define VVENV_N_INPUTS 8
#define VVENV_N_OUTPUTS 2
#define VVENV_RATE_HZ $rate_hz
#define VVENV_DEPTH $depth /* samples of the past the features reach back, plus the current one */
#define VVENV_PHYSICS $physics /* 1: the physics prior and the online stiffness identification are in the step */
#define VVENV_TRUSTED $trusted /* RLS snapshots kept for the identification's roll-back after a fault */
#define VVENV_MEMBERS $members /* networks per head: an ensemble's members (1: one estimator) */
#define VVENV_N_EXTRA (3 + 10 * VVENV_PHYSICS) /* values of vvenv_extra */

$checks

typedef struct {
    vvenv_real x0[8];                /* the first sample: the filter runs on the deviation from it */
    vvenv_real z[2][8];              /* Butterworth state per input (direct form II transposed) */
    vvenv_real past[VVENV_DEPTH][3]; /* ring of filtered a_x, a_y, r */
    vvenv_real prev_w[4];            /* filtered wheel speeds of the previous sample */
    vvenv_real prev_r;               /* filtered yaw rate of the previous sample */
    unsigned int head;               /* where the current sample goes in past */
    unsigned int count;              /* samples seen, saturating at VVENV_DEPTH (0: a new episode) */
    vvenv_checks checks;             /* the plausibility gate's and the channel guard's state */
    vvenv_real spread[2];            /* the members' variance of vx, vy in the last sample [m^2/s^2] */
    int fault;                       /* the guard's code in the last sample (0: none; vvenv_extra) */
#if VVENV_PHYSICS
    vvenv_real id_prev[5];           /* r, l_r r, vx delta - l_f r, vx F_yr, vx F_yf before */
    vvenv_real id_int, id_roll;      /* LI[a_y - r vx], LI[a_y] */
    vvenv_real id_hp[4];             /* the high-passed id_prev[1..4] */
    vvenv_real theta[3], p[3][3];    /* RLS of 1 / C_r, 1 / C_f [rad/N], g k [-]; its P */
    vvenv_real id_noise;             /* the regression's noise variance: var(theta_i) = P_ii id_noise */
    unsigned long id_updates;        /* RLS updates so far */
    unsigned long id_k;              /* samples the identification saw */
    unsigned long id_hold_until;     /* no update before this sample (a fault and its settling) */
    int id_fresh;                    /* the filters start afresh at the next sample (after a fault) */
    vvenv_real trusted[VVENV_TRUSTED][14]; /* ring of RLS snapshots (theta, P, noise, updates), last second */
    unsigned int trusted_n, trusted_head; /* ... how many, where the next goes */
    vvenv_real phys_vy, phys_r;      /* the physics vy [m/s] and the previous r [rad/s] */
#endif
} vvenv_state;

/* Forget the past: the next sample starts an episode. */
void vvenv_reset(vvenv_state *s);
/* One sample: in[8] as listed above, out[2] = (vx_hat, vy_hat) [m/s]. Returns 0; 2 when an input was implausible
   and masked (out is set; vvenv_masked counts per channel); 1 for a non-finite input (state unchanged, out
   untouched). */
int vvenv_step(vvenv_state *s, const vvenv_real in[8], vvenv_real out[2]);
/* n samples (in: n x 8 row-major, out: n x 2); returns how many were done (< n: sample that many is not finite);
   masked samples are done (and counted). */
long vvenv_run(vvenv_state *s, long n, const vvenv_real *in, vvenv_real *out);
/* After a step, what it knew besides the velocities (out[VVENV_N_EXTRA]): [0], [1] the members' variance of
   vx_hat, vy_hat [m^2/s^2] (0 for one estimator; an ensemble's sigma is sqrt(a^2 + c^2 var) per output, a and c
   its calibration); with the physics model also [2..4] 1 / C_r, 1 / C_f [rad/N] and the roll term g k [-] as
   identified, [5..7] their variances, [8] the physics vy [m/s], [9] the filtered yaw rate [rad/s], [10] the
   identification's updates, [11] 1 while it is held after a fault; last, the code of the channel fault the guard saw in the last sample (0: none;
   1 an input masked, 2 a wheel dropped out, 3 the yaw rate stuck, 4 frozen inputs, 5 the yaw rate's unit,
   6 the steering's sign: vvenv.estimation.identify.GUARD_REASONS; a physics model does not learn from it). */
void vvenv_extra(const vvenv_state *s, vvenv_real out[VVENV_N_EXTRA]);
/* vvenv_run with out n x (2 + VVENV_N_EXTRA): per sample vx_hat, vy_hat and vvenv_extra. */
long vvenv_run_extra(vvenv_state *s, long n, const vvenv_real *in, vvenv_real *out);
/* Inputs of channel 0-7 the plausibility gate masked since vvenv_reset (0 for another channel). */
unsigned long vvenv_masked(const vvenv_state *s, int channel);
/* sizeof(vvenv_state), for callers that allocate it without this header (FFI). */
unsigned long vvenv_state_size(void);

#ifdef __cplusplus
}
#endif

#endif /* VVENV_ESTIMATOR_H */
