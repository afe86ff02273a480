"""Online velocity estimation: the trained FNNs run sample by sample, causally, from the sensors alone.

``OnlineEstimator`` keeps what the features of ``vvenv.estimation.features`` need from the past (the causal
Butterworth filter's state, the last wheel speeds and yaw rate, a ring of past a_x, a_y and r for the
history inputs), so that step k computes exactly the features the offline pipeline computes for sample k
of the same episode, and then both networks. It needs numpy only (the artifact is read without torch).

In front of everything, on by default, the plausibility gate (``vvenv.estimation.gate``) holds any input no car
can produce (out of its physical range, or moving faster than physics allows) at its last plausible value; it
masks nothing on healthy driving, and the C export runs the same gate.

Two safeguards for deployment, both off by default (and then the estimator is bit for bit what it was, the
path ``vvenv.estimation.export`` generates C for): ``monitor=True`` detects dead, stuck and spiking wheel-speed
sensors and a stuck yaw rate, and replaces their readings by what the healthy sensors say
(``vvenv.estimation.monitor.SensorMonitor``); ``bias_compensation=True`` learns and subtracts the a_y and
yaw-rate offsets at standstill and in straight driving (``BiasEstimator``; a_x too with ``flat_road=True``).
Both act on the raw readings, in front of the filter and the features.

With an ``EnsembleArtifact`` (``vvenv.estimation.ensemble``) the estimates are the members' mean and
``sigma`` their calibrated standard deviations; while the monitor reports a fault, sigma is widened by
``FAULT_SIGMA_FACTOR``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vvenv.errors import InvalidParameterError
from vvenv.estimation.features import FeatureScales, FeatureSpec, butterworth2, vx_features, vy_features
from vvenv.estimation.gate import PlausibilityGate, PlausibilityLimits
from vvenv.estimation.identify import (
    GUARD_CODES,
    ROLL,
    IdentificationGuard,
    PhysicsSigma,
    PhysicsVy,
    Stiffness,
    StiffnessIdentifier,
)
from vvenv.estimation.loading import load_estimator
from vvenv.estimation.monitor import BiasEstimator, MonitorThresholds, SensorMonitor
from vvenv.estimation.protocol import Estimate, Outputs
from vvenv.estimation.vehicle import EstimatorVehicle

# sigma's factor while the monitor reports a faulty channel. The calibration cars drove with healthy sensors,
# so their sigma does not cover a masked channel's substitute (an axle partner's wheel, the yaw rate from the
# wheel speeds), which is noisier; 2 is a stated safety margin, not a fit: with it the 2-sigma band of a masked
# fault is as wide as the healthy 4-sigma band (the fault table's error growth is measured in train.fault_costs).
FAULT_SIGMA_FACTOR = 2.0


def outputs_of_artifact(artifact) -> Outputs:
    """What a model's estimator reports besides the velocities: both stds where it carries a sigma, the axle
    stiffness for a physics model."""
    sigma = carries_sigma(artifact)
    return Outputs(vx_std=sigma, vy_std=sigma, stiffness=artifact.feature_spec.physics)


def carries_sigma(artifact) -> bool:
    """Whether an artifact's estimates come with a standard deviation: an ensemble (its calibration), or a physics
    model with its ``PhysicsSigma`` calibration in ``info["sigma"]``."""
    if artifact.calibration is not None:
        return True
    return bool(artifact.feature_spec.physics and (artifact.info or {}).get("sigma"))


class OnlineEstimator:
    """vx_hat, vy_hat [m/s] per sample from a_x, a_y [m/s^2], r [rad/s], steering-wheel angle [rad] and
    the four wheel speeds [rad/s].

    Args:
        artifact: an ``EstimatorArtifact`` or an ``EnsembleArtifact`` (then ``sigma`` is set at every step),
            or what ``vvenv.estimation.load_estimator`` takes: ``"fnn"``, ``"ensemble"`` or the path of an
            ``estimator.npz`` / ``ensemble.npz``.
        vehicle: an ``EstimatorVehicle`` or what ``EstimatorVehicle.load`` takes (a catalog name, a params.json,
            a dict, a ``VehicleParams``); every part of the estimator reads this one record.
        gate: mask physically implausible inputs (``vvenv.estimation.gate.PlausibilityGate``, on by default:
            a sample no car can produce is held, never integrated); ``limits`` its ``PlausibilityLimits``.
        monitor: detect and mask sensor faults (``SensorMonitor``); ``thresholds`` its ``MonitorThresholds``.
        bias_compensation: learn and subtract the sensors' offsets (``BiasEstimator``); ``flat_road``: the road
            has no grade, so that a_x's offset is learnt too (on a grade it is indistinguishable from g sin(grade)).

    ``sigma``: (vx_std, vy_std) [m/s] of the last step's estimates for an ensemble and for a physics model that
    carries its calibration (``PhysicsSigma``: the physics share and the stiffness' uncertainty), else None;
    ``spread``: the members' standard deviation (vx, vy) [m/s] it is calibrated from.
    ``status``: what the safeguards saw (``PlausibilityGate.status`` under ``"gate"``, ``SensorMonitor.status``
    under ``"monitor"``, the learnt offsets under ``"bias"``; ``active`` is the channels reported faulty now;
    ``"channels"``: the ``IdentificationGuard``'s checks of the channels against each other, samples per reason
    under ``"faults"`` and this sample's under ``"now"``; a physics model's ``"identification"``: what held it).

    A physics model (``FeatureSpec.physics``) needs the car's rear-axle cornering stiffness: given in the vehicle
    parameters (``rear_axle_stiffness`` [N/rad], ``front_axle_stiffness`` optional), else identified online from
    the driving (``vvenv.estimation.identify.StiffnessIdentifier``; never from vy). ``stiffness`` is then the
    ``Stiffness`` in use (``source`` "given" or "identified", with its std), None for other models.
    ``reset(keep_stiffness=True)`` starts a new log of the same car with what was identified so far.
    """

    def __init__(
        self,
        artifact,
        vehicle,
        monitor: bool = False,
        bias_compensation: bool = False,
        thresholds: MonitorThresholds | None = None,
        flat_road: bool = False,
        gate: bool = True,
        limits: PlausibilityLimits | None = None,
    ):
        if isinstance(artifact, str | Path):
            artifact = load_estimator(artifact)
        self.artifact = artifact  # one estimator is an ensemble of one (EstimatorArtifact.members_vx, calibration None)
        self.backend = "numpy"
        self.spec = spec = FeatureSpec.from_dict(artifact.spec)
        self.vehicle = vehicle = EstimatorVehicle.load(vehicle)
        self.scales = FeatureScales.of(vehicle, spec.normalized, spec.axle_stiffness)
        self.dt = 1.0 / spec.rate_hz
        self.b, self.a = butterworth2(spec.cutoff_hz, spec.rate_hz)
        radius = vehicle.tire_radius
        self.gate = PlausibilityGate(radius, spec.rate_hz, limits) if gate else None
        self.monitor = SensorMonitor(vehicle, spec.rate_hz, thresholds) if monitor else None
        self.bias = BiasEstimator(vehicle, spec.rate_hz, flat_road=flat_road) if bias_compensation else None
        self.guard = IdentificationGuard(radius, spec.rate_hz)  # the channels against each other, every model
        self.outputs = outputs_of_artifact(artifact)
        self.identifier = self.physics = self.physics_sigma = None
        if spec.physics:  # the stiffness given is the identification's prior (held without a std)
            self.identifier = StiffnessIdentifier(vehicle, spec.rate_hz)
            self.physics = PhysicsVy(vehicle, spec.rate_hz)
            calibration = (artifact.info or {}).get("sigma") if artifact.calibration is None else None
            self.physics_sigma = PhysicsSigma(**calibration) if calibration else None
        self.reset()

    @property
    def stiffness(self) -> Stiffness | None:
        """The axle stiffness a physics model uses now (given or identified so far); None for other models."""
        return None if self.identifier is None else self.identifier.value

    def reset(self, keep_stiffness: bool = False) -> None:
        """Forget the past (a new episode); ``keep_stiffness``: keep the stiffness identified so far (the same
        car), else start its identification again."""
        if self.identifier is not None:
            self.identifier.reset(keep_stiffness)
        if self.physics is not None:
            self.physics.reset()
        self.guard.reset()
        self.k = 0
        self.fault = ""  # the guard's reason in the last sample (identify.GUARD_REASONS)
        self.x0 = None
        self.z = np.zeros((2, 8))  # filter state per input channel (direct form II transposed)
        self.past = np.zeros((self.spec.depth, 3))  # ring of filtered (a_x, a_y, r)
        self.prev_omega = None
        self.prev_r = None
        self.sigma: tuple[float, float] | None = None
        self.spread: tuple[float, float] | None = None
        if self.gate is not None:
            self.gate.reset()
        if self.monitor is not None:
            self.monitor.reset()
        if self.bias is not None:
            self.bias.reset()

    @property
    def status(self) -> dict:
        """What the monitor and the bias compensation saw so far (empty parts for those that are off)."""
        out: dict = {"active": {}, "monitor": None, "bias": None, "gate": None}
        out["channels"] = {"faults": dict(self.guard.faults), "now": self.fault}
        if self.gate is not None:
            out["gate"] = self.gate.status
        if self.monitor is not None:
            out["monitor"] = self.monitor.status
            out["active"] = dict(self.monitor.active)
        if self.bias is not None:
            out["bias"] = self.bias.status
        if self.identifier is not None:  # a physics model: what held its identification
            held = self.identifier.k < self.identifier.hold_until
            out["identification"] = {"faults": dict(self.guard.faults), "now": self.fault, "held": held}
        return out

    def _safeguard(self, u: np.ndarray) -> np.ndarray:
        """The inputs after the bias compensation and the fault masking (a new array)."""
        ax, ay, r_raw, swa = float(u[0]), float(u[1]), float(u[2]), float(u[3])
        b = self.bias.value if self.bias is not None else np.zeros(3)
        ax, ay, r = ax - b[0], ay - b[1], r_raw - b[2]
        omega = u[4:8]
        if self.monitor is not None:
            r, omega = self.monitor.step(ax, ay, r, r_raw, swa, omega)
        if self.bias is not None:  # learn from what the monitor let through; nothing while a fault is reported
            faulty = self.monitor is not None and bool(self.monitor.active)
            self.bias.update(float(u[0]), float(u[1]), r + b[2], swa, omega, hold=faulty)
        return np.array((ax, ay, r, swa, *omega), dtype=np.float64)

    def _filter(self, u: np.ndarray) -> np.ndarray:
        if not self.spec.filter_inputs:
            return u
        if self.x0 is None:
            self.x0 = u.copy()
        v = u - self.x0
        b, a, z = self.b, self.a, self.z
        y = b[0] * v + z[0]
        z[0] = b[1] * v - a[1] * y + z[1]
        z[1] = b[2] * v - a[2] * y
        return y + self.x0

    def _delayed(self, d: int) -> np.ndarray:
        """Filtered (a_x, a_y, r) of sample k - d, the first sample's before there were d samples."""
        return self.past[max(self.k - d, 0) % self.spec.depth]

    def step(self, ax: float, ay: float, r: float, steering_wheel_angle: float, omega) -> Estimate:
        """This sample's ``Estimate`` (unpacks as (vx_hat, vy_hat) [m/s]); call once per sample, in order."""
        u = np.array((ax, ay, r, steering_wheel_angle, *omega), dtype=np.float64)
        if not np.isfinite(u).all():
            raise InvalidParameterError(f"non-finite sensor values: {u}")
        if self.gate is not None:
            u = self.gate(u)
        if self.monitor is not None or self.bias is not None:
            u = self._safeguard(u)
        masked = self.gate is not None and bool(self.gate.last_masked)
        self.fault = self.guard.step(float(u[0]), float(u[1]), float(u[2]), float(u[3]), u[4:8].tolist(), masked)
        f = self._filter(u)
        ax, ay, r, swa, w = f[0], f[1], f[2], f[3], f[4:8]
        self.past[self.k % self.spec.depth] = (ax, ay, r)
        if self.prev_omega is None:
            self.prev_omega, self.prev_r = w.copy(), r
        dw = w - self.prev_omega
        dr = r - self.prev_r
        self.prev_omega, self.prev_r = w.copy(), r
        q = self.spec.q
        ax_q, _ay_q, r_q = self._delayed(q)
        x = vx_features(ax, ax_q, r, w, dw, dr, self.scales, self.dt)
        members_vx = self.artifact.members_vx(x)
        vx_hat = float(members_vx.mean())
        past = np.array([self._delayed(j * q) for j in range(2, self.spec.history + 2)]).reshape(-1, 3)
        vy_phys = None
        if self.physics is not None:
            ident = self.identifier
            ident.step(float(ay), float(r), float(swa), vx_hat, fault=bool(self.fault))
            vy_phys = self.physics.step(float(ay), float(r), vx_hat, ident.rear_stiffness, ident.rls.theta[ROLL])
        y = vy_features(
            ax,
            ay,
            r,
            r_q,
            swa,
            w,
            vx_hat,
            past[:, 2],
            past[:, 1],
            self.scales,
            self.spec.kinematic,
            self.spec.axle_stiffness,
            vy_phys,
        )
        members_vy = self.artifact.members_vy(y)
        vy_hat = float(members_vy.mean())
        widen = FAULT_SIGMA_FACTOR if self.monitor is not None and self.monitor.active else 1.0
        calibration = self.artifact.calibration
        if calibration is not None:  # the members' spread, calibrated
            self.spread = (float(members_vx.std()), float(members_vy.std()))
            self.sigma = (
                widen * float(calibration["vx"].sigma(self.spread[0])),
                widen * float(calibration["vy"].sigma(self.spread[1])),
            )
        elif self.physics_sigma is not None:  # the physics share and the stiffness' uncertainty (PhysicsSigma)
            slip = abs(vy_phys - self.physics.lr * float(r))
            vy_std = float(self.physics_sigma.vy_std(slip, self.identifier.rear_rel_std))
            self.sigma = (widen * self.physics_sigma.vx_a, widen * vy_std)
        self.k += 1
        return Estimate(vx_hat, vy_hat, self.sigma, self.stiffness, self.fault)

    def run_all(self, inputs) -> tuple[np.ndarray, np.ndarray]:
        """``step`` over (n, 8) inputs in ``INPUT_SIGNALS`` order: ``(out, fault)``, out (n, 2 + k) vx_hat, vy_hat
        [m/s] and the k columns of ``outputs.columns`` (the stds [m/s], the stiffness and its std [N/rad]); fault
        (n,) the guard's code per sample (0: none, else ``GUARD_REASONS[code - 1]``)."""
        rows = np.asarray(inputs, dtype=np.float64)
        out = np.empty((len(rows), 2 + len(self.outputs.columns)))
        fault = np.zeros(len(rows), dtype=np.int64)
        for k, u in enumerate(rows):
            values = list(self.step(u[0], u[1], u[2], u[3], u[4:8]))
            if self.outputs.vx_std or self.outputs.vy_std:
                values += self.sigma
            if self.outputs.stiffness:
                c = self.stiffness
                values += (c.front, c.rear, c.front_std, c.rear_std)
            out[k] = values
            fault[k] = GUARD_CODES[self.fault]
        return out, fault
