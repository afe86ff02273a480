"""The offline side of the features (the equations are in ``vvenv.estimation.features``, shared with the
online estimator): checks of recorded episodes, their causally filtered inputs and zero-phase filtered
labels, and the Eq. (3) / (4) feature matrices of whole episodes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import filtfilt, lfilter

from vvenv.errors import VvenvError
from vvenv.estimation.features import (
    INPUT_SIGNALS,
    SIDE,
    FeatureScales,
    FeatureSpec,
    Scaler,
    butterworth2,
    vx_feature_names,
    vy_feature_names,
)
from vvenv.estimation.features import vx_features as _vx_features
from vvenv.estimation.features import vy_features as _vy_features
from vvenv.estimation.identify import StiffnessIdentifier, identify_signals, physics_signals
from vvenv.estimation.vehicle_file import FRONT_KEY, REAR_KEY, VEHICLE_PARAMS
from vvenv.simulator.analysis import effective_axle_stiffness
from vvenv.simulator.vehicles import WHEELS, vehicle_from_dict

__all__ = [
    "REQUIRED_COLUMNS",
    "REQUIRED_VEHICLE",
    "SIDE",
    "WHEELS",
    "DatasetError",
    "EpisodeSignals",
    "FeatureSpec",
    "Scaler",
    "check_episode",
    "delayed",
    "episode_signals",
    "online_identification",
    "physics_vy",
    "true_stiffness",
    "with_true_stiffness",
    "vx_feature_names",
    "vx_features",
    "vy_feature_names",
    "vy_features",
]

REQUIRED_COLUMNS = ("time", *INPUT_SIGNALS, "vx", "vy")
REQUIRED_VEHICLE = tuple(VEHICLE_PARAMS)


class DatasetError(VvenvError, ValueError):
    """A dataset cannot be used for training or evaluation as it is; the message says what is missing."""


def _lowpass(x: np.ndarray, spec: FeatureSpec, zero_phase: bool) -> np.ndarray:
    b, a = butterworth2(spec.cutoff_hz, spec.rate_hz)
    if zero_phase:
        return filtfilt(b, a, x, axis=0) if len(x) > 9 else x
    return lfilter(b, a, x - x[:1], axis=0) + x[:1]  # start from the first value (no start-up transient)


def delayed(x: np.ndarray, q: int) -> np.ndarray:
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
    vx_true: np.ndarray | None = None  # the truth scores are taken against: unfiltered (None: the labels)
    vy_true: np.ndarray | None = None

    @property
    def truth(self) -> tuple[np.ndarray, np.ndarray]:
        """(vx, vy) [m/s] as every score takes them (``vvenv.estimation.metrics``): the recorded, unfiltered truth."""
        return (self.vx if self.vx_true is None else self.vx_true, self.vy if self.vy_true is None else self.vy_true)


def episode_signals(episode, spec: FeatureSpec) -> EpisodeSignals:
    """Inputs (causally filtered if asked) and labels (zero-phase filtered then) of one episode."""
    check_episode(episode, spec.rate_hz)
    inputs = episode.select(list(INPUT_SIGNALS))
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
        vx_true=episode["vx"],
        vy_true=episode["vy"],
    )


def vx_features(s: EpisodeSignals, spec: FeatureSpec) -> np.ndarray:
    """Eq. (3) for every sample of an episode: (samples, 15)."""
    scales = FeatureScales.of(s.vehicle, spec.normalized)
    return _vx_features(
        s.ax, delayed(s.ax, spec.q), s.r, s.omega, _diff(s.omega), _diff(s.r), scales, 1.0 / spec.rate_hz
    )


def physics_vy(s: EpisodeSignals, vx_hat: np.ndarray, identification=None) -> np.ndarray:
    """vy_phys [m/s] of every sample (``vvenv.estimation.identify.PhysicsVy``, the online code) with
    ``identification`` = (C_r [N/rad], g k [-], ...) per sample (``online_identification``; None: the online
    identification on this episode alone, from the vehicle's parameters: their stiffness held if given)."""
    if identification is None:
        (identification,) = online_identification([s], [vx_hat], ["car"], ["0"])
    c_rear, roll = identification[0], identification[1]
    return np.array(physics_signals(s.ay, s.r, vx_hat, c_rear, roll, s.vehicle))


def online_identification(
    signals: list[EpisodeSignals], vx_hats: list[np.ndarray], cars: list[str], keys: list[str]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """(C_r(k) [N/rad], g k(k) [-], std(C_r)/C_r(k) [-]) of every sample of every episode as the online identifier
    (``vvenv.estimation.identify.StiffnessIdentifier``) has them: per car (``cars[i]`` names episode i's car),
    from a cold start at its first episode (its vehicle parameters: a stiffness given there is held) and warm
    over its episodes in the order of ``keys`` (test ids), as in a car's life. Sensor signals and the vx
    estimate only, never vy. Returned in the order given."""
    identifiers: dict[str, StiffnessIdentifier] = {}
    out: list = [None] * len(signals)
    for i in sorted(range(len(signals)), key=lambda i: (cars[i], keys[i])):
        s = signals[i]
        c_r, roll, rel, identifiers[cars[i]] = identify_signals(
            s.ay, s.r, s.swa, vx_hats[i], s.vehicle, identifiers.get(cars[i])
        )
        out[i] = (np.array(c_r), np.array(roll), np.array(rel))
    return out


def true_stiffness(vehicle: dict) -> tuple[float, float]:
    """A recorded car's true dry effective axle cornering stiffness C_f', C_r' [N/rad] (compliance steer
    included; ``vehicle``: the episode's simulator parameters): what the "given" rows are told, whatever the road
    (they never know the surface)."""
    c_f, c_r = effective_axle_stiffness(vehicle_from_dict(vehicle), "dry")
    return float(c_f), float(c_r)


def with_true_stiffness(s: EpisodeSignals) -> EpisodeSignals:
    """The episode's signals with its car's true dry effective axle stiffness given in the vehicle parameters
    (``front_axle_stiffness``, ``rear_axle_stiffness``; compliance steer included): the "given" variant."""
    c_f, c_r = true_stiffness(s.vehicle)
    return replace(s, vehicle={**s.vehicle, FRONT_KEY: c_f, REAR_KEY: c_r})


def vy_features(s: EpisodeSignals, vx_hat: np.ndarray, spec: FeatureSpec, vy_phys=None) -> np.ndarray:
    """Eq. (4) plus the history for every sample: (samples, 10 + 2 history); ``vx_hat``: the vx network's
    estimate; ``vy_phys`` (a physics spec): the prior per sample (None: ``physics_vy`` identified on this
    episode alone)."""
    if spec.physics and vy_phys is None:
        vy_phys = physics_vy(s, vx_hat)
    # training and offline scoring on simulated cars: the axle-stiffness variant is told the car's true C_r
    scales = FeatureScales.of(s.vehicle, spec.normalized, spec.axle_stiffness, truth=True)
    lags = [j * spec.q for j in range(2, spec.history + 2)]
    r_past = np.stack([delayed(s.r, d) for d in lags], axis=-1) if lags else np.zeros((len(s.r), 0))
    ay_past = np.stack([delayed(s.ay, d) for d in lags], axis=-1) if lags else np.zeros((len(s.ay), 0))
    return _vy_features(
        s.ax,
        s.ay,
        s.r,
        delayed(s.r, spec.q),
        s.swa,
        s.omega,
        vx_hat,
        r_past,
        ay_past,
        scales,
        spec.kinematic,
        spec.axle_stiffness,
        vy_phys if spec.physics else None,
    )
