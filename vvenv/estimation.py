"""Online velocity estimation: the trained FNNs run sample by sample, causally, from the sensors alone.

``OnlineEstimator`` keeps what the features of ``train.features`` need from the past (the causal
Butterworth filter's state, the last wheel speeds and yaw rate, a ring of past a_x, a_y and r for the
history inputs), so that step k computes exactly the features the offline pipeline computes for sample k
of the same episode, and then both networks. It needs numpy only (the artifact is read without torch).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from train.features import SIDE as FEATURE_SIDE
from vvenv.errors import InvalidParameterError

SIDE = np.array(FEATURE_SIDE)  # +1 left wheels, -1 right wheels, as the offline features


class OnlineEstimator:
    """vx_hat, vy_hat [m/s] per sample from a_x, a_y [m/s^2], r [rad/s], steering-wheel angle [rad] and
    the four wheel speeds [rad/s].

    Args:
        artifact: a ``train.models.EstimatorArtifact`` or the path of its ``.npz`` file.
        vehicle: the vehicle's parameters (a ``VehicleParams`` or a dict with mass, yaw_inertia, track_front,
            track_rear, tire_radius, steering_ratio).
    """

    def __init__(self, artifact, vehicle):
        from train.models import EstimatorArtifact

        if isinstance(artifact, str | Path):
            artifact = EstimatorArtifact.load(artifact)
        self.artifact = artifact
        params = vehicle.to_dict() if hasattr(vehicle, "to_dict") else dict(vehicle)
        needed = ("mass", "yaw_inertia", "track_front", "track_rear", "tire_radius", "steering_ratio")
        missing = [k for k in needed if k not in params]
        if missing:
            raise InvalidParameterError(f"vehicle parameters missing for the estimator: {missing}")
        spec = artifact.spec
        self.q, self.history = int(spec["q"]), int(spec.get("history", 0))
        self.normalized, self.filtered = bool(spec["normalized"]), bool(spec["filter_inputs"])
        self.dt = 1.0 / float(spec["rate_hz"])
        n = params
        self.mass = n["mass"] if self.normalized else 1.0
        self.inertia = n["yaw_inertia"] if self.normalized else 1.0
        self.ratio = n["steering_ratio"] if self.normalized else 1.0
        self.radius = n["tire_radius"] if self.normalized else 1.0
        self.half_track = 0.25 * (n["track_front"] + n["track_rear"]) if self.normalized else 0.5
        from scipy.signal import butter

        self.b, self.a = butter(2, float(spec["cutoff_hz"]) / (0.5 / self.dt))
        self.depth = self.q * (self.history + 1) + 1  # samples of past a_x, a_y, r kept
        self.reset()

    def reset(self) -> None:
        """Forget the past (a new episode)."""
        self.k = 0
        self.x0 = None
        self.z = np.zeros((2, 8))  # filter state per input channel (direct form II transposed)
        self.past = np.zeros((self.depth, 3))  # ring of filtered (a_x, a_y, r)
        self.prev_omega = None
        self.prev_r = None

    def _filter(self, u: np.ndarray) -> np.ndarray:
        if not self.filtered:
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
        return self.past[max(self.k - d, 0) % self.depth]

    def step(self, ax: float, ay: float, r: float, steering_wheel_angle: float, omega) -> tuple[float, float]:
        """Estimates for this sample; call once per sample, in order."""
        u = np.array((ax, ay, r, steering_wheel_angle, *omega), dtype=np.float64)
        if not np.isfinite(u).all():
            raise InvalidParameterError(f"non-finite sensor values: {u}")
        f = self._filter(u)
        ax, ay, r, swa, w = f[0], f[1], f[2], f[3], f[4:8]
        self.past[self.k % self.depth] = (ax, ay, r)
        if self.prev_omega is None:
            self.prev_omega, self.prev_r = w.copy(), r
        dw = w - self.prev_omega
        dr = r - self.prev_r
        self.prev_omega, self.prev_r = w.copy(), r
        q = self.q
        ax_q, _ay_q, r_q = self._delayed(q)
        mismatch = ax - self.radius * dw / self.dt - SIDE * self.half_track * dr / self.dt
        rw = self.radius * w
        vx_features = np.concatenate(((ax, ax_q, r), rw, mismatch, dw))
        vx_hat = float(self.artifact.vx(vx_features / self.artifact.vx_maxima))
        history = []
        for j in range(2, self.history + 2):
            _ax_j, ay_j, r_j = self._delayed(j * q)
            history += [self.inertia * r_j, self.mass * ay_j]
        vy_features = np.concatenate(
            (
                (self.mass * ax, self.mass * ay, self.inertia * r, self.inertia * r_q, swa / self.ratio),
                rw,
                (ay - r * vx_hat,),
                history,
            )
        )
        vy_hat = float(self.artifact.vy(vy_features / self.artifact.vy_maxima))
        self.k += 1
        return vx_hat, vy_hat
