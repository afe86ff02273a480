"""The single-track Kalman filter as an online estimator (FilterEstimator, make_estimator("kf")): the same numbers
sample by sample (the envs) as in blocks (vvenv estimate), compiled as in numpy, in a Gym env that passes the env
checker and observes what the estimator declares."""

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from toolchain import CC

from train.real_logs import DEFAULT_REAL, _read_piece
from vvenv.estimation.backends import make_estimator, outputs_of
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.estimation.filter_estimator import FilterEstimator, filter_log

CAR = json.loads((DEFAULT_REAL / "ferrari_250lm.json").read_text())


def _lap(n=3000):
    c = _read_piece(DEFAULT_REAL / "ferrari_250lm__lap_00.csv.gz")
    return np.stack([c[s] for s in INPUT_SIGNALS], axis=1)[:n], c


def test_step_by_step_equals_the_blocks_and_numpy_equals_c():
    """30 s of the real race lap with a wheel drop-out: ``step`` per sample gives the bits of ``run_all`` on the
    whole block (the same gate, guard and filter; the compiled filter per sample or per block: the same C
    loop), and the numpy filter (SingleTrackKF, the reference) equals the C within 1e-9 m/s (measured ~1e-12)."""
    u, _ = _lap()
    u[1500:1700, 4:8] = 0.0
    block, fault = FilterEstimator(CAR).run_all(u)
    stepper = FilterEstimator(CAR)
    steps = np.array([(*stepper.step(*row[:4], row[4:]), stepper.sigma[1]) for row in u])
    assert np.array_equal(steps, block)
    assert stepper.status["channels"]["faults"]["wheel dropout"] == np.count_nonzero(fault == 2) > 0
    numpy_block, numpy_fault = FilterEstimator(CAR, backend="numpy").run_all(u)
    if CC is None:
        pytest.skip("no C compiler: the numpy filter ran")
    np.testing.assert_allclose(numpy_block, block, rtol=0, atol=1e-9)
    assert np.array_equal(numpy_fault, fault)


def test_the_filter_estimator_beats_the_trivial_estimates_on_the_real_lap():
    """The whole real lap from a cold start (no stiffness given: the per-load prior): vy RMSE below vy = 0's and
    below l_r r's (a zero or kinematic predictor fails this), vx the wheels' mean (its RMSE under 0.1 m/s)."""
    u, c = _lap(n=None)
    out = filter_log(CAR, {s: u[:, i] for i, s in enumerate(INPUT_SIGNALS)})
    rmse = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    vy_error = rmse(out["vy"] - c["vy"])
    assert vy_error < rmse(c["vy"]) and vy_error < rmse(CAR["lr"] * c["yaw_rate"] - c["vy"])
    assert rmse(out["vx"] - c["vx"]) < 0.1


@pytest.mark.parametrize("model", ["default", "fnn", "ensemble", "physics", "kf", "rear_axle"])
def test_the_env_observes_what_the_estimator_declares(model):
    """gym.make(id, estimator=model): the observation adds vx_hat, vy_hat and exactly the outputs the estimator
    declares (outputs_of: the filter's vy_std alone, the ensemble's two stds, the physics model's stiffness)."""
    env = gym.make("vvenv/StepSteer-v0", vehicle="e_class_sedan", estimator=model)
    try:
        obs, _ = env.reset(seed=0)
        declared = outputs_of(model)
        stiffness = {"axle_stiffness", "axle_stiffness_std"} if declared.stiffness else set()
        expected = {"vx_hat", "vy_hat"} | {c for c in declared.columns if c in ("vx_std", "vy_std")}
        added = set(obs) - set(env.unwrapped.observation_space.spaces)
        assert added == expected | stiffness
        assert env.get_wrapper_attr("estimator").outputs == declared
    finally:
        env.close()


@pytest.mark.parametrize("model", ["kf", "rear_axle"])
def test_an_env_runs_the_filter_and_passes_the_env_checker(model):
    """gym.make(id, estimator=model) passes the Gymnasium env checker for both filters; on the lane change its
    vy_hat is the filter run afterwards on the observed inputs (float32 of it: the observation's precision), and
    vy_std is its own."""
    env = gym.make("vvenv/DoubleLaneChange-v0", vehicle="e_class_sedan", estimator=model)
    try:
        check_env(env.unwrapped)
        check_env(env, skip_render_check=True)
        obs, info = env.reset(seed=0)
        driver = env.unwrapped.make_driver(lambda o, i: (i["vx"], i["vy"]))
        driver.reset(obs, info)
        rows, seen = [], []
        for _ in range(500):
            rows.append(np.array([obs["acceleration"][0], obs["acceleration"][1], obs["angular_rate"][2],
                                  obs["steering_wheel_angle"][0], *obs["wheel_speed"]], dtype=np.float64))  # fmt: skip
            obs, _r, terminated, truncated, info = env.step(driver(obs, info, env.unwrapped.sample_dt))
            seen.append((obs["vy_hat"][0], obs["vy_std"][0]))
            if terminated or truncated:
                break
        car = env.unwrapped.vehicle
    finally:
        env.close()
    # the wrapper estimated each observation as it came: the first one at the reset, then one per step
    rows.append(np.array([obs["acceleration"][0], obs["acceleration"][1], obs["angular_rate"][2],
                          obs["steering_wheel_angle"][0], *obs["wheel_speed"]], dtype=np.float64))  # fmt: skip
    replay, _ = make_estimator(model, car).run_all(np.array(rows))
    np.testing.assert_array_equal(np.array(seen, np.float32), replay[1:, 1:3].astype(np.float32))
