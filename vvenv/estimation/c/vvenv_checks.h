/* The state of the plausibility gate and of the channel guard (vvenv.estimation.gate.PlausibilityGate,
   vvenv.estimation.identify.IdentificationGuard) of c/vvenv_checks.c, over vvenv_real (defined before): part of
   the network export's vvenv_state (vvenv export writes this type into vvenv_estimator.h) and of the rear-axle
   filter's compiled step (c/filter_step.c). Zeroed: a new episode. */
typedef struct {
    vvenv_real gate_last[8];         /* plausibility gate: the last plausible value per input */
    vvenv_real gate_since[8];        /* ... samples masked since it */
    unsigned char gate_known[8];     /* ... whether there is one yet */
    unsigned long masked[8];         /* inputs masked per channel since the reset */
    vvenv_real guard_speed, guard_r; /* IdentificationGuard: the car's speed [m/s], the last yaw rate [rad/s] */
    vvenv_real guard_lo, guard_hi;   /* ... the steering's range while the yaw rate has not changed [rad] */
    unsigned long guard_unchanged;   /* ... samples the yaw rate has not changed */
    vvenv_real guard_last[8];        /* ... the last gated inputs */
    unsigned long guard_frozen;      /* ... samples none of them has changed */
    unsigned long guard_count[2];    /* ... net contradicting samples: yaw rate unit, steering sign */
    int guard_bad[2];                /* ... whether each is reported */
} vvenv_checks;
