"""The filters as online estimators: ``FilterEstimator`` (``make_estimator("kf" | "rear_axle", car)``).

In front of the filter (``vvenv.estimation.kalman``'s single-track filter or ``vvenv.estimation.rear_axle``), as in
every model: the plausibility gate (an input no car can produce is held at its last plausible value) and the
guard's checks of the channels against each other (``identify.IdentificationGuard``: reported in ``fault``, the
filter keeps running). vx is the median of the four wheels' speeds carried to the CG (``wheel_speed.wheel_vx``);
vy and its std are the filter's own (its covariance). The single-track filter's stiffness is the vehicle's where
given, else the per-load prior (``kalman.axle_stiffness``), held, so its ``stiffness`` is None; the rear-axle
filter reports the C_r it identifies, with its std, in ``stiffness`` and in its declared outputs
(``FILTER_OUTPUTS``: the CSV's and the envs' stiffness columns).

``step`` does one sample (the envs); ``run_all`` a block of samples (``vvenv estimate``: the gate and the filter
on whole arrays, the same numbers). With a C compiler the filter runs compiled (``CompiledKF``,
``CompiledRearAxle``), else in numpy (``SingleTrackKF``, ``RearAxleFilter``: the references).
"""

from __future__ import annotations

import math

import numpy as np

from vvenv.errors import CompilerError, InvalidParameterError
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.estimation.gate import PlausibilityGate
from vvenv.estimation.identify import GUARD_CODES, IdentificationGuard, Stiffness, guard_reason
from vvenv.estimation.kalman import CompiledKF, KalmanTuning, SingleTrackKF
from vvenv.estimation.loading import FILTER_MODEL, FILTERS, REAR_AXLE_MODEL
from vvenv.estimation.protocol import Estimate, Outputs, check_backend_name
from vvenv.estimation.rear_axle import CompiledRearAxle, RearAxleFilter, RearAxleTuning
from vvenv.estimation.vehicle import EstimatorVehicle
from vvenv.estimation.wheel_speed import wheel_vx, wheel_vx_sample

FILTER_MODELS = FILTERS  # the names make_estimator, the envs and vvenv estimate take for the two cores
# What each core reports besides the velocities: the rear-axle filter its C_r in use (identified online) with its
# std; C_f, which it does not identify, at the per-load prior's ratio C_f / C_r (as vvenv identify writes it).
FILTER_OUTPUTS = {FILTER_MODEL: Outputs(vy_std=True), REAR_AXLE_MODEL: Outputs(vy_std=True, stiffness=True)}


class FilterEstimator:
    """The filter of the module docstring for one car.

    Args:
        vehicle: an ``EstimatorVehicle`` or what ``EstimatorVehicle.load`` takes (a params dict, a catalog
            ``VehicleParams``; the axle stiffness used only where the parameters give it).
        tuning: the filter's ``KalmanTuning`` (``RearAxleTuning`` with ``core="rear_axle"``).
        rate_hz: the sample rate [Hz].
        backend: "auto" (compiled where a C compiler builds it, else numpy), "numpy" or "compiled".
        core: ``FILTER_MODEL`` (the single-track Kalman filter) or ``REAR_AXLE_MODEL`` (the rear-axle filter).
    """

    def __init__(
        self,
        vehicle,
        tuning: KalmanTuning | RearAxleTuning | None = None,
        rate_hz: float = 100.0,
        backend: str = "auto",
        core: str = FILTER_MODEL,
    ):
        check_backend_name(backend)
        if core not in FILTER_MODELS:
            raise InvalidParameterError(f"unknown filter {core!r}; valid filters: {', '.join(FILTER_MODELS)}")
        self.vehicle = EstimatorVehicle.load(vehicle)
        self.outputs = FILTER_OUTPUTS[core]
        prior_f, prior_r = self.vehicle.prior_stiffness
        self._front_ratio = prior_f / prior_r
        self.kf: CompiledKF | SingleTrackKF | CompiledRearAxle | RearAxleFilter
        rear = core == REAR_AXLE_MODEL
        reference, compiled = (RearAxleFilter, CompiledRearAxle) if rear else (SingleTrackKF, CompiledKF)
        if backend == "numpy":
            self.kf = reference(self.vehicle, tuning, rate_hz)
        else:
            try:
                self.kf = compiled(self.vehicle, tuning, rate_hz)
            except CompilerError:
                if backend == "compiled":
                    raise
                self.kf = reference(self.vehicle, tuning, rate_hz)
        self.backend = "compiled" if isinstance(self.kf, CompiledKF | CompiledRearAxle) else "numpy"
        radius = self.vehicle.tire_radius
        self.gate = PlausibilityGate(radius, rate_hz)
        self.guard = IdentificationGuard(radius, rate_hz)
        self.reset()

    def reset(self) -> None:
        """Forget the past (a new log): the filter starts at vy = 0 with r the first sample's."""
        self.gate.reset()
        self.guard.reset()
        self.started = False
        self.sigma: tuple[float, float] | None = None  # (nan: vx_std is not estimated, vy_std [m/s])
        self.stiffness: Stiffness | None = None  # the rear-axle filter's in use after the last sample (else None)
        self.fault = ""

    @property
    def status(self) -> dict:
        """What the plausibility gate masked and the guard saw since ``reset``; with the rear-axle filter also its
        ``rear_axle``: ``c_rear``, ``c_rear_std`` [N/rad] in use and ``at_bound``."""
        status = {"gate": self.gate.status, "channels": {"faults": dict(self.guard.faults), "now": self.fault}}
        if isinstance(self.kf, RearAxleFilter):
            rear, rear_std = self.kf.rear_stiffness
            status["rear_axle"] = {"c_rear": rear, "c_rear_std": rear_std, "at_bound": self.kf.at_bound}
        return status

    def _filter(self, vx, swa, r, ay) -> np.ndarray:
        """(n, 2) vy, vy_std [m/s], with the rear-axle filter (n, 4): and C_r, its std [N/rad]."""
        if not self.started:
            self.kf.reset(float(r[0]))
            self.started = True
        if isinstance(self.kf, RearAxleFilter):
            return self.kf.run(vx, swa, r, ay)
        if self.backend == "compiled":
            return np.column_stack(self.kf.run(vx, swa, r, ay))
        return np.array([self.kf.step(*row) for row in zip(vx, swa, r, ay, strict=True)]).reshape(-1, 2)

    def _axles(self, rear, rear_std) -> tuple:
        """(C_f, C_r, C_f std, C_r std) [N/rad] (floats or arrays) of the rear-axle filter's C_r and its std: C_f,
        which it does not identify, at the prior's ratio (``protocol.STIFFNESS_COLUMNS``' order)."""
        return rear * self._front_ratio, rear, rear_std * self._front_ratio, rear_std

    def _stiffness(self, rear: float, rear_std: float) -> Stiffness:
        """The ``Stiffness`` of the rear-axle filter's C_r and its std [N/rad]."""
        source = "given" if self.vehicle.stiffness_given else "identified"
        front, rear, front_std, rear_std = self._axles(float(rear), float(rear_std))
        return Stiffness(front, rear, front_std, rear_std, source=source)

    def step(self, ax: float, ay: float, r: float, steering_wheel_angle: float, omega) -> Estimate:
        """This sample's ``Estimate`` (unpacks as (vx_hat, vy_hat) [m/s]; its sigma (nan, vy_std) and fault): the
        numbers of ``run_all`` on this one sample, without its arrays (the gate's and the filter's own step)."""
        u = np.array((ax, ay, r, steering_wheel_angle, *omega), dtype=np.float64)
        if not np.isfinite(u).all():
            raise InvalidParameterError(f"non-finite sensor values: {u}")
        g = self.gate(u).tolist()
        self.fault = self.guard.step(g[0], g[1], g[2], g[3], g[4:8], bool(self.gate.last_masked))
        vx = wheel_vx_sample(g[4:8], g[3], g[2], self.vehicle)  # run_all's bits, without its arrays
        if not self.started:
            self.kf.reset(g[2])
            self.started = True
        vy, vy_std = self.kf.step(vx, g[3], g[2], g[1])
        self.sigma = (math.nan, vy_std)
        if isinstance(self.kf, RearAxleFilter):
            self.stiffness = self._stiffness(*self.kf.rear_stiffness)
        return Estimate(vx, vy, self.sigma, self.stiffness, self.fault)

    def run_all(self, inputs) -> tuple[np.ndarray, np.ndarray]:
        """``(out, fault)`` for (n, 8) inputs in ``features.INPUT_SIGNALS`` order, continuing from the current
        state: out (n, 3) vx_hat, vy_hat, vy_std [m/s], with the rear-axle filter (n, 7) and c_front, c_rear,
        c_front_std, c_rear_std [N/rad] (``outputs.columns``); fault (n,) the guard's code per sample (0: none, else
        ``GUARD_REASONS[code - 1]``)."""
        raw = np.ascontiguousarray(inputs, dtype=np.float64)
        if raw.ndim != 2 or raw.shape[1] != 8:
            raise InvalidParameterError(f"inputs must be (samples, 8), got {raw.shape}")
        if not np.isfinite(raw).all():
            bad = int(np.flatnonzero(~np.isfinite(raw).all(axis=1))[0])
            raise InvalidParameterError(f"non-finite sensor values in sample {bad}: {raw[bad]}")
        u = self.gate.run(raw)
        masked = (u != raw).any(axis=1)  # the gate replaced an input of the sample
        fault = np.zeros(len(u), dtype=np.int64)
        for i, (row, m) in enumerate(zip(u.tolist(), masked.tolist(), strict=True)):
            fault[i] = GUARD_CODES[self.guard.step(row[0], row[1], row[2], row[3], row[4:8], m)]
        vx = wheel_vx(u[:, 4:8], u[:, 3], u[:, 2], self.vehicle)
        width = 4 if self.outputs.stiffness else 2
        filtered = self._filter(vx, u[:, 3], u[:, 2], u[:, 1]) if len(u) else np.empty((0, width))
        columns = [vx, filtered[:, 0], filtered[:, 1]]
        if self.outputs.stiffness:
            columns += self._axles(filtered[:, 2], filtered[:, 3])
        if len(u):
            self.fault = guard_reason(int(fault[-1]))
            self.sigma = (math.nan, float(filtered[-1, 1]))
            if self.outputs.stiffness:
                self.stiffness = self._stiffness(float(filtered[-1, 2]), float(filtered[-1, 3]))
        return np.column_stack(columns), fault


CHUNK = 65536  # samples per block of filter_log: its memory stays a few MB whatever the log's length


def filter_log(vehicle, signals: dict, tuning=None, rate_hz: float = 100.0, core: str = FILTER_MODEL) -> dict:
    """``FilterEstimator`` (``core``: ``FILTER_MODELS``) over one log from a cold start, block by block: {"vx",
    "vy", "vy_std"} [m/s] arrays, "fault" (the guard's code per sample), "masked" (samples the gate masked per
    input) and "estimator" (the ``FilterEstimator`` at the log's end: e.g. what the rear-axle filter identified)
    from ``signals`` (the columns of ``features.INPUT_SIGNALS``, finite)."""
    estimator = FilterEstimator(vehicle, tuning, rate_hz, core=core)
    n = len(signals[INPUT_SIGNALS[0]])
    out = {"vx": np.empty(n), "vy": np.empty(n), "vy_std": np.empty(n), "fault": np.zeros(n, dtype=np.int64)}
    for k in range(0, n, CHUNK):
        block = np.stack([np.asarray(signals[c][k : k + CHUNK], dtype=np.float64) for c in INPUT_SIGNALS], axis=1)
        values, fault = estimator.run_all(block)
        out["vx"][k : k + len(block)], out["vy"][k : k + len(block)], out["vy_std"][k : k + len(block)] = values.T[:3]
        out["fault"][k : k + len(block)] = fault
    out["masked"] = estimator.status["gate"]["masked"]
    out["estimator"] = estimator
    return out
