"""Gymnasium wrappers of vvenv envs: online velocity estimates in the observation."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

DEFAULT_ESTIMATOR = Path(__file__).parent / "data" / "default_estimator.npz"
ESTIMATE_SPACE = spaces.Box(-100.0, 100.0, (1,), np.float32)


def resolve_estimator(model) -> Path:
    """``"default"`` (the estimator shipped in the package) or a path to an ``estimator.npz``."""
    from vvenv.errors import InvalidParameterError

    path = DEFAULT_ESTIMATOR if model == "default" else Path(model)
    if not path.exists():
        raise InvalidParameterError(f"estimator file {path} does not exist; use 'default' or a trained estimator.npz")
    return path


def estimate(estimator, obs: dict) -> tuple[float, float]:
    """One online step of ``estimator`` (``vvenv.estimation.OnlineEstimator``) on an env observation."""
    acc, rate = obs["acceleration"], obs["angular_rate"]
    return estimator.step(
        float(acc[0]), float(acc[1]), float(rate[2]), float(obs["steering_wheel_angle"][0]), obs["wheel_speed"]
    )


def with_estimates(obs: dict, vx_hat: float, vy_hat: float) -> dict:
    return {**obs, "vx_hat": np.array([vx_hat], np.float32), "vy_hat": np.array([vy_hat], np.float32)}


def estimated_velocity(obs: dict, info: dict) -> tuple[float, float]:
    """A driver's velocity source that reads the online estimates from the observation [m/s]."""
    return float(obs["vx_hat"][0]), float(obs["vy_hat"][0])


class VelocityEstimates(gym.Wrapper):
    """Adds ``vx_hat`` and ``vy_hat`` [m/s] (the trained FNNs, run causally from the observation alone)
    to the observation of a vvenv env; ground truth stays in ``info``.

    Args:
        env: a vvenv env (its ``unwrapped.vehicle`` gives the parameters the features use).
        model: ``"default"`` or the path of an ``estimator.npz`` (``vvenv train``).
    """

    def __init__(self, env: gym.Env, model="default"):
        super().__init__(env)
        from train.models import EstimatorArtifact

        self.artifact = EstimatorArtifact.load(resolve_estimator(model))
        self.observation_space = spaces.Dict(
            {**env.observation_space.spaces, "vx_hat": ESTIMATE_SPACE, "vy_hat": ESTIMATE_SPACE}
        )
        self.estimator = None

    def reset(self, *, seed=None, options=None):
        from vvenv.estimation import OnlineEstimator

        obs, info = self.env.reset(seed=seed, options=options)
        self.estimator = OnlineEstimator(self.artifact, self.env.unwrapped.vehicle)  # the episode's vehicle
        return with_estimates(obs, *estimate(self.estimator, obs)), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return with_estimates(obs, *estimate(self.estimator, obs)), reward, terminated, truncated, info
