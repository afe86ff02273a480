"""The online-estimate wrapper with the shipped default estimator, driving a course closed loop."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import vvenv  # noqa: F401
from vvenv.envs.wrappers import VelocityEstimates, estimated_velocity
from vvenv.errors import InvalidParameterError
from vvenv.estimation import FNN_ESTIMATOR


def test_default_estimator_is_small_and_loads_with_numpy():
    from vvenv.estimation import EstimatorArtifact

    assert FNN_ESTIMATOR.stat().st_size < 1_000_000
    artifact = EstimatorArtifact.load(FNN_ESTIMATOR)
    # Trained on Table 2 (the paper's simulation fleet) and the random training fleet, none of the unseen cars.
    vehicles = set(artifact.info["training_vehicles"])
    assert {"c_class_sedan", "e_class_suv", "escalade"} <= vehicles
    assert {v for v in vehicles - {"c_class_sedan", "e_class_suv", "escalade"}} == {
        f"fleet0_{i:03d}" for i in range(20)
    }


def test_driver_on_estimates_completes_the_double_lane_change():
    """The scripted driver fed by vx_hat, vy_hat (not the truth) keeps within the cones at 60 km/h, and the
    estimates stay within 0.1 m/s RMSE of the truth over the run (the held-out NRMS of the model is
    0.7 % for vx, i.e. about 0.1 m/s at this speed), and vy_hat's RMSE is under half of what vy = 0 scores
    (rms of the true vy), so a zero or constant vy estimate fails this test."""
    env = VelocityEstimates(gym.make("vvenv/DoubleLaneChange-v0", vehicle="escalade", speed_kph=60))
    try:
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs) and "vx" not in obs  # truth stays in info
        driver = env.unwrapped.make_driver(estimated_velocity)
        driver.reset(obs, info)
        errors, vy_true = [], []
        while True:
            obs, _, terminated, truncated, info = env.step(driver(obs, info, 0.01))
            assert env.observation_space.contains(obs)
            errors.append((obs["vx_hat"][0] - info["vx"], obs["vy_hat"][0] - info["vy"]))
            vy_true.append(info["vy"])
            if terminated or truncated:
                break
    finally:
        env.close()
    assert terminated and not truncated and info["is_success"] and info["termination"] == "" and info["progress"] == 1.0
    rmse = np.sqrt(np.mean(np.square(errors), axis=0))
    zero_vy = float(np.sqrt(np.mean(np.square(vy_true))))  # the RMSE of vy_hat = 0
    assert rmse[0] < 0.1 and rmse[1] < 0.1
    assert rmse[1] < 0.5 * zero_vy, (rmse[1], zero_vy)


def test_unknown_estimator_file_is_a_clear_error():
    with pytest.raises(InvalidParameterError, match="does not exist"):
        VelocityEstimates(gym.make("vvenv/StepSteer-v0"), model="no/such/estimator.npz")


def test_make_with_estimator_equals_the_wrapper():
    """gym.make(id, estimator="default") gives the observation VelocityEstimates gives (same seed, same
    actions), and passes Gymnasium's env checker with warnings as errors."""
    import warnings

    from gymnasium.utils.env_checker import check_env

    made = gym.make("vvenv/StepSteer-v0", estimator="default")
    wrapped = VelocityEstimates(gym.make("vvenv/StepSteer-v0"))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(made.unwrapped)
        a, _ = made.reset(seed=3)
        b, _ = wrapped.reset(seed=3)
        for k in range(100):
            action = np.array([0.1 * np.sin(k / 10), 0.2], np.float32)
            a, *_ = made.step(action)
            b, *_ = wrapped.step(action)
            assert a["vx_hat"] == b["vx_hat"] and a["vy_hat"] == b["vy_hat"]
    finally:
        made.close()
        wrapped.close()
