"""The Gymnasium envs: env checker, registration, determinism, vector envs, the env card's contract (spaces,
action mapping, reward, episode end), rendering, bad input and the step steer driver.

References are laws and documented contracts (``vvenv.envs.base.VehicleEnv``'s docstring, the env cards),
round trips (a run against a second, independent run; vector envs against single envs) and exact equalities.
"""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers import TimeLimit

import vvenv  # noqa: F401  (registers the ids)
from vvenv.envs import IDS, MANEUVERS, MAX_EPISODE_STEPS
from vvenv.envs import make as make_maneuver
from vvenv.envs.base import SPIN_OUT_SIDESLIP, TERMINAL_PENALTY
from vvenv.envs.render import save_episode_png
from vvenv.errors import InvalidCommandError, InvalidParameterError, ResetNeededError, UnknownNameError
from vvenv.scenarios import campaigns
from vvenv.scenarios.courses import cone_distance
from vvenv.scenarios.episode import run_test
from vvenv.simulator.drive import full_throttle
from vvenv.simulator.sensors import SensorConfig
from vvenv.simulator.sim import SimConfig
from vvenv.simulator.surfaces import SURFACES
from vvenv.simulator.vehicles import CATALOG, SIMULATION_FLEET, get_vehicle

OBS_SHAPES = {  # the env card (VehicleEnv docstring)
    "acceleration": (3,),
    "angular_rate": (3,),
    "wheel_speed": (4,),
    "steering_wheel_angle": (1,),
    "drive_torque": (4,),
    "brake_torque": (4,),
    "position": (2,),
    "heading": (1,),
}
INFO_KEYS = {"vx", "vy", "yaw_rate", "truth", "progress", "termination"}
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# gymnasium.make's passive checker warns about the 0-width drive bounds of an RWD car's front wheels in
# action_mode="wheel_torques": the documented design (see test_env_checker_passes_in_wheel_torque_mode_...).
ZERO_WIDTH_BOUNDS = pytest.mark.filterwarnings("ignore:.*A Box action space maximum and minimum values are equal")


@pytest.fixture
def make_env():
    """``make_env(env_id, **kwargs)``: ``gym.make("vvenv/<env_id>")``; every env is closed at teardown."""
    made = []

    def make(env_id, **kwargs):
        env = gym.make(f"vvenv/{env_id}", **kwargs)
        made.append(env)
        return env

    yield make
    for env in made:
        env.close()


def open_loop_actions(n: int = 300) -> np.ndarray:
    """Cosine steer at 1 Hz (bounded lateral drift: it stays inside the DLC's first lane), throttle then brake:
    a fixed normalised action sequence (no feedback)."""
    t = np.arange(n) / 100.0
    steer = 0.03 * np.cos(2 * np.pi * 1.0 * t)
    longitudinal = np.where(np.arange(n) < n // 2, 0.2, -0.1)
    return np.stack([steer, longitudinal], axis=1).astype(np.float32)


def rollout(env, seed: int, actions) -> list[tuple]:
    """(obs, reward, terminated, truncated, info) of the reset (reward 0) and of every step until the end."""
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, False, False, info)]
    for action in actions:
        out.append(env.step(action))
        if out[-1][2] or out[-1][3]:
            break
    return out


def drive_constant(env, action, seed: int = 0, max_steps: int = 3000):
    """Step a constant action until the episode ends; returns (steps, last step's tuple)."""
    env.reset(seed=seed)
    action = np.asarray(action, np.float32)
    for k in range(1, max_steps + 1):
        step = env.step(action)
        if step[2] or step[3]:
            return k, step
    return max_steps, step


# ---------------------------------------------------------------------------------------------- 1. env checker
@pytest.mark.parametrize("env_id", IDS)
def test_env_checker_passes_without_warnings(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(f"vvenv/{env_id}")
        try:
            check_env(env.unwrapped)
        finally:
            env.close()


def test_env_checker_passes_with_rgb_array_rendering():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make("vvenv/DoubleLaneChange-v0", render_mode="rgb_array")
        try:
            check_env(env.unwrapped)  # includes gymnasium's render checks
        finally:
            env.close()


def test_env_checker_passes_in_wheel_torque_mode_except_for_its_documented_bounds():
    """Physical-unit bounds and 0-width drive bounds of non-driven wheels are the documented design; gymnasium
    warns about exactly those two properties, and nothing else is allowed."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*A Box action space maximum and minimum values are equal")
        warnings.filterwarnings("ignore", message=".*we recommend using a symmetric and normalized space")
        env = gym.make("vvenv/DoubleLaneChange-v0", action_mode="wheel_torques", steer_input="steering_wheel")
        try:
            check_env(env.unwrapped)
        finally:
            env.close()


# ---------------------------------------------------------------------------------------------- 2. registration
def test_make_in_a_fresh_interpreter_without_importing_vvenv_first():
    code = (
        "import sys\n"
        "import gymnasium as gym\n"
        "assert 'vvenv' not in sys.modules\n"
        "env = gym.make('vvenv:vvenv/DoubleLaneChange-v0')\n"
        "obs, info = env.reset(seed=0)\n"
        "assert env.observation_space.contains(obs)\n"
        "print(env.spec.id, env.spec.max_episode_steps, type(env.unwrapped).__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1].split() == [
        "vvenv/DoubleLaneChange-v0",
        str(MAX_EPISODE_STEPS),
        "DoubleLaneChangeEnv",
    ]


def test_ids_are_versioned_and_carry_a_time_limit(make_env):
    assert set(MANEUVERS.values()) == set(IDS)
    for env_id in IDS:
        spec = gym.spec(f"vvenv/{env_id}")
        assert env_id.endswith("-v0")
        assert (spec.namespace, spec.name, spec.version) == ("vvenv", env_id.removesuffix("-v0"), 0)
        assert spec.max_episode_steps == MAX_EPISODE_STEPS
    env = make_env("DoubleLaneChange-v0")
    wrappers = []
    while env is not env.unwrapped:
        wrappers.append(env)
        env = env.env
    limits = [w for w in wrappers if isinstance(w, TimeLimit)]
    assert len(limits) == 1 and limits[0].spec.max_episode_steps == MAX_EPISODE_STEPS


def test_time_limit_truncates_at_max_episode_steps(make_env):
    env = make_env("DoubleLaneChange-v0", max_episode_steps=5)
    steps = rollout(env, 0, open_loop_actions(20))
    assert len(steps) == 1 + 5
    assert [s[3] for s in steps[1:]] == [False] * 4 + [True]
    assert not any(s[2] for s in steps)
    assert steps[-1][4]["progress"] < 1.0 and steps[-1][4]["termination"] == ""


# ---------------------------------------------------------------------------------------------- 3. determinism
@pytest.mark.parametrize("env_id", ["DoubleLaneChange-v0", "StepSteer-v0", "LoopRoad-v0"])
def test_same_seed_same_actions_give_identical_episodes(make_env, env_id):
    actions = open_loop_actions(300)
    a = rollout(make_env(env_id), 42, actions)
    b = rollout(make_env(env_id), 42, actions)
    assert len(a) == len(b) == 301  # the whole sequence ran (no early end), so all of it is compared
    for (oa, ra, ta, tra, ia), (ob, rb, tb, trb, ib) in zip(a, b, strict=True):
        assert oa.keys() == ob.keys()
        assert all(np.array_equal(oa[k], ob[k]) for k in oa)
        assert (ra, ta, tra) == (rb, tb, trb)
        assert ia["truth"] == ib["truth"]
    # A non-trivial run: the car moved and turned (else equality would prove little).
    yaw_rates = [s[4]["yaw_rate"] for s in a]
    assert np.ptp(yaw_rates) > 0.02 and a[-1][4]["time"] == pytest.approx(3.0)


@pytest.mark.parametrize("env_id", ["DoubleLaneChange-v0", "StepSteer-v0", "LoopRoad-v0"])
def test_other_seed_changes_sensor_noise_only(make_env, env_id):
    """With identical wheels (the rolling-radius offsets are the seed's one physical draw) another seed
    changes the sensor noise and nothing else."""
    actions = open_loop_actions(300)
    same_wheels = SimConfig(tire_radius_spread=0.0)
    a = rollout(make_env(env_id, sim_config=same_wheels), 1, actions)
    b = rollout(make_env(env_id, sim_config=same_wheels), 2, actions)
    assert len(a) == len(b) == 301
    assert [s[4]["truth"] for s in a] == [s[4]["truth"] for s in b]  # open loop: noise never reaches physics
    assert [s[1:4] for s in a] == [s[1:4] for s in b]  # reward and end flags depend on truth and action only
    for key in ("acceleration", "angular_rate", "wheel_speed", "position"):
        assert not np.array_equal(np.stack([s[0][key] for s in a]), np.stack([s[0][key] for s in b])), key


# ---------------------------------------------------------------------------------------------- 4. vector envs
def _sync_vector(n):
    return gym.vector.SyncVectorEnv([lambda: gym.make("vvenv/StepSteer-v0") for _ in range(n)])


def _async_vector(n, **kwargs):
    return gym.make_vec("vvenv/StepSteer-v0", num_envs=n, vectorization_mode="async", **kwargs)


def _farm_vector(n, **kwargs):
    """The default of ``gym.make_vec``: vvenv's ``FarmVectorEnv``, 2 shares of the envs (the caller steps the
    first, a worker process the other)."""
    return gym.make_vec("vvenv/StepSteer-v0", num_envs=n, workers=2, **kwargs)


def _farm_one_process(n, **kwargs):
    """Every env in one worker process: the farm's loop over several envs per message."""
    return gym.make_vec("vvenv/StepSteer-v0", num_envs=n, workers=1, caller_steps=False, **kwargs)


def _farm_blocking(n, **kwargs):
    """A farm whose processes block on their pipes at once (``spin_s=0``) instead of polling first."""
    return _farm_vector(n, spin_s=0.0, **kwargs)


VECTOR_FACTORIES = {
    "sync": _sync_vector,
    "async": _async_vector,
    "farm": _farm_vector,
    "farm_1": _farm_one_process,
    "farm_blocking": _farm_blocking,
}


@pytest.mark.parametrize("factory", VECTOR_FACTORIES.values(), ids=VECTOR_FACTORIES.keys())
def test_vector_env_equals_single_envs_with_the_same_seeds(make_env, factory):
    seeds, n_steps = [11, 12], 50
    actions = np.stack([open_loop_actions(n_steps), -open_loop_actions(n_steps)], axis=1)  # (steps, env, 2)
    singles = [make_env("StepSteer-v0") for _ in seeds]
    envs = factory(len(seeds))
    try:
        obs, info = envs.reset(seed=seeds)
        single = [env.reset(seed=s) for env, s in zip(singles, seeds, strict=True)]
        for k in range(n_steps + 1):
            for i, (o, inf) in enumerate(single):
                for key in OBS_SHAPES:
                    assert np.array_equal(obs[key][i], o[key]), (k, i, key)
                assert info["vx"][i] == inf["vx"]
            if k == n_steps:
                break
            obs, reward, terminated, truncated, info = envs.step(actions[k])
            steps = [env.step(actions[k, i]) for i, env in enumerate(singles)]
            single = [(s[0], s[4]) for s in steps]
            assert reward.tolist() == [s[1] for s in steps]
            assert not terminated.any() and not truncated.any()
    finally:
        envs.close()
    assert not np.array_equal(obs["angular_rate"][0], obs["angular_rate"][1])  # the two envs differ


@pytest.mark.parametrize("factory", [_async_vector, _farm_vector, _farm_one_process], ids=["async", "farm", "farm_1"])
def test_async_vector_env_episodes_equal_single_env_episodes_across_autoreset(make_env, factory):
    """``gym.make_vec(id, num_envs=2, ...)`` (Gymnasium's AsyncVectorEnv, vvenv's farm) over episodes cut at 20
    steps: each env's episodes are a single env's (same seeds, same observations bit for bit), the truncation is
    reported on the 20th step and the next step is Gymnasium's next-step autoreset (the reset observation,
    reward 0), whose unseeded reset continues the env's generator as a single env's ``reset()`` does."""
    seeds, n_steps, limit = [31, 32], 45, 20
    actions = np.stack([open_loop_actions(n_steps), -open_loop_actions(n_steps)], axis=1)
    singles = [make_env("StepSteer-v0", max_episode_steps=limit) for _ in seeds]
    envs = factory(2, max_episode_steps=limit)
    try:
        obs, _ = envs.reset(seed=seeds)
        single = [env.reset(seed=s)[0] for env, s in zip(singles, seeds, strict=True)]
        done = [False, False]
        for k in range(n_steps):
            for i, o in enumerate(single):
                for key in OBS_SHAPES:
                    assert np.array_equal(obs[key][i], o[key]), (k, i, key)
            obs, reward, terminated, truncated, _ = envs.step(actions[k])
            for i, env in enumerate(singles):
                if done[i]:  # next-step autoreset: the action is ignored
                    single[i], expected = env.reset()[0], (0.0, False, False)
                else:
                    o, r, te, tr, _ = env.step(actions[k, i])
                    single[i], expected = o, (r, te, tr)
                assert (reward[i], terminated[i], truncated[i]) == expected, (k, i)
                done[i] = expected[1] or expected[2]
            assert truncated.tolist() == [(k + 1) % (limit + 1) == limit] * 2, k  # steps 20 and 41
    finally:
        envs.close()


def _equal_infos(a: dict, b: dict) -> bool:
    """Gymnasium vector infos equal key for key (arrays element-wise, object arrays by ==)."""
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_farm_infos_are_gymnasium_vector_infos():
    """Against Gymnasium's own ``AsyncVectorEnv`` on the same seeds and actions, episodes cut at 10 steps: with
    ``full_info=True`` the farm's infos are equal on every step (every key, every mask); by default the numeric
    scalars are equal on every step and the other values (``termination``, ``truth``, ``maneuver``) are there,
    equal, exactly for the envs whose episode ended or restarted on that step (their mask)."""
    seeds, n_steps, limit = [5, 6, 7], 25, 10
    actions = np.stack([open_loop_actions(n_steps)] * 3, axis=1) * np.array([1.0, -1.0, 0.5])[None, :, None]
    reference = _async_vector(3, max_episode_steps=limit)
    full = _farm_vector(3, max_episode_steps=limit, full_info=True)
    lean = _farm_one_process(3, max_episode_steps=limit)
    try:
        infos = [envs.reset(seed=seeds)[1] for envs in (reference, full, lean)]
        assert _equal_infos(infos[0], infos[1]) and _equal_infos(infos[0], infos[2])  # resets: every value
        restarted = np.zeros(3, bool)
        for k in range(n_steps):
            out = [envs.step(actions[k]) for envs in (reference, full, lean)]
            (_, r, te, tr, ref), (_, r_full, *_, info_full), (_, r_lean, *_, info_lean) = out
            assert np.array_equal(r, r_full) and np.array_equal(r, r_lean)
            assert _equal_infos(ref, info_full), k
            ends = te | tr | restarted
            for key in ref:
                if key.startswith("_"):
                    continue
                if np.issubdtype(ref[key].dtype, np.number) or ref[key].dtype == bool:
                    assert np.array_equal(info_lean[key], ref[key]) and info_lean[f"_{key}"].all(), (k, key)
                else:
                    assert info_lean.get(f"_{key}", np.zeros(3, bool)).tolist() == ends.tolist(), (k, key)
                    for i in np.flatnonzero(ends):
                        assert info_lean[key][i] == ref[key][i], (k, key, i)
            restarted = te | tr
        assert restarted.sum() == 0 and k == n_steps - 1  # steps 10 and 21 ended episodes, 11 and 22 restarted
    finally:
        for envs in (reference, full, lean):
            envs.close()


def test_farm_refuses_bad_actions_and_loses_nothing(make_env):
    """A NaN or misshapen action is an ``InvalidCommandError`` before any env steps: the next valid step gives a
    single env's observation, as if the bad call never happened."""
    envs = _farm_vector(2)
    single = make_env("StepSteer-v0")
    try:
        envs.reset(seed=[3, 4])
        single.reset(seed=3)
        good = np.array([[0.1, 0.2], [0.0, 0.0]], np.float32)
        with pytest.raises(InvalidCommandError, match=r"envs \[1\]"):
            envs.step(np.array([[0.1, 0.2], [np.nan, 0.0]]))
        with pytest.raises(InvalidCommandError, match="shape"):
            envs.step(good[0])
        obs = envs.step(good)[0]
        expected = single.step(good[0])[0]
        assert all(np.array_equal(obs[key][0], expected[key]) for key in OBS_SHAPES)
    finally:
        envs.close()


def test_farm_errors_are_typed_and_name_the_env():
    """An unknown vehicle fails in the parent before a worker starts (``UnknownNameError`` listing the valid
    ones); an error raised inside a worker (a bad reset option) reaches the caller as its own type, naming the
    env, and a reset afterwards works; a killed worker is a ``VectorEnvWorkerError`` naming the envs it ran, and so
    is every later step, reset and get_attr; close() still works."""
    from vvenv.envs.vector import VectorEnvWorkerError

    with pytest.raises(UnknownNameError, match="valid vehicles"):
        gym.make_vec("vvenv/StepSteer-v0", num_envs=2, vehicle="batmobile")
    envs = _farm_vector(2)
    try:
        with pytest.raises(InvalidParameterError, match="unknown reset options") as err:
            envs.reset(seed=0, options={"colour": "red"})
        assert any("env 0" in note for note in err.value.__notes__)
        with pytest.raises(ResetNeededError):
            envs.step(np.zeros((2, 2), np.float32))
        obs, _ = envs.reset(seed=0)
        assert obs["wheel_speed"].shape == (2, 4)
        envs.unwrapped._processes[0].kill()
        with pytest.raises(VectorEnvWorkerError, match=r"worker process 0 .*envs 1\.\.1"):
            envs.step(np.zeros((2, 2), np.float32))
        # every later call too (before, a raw BrokenPipeError), and close() still works
        for call in (lambda: envs.step(np.zeros((2, 2), np.float32)), lambda: envs.reset(seed=0),
                     lambda: envs.unwrapped.get_attr("vehicle")):  # fmt: skip
            with pytest.raises(VectorEnvWorkerError, match="died"):
                call()
    finally:
        envs.close()


def test_farm_polls_only_when_its_processes_fit_the_cores():
    """``spin_s`` defaults to ``SPIN_S`` when the busy processes fit the usable cores (the shares, and the caller
    too when it only waits, ``caller_steps=False``) and to 0 when they do not (polling would take a core another
    process needs); a value outside [0, 1] s is refused before any process starts."""
    import os

    from vvenv.envs.vector import SPIN_S

    cores = len(os.sched_getaffinity(0))
    fits = gym.make_vec("vvenv/StepSteer-v0", num_envs=1, workers=1)
    more = gym.make_vec("vvenv/StepSteer-v0", num_envs=cores + 1, workers=cores + 1, caller_steps=False)
    waiting = gym.make_vec("vvenv/StepSteer-v0", num_envs=cores, workers=cores, caller_steps=False)
    try:
        assert fits.unwrapped.spin_s == SPIN_S and more.unwrapped.spin_s == 0.0
        assert waiting.unwrapped.spin_s == 0.0  # cores workers and a polling caller: one process too many
    finally:
        fits.close()
        more.close()
        waiting.close()
    for bad in (-1e-3, 2.0, "fast", True):
        with pytest.raises(InvalidParameterError, match="spin_s"):
            gym.make_vec("vvenv/StepSteer-v0", num_envs=2, spin_s=bad)


def test_farm_reaches_every_env_in_env_order(make_env):
    """``get_attr`` / ``call`` / ``render`` of a farm of 3 envs on 2 shares give each env's own value in env order:
    the sample period of each env (10 ms at 100 Hz), and the third env's top-down frame (``render``, and
    ``call("render")``) equal to a single env's frame after the same seeded reset and 5 steps."""
    envs = _farm_vector(3, render_mode="rgb_array")
    single = make_env("StepSteer-v0", render_mode="rgb_array")
    try:
        envs.reset(seed=[1, 2, 3])
        single.reset(seed=3)
        for _ in range(5):
            envs.step(np.zeros((3, 2), np.float32))
            single.step(np.zeros(2, np.float32))
        assert envs.get_attr("sample_dt") == (0.01, 0.01, 0.01)
        assert envs.call("render")[2].shape == single.render().shape
        frames = envs.render()
        assert len(frames) == 3 and np.array_equal(frames[2], single.render())
    finally:
        envs.close()


# ---------------------------------------------------------------------------------------------- 5. spaces, contract
@pytest.mark.parametrize("env_id", IDS)
def test_observation_and_info_follow_the_env_card(make_env, env_id):
    env = make_env(env_id)
    assert env.observation_space.keys() == OBS_SHAPES.keys()
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    for obs, *_, info in rollout(env, 0, open_loop_actions(3)):
        assert obs.keys() == OBS_SHAPES.keys()  # exactly the sensors: no ground truth in the observation
        assert {k: v.shape for k, v in obs.items()} == OBS_SHAPES
        assert all(v.dtype == np.float32 for v in obs.values())
        assert env.observation_space.contains(obs)
        assert INFO_KEYS <= info.keys()
        truth = info["truth"]
        assert (info["vx"], info["vy"], info["yaw_rate"]) == (truth.vx, truth.vy, truth.yaw_rate)
        assert 0.0 <= info["progress"] <= 1.0 and info["termination"] == ""


def test_ideal_sensors_observe_the_truth_exactly(make_env):
    env = make_env("StepSteer-v0", sensors=SensorConfig.ideal())
    for obs, *_, info in rollout(env, 0, open_loop_actions(100))[1::20]:
        t = info["truth"]
        assert np.array_equal(obs["angular_rate"], np.array(t.angular_velocity, np.float32))
        assert np.array_equal(obs["wheel_speed"], np.array(t.wheel_speed, np.float32))
        assert np.array_equal(obs["position"], np.array(t.position[:2], np.float32))
        assert obs["heading"][0] == np.float32(t.yaw)


@ZERO_WIDTH_BOUNDS
def test_wheel_torque_action_space_bounds_are_the_vehicle_limits(make_env):
    v = get_vehicle("e_class_sedan")  # RWD
    assert v.drive_shares()[:2] == (0.0, 0.0) and min(v.drive_shares()[2:]) > 0
    t, b, d = v.max_drive_torque, v.max_brake_torque, v.max_road_wheel_angle
    road = make_env("DoubleLaneChange-v0", vehicle="e_class_sedan", action_mode="wheel_torques").unwrapped
    assert road.action_space.shape == (9,)
    assert np.array_equal(road.action_space.low, np.array([-d, 0, 0, -t, -t, 0, 0, 0, 0], np.float32))
    assert np.array_equal(road.action_space.high, np.array([d, 0, 0, t, t, b, b, b, b], np.float32))
    wheel = make_env(
        "DoubleLaneChange-v0", vehicle="e_class_sedan", action_mode="wheel_torques", steer_input="steering_wheel"
    ).unwrapped
    assert wheel.action_space.high[0] == np.float32(d * v.steering_ratio) == -wheel.action_space.low[0]
    assert np.array_equal(wheel.action_space.high[1:], road.action_space.high[1:])
    awd = make_env("DoubleLaneChange-v0", vehicle="e_class_suv", action_mode="wheel_torques").unwrapped
    assert np.array_equal(awd.action_space.high[1:5], np.full(4, get_vehicle("e_class_suv").max_drive_torque, "f4"))
    # The command: steering-wheel angle / ratio, torques passed through, out-of-bounds values clipped.
    angle = 0.5 * d * v.steering_ratio
    command = wheel.command(np.array([angle, 300.0, 300.0, 400.0, 2 * t, 0, 0, 100.0, 100.0]))
    assert command.steer == angle / v.steering_ratio
    assert command.drive_torque == (0.0, 0.0, 400.0, float(np.float32(t)))
    assert command.brake_torque == (0.0, 0.0, 100.0, 100.0)
    assert road.command(np.array([0.2, 0, 0, 0, 0, 0, 0, 0, 0])).steer == 0.2


@pytest.mark.parametrize("vehicle", ["e_class_sedan", "e_class_suv", "midsize_sedan"])  # RWD, AWD, FWD
def test_normalized_action_maps_to_full_throttle_and_full_brake(make_env, vehicle):
    env = make_env("DoubleLaneChange-v0", vehicle=vehicle).unwrapped
    env.reset(seed=0)
    v = env.vehicle
    throttle = env.command([0.0, 1.0])
    assert throttle.drive_torque == full_throttle(env._sim) and throttle.brake_torque == (0.0,) * 4
    assert throttle.steer == 0.0
    assert env.command([0.0, 0.5]).drive_torque == tuple(0.5 * x for x in full_throttle(env._sim))
    brake = env.command([0.0, -1.0])
    assert brake.drive_torque == (0.0,) * 4
    fl, fr, rl, rr = brake.brake_torque
    assert fl == fr and rl == rr
    assert fl / (fl + rl) == pytest.approx(v.brake_front_share, rel=1e-12)
    assert max(fl, rl) == pytest.approx(v.max_brake_torque, rel=1e-12)  # full brake on the more loaded axle
    assert env.command([0.5, 0.0]).steer == 0.5 * v.max_road_wheel_angle
    assert env.command([3.0, -7.0]) == env.command([1.0, -1.0])  # out of bounds: clipped


def _clipped_pair(make_env, env_id, action, clipped, **kwargs):
    """The first step of two same-seed envs, one given ``action``, the other its clipped value."""
    steps = []
    for a in (action, clipped):
        env = make_env(env_id, **kwargs)
        env.reset(seed=5)
        steps.append(env.step(np.asarray(a, np.float32)))
    return steps


OUT_OF_BOUNDS = (  # (env kwargs, action, its clipped value)
    ("kwargs", "action", "clipped"),
    [
        pytest.param({}, [0.0, 5.0], [0.0, 1.0], id="normalized"),
        pytest.param(
            {"action_mode": "wheel_torques"}, [0, 100, 100, 0, 0, 0, 0, 0, 0], [0] * 9, id="rwd_front_drive_torque"
        ),
    ],
)


@ZERO_WIDTH_BOUNDS
@pytest.mark.parametrize(*OUT_OF_BOUNDS)
def test_out_of_bounds_actions_drive_the_car_like_their_clipped_value(make_env, kwargs, action, clipped):
    (oa, *_, ia), (ob, *_, ib) = _clipped_pair(make_env, "StepSteer-v0", action, clipped, **kwargs)
    assert all(np.array_equal(oa[k], ob[k]) for k in OBS_SHAPES) and ia["truth"] == ib["truth"]


@ZERO_WIDTH_BOUNDS
@pytest.mark.parametrize(*OUT_OF_BOUNDS)
def test_out_of_bounds_actions_are_rewarded_like_their_clipped_value(make_env, kwargs, action, clipped):
    (_, ra, *_), (_, rb, *_) = _clipped_pair(make_env, "StepSteer-v0", action, clipped, **kwargs)
    assert ra == rb


# ---------------------------------------------------------------------------------------------- 6. episode end
def test_scripted_double_lane_change_completes_with_reward_law():
    spec = campaigns.TestSpec("t/dlc", "dlc", "vvenv/DoubleLaneChange-v0", "e_class_sedan", "dry", 0.0, 60.0, seed=3)
    steps = []
    result = run_test(spec, on_step=lambda *step: steps.append(step))
    assert result.completed and result.termination == ""
    *_, (obs, action, reward, terminated, truncated, info) = steps
    assert terminated and not truncated and info["is_success"] and info["progress"] == 1.0 and info["termination"] == ""
    assert not any(s[3] or s[4] for s in steps[:-1])
    rewards = np.array([s[2] for s in steps])
    assert rewards.max() <= 1.0 and rewards.mean() > 0.9  # documented maximum; a good driver is near it
    # The reward law of the env card, recomputed from info and the actions.
    previous = np.zeros(2)
    for _obs, action, reward, _te, _tr, info in steps:
        v_ref = info["target_speed"]
        speed = math.hypot(info["vx"], info["vy"])
        a = np.asarray(action, np.float64)
        law = (
            1.0
            - 0.5 * info["lateral_error"] ** 2
            - 0.5 * ((speed - v_ref) / max(v_ref, 5.0)) ** 2
            - 0.1 * float(np.sum((a - previous) ** 2))
        )
        assert reward == pytest.approx(law, rel=1e-5, abs=1e-6)
        previous = a


def test_straight_through_the_double_lane_change_leaves_the_cones(make_env):
    env = make_env("DoubleLaneChange-v0", speed_kph=100.0)
    _, (_obs, reward, terminated, truncated, info) = drive_constant(env, [0.0, 0.0])
    assert terminated and not truncated
    assert info["termination"] == "cones" and reward == TERMINAL_PENALTY


def test_touching_a_cone_terminates_with_cones(make_env):
    env = make_env("DoubleLaneChange-v0", speed_kph=100.0)
    _, (_obs, reward, terminated, truncated, info) = drive_constant(env, [0.01, 0.0])  # drifts into lane 1's left
    assert terminated and not truncated
    assert info["termination"] == "cones" and reward == TERMINAL_PENALTY and info["cone_hits"] >= 1
    u, t = env.unwrapped, info["truth"]
    clearance = cone_distance(u.course.cones, t.position[0], t.position[1], t.yaw, *_half_body(u.vehicle))
    assert clearance.min() < 0.0  # the criterion: a cone inside the body footprint


def _half_body(v):
    return 0.5 * v.body_length, 0.5 * v.body_width


def test_cone_contact_equals_the_footprint_distance_to_every_cone(make_env):
    """Reference: ``cone_distance`` to all the course's cones (< 0: touched) for 3000 poses around the cones of
    the double lane change; the env's step test (cones near the CG by x, then inside the body's rectangle, then
    ``cone_distance``) must decide the same for each, gates aside."""
    import types

    env = make_env("DoubleLaneChange-v0", speed_kph=60.0)
    env.reset(seed=0)
    u = env.unwrapped
    cones, rng = u.course.cones, np.random.default_rng(7)
    hits = 0
    for _ in range(3000):
        cx, cy = cones[rng.integers(len(cones))]
        x, y, yaw = cx + rng.uniform(-3.0, 3.0), cy + rng.uniform(-1.5, 1.5), rng.uniform(-0.6, 0.6)
        touched = bool((cone_distance(cones, x, y, yaw, *_half_body(u.vehicle)) < 0.0).any())
        in_gates = all(not g.x0 <= x <= g.x1 or g.y_right <= y <= g.y_left for g in u.course.gates)
        if in_gates:
            assert u._outside_cones(types.SimpleNamespace(position=(x, y, 0.0), yaw=yaw)) == touched
            hits += touched
    assert 100 < hits  # both outcomes were tested


def test_hard_steer_with_throttle_on_ice_spins_out(make_env):
    env = make_env("StepSteer-v0", surface="ice", speed_kph=100.0)
    steps, (_obs, reward, terminated, truncated, info) = drive_constant(env, [1.0, 1.0])
    assert terminated and not truncated and info["termination"] == "spin_out" and reward == TERMINAL_PENALTY
    t = info["truth"]
    assert abs(t.sideslip) > SPIN_OUT_SIDESLIP and math.hypot(t.vx, t.vy) > 3.0  # the documented criterion
    assert info["progress"] < 1.0


def test_hard_steer_on_an_icy_road_leaves_the_road(make_env):
    env = make_env("LoopRoad-v0", surface="ice", speed_kph=100.0)
    _, (_obs, reward, terminated, truncated, info) = drive_constant(env, [1.0, 0.0])
    assert terminated and not truncated and info["termination"] == "off_road" and reward == TERMINAL_PENALTY
    assert abs(info["lateral_error"]) > env.unwrapped.course.half_width


def test_render_rgb_array_follows_the_car(make_env):
    env = make_env("DoubleLaneChange-v0", render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    first = env.render()
    assert first.shape == (400, 640, 3) and first.dtype == np.uint8  # (H, W, 3) of the default 640 x 400 view
    driver = env.unwrapped.make_driver()
    driver.reset(obs, info)
    for _ in range(100):
        obs, *_, info = env.step(driver(obs, info, 0.01))
    later = env.render()
    assert later.shape == first.shape and later.dtype == np.uint8
    assert not np.array_equal(first, later)
    plain = make_env("DoubleLaneChange-v0")  # render_mode None
    plain.reset(seed=0)
    assert plain.render() is None


def test_save_episode_png_writes_a_valid_png(make_env, tmp_path):
    from PIL import Image

    env = make_env("DoubleLaneChange-v0")
    rollout(env, 0, open_loop_actions(50))
    u = env.unwrapped
    target = tmp_path / "episode.png"
    save_episode_png(target, u.course, u.vehicle, u.trace, title="dlc", yaws=np.zeros(len(u.trace)))
    assert target.read_bytes()[:8] == PNG_SIGNATURE
    with Image.open(target) as image:
        assert image.format == "PNG" and image.size == (1100, 495)  # figsize (10, 4.5) at 110 dpi


# ---------------------------------------------------------------------------------------------- 7. bad input
def test_unknown_maneuver_lists_the_valid_names():
    with pytest.raises(UnknownNameError) as error:
        make_maneuver("moose")
    assert all(name in str(error.value) for name in [*MANEUVERS, *IDS])
    env = make_maneuver("double_lane_change")
    try:
        assert env.spec.id == "vvenv/DoubleLaneChange-v0"
    finally:
        env.close()


@pytest.mark.parametrize(("kwarg", "valid"), [("vehicle", list(CATALOG)), ("surface", list(SURFACES))])
def test_unknown_vehicle_or_surface_lists_the_valid_names(kwarg, valid):
    with pytest.raises(UnknownNameError) as error:
        gym.make("vvenv/StepSteer-v0", **{kwarg: "moose"})
    assert "moose" in str(error.value) and all(name in str(error.value) for name in valid)


def test_speed_outside_the_range_names_the_range(make_env):
    with pytest.raises(InvalidParameterError, match=r"\[5, 160\]"):
        gym.make("vvenv/DoubleLaneChange-v0", speed_kph=200.0)
    with pytest.raises(InvalidParameterError, match=r"\[0, 10\]"):
        gym.make("vvenv/ParkingSteer-v0", speed_kph=30.0)
    env = make_env("DoubleLaneChange-v0")
    with pytest.raises(InvalidParameterError, match=r"\[5, 160\]"):
        env.reset(options={"speed_kph": 4.0})


@pytest.mark.parametrize("env_id", ["Slalom-v0", "Roundabout-v0"])
def test_grade_without_grade_support_raises(make_env, env_id):
    with pytest.raises(InvalidParameterError, match="grade"):
        gym.make(f"vvenv/{env_id}", grade=5.0)
    env = make_env(env_id)
    with pytest.raises(InvalidParameterError, match="grade"):
        env.reset(options={"grade": 5.0})


@ZERO_WIDTH_BOUNDS
def test_malformed_actions_raise(make_env):
    env = make_env("StepSteer-v0")
    env.reset(seed=0)
    for action in ([0.0, 0.0, 0.0], [[0.0, 0.0]], [math.nan, 0.0], [0.0, math.inf]):
        with pytest.raises(InvalidCommandError):
            env.step(np.array(action, np.float32))
    torques = make_env("StepSteer-v0", action_mode="wheel_torques")
    torques.reset(seed=0)
    with pytest.raises(InvalidCommandError, match=r"\(9,\)"):
        torques.step(np.zeros(2, np.float32))


def test_unknown_reset_option_raises(make_env):
    env = make_env("StepSteer-v0")
    with pytest.raises(InvalidParameterError, match="weather"):
        env.reset(options={"weather": "rain"})


def test_reset_option_surface_sets_the_episode_surface(make_env):
    env = make_env("StepSteer-v0")
    _, info = env.reset(seed=0)
    assert info["truth"].surface == ("dry",) * 4
    _, info = env.reset(seed=0, options={"surface": "ice"})
    assert info["truth"].surface == ("ice",) * 4
    *_, info = env.step(np.zeros(2, np.float32))
    assert info["truth"].surface == ("ice",) * 4


# ---------------------------------------------------------------------------------------------- 8. step steer
@pytest.mark.parametrize("speed_kph", [60.0, 100.0])
@pytest.mark.parametrize("vehicle", SIMULATION_FLEET)
def test_step_steer_reaches_its_lateral_acceleration(make_env, vehicle, speed_kph):
    target = 4.0
    env = make_env(
        "StepSteer-v0",
        vehicle=vehicle,
        speed_kph=speed_kph,
        lateral_acceleration=target,
        sensors=SensorConfig.ideal(),
    )
    obs, info = env.reset(seed=0)
    driver = env.unwrapped.make_driver()
    driver.reset(obs, info)
    hold_end = 1.0 + 0.15 + 4.0  # env card: 1 s straight, 0.15 s ramp, 4 s hold
    ay = []
    while True:
        obs, _reward, terminated, truncated, info = env.step(driver(obs, info, 0.01))
        if hold_end - 1.0 <= info["time"] < hold_end:
            ay.append(obs["acceleration"][1])
        if terminated or truncated:
            break
    assert terminated and not truncated and info["is_success"] and info["termination"] == ""
    assert len(ay) == 100
    assert np.mean(ay) == pytest.approx(target, rel=0.10)


def test_reset_options_hold_for_one_episode(make_env):
    """reset(options=...) changes that episode only; the next plain reset is back to the constructor's."""
    env = make_env("StepSteer-v0")
    _, info = env.reset(seed=0, options={"surface": "ice", "speed_kph": 30.0})
    assert set(info["truth"].surface) == {"ice"} and info["vx"] == pytest.approx(30 / 3.6, rel=1e-3)
    _, info = env.reset(seed=0)
    assert set(info["truth"].surface) == {"dry"} and info["vx"] == pytest.approx(60 / 3.6, rel=1e-3)


# ------------------------------------------------------------------------------------ 9. Gymnasium conventions
def test_spaces_are_fixed_for_the_env_life(make_env):
    """A reset option that would change the action space (wheel-torque bounds of another car) is refused with
    a message naming the fix; one that keeps the spaces (normalized actions) is accepted and the spaces stay."""
    env = make_env("StepSteer-v0", vehicle="e_class_sedan", action_mode="wheel_torques")
    env.reset(seed=0)
    space = env.action_space
    with pytest.raises(InvalidParameterError, match="action space.*make a new env"):
        env.reset(seed=0, options={"vehicle": "escalade"})
    assert env.action_space == space
    norm = make_env("StepSteer-v0", vehicle="e_class_sedan")
    spaces_before = (norm.action_space, norm.observation_space)
    norm.reset(seed=0, options={"vehicle": "escalade"})
    assert norm.unwrapped.vehicle.name == "escalade"
    assert (norm.action_space, norm.observation_space) == spaces_before


@pytest.mark.parametrize("rate", [100.0, 200.0])
def test_render_fps_is_the_step_rate(make_env, rate):
    """metadata["render_fps"] equals the number of env steps per simulated second (1 / sample_dt)."""
    env = make_env("StepSteer-v0", sensors=SensorConfig(rate_hz=rate), render_mode="rgb_array")
    assert env.unwrapped.metadata["render_fps"] == pytest.approx(1.0 / env.unwrapped.sample_dt) == rate


def test_step_before_reset_is_one_exception():
    """The env's own check raises vvenv's ResetNeededError, which is also Gymnasium's ResetNeeded."""
    from vvenv.envs.maneuvers import StepSteerEnv

    env = StepSteerEnv()
    with pytest.raises(gym.error.ResetNeeded) as caught:
        env.step(np.zeros(2, np.float32))
    assert isinstance(caught.value, ResetNeededError)
    env.close()


def test_make_with_estimator_applies_the_observation_wrapper():
    """gym.make(id, estimator=...) wraps the env in VelocityEstimates, an ObservationWrapper, inside the
    standard wrappers; its observations are in its space."""
    from vvenv.envs.wrappers import VelocityEstimates

    env = gym.make("vvenv/StepSteer-v0", estimator="default")
    try:
        layers = []
        e = env
        while isinstance(e, gym.Wrapper):
            layers.append(type(e))
            e = e.env
        assert VelocityEstimates in layers and issubclass(VelocityEstimates, gym.ObservationWrapper)
        assert {"vx_hat", "vy_hat"} <= set(env.observation_space.spaces)
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        obs, *_ = env.step(np.zeros(2, np.float32))
        assert env.observation_space.contains(obs)
    finally:
        env.close()


@pytest.mark.parametrize(("env_id", "speed"), [("vvenv/StepSteer-v0", 80.0), ("vvenv/LoopRoad-v0", 40.0)])
def test_mirror_is_the_same_test_turning_the_other_way(env_id, speed):
    """``mirror=True`` reflects the course (open-loop steering negated): with ideal sensors the physics is
    symmetric, so vx is equal and vy, yaw rate and lateral error are negated at every step. Tolerance 1e-6
    (m/s, rad/s, m): float rounding of the pybullet integration differs between the two sides (measured
    below 1e-8); a one-sided physics or course would differ by the size of vy itself (0.2 m/s here)."""
    keys = ("vx", "vy", "yaw_rate", "lateral_error")
    traces = {}
    for mirror in (False, True):
        rows = []
        spec = campaigns.TestSpec("t", "t", env_id, "e_class_sedan", "dry", 0.0, speed, seed=1)
        result = run_test(
            spec,
            on_step=lambda *step, rows=rows: rows.append([step[-1][k] for k in keys]),
            mirror=mirror,
            sensors=SensorConfig.ideal(),
            sim_config=SimConfig(tire_radius_spread=0.0),  # the wheels' offsets are not mirrored
        )
        assert result.completed
        traces[mirror] = np.array(rows)
    a, b = traces[False], traces[True]
    assert a.shape == b.shape and np.abs(a[:, 1]).max() > 0.1
    np.testing.assert_allclose(b[:, 0], a[:, 0], atol=1e-6)
    np.testing.assert_allclose(b[:, 1:], -a[:, 1:], atol=1e-6)
