"""The single-track Kalman filter as an online estimator: ``FilterEstimator`` (``make_estimator("kf", car)``).

In front of the filter (``vvenv.estimation.kalman``), as in every model: the plausibility gate (an input no car
can produce is held at its last plausible value) and the guard's checks of the channels against each other
(``identify.IdentificationGuard``: reported in ``fault``, the filter keeps running). vx is the median of the four
wheels' speeds carried to the CG (``wheel_speed.wheel_vx``); vy and its std are the filter's own (its
covariance). The stiffness is the
vehicle's where given, else the per-load prior (``kalman.axle_stiffness``), held: none is identified, so
``stiffness`` is None.

``step`` does one sample (the envs); ``run_all`` a block of samples (``vvenv estimate``: the gate and the filter
on whole arrays, the same numbers). With a C compiler the filter runs compiled (``CompiledKF``), else in numpy
(``SingleTrackKF``, the reference: equal to ~1e-12).
"""

from __future__ import annotations

import math

import numpy as np

from vvenv.errors import CompilerError, InvalidParameterError
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.estimation.gate import PlausibilityGate
from vvenv.estimation.identify import GUARD_CODES, IdentificationGuard, guard_reason
from vvenv.estimation.kalman import CompiledKF, KalmanTuning, SingleTrackKF
from vvenv.estimation.loading import FILTER_MODEL, FILTERS, REAR_AXLE_MODEL
from vvenv.estimation.protocol import Estimate, Outputs, check_backend_name
from vvenv.estimation.rear_axle import CompiledRearAxle, RearAxleFilter, RearAxleTuning
from vvenv.estimation.vehicle import EstimatorVehicle
from vvenv.estimation.wheel_speed import wheel_vx

FILTER_MODELS = FILTERS  # the names make_estimator, the envs and vvenv estimate take for the two cores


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

    outputs = Outputs(vy_std=True)
    stiffness = None  # held at the given value or the prior: nothing identified online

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

    def _filter(self, vx, swa, r, ay) -> tuple[np.ndarray, np.ndarray]:
        if not self.started:
            self.kf.reset(float(r[0]))
            self.started = True
        if self.backend == "compiled":
            return self.kf.run(vx, swa, r, ay)
        out = np.array([self.kf.step(*row) for row in zip(vx, swa, r, ay, strict=True)]).reshape(-1, 2)
        return out[:, 0], out[:, 1]

    def step(self, ax: float, ay: float, r: float, steering_wheel_angle: float, omega) -> Estimate:
        """This sample's ``Estimate`` (unpacks as (vx_hat, vy_hat) [m/s]; its sigma (nan, vy_std) and fault): the
        numbers of ``run_all`` on this one sample, without its arrays (the gate's and the filter's own step)."""
        u = np.array((ax, ay, r, steering_wheel_angle, *omega), dtype=np.float64)
        if not np.isfinite(u).all():
            raise InvalidParameterError(f"non-finite sensor values: {u}")
        g = self.gate(u).tolist()
        self.fault = self.guard.step(g[0], g[1], g[2], g[3], g[4:8], bool(self.gate.last_masked))
        vx = float(wheel_vx(np.array([g[4:8]]), np.array([g[3]]), np.array([g[2]]), self.vehicle)[0])  # run_all's
        if not self.started:
            self.kf.reset(g[2])
            self.started = True
        vy, vy_std = self.kf.step(vx, g[3], g[2], g[1])
        self.sigma = (math.nan, vy_std)
        return Estimate(vx, vy, self.sigma, None, self.fault)

    def run_all(self, inputs) -> tuple[np.ndarray, np.ndarray]:
        """``(out, fault)`` for (n, 8) inputs in ``features.INPUT_SIGNALS`` order, continuing from the current
        state: out (n, 3) vx_hat, vy_hat, vy_std [m/s]; fault (n,) the guard's code per sample (0: none, else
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
        vy, vy_std = self._filter(vx, u[:, 3], u[:, 2], u[:, 1]) if len(u) else (np.empty(0), np.empty(0))
        if len(u):
            self.fault = guard_reason(int(fault[-1]))
            self.sigma = (math.nan, float(vy_std[-1]))
        return np.column_stack([vx, vy, vy_std]), fault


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
        out["vx"][k : k + len(block)], out["vy"][k : k + len(block)], out["vy_std"][k : k + len(block)] = values.T
        out["fault"][k : k + len(block)] = fault
    out["masked"] = estimator.status["gate"]["masked"]
    out["estimator"] = estimator
    return out
