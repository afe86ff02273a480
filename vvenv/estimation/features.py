"""The paper's input features (Section 2.1, Eqs. (3), (4) and (7)): the one place they are written.

The same functions serve the online estimator (one sample: scalars and 4-vectors) and the offline
training pipeline (whole episodes: arrays of samples), so that both compute the same bits.

Per sample k, with the vehicle's parameters:

vx network, Eq. (3):   a_x(k), a_x(k-q), r(k), R_eff w_i(k), a_x - R_eff dw_i/dt - s_i (T_w/2) dr/dt,
                       w_i(k) - w_i(k-1)                      for the four wheels i
vy network, Eq. (4):   m a_x(k), m a_y(k), I_z r(k), I_z r(k-q), delta(k)/S_ratio, R_eff w_i(k),
                       a_y(k) - r(k) vx_hat(k)                (vx_hat: the vx network's estimate, Sec. 2.3)
                       plus I_z r and m a_y at k - j q, j = 2..history+1 ("eight previous time steps", Sec. 2.3)
                       and, with ``kinematic`` (ours, beyond the paper), the kinematic lateral velocities of the
                       CG that the single-track model gives at low speed: l_r r(k) and vx_hat(k) delta(k) l_r / L

The fifth term of Eq. (3) is printed as a_x - T_w r - R_eff w_dot, which mixes units; we use the
dimensionally consistent form it stands for: the mismatch between the body's and each wheel's
acceleration, where a free-rolling left (s = +1) or right (s = -1) wheel at half the track T_w/2 from the CG
has R_eff dw/dt = dvx/dt - s (T_w/2) dr/dt, so the term is zero without slip. Time derivatives are backward
differences at the sample rate (causal). ``normalized=False`` gives the ablation without the vehicle
parameters (w_i instead of R_eff w_i, a_x instead of m a_x, r instead of I_z r, the steering-wheel angle
instead of delta/S_ratio, T_w = 1 m).

Eq. (7): every feature is divided by its maximum magnitude over the training set (stored with the model),
so a new vehicle's physically normalised features are rescaled exactly as the training vehicles' were.
``Scaler.fit(..., percentile=p)`` is the robust variant (ours): the p-th percentile of |x| instead of the
maximum, and the scaled features clipped to +-``clip``, so that a few wheel-speed spikes (wheel lock, a
kerb) do not squash the slip signals to a hundredth of their range.

numpy only: the runtime (envs, ``vvenv estimate``) and ``train/`` both import this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vvenv.errors import InvalidParameterError
from vvenv.estimation.vehicle import EstimatorVehicle
from vvenv.estimation.vehicle_file import REAR_KEY
from vvenv.simulator.analysis import effective_axle_stiffness
from vvenv.simulator.vehicles import WHEEL_SIDE, WHEELS, vehicle_from_dict

SIDE = np.array(WHEEL_SIDE)  # +1 left wheels, -1 right wheels

# The measured signals the features are made from, in the order the estimator takes them.
INPUT_SIGNALS = ("ax", "ay", "yaw_rate", "steering_wheel_angle", *(f"omega_{w}" for w in WHEELS))


@dataclass(frozen=True)
class FeatureSpec:
    """How features are made.

    Attributes:
        q: history offset [samples] of a_x(k-q) and r(k-q) (the paper tries 2, 4, 6, 8; 8 for vy).
        history: further past samples of the vy inputs: I_z r and m a_y at k - j q for j = 2..history+1
            (Section 2.3: "eight previous time steps of the yaw rate and lateral accelerations"; 0: Eq. (4) only).
        normalized: divide/multiply by the vehicle parameters (the paper's formulation) or not (ablation).
        filter_inputs: causal 2nd-order Butterworth low pass on the input signals.
        cutoff_hz: the filter's cutoff [Hz] (the paper: 10 Hz); rate_hz: the sample rate [Hz].
        kinematic: add the kinematic CG lateral velocities l_r r and vx_hat delta l_r / L [m/s] to the vy
            inputs (not in the paper).
        residual: the vx network learns the correction to the wheel-speed velocity mean(R_eff w_i) rather than
            vx itself (not in the paper): ``wheel_velocity`` of its inputs is added to its output.
        axle_stiffness: add the rear axle's quasi-static lateral velocity l_r r - vx_hat m a_y l_f / (L C_r)
            [m/s] to the vy inputs (not in the paper; it needs the car's rear-axle cornering stiffness C_r,
            ``rear_axle_stiffness``).
        physics: the hybrid (not in the paper): the physics lateral velocity vy_phys [m/s] of
            ``vvenv.estimation.identify.PhysicsVy`` (Eq. (7) there: the rear axle's velocity with the car's C_r,
            given in the vehicle parameters or identified online, fused with the body kinematics) is the vy
            network's last input and its prior: the network learns vy - vy_phys.
    """

    q: int = 8
    history: int = 4
    normalized: bool = True
    filter_inputs: bool = True
    cutoff_hz: float = 10.0
    rate_hz: float = 100.0
    kinematic: bool = False
    residual: bool = False
    axle_stiffness: bool = False
    physics: bool = False

    def __post_init__(self):
        if not (0 <= self.history <= 20):
            raise InvalidParameterError(f"history must be in [0, 20], got {self.history}")
        if not (1 <= self.q <= 50):
            raise InvalidParameterError(f"history offset q must be in [1, 50] samples, got {self.q}")
        if not (0 < self.cutoff_hz < self.rate_hz / 2):
            raise InvalidParameterError(
                f"cutoff {self.cutoff_hz} Hz must be below the Nyquist rate {self.rate_hz / 2} Hz"
            )

    @classmethod
    def from_dict(cls, spec: dict) -> FeatureSpec:
        """The spec stored in an estimator artifact (extra keys ignored; ``history`` 0 when absent)."""
        return cls(
            q=int(spec["q"]),
            history=int(spec.get("history", 0)),
            normalized=bool(spec["normalized"]),
            filter_inputs=bool(spec["filter_inputs"]),
            cutoff_hz=float(spec["cutoff_hz"]),
            rate_hz=float(spec["rate_hz"]),
            kinematic=bool(spec.get("kinematic", False)),
            residual=bool(spec.get("residual", False)),
            axle_stiffness=bool(spec.get("axle_stiffness", False)),
            physics=bool(spec.get("physics", False)),
        )

    @property
    def depth(self) -> int:
        """Samples of the past the features reach back, plus the current one."""
        return self.q * (self.history + 1) + 1


@dataclass(frozen=True)
class Feature:
    """One row of the feature table ``FEATURES``, the one place a network input is declared.

    Attributes:
        name: its name; ``{w}`` stands for each wheel (fl, fr, rl, rr: four columns), ``{q}`` for the history
            offset q [samples], ``{jq}`` for j q, j = 2..history + 1 (the history pairs).
        unit: the unit of the normalized feature.
        parity: +1 where the mirror image (the same motion turning the other way) leaves it unchanged, -1 where it
            changes sign (a wheel feature also swaps left and right).
        slot: where the C step keeps it (``c_export``'s pool); the table's order is the pool's.
        heads: the networks that take it ("vx", "vy" or both), in the order of ``VX_ORDER`` / ``VY_ORDER``.
        flag: the ``FeatureSpec`` flag it needs (None: always there).
        prior: the prior it carries ("wheel_velocity": the mean of the four is the residual vx network's prior;
            "physics": the physics vy network's), ``head.Head.prior_columns``.
    """

    name: str
    unit: str
    parity: int
    slot: str
    heads: tuple[str, ...]
    flag: str | None = None
    prior: str | None = None


PHYSICS_FEATURE = "vy_phys"
FEATURES = (
    Feature("ax", "m/s^2", +1, "F_AX", ("vx",)),
    Feature("ax_k-{q}", "m/s^2", +1, "F_AX_Q", ("vx",)),
    Feature("r", "rad/s", -1, "F_R", ("vx",)),
    Feature("R_w_{w}", "m/s", +1, "F_RW", ("vx", "vy"), prior="wheel_velocity"),
    Feature("accel_mismatch_{w}", "m/s^2", +1, "F_MISMATCH", ("vx",)),
    Feature("dw_{w}", "rad/s", +1, "F_DW", ("vx",)),
    Feature("m_ax", "N", +1, "F_M_AX", ("vy",)),
    Feature("m_ay", "N", -1, "F_M_AY", ("vy",)),
    Feature("Iz_r", "N m s", -1, "F_IZ_R", ("vy",)),
    Feature("Iz_r_k-{q}", "N m s", -1, "F_IZ_R_Q", ("vy",)),
    Feature("delta", "rad", -1, "F_DELTA", ("vy",)),
    Feature("ay_corner", "m/s^2", -1, "F_AY_CORNER", ("vy",)),
    Feature("lr_r", "m/s", -1, "F_LR_R", ("vy",), flag="kinematic"),
    Feature("vy_kin", "m/s", -1, "F_VY_KIN", ("vy",), flag="kinematic"),
    Feature("vy_axle", "m/s", -1, "F_VY_AXLE", ("vy",), flag="axle_stiffness"),
    Feature(PHYSICS_FEATURE, "m/s", -1, "F_VY_PHYS", ("vy",), flag="physics", prior="physics"),
    Feature("Iz_r_k-{jq}", "N m s", -1, "F_HISTORY", ("vy",)),  # the pool's last slot: 2 x history entries
    Feature("m_ay_k-{jq}", "N", -1, "F_HISTORY", ("vy",)),
)
# The networks' column order (Eqs. 3 and 4 of the paper, then ours; the physics prior last): names of FEATURES.
VX_ORDER = ("ax", "ax_k-{q}", "r", "R_w_{w}", "accel_mismatch_{w}", "dw_{w}")
VY_ORDER = (
    "m_ax",
    "m_ay",
    "Iz_r",
    "Iz_r_k-{q}",
    "delta",
    "R_w_{w}",
    "ay_corner",
    "HISTORY",
    "lr_r",
    "vy_kin",
    "vy_axle",
    PHYSICS_FEATURE,
)  # fmt: skip  (HISTORY: the pairs I_z r, m a_y at k - j q, j = 2..)
FEATURE = {f.name: f for f in FEATURES}


def feature_columns(feature: Feature, spec: FeatureSpec | None) -> list[str]:
    """The column names one table row gives for a spec (four for a wheel feature, one per history offset; None:
    only rows that do not depend on the spec)."""
    if "{w}" in feature.name:
        return [feature.name.replace("{w}", w) for w in WHEELS]
    if "{jq}" in feature.name:
        return [feature.name.replace("{jq}", str(j * spec.q)) for j in range(2, spec.history + 2)]
    return [feature.name.replace("{q}", str(spec.q)) if "{q}" in feature.name else feature.name]


def _names(order: tuple[str, ...], spec: FeatureSpec) -> list[str]:
    names = []
    for entry in order:
        if entry == "HISTORY":  # interleaved: I_z r(k - 2q), m a_y(k - 2q), I_z r(k - 3q), ...
            yaw, lateral = (feature_columns(FEATURE[n], spec) for n in ("Iz_r_k-{jq}", "m_ay_k-{jq}"))
            pairs = zip(yaw, lateral, strict=True)
            names += [name for pair in pairs for name in pair]
        elif FEATURE[entry].flag is None or getattr(spec, FEATURE[entry].flag):
            names += feature_columns(FEATURE[entry], spec)
    return names


def prior_columns_of(prior: str) -> tuple[str, ...]:
    """The column names that carry ``prior`` ("wheel_velocity": the four R_w_*, "physics": vy_phys), from the
    table (no prior row depends on the spec's q or history)."""
    return tuple(c for f in FEATURES if f.prior == prior for c in feature_columns(f, None))


def vx_feature_names(spec: FeatureSpec) -> list[str]:
    """The vx network's input columns for a spec, in order (Eq. 3)."""
    return _names(VX_ORDER, spec)


def vy_feature_names(spec: FeatureSpec) -> list[str]:
    """The vy network's input columns for a spec, in order (Eq. 4, the history, ours; the physics prior last)."""
    return _names(VY_ORDER, spec)


def physics_prior(vy_inputs: np.ndarray) -> np.ndarray:
    """vy_phys [m/s] of Eq. (4) feature rows of a ``physics`` spec (its last column): the prior the vy network
    corrects."""
    return vy_inputs[..., -1]


MIRROR_WHEEL = {"fl": "fr", "fr": "fl", "rl": "rr", "rr": "rl"}
# the features (by the name of their current value: histories share it) that change sign when the car turns the
# other way, from the table's parity
ODD_FEATURES = tuple(dict.fromkeys(f.name.split("_k-")[0] for f in FEATURES if f.parity < 0))


def mirror_map(names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """The features of the mirror image (the same motion turning the other way: a_y, r, delta, v_y negated,
    left and right wheels swapped) as ``sign * x[..., perm]``; returns (perm, sign). Wheel features swap
    FL<->FR and RL<->RR; features of r, a_y, delta and a_y - r vx_hat (and their histories) change sign."""
    index = {n: i for i, n in enumerate(names)}
    perm, sign = [], []
    for n in names:
        stem, _, suffix = n.rpartition("_")
        if suffix in MIRROR_WHEEL:
            perm.append(index[f"{stem}_{MIRROR_WHEEL[suffix]}"])
            sign.append(1.0)
            continue
        perm.append(index[n])
        base = n.split("_k-")[0]
        sign.append(-1.0 if base in ODD_FEATURES else 1.0)
    return np.array(perm, dtype=np.int64), np.array(sign)


AXLE_STIFFNESS = REAR_KEY  # "rear_axle_stiffness" [N/rad]: both rear tires, compliance included, on dry


def rear_axle_stiffness(vehicle, truth: bool = False) -> float:
    """C_r [N/rad] of a vehicle: the ``rear_axle_stiffness`` given (``EstimatorVehicle``: a skidpad test, a published
    model, ``vvenv identify``); with ``truth`` (training on simulated cars only, said where it is done) the
    simulator's true dry effective value of a full vehicle record (a dict with its ``tire``,
    ``vvenv.simulator.analysis.effective_axle_stiffness``). Never the truth implicitly: a model that needs C_r on a
    catalog car or a recording gets it given, or an ``InvalidParameterError``."""
    car = EstimatorVehicle.load(vehicle)
    if car.stiffness_given:
        return car.rear_axle_stiffness
    if truth and isinstance(vehicle, dict) and "tire" in vehicle:
        return float(effective_axle_stiffness(vehicle_from_dict(vehicle), "dry")[1])
    raise InvalidParameterError(
        f"this model needs the car's {AXLE_STIFFNESS} [N/rad] in its vehicle parameters (a skidpad test, a published "
        "model or vvenv identify); the simulator's true value is never taken without being asked for"
    )


@dataclass(frozen=True)
class FeatureScales:
    """The vehicle parameters that multiply or divide the signals (all 1, T_w/2 = 0.5 m, when not normalized).

    Attributes:
        mass [kg], inertia: yaw inertia [kg m^2], ratio: steering ratio [-], radius: R_eff [m],
        half_track: half the mean track T_w/2 [m]; lr: CG to rear axle [m], wheelbase [m] (1 and 2 when not
        normalized); c_rear: rear-axle cornering stiffness [N/rad] (only with ``axle_stiffness``).
    """

    mass: float
    inertia: float
    ratio: float
    radius: float
    half_track: float
    lr: float = 1.0
    wheelbase: float = 2.0
    c_rear: float = math.nan

    @classmethod
    def of(cls, vehicle, normalized: bool, axle_stiffness: bool = False, truth: bool = False) -> FeatureScales:
        """The scales of ``vehicle``; C_r (``axle_stiffness``) as ``rear_axle_stiffness`` gives it (``truth``)."""
        c_rear = rear_axle_stiffness(vehicle, truth) if axle_stiffness else math.nan
        if not normalized:
            return cls(1.0, 1.0, 1.0, 1.0, 0.5, c_rear=c_rear)
        v = EstimatorVehicle.load(vehicle)
        half_track = 0.25 * (v.track_front + v.track_rear)
        return cls(v.mass, v.yaw_inertia, v.steering_ratio, v.tire_radius, half_track, v.lr, v.wheelbase, c_rear)


def vx_features(ax, ax_q, r, omega, d_omega, d_r, scales: FeatureScales, dt: float) -> np.ndarray:
    """Eq. (3): (..., 15) from a_x(k), a_x(k-q) [m/s^2], r(k) [rad/s] (shape (...)), w_i(k) and
    w_i(k) - w_i(k-1) [rad/s] (shape (..., 4)) and r(k) - r(k-1) [rad/s]; ``dt`` the sample period [s]."""
    ax, d_r = np.asarray(ax), np.asarray(d_r)
    mismatch = ax[..., None] - scales.radius * (d_omega / dt) - SIDE * scales.half_track * (d_r[..., None] / dt)
    return np.concatenate(
        (np.stack(np.broadcast_arrays(ax, ax_q, r), axis=-1), scales.radius * omega, mismatch, d_omega), axis=-1
    )


# the R_eff w_i columns of the Eq. (3) features (the vx columns do not depend on the spec): slice(3, 7)
_start = sum(4 if "{w}" in name else 1 for name in VX_ORDER[: VX_ORDER.index("R_w_{w}")])
WHEEL_VELOCITY_COLUMNS = slice(_start, _start + len(WHEELS))


def wheel_velocity(vx_inputs: np.ndarray) -> np.ndarray:
    """mean(R_eff w_i) [m/s] of Eq. (3) feature rows (..., 15): the prior a ``residual`` vx network corrects."""
    return np.mean(vx_inputs[..., WHEEL_VELOCITY_COLUMNS], axis=-1)


def vy_features(
    ax,
    ay,
    r,
    r_q,
    swa,
    omega,
    vx_hat,
    r_past,
    ay_past,
    scales: FeatureScales,
    kinematic: bool = False,
    axle_stiffness: bool = False,
    vy_phys=None,
) -> np.ndarray:
    """Eq. (4) plus the history: (..., 10 + 2 history [+ 2 kinematic]) from a_x, a_y [m/s^2], r, r(k-q)
    [rad/s], the steering-wheel angle [rad], w_i [rad/s] (..., 4), the vx network's estimate [m/s], and r, a_y
    at k - j q for j = 2..history+1 (..., history); ``kinematic`` appends l_r r and vx_hat delta l_r / L [m/s];
    ``vy_phys`` [m/s] (a physics spec's prior, ``vvenv.estimation.identify.PhysicsVy``), when given, comes last."""
    s = scales
    ax, ay, r = np.asarray(ax), np.asarray(ay), np.asarray(r)
    delta = swa / s.ratio
    head = np.stack(np.broadcast_arrays(s.mass * ax, s.mass * ay, s.inertia * r, s.inertia * r_q, delta), -1)
    corner = (ay - r * vx_hat)[..., None]
    past = np.stack((s.inertia * np.asarray(r_past), s.mass * np.asarray(ay_past)), axis=-1)  # (..., history, 2)
    parts = [head, s.radius * omega, corner, past.reshape(*past.shape[:-2], -1)]
    if kinematic:
        parts.append(np.stack(np.broadcast_arrays(s.lr * r, vx_hat * delta * s.lr / s.wheelbase), -1))
    if axle_stiffness:  # rear slip angle from the rear axle's share m a_y l_f / L of the lateral force
        lf = s.wheelbase - s.lr
        parts.append(np.asarray(s.lr * r - vx_hat * s.mass * ay * lf / (s.wheelbase * s.c_rear))[..., None])
    if vy_phys is not None:
        parts.append(np.broadcast_to(np.asarray(vy_phys, dtype=float), np.shape(ay))[..., None])
    return np.concatenate(parts, axis=-1)


def butterworth2(cutoff_hz: float, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of the 2nd-order Butterworth low pass by the bilinear transform with pre-warping (the
    coefficients of ``scipy.signal.butter(2, cutoff / (rate / 2))``, in closed form)."""
    k = math.tan(math.pi * cutoff_hz / rate_hz)
    norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    b0 = k * k * norm
    return np.array([b0, 2.0 * b0, b0]), np.array(
        [1.0, 2.0 * (k * k - 1.0) * norm, (1.0 - math.sqrt(2.0) * k + k * k) * norm]
    )


@dataclass(frozen=True)
class Scaler:
    """Eq. (7): each feature divided by its maximum magnitude over the training set (``maxima``), then
    clipped to +-``clip`` (inf: the paper's, nothing clipped)."""

    maxima: np.ndarray
    clip: float = math.inf

    @classmethod
    def fit(
        cls, features: np.ndarray, perm: np.ndarray | None = None, percentile: float = 100.0, clip: float = math.inf
    ) -> Scaler:
        """The ``percentile`` of |features| per column (100: the maxima, Eq. 7); with a mirror ``perm`` the larger
        of each mirrored pair for both, so that scaling commutes with mirroring."""
        a = np.abs(features)
        m = a.max(axis=0) if percentile >= 100.0 else np.percentile(a, percentile, axis=0)
        if perm is not None:
            m = np.maximum(m, m[perm])
        return cls(np.where(m > 0, m, 1.0), clip)

    def __call__(self, features: np.ndarray) -> np.ndarray:
        x = features / self.maxima
        return x if math.isinf(self.clip) else np.clip(x, -self.clip, self.clip)
