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
``CompiledRearAxle``), else in numpy (``SingleTrackKF``, ``RearAxleFilter``: the references); the compiled
rear-axle filter runs the whole step, the checks and vx included, in one C call per sample or per block
(``CompiledStep``: the C gate and guard of the network export, ``c/vvenv_checks.c``), the same numbers as the
Python path in front of the numpy filter (tested).
"""

from __future__ import annotations

import ctypes
import math

import numpy as np

from vvenv.compiler import compile_shared
from vvenv.errors import CompilerError, InvalidParameterError
from vvenv.estimation.c_files import c_file
from vvenv.estimation.checks import limits_struct
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.estimation.gate import PlausibilityGate
from vvenv.estimation.identify import GUARD_CODES, GUARD_REASONS, IdentificationGuard, Stiffness, guard_reason
from vvenv.estimation.kalman import CompiledKF, KalmanTuning, SingleTrackKF
from vvenv.estimation.loading import FILTER_MODEL, FILTERS, REAR_AXLE_MODEL
from vvenv.estimation.protocol import Estimate, Outputs, check_backend_name
from vvenv.estimation.rear_axle import (
    COMPILE_FLAGS,
    CompiledRearAxle,
    RearAxleFilter,
    RearAxleTuning,
    _with_stiffness,
    wheel_constants,
)
from vvenv.estimation.vehicle import EstimatorVehicle
from vvenv.estimation.wheel_speed import wheel_vx, wheel_vx_sample

FILTER_MODELS = FILTERS  # the names make_estimator, the envs and vvenv estimate take for the two cores
# What each core reports besides the velocities: the rear-axle filter its C_r in use (identified online) with its
# std; C_f, which it does not identify, at the per-load prior's ratio C_f / C_r (as vvenv identify writes it).
FILTER_OUTPUTS = {FILTER_MODEL: Outputs(vy_std=True), REAR_AXLE_MODEL: Outputs(vy_std=True, stiffness=True)}


class CompiledStep:
    """The whole online step of ``FilterEstimator`` with the compiled rear-axle filter ``kf`` in one C call
    (``c/filter_step.c``: the non-finite check, the plausibility gate and the channel guard of
    ``c/vvenv_checks.c``, vx from the wheels of ``c/wheel_vx.c``, the filter of ``c/rear_axle.c`` on ``kf``'s own
    state), per sample (``step``) or per block (``run``); the car's limits and constants given at run time (one
    library for every car). The gate's and the guard's state is the C's (``status``)."""

    _library = None
    STATUS = 28  # values of vv_fs_status

    def __init__(self, kf: CompiledRearAxle, rate_hz: float):
        if CompiledStep._library is None:
            sources = {name: c_file(name) for name in ("vvenv_checks.h", "vvenv_checks.c", "rear_axle.c", "wheel_vx.c")}
            path = compile_shared("filter_step", c_file("filter_step.c"), COMPILE_FLAGS, headers=sources)
            lib = ctypes.CDLL(str(path))
            for name in ("vv_fs_state_size", "vv_fs_limits_size"):
                getattr(lib, name).restype, getattr(lib, name).argtypes = ctypes.c_ulong, []
            lib.vv_fs_reset.restype, lib.vv_fs_status.restype = None, None
            lib.vv_fs_run.restype = ctypes.c_long  # (vv_fs_step's arguments are ctypes objects: no argtypes to check)
            if lib.vv_fs_limits_size() != ctypes.sizeof(limits_struct(1.0, 100.0)):
                raise CompilerError("the compiled vvenv_limits does not match checks.Limits")  # a damaged install
            CompiledStep._library = lib
        lib = self._lib = CompiledStep._library
        self.kf = kf
        self._limits = ctypes.byref(limits_struct(kf.vehicle.tire_radius, rate_hz))
        self._wheel = (ctypes.c_double * 6)(*wheel_constants(kf.vehicle))
        self._state = (ctypes.c_double * -(-lib.vv_fs_state_size() // 8))()  # 8-byte aligned
        self._in = (ctypes.c_double * 8)()
        self.out = (ctypes.c_double * 5)()  # vx, vy, vy_std [m/s], the bounded theta [rad/N], P after the sample
        self._step = lib.vv_fs_step
        self.reset()

    def reset(self) -> None:
        """A new log: the checks forget the past (the filter is ``kf``'s to reset)."""
        self._lib.vv_fs_reset(self._state)

    def step(self, ax, ay, r, steering_wheel_angle, omega) -> int:
        """One sample into ``out``: the guard's code (0: none, else ``GUARD_REASONS[code - 1]``); -1 for a
        non-finite input (nothing changed)."""
        buf = self._in
        w0, w1, w2, w3 = omega
        try:
            buf[:] = (ax, ay, r, steering_wheel_angle, w0, w1, w2, w3)
        except TypeError:  # what numpy converts to a float (a numeric string)
            buf[:] = np.array((ax, ay, r, steering_wheel_angle, w0, w1, w2, w3), dtype=np.float64).tolist()
        kf = self.kf
        return self._step(self._state, self._limits, self._wheel, kf._state, kf._car, buf, self.out)

    def run(self, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(out (n, 5) as ``out`` per sample, fault (n,) codes) of (n, 8) finite contiguous float64 samples."""
        out, fault = np.empty((len(raw), 5)), np.zeros(len(raw), dtype=np.dtype(ctypes.c_long))  # C's long
        real_p = ctypes.POINTER(ctypes.c_double)
        kf = self.kf
        done = self._lib.vv_fs_run(self._state, self._limits, self._wheel, kf._state, kf._car, ctypes.c_long(len(raw)),
                                   raw.ctypes.data_as(real_p), out.ctypes.data_as(real_p),
                                   fault.ctypes.data_as(ctypes.POINTER(ctypes.c_long)))  # fmt: skip
        if done < len(raw):  # (the caller checks first)
            raise InvalidParameterError(f"non-finite sensor values in sample {done}: {raw[done]}")
        return out, fault.astype(np.int64, copy=False)

    @property
    def status(self) -> tuple[dict, dict]:
        """(the gate's status, the guard's ``faults``) as ``PlausibilityGate.status`` and
        ``IdentificationGuard.faults`` give them."""
        values = (ctypes.c_ulong * self.STATUS)()
        self._lib.vv_fs_status(self._state, values)
        v = list(values)
        gate = {
            "masked": {n: c for n, c in zip(INPUT_SIGNALS, v[:8], strict=True) if c},
            "now": [n for n, m in zip(INPUT_SIGNALS, v[8:16], strict=True) if m],
        }
        return gate, {GUARD_REASONS[code - 1]: v[16 + code - 1] for code in v[22:] if code}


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
        # the Python checks: the numpy path's (with the compiled rear-axle filter the C's state is the checks')
        self._gate = PlausibilityGate(radius, rate_hz)
        self._guard = IdentificationGuard(radius, rate_hz)
        self._source = "given" if self.vehicle.stiffness_given else "identified"
        # the compiled rear-axle filter: the whole step in one C call (the Python gate and guard then unused)
        self._compiled: CompiledStep | None = None
        if isinstance(self.kf, CompiledRearAxle):
            try:
                self._compiled = CompiledStep(self.kf, rate_hz)
            except CompilerError:  # (built where the filter was: a failure is a damaged installation)
                if backend == "compiled":
                    raise
        self.reset()

    def reset(self) -> None:
        """Forget the past (a new log): the filter starts at vy = 0 with r the first sample's."""
        self._gate.reset()
        self._guard.reset()
        if self._compiled is not None:
            self._compiled.reset()
        self.started = False
        self.sigma: tuple[float, float] | None = None  # (nan: vx_std is not estimated, vy_std [m/s])
        self.stiffness: Stiffness | None = None  # the rear-axle filter's in use after the last sample (else None)
        self.fault = ""

    @property
    def status(self) -> dict:
        """What the plausibility gate masked and the guard saw since ``reset``; with the rear-axle filter also its
        ``rear_axle``: ``c_rear``, ``c_rear_std`` [N/rad] in use and ``at_bound``."""
        gate, faults = self._compiled.status if self._compiled else (self._gate.status, dict(self._guard.faults))
        status = {"gate": gate, "channels": {"faults": faults, "now": self.fault}}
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
        front, rear, front_std, rear_std = self._axles(float(rear), float(rear_std))
        return Stiffness(front, rear, front_std, rear_std, source=self._source)

    def step(self, ax: float, ay: float, r: float, steering_wheel_angle: float, omega) -> Estimate:
        """This sample's ``Estimate`` (unpacks as (vx_hat, vy_hat) [m/s]; its sigma (nan, vy_std) and fault): the
        numbers of ``run_all`` on this one sample, without its arrays (the gate's and the filter's own step; with
        the compiled rear-axle filter all of it in one C call, ``CompiledStep``)."""
        if self._compiled is not None:
            return self._compiled_step(ax, ay, r, steering_wheel_angle, omega)
        g = self._gate(self._finite(ax, ay, r, steering_wheel_angle, omega)).tolist()
        self.fault = self._guard.step(g[0], g[1], g[2], g[3], g[4:8], bool(self._gate.last_masked))
        vx = wheel_vx_sample(g[4:8], g[3], g[2], self.vehicle)  # run_all's bits, without its arrays
        if not self.started:
            self.kf.reset(g[2])
            self.started = True
        vy, vy_std = self.kf.step(vx, g[3], g[2], g[1])
        self.sigma = (math.nan, vy_std)
        if isinstance(self.kf, RearAxleFilter):
            self.stiffness = self._stiffness(*self.kf.rear_stiffness)
        return Estimate(vx, vy, self.sigma, self.stiffness, self.fault)

    def _compiled_step(self, ax, ay, r, steering_wheel_angle, omega) -> Estimate:
        """``step`` in one call of ``CompiledStep``: the same numbers."""
        if not self.started:  # a log's first sample: the filter starts afresh, on a sample that is finite
            self._finite(ax, ay, r, steering_wheel_angle, omega)
            self.kf.reset(float(r))  # (the ungated r: the rear-axle filter's reset does not read it)
            self.started = True
        code = self._compiled.step(ax, ay, r, steering_wheel_angle, omega)
        if code < 0:  # a non-finite input: nothing was changed
            u = self._finite(ax, ay, r, steering_wheel_angle, omega)
            raise InvalidParameterError(f"non-finite sensor values: {u}")  # (what _finite raises)
        vx, vy, vy_std, theta, p = self._compiled.out
        self.fault = guard_reason(code)
        self.sigma = (math.nan, vy_std)
        self.stiffness = self._stiffness(1.0 / theta, math.sqrt(p) / (theta * theta))  # rear_axle._c_rear in floats
        return Estimate(vx, vy, self.sigma, self.stiffness, self.fault)

    @staticmethod
    def _finite(ax, ay, r, steering_wheel_angle, omega) -> np.ndarray:
        """The sample as float64 in ``INPUT_SIGNALS`` order; ``InvalidParameterError`` if an input is not finite."""
        u = np.array((ax, ay, r, steering_wheel_angle, *omega), dtype=np.float64)
        if not np.isfinite(u).all():
            raise InvalidParameterError(f"non-finite sensor values: {u}")
        return u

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
        if self._compiled is not None:
            return self._compiled_run_all(raw)
        u = self._gate.run(raw)
        masked = (u != raw).any(axis=1)  # the gate replaced an input of the sample
        fault = np.zeros(len(u), dtype=np.int64)
        for i, (row, m) in enumerate(zip(u.tolist(), masked.tolist(), strict=True)):
            fault[i] = GUARD_CODES[self._guard.step(row[0], row[1], row[2], row[3], row[4:8], m)]
        vx = wheel_vx(u[:, 4:8], u[:, 3], u[:, 2], self.vehicle)
        width = 4 if self.outputs.stiffness else 2
        filtered = self._filter(vx, u[:, 3], u[:, 2], u[:, 1]) if len(u) else np.empty((0, width))
        return self._columns(vx, filtered, fault)

    def _columns(self, vx: np.ndarray, filtered: np.ndarray, fault: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``run_all``'s (out, fault) of vx and the filter's (n, 2) vy, vy_std (with the stiffness (n, 4): and C_r,
        its std), keeping the last sample's fault, sigma and stiffness."""
        columns = [vx, filtered[:, 0], filtered[:, 1]]
        if self.outputs.stiffness:
            columns += self._axles(filtered[:, 2], filtered[:, 3])
        if len(vx):
            self.fault = guard_reason(int(fault[-1]))
            self.sigma = (math.nan, float(filtered[-1, 1]))
            if self.outputs.stiffness:
                self.stiffness = self._stiffness(float(filtered[-1, 2]), float(filtered[-1, 3]))
        return np.column_stack(columns), fault

    def _compiled_run_all(self, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``run_all`` of finite (n, 8) samples in one call of ``CompiledStep``: n of its steps."""
        if len(raw) and not self.started:
            self.kf.reset(float(raw[0, 2]))  # (the ungated r: the rear-axle filter's reset does not read it)
            self.started = True
        out, fault = self._compiled.run(raw)
        return self._columns(out[:, 0], _with_stiffness(out[:, 1:]), fault)  # vy, vy_std, C_r, its std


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
