"""Gymnasium wrappers of vvenv envs: online velocity estimates in the observation."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from vvenv.estimation import load_estimator, resolve_model
from vvenv.estimation.backends import check_backend, check_safeguards, make_estimator, outputs_of
from vvenv.estimation.filter_estimator import FILTER_MODELS

ESTIMATE_SPACE = spaces.Box(-100.0, 100.0, (1,), np.float32)
ESTIMATE_KEYS = ("vx_hat", "vy_hat")
SIGMA_SPACE = spaces.Box(0.0, 100.0, (1,), np.float32)
SIGMA_KEYS = ("vx_std", "vy_std")  # the estimates' standard deviations, those the estimator declares (its outputs)
# with a physics model (``model="physics"``): (front, rear) axle cornering stiffness in use and its std [N/rad]
STIFFNESS_SPACE = spaces.Box(0.0, 1e7, (2,), np.float32)
STIFFNESS_KEYS = ("axle_stiffness", "axle_stiffness_std")


def estimated_velocity(obs: dict, info: dict) -> tuple[float, float]:
    """A driver's velocity source that reads the online estimates from the observation [m/s]."""
    return float(obs["vx_hat"][0]), float(obs["vy_hat"][0])


def estimated_velocity_with_sigma(obs: dict, info: dict) -> tuple[float, float, float, float]:
    """A driver's velocity source that reads the online estimates and their standard deviations from the
    observation (an ensemble's: ``estimator="ensemble"``): (vx, vy, vx_std, vy_std) [m/s]."""
    if "vx_std" not in obs:
        raise KeyError("the observation has no vx_std / vy_std: use an ensemble (estimator='ensemble')")
    return float(obs["vx_hat"][0]), float(obs["vy_hat"][0]), float(obs["vx_std"][0]), float(obs["vy_std"][0])


class VelocityEstimates(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Adds ``vx_hat`` and ``vy_hat`` [m/s] (the trained FNNs, run causally from the observation alone)
    to the observation of a vvenv env, and with an ensemble their standard deviations ``vx_std`` and ``vy_std``
    [m/s]; with a physics model (``"physics"``) the (front, rear) axle cornering stiffness identified so far and
    its std, ``axle_stiffness`` and ``axle_stiffness_std`` [N/rad]; ground truth stays in ``info``.
    ``gym.make(id, estimator=model)`` applies this wrapper. Every step's ``info["estimator_channel_fault"]`` is
    the reason of the channel fault the estimator's guard saw in the sample ("" if none;
    ``vvenv.estimation.identify.IdentificationGuard``).

    Args:
        env: a vvenv env (its ``unwrapped.vehicle`` gives the parameters the features use).
        model: ``"default"`` (the rear-axle filter, as ``"rear_axle"``), ``"fnn"`` (the paper's networks),
            ``"ensemble"`` (the shipped ensemble: estimates with sigma), ``"physics"`` (the
            shipped hybrid, identifying the car's axle stiffness while it drives), ``"kf"`` (the single-track
            Kalman filter: ``vy_std`` too, the car's given stiffness or the per-load prior), ``"rear_axle"`` (the
            rear-axle filter: ``vy_std`` too, its stiffness identified online), or the path of an
            ``estimator.npz`` (``vvenv train``) or ``ensemble.npz`` (``vvenv ensemble``). The keys it adds are
            those its estimator declares (``vvenv.estimation.backends.outputs_of``).
        monitor: detect and mask sensor faults (``OnlineEstimator(..., monitor=True)``); then every step's
            ``info["estimator_faults"]`` is the channels reported faulty at that step (channel -> kind, e.g.
            ``{"omega_fl": "dropout"}``; empty when all are healthy), and ``estimator.status`` the whole record.
        bias_compensation: learn and subtract the sensors' offsets (``OnlineEstimator(...,
            bias_compensation=True)``).
        backend: ``"auto"`` (default): the fused compiled step (``vvenv.estimation.export.CompiledEstimator``,
            equal to the numpy step within ~1e-14 relative, ~40x faster) where it applies (every model, its sigma
            and identified stiffness included; no monitor, no bias compensation) and a C compiler is found, else
            the numpy ``OnlineEstimator``;
            ``"numpy"``: always the reference; ``"compiled"``: the fused step or an error (``CompilerNotFoundError``, or
            ``InvalidParameterError`` where it does not apply). ``backend_used`` says which one runs.
    """

    def __init__(
        self,
        env: gym.Env,
        model="default",
        monitor: bool = False,
        bias_compensation: bool = False,
        backend: str = "auto",
    ):
        extra = {"monitor": True} if monitor else {}
        if bias_compensation:
            extra["bias_compensation"] = True
        if backend != "auto":
            extra["backend"] = backend
        gym.utils.RecordConstructorArgs.__init__(self, model=str(model), **extra)
        gym.ObservationWrapper.__init__(self, env)
        check_safeguards(model, monitor, bias_compensation)  # at construction, not at the first reset
        name = resolve_model(model)
        self.model = str(name) if str(name) in FILTER_MODELS else load_estimator(name)
        self.monitor, self.bias_compensation = bool(monitor), bool(bias_compensation)
        self.outputs = outputs_of(self.model)  # what the estimator reports: the observation's keys
        self.sigma_keys = tuple(c for c in self.outputs.columns if c in SIGMA_KEYS)
        added = (
            dict.fromkeys(ESTIMATE_KEYS, ESTIMATE_SPACE)
            | dict.fromkeys(self.sigma_keys, SIGMA_SPACE)
            | (dict.fromkeys(STIFFNESS_KEYS, STIFFNESS_SPACE) if self.outputs.stiffness else {})
        )
        self.observation_space = spaces.Dict({**env.observation_space.spaces, **added})
        check_backend(backend, monitor, bias_compensation)
        self.backend = backend
        self.backend_used: str | None = None  # set at the reset: "compiled" or "numpy"
        self.estimator = None  # make_estimator's, made at every reset for the episode's car

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.estimator = self._make_estimator(self.env.unwrapped.vehicle)  # the episode's vehicle
        return self.observation(obs), self._with_faults(info)

    def _make_estimator(self, vehicle):
        estimator = make_estimator(self.model, vehicle, self.backend, self.monitor, self.bias_compensation)
        if self.backend == "auto" and estimator.backend == "numpy":
            self.backend = "numpy"  # the compiled step could not be built: do not try again at every reset
        self.backend_used = estimator.backend
        return estimator

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self.observation(obs), reward, terminated, truncated, self._with_faults(info)

    def _with_faults(self, info: dict) -> dict:
        info = {**info, "estimator_channel_fault": self.estimator.fault}  # the guard's reason ("": none)
        if not self.monitor:
            return info
        return {**info, "estimator_faults": self.estimator.monitor.active}

    def observation(self, observation: dict) -> dict:
        acc, rate = observation["acceleration"], observation["angular_rate"]
        estimate = self.estimator.step(
            float(acc[0]),
            float(acc[1]),
            float(rate[2]),
            float(observation["steering_wheel_angle"][0]),
            observation["wheel_speed"],
        )
        out = {
            **observation,
            "vx_hat": np.array([estimate.vx], np.float32),
            "vy_hat": np.array([estimate.vy], np.float32),
        }
        for key, std in zip(SIGMA_KEYS, estimate.sigma or (), strict=False):
            if key in self.sigma_keys:
                out[key] = np.array([std], np.float32)
        if self.outputs.stiffness:
            c = estimate.stiffness
            out["axle_stiffness"] = np.array([c.front, c.rear], np.float32)
            out["axle_stiffness_std"] = np.array([c.front_std, c.rear_std], np.float32)
        return out
