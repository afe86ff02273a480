"""The paper's input features (Section 2.1, Eqs. (3), (4) and (7)) computed from recorded episodes.

Per sample k, with vehicle parameters from the episode's metadata:

vx network, Eq. (3):   a_x(k), a_x(k-q), r(k), R_eff w_i(k), a_x - R_eff dw_i/dt - s_i (T_w/2) dr/dt,
                       w_i(k) - w_i(k-1)                      for the four wheels i
vy network, Eq. (4):   m a_x(k), m a_y(k), I_z r(k), I_z r(k-q), delta(k)/S_ratio, R_eff w_i(k),
                       a_y(k) - r(k) vx_hat(k)                (vx_hat: the vx network's estimate, Sec. 2.3)

The fifth term of Eq. (3) is printed as a_x - T_w r - R_eff w_dot, which mixes units; we use the
dimensionally consistent form it stands for: the mismatch between the body's and each wheel's
acceleration, where a free-rolling left (s = +1) or right (s = -1) wheel at half the track T_w/2 from the CG
has R_eff dw/dt = dvx/dt - s (T_w/2) dr/dt, so the term is zero without slip. Time derivatives are backward
differences at the sample rate (causal). ``normalized=False`` gives the ablation without the vehicle
parameters (w_i instead of R_eff w_i, a_x instead of m a_x, r instead of I_z r, the steering-wheel angle
instead of delta/S_ratio, T_w = 1 m).

Eq. (7): every feature is divided by its maximum magnitude over the training set (stored with the model),
so a new vehicle's physically normalised features are rescaled exactly as the training vehicles' were.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, filtfilt, lfilter

from vvenv.errors import VvenvError

WHEELS = ("fl", "fr", "rl", "rr")
SIDE = (1.0, -1.0, 1.0, -1.0)  # +1 left wheels, -1 right wheels
REQUIRED_COLUMNS = (
    "time",
    "ax",
    "ay",
    "yaw_rate",
    "steering_wheel_angle",
    *(f"omega_{w}" for w in WHEELS),
    "vx",
    "vy",
)
REQUIRED_VEHICLE = ("mass", "yaw_inertia", "lf", "lr", "track_front", "track_rear", "tire_radius", "steering_ratio")


class DatasetError(VvenvError, ValueError):
    """A dataset cannot be used for training or evaluation as it is; the message says what is missing."""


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
    """

    q: int = 8
    history: int = 4
    normalized: bool = True
    filter_inputs: bool = True
    cutoff_hz: float = 10.0
    rate_hz: float = 100.0

    def __post_init__(self):
        if not (0 <= self.history <= 20):
            raise DatasetError(f"history must be in [0, 20], got {self.history}")
        if not (1 <= self.q <= 50):
            raise DatasetError(f"history offset q must be in [1, 50] samples, got {self.q}")
        if not (0 < self.cutoff_hz < self.rate_hz / 2):
            raise DatasetError(f"cutoff {self.cutoff_hz} Hz must be below the Nyquist rate {self.rate_hz / 2} Hz")


def vx_feature_names(spec: FeatureSpec) -> list[str]:
    return (
        ["ax", f"ax_k-{spec.q}", "r"]
        + [f"R_w_{w}" for w in WHEELS]
        + [f"accel_mismatch_{w}" for w in WHEELS]
        + [f"dw_{w}" for w in WHEELS]
    )


def vy_feature_names(spec: FeatureSpec) -> list[str]:
    past = [(f"Iz_r_k-{j * spec.q}", f"m_ay_k-{j * spec.q}") for j in range(2, spec.history + 2)]
    return (
        ["m_ax", "m_ay", "Iz_r", f"Iz_r_k-{spec.q}", "delta"]
        + [f"R_w_{w}" for w in WHEELS]
        + ["ay_corner"]
        + [name for pair in past for name in pair]
    )


def _lowpass(x: np.ndarray, spec: FeatureSpec, zero_phase: bool) -> np.ndarray:
    b, a = butter(2, spec.cutoff_hz / (spec.rate_hz / 2))
    if zero_phase:
        return filtfilt(b, a, x, axis=0) if len(x) > 9 else x
    return lfilter(b, a, x - x[:1], axis=0) + x[:1]  # start from the first value (no start-up transient)


def _delayed(x: np.ndarray, q: int) -> np.ndarray:
    """x(k - q), holding the first value for the first q samples (causal)."""
    return np.concatenate((np.repeat(x[:1], q, axis=0), x[:-q]), axis=0)


def _diff(x: np.ndarray) -> np.ndarray:
    """x(k) - x(k-1), 0 at k = 0."""
    return np.concatenate((np.zeros_like(x[:1]), np.diff(x, axis=0)), axis=0)


def check_episode(episode, rate_hz: float = 100.0) -> None:
    """Raise ``DatasetError`` naming what is missing, non-finite or at another sample rate than ``rate_hz``
    [Hz] in an episode (never train on garbage)."""
    missing = [c for c in REQUIRED_COLUMNS if c not in episode.columns]
    if missing:
        raise DatasetError(f"{episode.path}: missing channels {missing}")
    missing = [p for p in REQUIRED_VEHICLE if p not in episode.vehicle]
    if missing:
        raise DatasetError(f"{episode.path}: vehicle parameters missing {missing}")
    if len(episode.data) < 20:
        raise DatasetError(f"{episode.path}: only {len(episode.data)} samples")
    bad = [c for c in REQUIRED_COLUMNS if not np.isfinite(episode[c]).all()]
    if bad:
        raise DatasetError(f"{episode.path}: non-finite values in {bad}")
    step = float(np.median(np.diff(episode["time"])))
    if abs(step * rate_hz - 1.0) > 1e-6:
        raise DatasetError(
            f"{episode.path}: sampled at {1 / step:g} Hz, the features need {rate_hz:g} Hz (resample the log first)"
        )


@dataclass(frozen=True)
class EpisodeSignals:
    """The signals the features need, as arrays [samples], filtered as the spec says."""

    ax: np.ndarray
    ay: np.ndarray
    r: np.ndarray
    swa: np.ndarray
    omega: np.ndarray  # (samples, 4)
    vx: np.ndarray  # labels: zero-phase filtered when inputs are filtered
    vy: np.ndarray
    vehicle: dict


def episode_signals(episode, spec: FeatureSpec) -> EpisodeSignals:
    """Inputs (causally filtered if asked) and labels (zero-phase filtered then) of one episode."""
    check_episode(episode, spec.rate_hz)
    inputs = episode.select(["ax", "ay", "yaw_rate", "steering_wheel_angle", *(f"omega_{w}" for w in WHEELS)])
    labels = episode.select(["vx", "vy"])
    if spec.filter_inputs:
        inputs = _lowpass(inputs, spec, zero_phase=False)
        labels = _lowpass(labels, spec, zero_phase=True)
    return EpisodeSignals(
        ax=inputs[:, 0],
        ay=inputs[:, 1],
        r=inputs[:, 2],
        swa=inputs[:, 3],
        omega=inputs[:, 4:8],
        vx=labels[:, 0],
        vy=labels[:, 1],
        vehicle=episode.vehicle,
    )


def vx_features(s: EpisodeSignals, spec: FeatureSpec) -> np.ndarray:
    """Eq. (3) per sample: (samples, 15)."""
    v = s.vehicle
    radius = v["tire_radius"] if spec.normalized else 1.0
    half_track = 0.5 * (v["track_front"] + v["track_rear"]) / 2 if spec.normalized else 0.5
    dt = 1.0 / spec.rate_hz
    omega_dot = _diff(s.omega) / dt
    r_dot = _diff(s.r) / dt
    mismatch = s.ax[:, None] - radius * omega_dot - np.array(SIDE)[None, :] * half_track * r_dot[:, None]
    return np.column_stack((s.ax, _delayed(s.ax, spec.q), s.r, radius * s.omega, mismatch, _diff(s.omega)))


def vy_features(s: EpisodeSignals, vx_hat: np.ndarray, spec: FeatureSpec) -> np.ndarray:
    """Eq. (4) per sample, plus the history: (samples, 10 + 2 history); ``vx_hat``: the vx network's estimate."""
    v = s.vehicle
    mass = v["mass"] if spec.normalized else 1.0
    inertia = v["yaw_inertia"] if spec.normalized else 1.0
    delta = s.swa / v["steering_ratio"] if spec.normalized else s.swa
    radius = v["tire_radius"] if spec.normalized else 1.0
    past = []
    for j in range(2, spec.history + 2):
        past += [inertia * _delayed(s.r, j * spec.q), mass * _delayed(s.ay, j * spec.q)]
    return np.column_stack(
        (
            mass * s.ax,
            mass * s.ay,
            inertia * s.r,
            inertia * _delayed(s.r, spec.q),
            delta,
            radius * s.omega,
            s.ay - s.r * vx_hat,
            *past,
        )
    )


@dataclass(frozen=True)
class Scaler:
    """Eq. (7): each feature divided by its maximum magnitude over the training set."""

    maxima: np.ndarray

    @classmethod
    def fit(cls, features: np.ndarray) -> Scaler:
        m = np.abs(features).max(axis=0)
        return cls(np.where(m > 0, m, 1.0))

    def __call__(self, features: np.ndarray) -> np.ndarray:
        return features / self.maxima
