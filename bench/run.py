"""Benchmarks of the vvenv simulator; writes bench/out/results.json and prints a summary table.

Usage: ``python bench/run.py [--quick] [--only sim] [--out PATH] [--profile]`` (``make bench``).

Each benchmark is one function in ``BENCHMARKS`` (name -> function). A function takes the parsed
arguments and returns a dict of top-level result keys; ``main`` merges them into the existing results file
(dict values one level deep, so ``targets`` and ``pass`` from several benchmarks coexist), so later
benchmarks (env_steps_per_s, dataset_load_s, ...) add their keys without erasing these.

Figures of the ``sim`` benchmark (RTF = simulated seconds per wall second, one process on one core):

- ``sim_rtf_single_core``: one e_class_sedan, dt = 2 ms, 100 Hz default (noisy) sensors, sinusoidal steer
  at 25 m/s with cruise torque; best of the repeats (``sim_rtf_single_core_median`` the median).
- ``sim_rtf_ideal_sensors``: the same with ``SensorConfig.ideal()``, to show what the sensor model costs.
- ``pybullet_floor_rtf``: only the pybullet calls one ``VehicleSim.step`` makes, on the same client and body:
  per sub-step getBasePositionAndOrientation, getBaseVelocity, getMatrixFromQuaternion, rayTestBatch of the
  4 wheel rays, applyExternalForce, applyExternalTorque, stepSimulation; per sample getEulerFromQuaternion.
  The chassis is held up by a constant m g force, so (as in the real sim) it never touches the ground.
- ``sim_overhead_ratio`` = pybullet_floor_rtf / sim_rtf_single_core: how many times slower the full step
  is than its pybullet calls alone; ``us_per_substep`` gives the wall time per physics sub-step of each.

Figures of the ``env`` benchmark (Gymnasium envs made with ``gymnasium.make``, wrappers included; episodes
that end are reset inside the timed loop, so the figures are throughput of a stepping loop, resets included):

- ``env_steps_per_s``: one DoubleLaneChange-v0 at 60 km/h stepped with its scripted driver (the driver's
  time included), best of the repeats; ``env_sim_s_per_wall_s`` = env_steps_per_s * 0.01 (100 Hz steps).
- ``env_steps_per_s_async2``: total env steps per second of an ``AsyncVectorEnv`` of 2 StepSteer-v0 workers
  with a constant action; the process's CPU pinning is lifted for it (the workers inherit the affinity of
  the parent), so both cores are used. ``details.env.async2`` has the one-env StepSteer-v0 figure of the
  same loop, the speed-up, and the IPC ceiling of the loop (CartPole-v1 in 2 async workers).
- ``highway_env_steps_per_s``: highway-env's highway-fast-v0 and roundabout-v0 with random actions, per env
  a dict of steps/s (best and median), its ``simulation_frequency`` and ``policy_frequency`` and the simulated
  seconds per wall second (steps/s / policy_frequency); runs and resets per run in ``details.env.highway_env``.

Figures of the ``dataset`` and ``fleet`` benchmarks (2 workers, CPU pinning lifted): ``campaign_table2_wall_s``,
``dataset_bytes_per_sample`` and ``campaign_table2_sim_s_per_wall_s_per_worker`` (the episodes' simulated
seconds per wall second, per worker) of Table 2, ``dataset_compact_bytes_per_sample`` of the same tests recorded
with ``--compact`` (target 400); ``fleet_*`` the same of ``vvenv record --campaign fleet --cars
200`` (20 with --quick), with this process's resident memory after 25 cars and at the end (flat over the run).

``ratios`` (issue 19), each between two figures of the same run: ``env_over_sim`` (env_sim_s_per_wall_s /
sim_rtf_single_core), ``async2_over_one_env``, ``farm{2,8}_over_one_env`` and ``farm{2,8}_over_two_one_env_processes``
(the farm against two independent one-env processes stepping at once: the share of the 2-core ceiling it
reaches), ``campaign_table2_per_worker_over_sim`` and
``fleet_per_worker_over_sim`` (per-worker simulated seconds per wall second / sim_rtf_single_core); only the
ratios whose two figures ran are written.
"""

from __future__ import annotations

import argparse
import cProfile
import datetime
import importlib.metadata
import json
import math
import os
import platform
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pybullet as p

from vvenv.provenance import cpu_model, source_commit
from vvenv.simulator.drive import cruise_torque
from vvenv.simulator.sensors import SensorConfig
from vvenv.simulator.sim import Command, VehicleSim
from vvenv.simulator.track import GROUND_GROUP
from vvenv.simulator.vehicles import G

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_OUT = ROOT / "bench" / "out" / "results.json"

VEHICLE = "e_class_sedan"
SPEED = 25.0  # [m/s]
STEER_AMPLITUDE = 0.02  # mean road-wheel angle [rad]
STEER_FREQUENCY = 0.5  # [Hz]
TARGETS = {"sim_rtf_single_core": 50.0}
FLEET_CARS = 200  # cars of the fleet benchmark (one test each)
ENV_ID = "vvenv/DoubleLaneChange-v0"
ENV_SPEED_KPH = 60.0
ASYNC_ENV_ID = "vvenv/StepSteer-v0"
ASYNC_ACTION = (0.05, 0.0)  # constant normalised [steer, longitudinal]
FARM_NUM_ENVS = (2, 8)  # FarmVectorEnv sizes measured on 2 workers
HIGHWAY_ENV_IDS = ("highway-fast-v0", "roundabout-v0")
HIGHWAY_KEYS = ("steps_per_s", "steps_per_s_median", "simulation_frequency", "policy_frequency", "sim_s_per_wall_s")
HIGHWAY_STEPS_PER_SIM_S = 10  # highway-env steps per run = this * --duration (200 by default, 40 with --quick)
try:
    START_AFFINITY = os.sched_getaffinity(0)  # before main() pins the process
except AttributeError:
    START_AFFINITY = None


# ---------------------------------------------------------------------------------------------- helpers
def pin_to_one_core() -> int | None:
    """Pin this process to one CPU (the first it may use); returns the CPU, or None where not possible."""
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return cpu
    except (AttributeError, OSError, ValueError):
        return None


def _version(package: str) -> str | None:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return None


def machine_info(pinned_cpu: int | None) -> dict:
    """What the figures were measured on."""
    return {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "machine": platform.machine(),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "pinned_cpu": pinned_cpu,
        "python": platform.python_version(),
        "pybullet": _version("pybullet"),
        "numpy": _version("numpy"),
        "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "git_commit": source_commit(),
    }


def manoeuvre(sim: VehicleSim, duration: float) -> list[Command]:
    """Sinusoidal steer at SPEED with cruise torque: one command per sensor sample (built before timing)."""
    torque = cruise_torque(sim, SPEED)
    rate = sim.config.sensor_rate_hz
    return [
        Command(steer=STEER_AMPLITUDE * math.sin(2 * math.pi * STEER_FREQUENCY * k / rate), drive_torque=torque)
        for k in range(round(duration * rate))
    ]


def drive(sim: VehicleSim, commands: list[Command], seed: int) -> float:
    """Reset at SPEED and run ``commands``; returns the wall time of the stepping alone [s]."""
    sim.reset(speed=SPEED, seed=seed)
    step = sim.step
    start = time.perf_counter()
    for command in commands:
        sample = step(command)
    wall = time.perf_counter() - start
    if not 0.8 * SPEED < sample.truth.vx < 1.2 * SPEED:  # the manoeuvre must stay what it claims to be
        raise RuntimeError(f"benchmark drive ended at vx = {sample.truth.vx:.2f} m/s, expected about {SPEED}")
    return wall


def summarize(walls: list[float], sim_seconds: float, substeps: int) -> dict:
    """RTF best/median and us per sub-step (best run) from the wall times of the repeats."""
    rtfs = [sim_seconds / w for w in walls]
    return {
        "rtf_best": max(rtfs),
        "rtf_median": statistics.median(rtfs),
        "rtf_runs": rtfs,
        "us_per_substep": 1e6 * min(walls) / substeps,
    }


def sim_runner(sensors: SensorConfig | None, duration: float):
    """(sim, run(r) -> wall [s] of one drive of the full VehicleSim.step loop, simulated s, sub-steps)."""
    sim = VehicleSim(VEHICLE, sensors=sensors)
    drive(sim, manoeuvre(sim, 0.5), seed=0)  # warm-up
    commands = manoeuvre(sim, duration)
    return (
        sim,
        lambda r: drive(sim, commands, seed=r),
        len(commands) * sim.config.sample_dt,
        len(commands) * sim.config.substeps,
    )


def floor_run(sim: VehicleSim, n_samples: int) -> float:
    """The bare pybullet calls of ``n_samples`` sensor periods on the sim's own client and body [s wall]."""
    sim.reset(speed=SPEED, seed=0)
    c, b = sim.client, sim.body
    substeps = sim.config.substeps
    # The wheel rays the car casts at its reset pose (same formula as VehicleSim._cast_rays).
    px, py, pz = sim._pos
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = sim._R
    froms, tos = [], []
    for (mx, my, mz), length in zip(sim.mounts, sim.ray_length, strict=True):
        ax, ay, az = (
            px + r00 * mx + r01 * my + r02 * mz,
            py + r10 * mx + r11 * my + r12 * mz,
            pz + r20 * mx + r21 * my + r22 * mz,
        )
        froms.append((ax, ay, az))
        tos.append((ax - r02 * length, ay - r12 * length, az - r22 * length))
    hits = p.rayTestBatch(froms, tos, collisionFilterMask=GROUND_GROUP, physicsClientId=c)
    if any(h[0] < 0 for h in hits):
        raise RuntimeError("floor benchmark: a wheel ray misses the ground")
    lift = (0.0, 0.0, sim.vehicle.mass * G)  # hold the chassis up: no contacts, like the real car
    torque = (0.0, 0.0, 0.0)
    world = p.WORLD_FRAME
    start = time.perf_counter()
    for _ in range(n_samples):
        for _ in range(substeps):
            pos, orn = p.getBasePositionAndOrientation(b, physicsClientId=c)
            p.getBaseVelocity(b, physicsClientId=c)
            p.getMatrixFromQuaternion(orn)
            p.rayTestBatch(froms, tos, collisionFilterMask=GROUND_GROUP, physicsClientId=c)
            p.applyExternalForce(b, -1, lift, pos, world, physicsClientId=c)
            p.applyExternalTorque(b, -1, torque, world, physicsClientId=c)
            p.stepSimulation(physicsClientId=c)
        p.getEulerFromQuaternion(orn)
    return time.perf_counter() - start


def floor_runner(duration: float):
    """(sim, run(r) -> wall [s] of the pybullet calls alone on the same bodies and client, simulated s, sub-steps)."""
    sim = VehicleSim(VEHICLE)
    floor_run(sim, 50)  # warm-up
    n_samples = round(duration * sim.config.sensor_rate_hz)
    return sim, lambda r: floor_run(sim, n_samples), n_samples * sim.config.sample_dt, n_samples * sim.config.substeps


def measure_in_turn(runners: dict, repeats: int) -> dict:
    """``summarize`` of each runner, their runs taken in turn within each repeat (the VM's speed drifts)."""
    walls = {name: [] for name in runners}
    try:
        for r in range(repeats):
            for name, (_sim, run, _seconds, _substeps) in runners.items():
                walls[name].append(run(r))
    finally:
        for sim, *_ in runners.values():
            sim.close()
    return {name: summarize(walls[name], seconds, substeps) for name, (_, _, seconds, substeps) in runners.items()}


# ---------------------------------------------------------------------------------------------- benchmarks
def bench_sim(args: argparse.Namespace) -> dict:
    """Single-car RTF with noisy and ideal sensors, beside the pybullet floor."""
    duration, repeats = args.duration, args.repeats
    runners = {
        "noisy": sim_runner(SensorConfig(), duration),
        "ideal": sim_runner(SensorConfig.ideal(), duration),
        "floor": floor_runner(duration),
    }
    measured = measure_in_turn(runners, repeats)
    noisy, ideal, floor = measured["noisy"], measured["ideal"], measured["floor"]
    value = noisy["rtf_best"]
    return {
        "sim_rtf_single_core": value,
        "sim_rtf_single_core_median": noisy["rtf_median"],
        "sim_rtf_ideal_sensors": ideal["rtf_best"],
        "sim_rtf_ideal_sensors_median": ideal["rtf_median"],
        "pybullet_floor_rtf": floor["rtf_best"],
        "pybullet_floor_rtf_median": floor["rtf_median"],
        "sim_overhead_ratio": floor["rtf_best"] / value,
        # The same ratio within each turn (a floor run and a sim run a second apart), their median.
        "sim_overhead_ratio_per_turn": statistics.median(
            f / n for f, n in zip(floor["rtf_runs"], noisy["rtf_runs"], strict=True)
        ),
        "us_per_substep": {
            "sim": noisy["us_per_substep"],
            "sim_ideal_sensors": ideal["us_per_substep"],
            "pybullet_floor": floor["us_per_substep"],
        },
        "targets": {"sim_rtf_single_core": TARGETS["sim_rtf_single_core"]},
        "pass": {"sim_rtf_single_core": value >= TARGETS["sim_rtf_single_core"]},
        "details": {
            "sim": {
                "vehicle": VEHICLE,
                "manoeuvre": f"sinusoidal steer {STEER_AMPLITUDE} rad at {STEER_FREQUENCY} Hz, {SPEED} m/s, "
                "cruise torque",
                "physics_dt_s": 0.002,
                "sensor_rate_hz": 100.0,
                "simulated_s_per_run": duration,
                "repeats": repeats,
                "quick": args.quick,
                "rtf_runs": {
                    "sim": noisy["rtf_runs"],
                    "sim_ideal_sensors": ideal["rtf_runs"],
                    "pybullet_floor": floor["rtf_runs"],
                },
                "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            }
        },
    }


def _driven_steps(env, n_steps: int, seed: int) -> tuple[float, int]:
    """Step ``env`` ``n_steps`` times with its scripted driver, resetting when an episode ends;
    returns (wall time [s], episodes started)."""
    start = time.perf_counter()
    obs, info = env.reset(seed=seed)
    driver = env.unwrapped.make_driver()
    driver.reset(obs, info)
    dt = 1.0 / env.unwrapped.sensor_config.rate_hz
    episodes = 1
    for _ in range(n_steps):
        obs, _reward, terminated, truncated, info = env.step(driver(obs, info, dt))
        if terminated or truncated:
            obs, info = env.reset()
            driver = env.unwrapped.make_driver()
            driver.reset(obs, info)
            episodes += 1
    return time.perf_counter() - start, episodes


def _constant_steps(env, n_steps: int, action, seed: int) -> float:
    """Wall time [s] of ``n_steps`` steps of a single env with a constant action (resets included)."""
    start = time.perf_counter()
    env.reset(seed=seed)
    for _ in range(n_steps):
        _obs, _reward, terminated, truncated, _info = env.step(action)
        if terminated or truncated:
            env.reset()
    return time.perf_counter() - start


def _one_env_process(n_steps: int, action, seed: int, queue, barrier) -> None:
    import gymnasium as gym

    import vvenv  # noqa: F401  (registers the ids)

    env = gym.make(ASYNC_ENV_ID)
    _constant_steps(env, 50, action, seed)
    barrier.wait()  # both processes built and warm: they step at the same time
    queue.put(_constant_steps(env, n_steps, action, seed))
    env.close()


def _side_by_side_steps(n_steps: int, action, seed: int) -> float:
    """Total steps/s of two independent one-env processes stepping at the same time (both start at a barrier,
    after their imports and warm-up; total = all steps over the slower one's wall time): what the 2 cores give
    this env with no vector env at all (the ceiling of any 2-worker vector env on this machine)."""
    import multiprocessing

    queue, barrier = multiprocessing.Queue(), multiprocessing.Barrier(2)
    processes = [
        multiprocessing.Process(target=_one_env_process, args=(n_steps, action, seed + i, queue, barrier))
        for i in (0, 1)
    ]
    for process in processes:
        process.start()
    walls = [queue.get() for _ in processes]
    for process in processes:
        process.join()
    return 2 * n_steps / max(walls)


def _vector_steps(envs, n_steps: int, actions, seed: int) -> float:
    """Wall time [s] of ``n_steps`` batched steps of a vector env (its autoreset handles episode ends)."""
    start = time.perf_counter()
    envs.reset(seed=seed)
    for _ in range(n_steps):
        envs.step(actions)
    return time.perf_counter() - start


class _Unpinned:
    """Lift this process's CPU pinning (back to the affinity it started with) for the ``with`` block."""

    def __enter__(self):
        self.saved = None
        if START_AFFINITY is not None:
            self.saved = os.sched_getaffinity(0)
            os.sched_setaffinity(0, START_AFFINITY)
        return self

    def __exit__(self, *exc):
        if self.saved is not None:
            os.sched_setaffinity(0, self.saved)


def measure_highway_env(env_id: str, n_steps: int, repeats: int) -> dict:
    """Random-action stepping of one highway-env env; resets on episode end are inside the timed loop."""
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers the ids)

    env = gym.make(env_id)
    try:
        config = env.unwrapped.config
        policy_hz, sim_hz = float(config["policy_frequency"]), float(config["simulation_frequency"])
        env.action_space.seed(0)
        env.reset(seed=0)
        for _ in range(5):  # warm-up
            env.step(env.action_space.sample())
        rates, resets = [], []
        for r in range(repeats):
            actions = [env.action_space.sample() for _ in range(n_steps)]
            env.reset(seed=r)
            n_resets = 0
            start = time.perf_counter()
            for action in actions:
                _obs, _reward, terminated, truncated, _info = env.step(action)
                if terminated or truncated:
                    env.reset()
                    n_resets += 1
            rates.append(n_steps / (time.perf_counter() - start))
            resets.append(n_resets)
        best = max(rates)
        return {
            "steps_per_s": best,
            "steps_per_s_median": statistics.median(rates),
            "steps_per_s_runs": rates,
            "simulation_frequency": sim_hz,
            "policy_frequency": policy_hz,
            "sim_s_per_wall_s": best / policy_hz,
            "steps_per_run": n_steps,
            "episode_resets_per_run": resets,
            "highway_env": _version("highway-env"),
        }
    finally:
        env.close()


def bench_env(args: argparse.Namespace) -> dict:
    """Gymnasium env throughput: one vvenv env with its scripted driver, 2 async workers, and highway-env."""
    import gymnasium as gym

    import vvenv  # noqa: F401  (registers the ids)

    repeats = args.repeats
    n_steps = round(args.duration * 100)  # 100 Hz env steps

    env = gym.make(ENV_ID, speed_kph=ENV_SPEED_KPH)
    bare, bare_run, bare_seconds, _ = sim_runner(SensorConfig(), args.duration)  # bench_sim's loop
    try:
        dt = 1.0 / env.unwrapped.sensor_config.rate_hz
        _driven_steps(env, 50, seed=0)  # warm-up
        runs, bare_rtfs = [], []
        for r in range(repeats):  # the env and the bare sim in turn: the ratio within a turn
            runs.append(_driven_steps(env, n_steps, seed=r))
            bare_rtfs.append(bare_seconds / bare_run(r))
    finally:
        env.close()
        bare.close()
    rates = [n_steps / wall for wall, _ in runs]
    per_turn = statistics.median(rate * dt / rtf for rate, rtf in zip(rates, bare_rtfs, strict=True))
    single = max(rates)

    action = np.array(ASYNC_ACTION, np.float32)
    with _Unpinned():
        affinity = sorted(os.sched_getaffinity(0)) if START_AFFINITY is not None else None
        # One env, Gymnasium's AsyncVectorEnv of 2 and vvenv's FarmVectorEnv (gym.make_vec's default for vvenv
        # ids) of 2 envs and of 8 envs on 2 shares (4 per message), run in turn within each repeat so that the
        # machine's drifting speed falls on all of them alike.
        contenders = {
            "one": (gym.make(ASYNC_ENV_ID), 1),
            "async2": (gym.make_vec(ASYNC_ENV_ID, num_envs=2, vectorization_mode="async"), 2),
        }
        for num_envs in FARM_NUM_ENVS:
            contenders[f"farm{num_envs}"] = (gym.make_vec(ASYNC_ENV_ID, num_envs=num_envs, workers=2), num_envs)
        turn_rates = {name: [] for name in contenders}
        try:
            for r in range(repeats + 1):  # the first round warms up
                for name, (envs, n) in contenders.items():
                    if n == 1:
                        wall = _constant_steps(envs, n_steps if r else 50, action, seed=r)
                    else:
                        wall = _vector_steps(envs, n_steps if r else 50, np.tile(action, (n, 1)), seed=r)
                    if r:
                        turn_rates[name].append(n * n_steps / wall)
        finally:
            for envs, _ in contenders.values():
                envs.close()
        one_rates, vec_rates = turn_rates["one"], turn_rates["async2"]
        farm_rates = {n: turn_rates[f"farm{n}"] for n in FARM_NUM_ENVS}
        pair_rates = [_side_by_side_steps(n_steps, action, seed=r) for r in range(repeats)]
        # The IPC ceiling of the same loop: gymnasium's CartPole-v1 (microseconds per step) in 2 workers.
        envs = gym.make_vec("CartPole-v1", num_envs=2, vectorization_mode="async")
        try:
            cart_actions = np.zeros(2, np.int64)
            _vector_steps(envs, 50, cart_actions, seed=0)
            cart_rates = [2 * n_steps / _vector_steps(envs, n_steps, cart_actions, seed=r) for r in range(repeats)]
        finally:
            envs.close()
    async2 = max(vec_rates)

    n_highway = round(HIGHWAY_STEPS_PER_SIM_S * args.duration)
    highway = {env_id: measure_highway_env(env_id, n_highway, repeats) for env_id in HIGHWAY_ENV_IDS}
    now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    return {
        "env_steps_per_s": single,
        "env_steps_per_s_median": statistics.median(rates),
        "env_sim_s_per_wall_s": single * dt,
        "env_over_sim_per_turn": per_turn,
        "env_steps_per_s_async2": async2,
        "env_steps_per_s_async2_median": statistics.median(vec_rates),
        **{f"env_steps_per_s_farm{n}": max(rates_n) for n, rates_n in farm_rates.items()},
        "highway_env_steps_per_s": {env_id: {k: h[k] for k in HIGHWAY_KEYS} for env_id, h in highway.items()},
        "details": {
            "env": {
                "single": {
                    "env_id": ENV_ID,
                    "speed_kph": ENV_SPEED_KPH,
                    "driver": "scripted (env.unwrapped.make_driver())",
                    "steps_per_run": n_steps,
                    "step_dt_s": dt,
                    "episodes_per_run": [episodes for _, episodes in runs],
                    "steps_per_s_runs": rates,
                    "bare_sim_rtf_runs": bare_rtfs,
                },
                "async2": {
                    "env_id": ASYNC_ENV_ID,
                    "action": list(ASYNC_ACTION),
                    "num_envs": 2,
                    "vector_steps_per_run": n_steps,
                    "cpu_affinity": affinity,
                    "total_steps_per_s_runs": vec_rates,
                    "one_env_steps_per_s": max(one_rates),
                    "one_env_steps_per_s_runs": one_rates,
                    "speedup_vs_one_env": async2 / max(one_rates),
                    "cartpole_async2_total_steps_per_s": max(cart_rates),
                    "two_one_env_processes_total_steps_per_s_runs": pair_rates,
                    "two_one_env_processes_over_one_env": max(pair_rates) / max(one_rates),
                },
                "farm": {
                    "env_id": ASYNC_ENV_ID,
                    "vector_env": "gym.make_vec(id, num_envs=N, workers=2): vvenv.envs.vector.FarmVectorEnv",
                    "workers": 2,
                    "vector_steps_per_run": n_steps,
                    **{
                        f"num_envs_{n}": {
                            "total_steps_per_s_runs": rates_n,
                            "speedup_vs_one_env": max(rates_n) / max(one_rates),
                        }
                        for n, rates_n in farm_rates.items()
                    },
                },
                "highway_env": highway,
                "repeats": repeats,
                "quick": args.quick,
                "date_utc": now,
            }
        },
    }


def bench_dataset(args: argparse.Namespace) -> dict:
    """The whole Table 2 campaign recorded on 2 workers, loading it all into numpy, and training both FNNs;
    the same tests recorded again with ``compact=True`` (``vvenv record --compact``: no Foxglove channels).

    ``dataset_bytes_per_sample`` [B] is the default's (Foxglove channels kept), ``dataset_compact_bytes_per_sample``
    the compact one's (target 400, issue 19), both file bytes over samples of the same tests; ``details.dataset.
    compact_loads_identical``: every compact episode loads to the bitwise same array as the default one.
    ``--quick`` records only the first 20 tests (the figures are then not the campaign's)."""
    import shutil
    import tempfile

    from recorders import build_dataset, load_dataset
    from vvenv.scenarios.campaigns import table2

    specs = table2()
    if args.quick:
        specs = specs[:20]
    out = Path(tempfile.mkdtemp(prefix="vvenv_bench_dataset_"))
    try:
        with _Unpinned():
            start = time.perf_counter()
            manifest = build_dataset(specs, out / "default", workers=2, progress=False, campaign="table2")
            wall = time.perf_counter() - start
        load_runs = []
        for _ in range(max(1, args.repeats)):
            start = time.perf_counter()
            episodes = load_dataset(out / "default")
            load_runs.append(time.perf_counter() - start)
        samples = sum(len(e.data) for e in episodes)
        totals = manifest["totals"]
        with _Unpinned():
            start = time.perf_counter()
            compact = build_dataset(specs, out / "compact", workers=2, progress=False, campaign="table2", compact=True)
            compact_wall = time.perf_counter() - start
        start = time.perf_counter()
        compact_episodes = load_dataset(out / "compact")
        compact_load = time.perf_counter() - start
        identical = len(compact_episodes) == len(episodes) and all(
            c.data.tobytes() == e.data.tobytes() and c.columns == e.columns
            for c, e in zip(compact_episodes, episodes, strict=True)
        )
        del compact_episodes
        compact_bytes_per_sample = compact["totals"]["bytes"] / max(1, compact["totals"]["samples"])
        # Both FNNs of the paper on this campaign (the paper: 2 hours on a GPU).
        from train.pipeline import TrainArgs, train

        with _Unpinned():
            summary = train(
                TrainArgs(data=[str(out / "default")], out=str(out / "model"), baselines=(), progress=False)
            )
    finally:
        shutil.rmtree(out, ignore_errors=True)
    return {
        "campaign_table2_wall_s": wall,
        "campaign_table2_sim_s_per_wall_s_per_worker": _simulated_s(manifest) / wall / 2,
        "dataset_mb": totals["bytes"] / 1e6,
        "dataset_bytes_per_sample": totals["bytes"] / max(1, totals["samples"]),
        "dataset_compact_mb": compact["totals"]["bytes"] / 1e6,
        "dataset_compact_bytes_per_sample": compact_bytes_per_sample,
        "campaign_table2_compact_wall_s": compact_wall,
        "campaign_table2_compact_sim_s_per_wall_s_per_worker": _simulated_s(compact) / compact_wall / 2,
        "dataset_samples": samples,
        "dataset_load_s": min(load_runs),
        "train_fnn_wall_s": summary["fnn_wall_s"],
        "targets": {
            "campaign_table2_wall_s_max": 120.0,
            "dataset_load_s_max": 2.0,
            "train_fnn_wall_s_max": 300.0,
            "dataset_compact_bytes_per_sample_max": 400.0,
        },
        "pass": {
            "campaign_table2_wall_s_max": wall < 120.0,
            "dataset_load_s_max": min(load_runs) < 2.0,
            "train_fnn_wall_s_max": summary["fnn_wall_s"] < 300.0,
            "dataset_compact_bytes_per_sample_max": compact_bytes_per_sample <= 400.0,
        },
        "details": {
            "dataset": {
                "episodes": totals["episodes"],
                "failed": totals["failed"],
                "workers": 2,
                "quick_subset": args.quick,
                "load_s_runs": load_runs,
                "load_validates_crcs": True,
                "compact_samples": compact["totals"]["samples"],
                "compact_load_s": compact_load,
                "compact_loads_identical": identical,
                "bytes_target_400": "for the compact mode: the default holds the same lossless signals plus the "
                "Foxglove channels",
                "train_samples": summary["samples"],
                "train_epochs": summary["args"]["epochs"],
                "train_fnn": "10 x 10 Leaky ReLU, vx then vy (on the vx estimate), 2 CPU threads",
            }
        },
    }


def _simulated_s(manifest: dict) -> float:
    """Simulated seconds of a campaign's episodes (their ``duration_s``) [s]."""
    return sum(e["duration_s"] or 0.0 for e in manifest["episodes"])


def _rss_mb() -> float | None:
    """This process's resident memory now [MB] (Linux /proc; None elsewhere)."""
    try:
        return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError, IndexError):
        return None


def bench_fleet(args: argparse.Namespace) -> dict:
    """``vvenv record --campaign fleet --cars N`` in-process: FLEET_CARS random cars (20 with ``--quick``), one
    test each, on 2 workers; its wall time, bytes, simulated seconds per wall second per worker, and this
    (parent) process's resident memory every 25 cars (flat: the specs are made as they are consumed)."""
    import shutil
    import tempfile

    from recorders import build_dataset
    from vvenv.scenarios.campaigns import fleet_cars

    n = 20 if args.quick else FLEET_CARS
    rss = []

    def cars():
        for k, spec in enumerate(fleet_cars(n)):
            if k % 25 == 0:
                rss.append(_rss_mb())
            yield spec

    out = Path(tempfile.mkdtemp(prefix="vvenv_bench_fleet_"))
    try:
        with _Unpinned():
            start = time.perf_counter()
            manifest = build_dataset(cars(), out, workers=2, progress=False, campaign="fleet", total=n)
            wall = time.perf_counter() - start
        rss.append(_rss_mb())
    finally:
        shutil.rmtree(out, ignore_errors=True)
    totals = manifest["totals"]
    return {
        "fleet_cars": n,
        "fleet_wall_s": wall,
        "fleet_bytes": totals["bytes"],
        "fleet_samples": totals["samples"],
        "fleet_bytes_per_sample": totals["bytes"] / max(1, totals["samples"]),
        "fleet_sim_s_per_wall_s_per_worker": _simulated_s(manifest) / wall / 2,
        # After the first 25 cars (the imports and caches of the first tests are in) and at the end.
        "fleet_parent_rss_mb": {"first": rss[min(1, len(rss) - 1)], "last": rss[-1]},
        "details": {
            "fleet": {
                "episodes": totals["episodes"],
                "failed": totals["failed"],
                "workers": 2,
                "parent_rss_mb_every_25_cars": rss,
                "campaign": f"fleet_cars({n}): one test per random car of the WIDE population, FAR_ROWS cycled",
            }
        },
    }


C_LOOP_SAMPLES = 10_000  # samples of the one CompiledEstimator.run call timed
BATCH_ROWS = 1_000_000  # feature rows of each network in the batch figures
BATCH_TARGET = 2e6  # issue 19: samples per second of both networks


def measure_batch(artifact, rng, repeats: int) -> dict:
    """Batch inference of both heads on BATCH_ROWS random feature rows each: through ``BatchEstimator`` on every
    CPU (pinning lifted) and on this pinned core, and the old figure, both FNNs alone in numpy float64, pinned."""
    from vvenv.estimation.batch import BatchEstimator, usable_cpus

    bx = rng.normal(size=(BATCH_ROWS, len(artifact.vx_maxima)))
    by = rng.normal(size=(BATCH_ROWS, len(artifact.vy_maxima)))
    # (OpenBLAS sized its pool, 2 threads here, before the pinning: they share the pinned core, ~2x slower than
    # one thread would be, measured; kept as it was, the figure of the earlier runs.)
    start = time.perf_counter()
    artifact.vx(bx)
    artifact.vy(by)
    out = {"numpy_samples_per_s": BATCH_ROWS / (time.perf_counter() - start)}
    fast = BatchEstimator(artifact)  # (built here, before the timing)

    def best() -> float:
        fast.estimate("vx", bx[:1000])  # warm: the libraries loaded, the threads' code paged in
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            fast.estimate("vx", bx)
            fast.estimate("vy", by)
            times.append(time.perf_counter() - start)
        return BATCH_ROWS / min(times)

    out["samples_per_s_pinned_one_thread"] = best()
    with _Unpinned():
        out |= {"samples_per_s": best(), "threads": usable_cpus()}
    return out | {"backend": fast.backend, "dtype": fast.dtype, "rows": BATCH_ROWS}


def measure_compiled_estimator(artifact, vehicle, inputs, repeats: int) -> dict:
    """The fused online step (``CompiledEstimator``: the double C export via ctypes): per ``step`` call from
    Python on ``inputs`` (after a warm-up, like the numpy figure), and per sample of one ``run`` over
    C_LOOP_SAMPLES samples (best of the repeats); {"skipped": reason} when there is no C compiler."""
    import shutil
    import tempfile

    from vvenv.errors import CompilerError
    from vvenv.estimation.export import CompiledEstimator

    cache = Path(tempfile.mkdtemp(prefix="vvenv_bench_cc_"))
    try:
        compiled = CompiledEstimator(artifact, vehicle, cache_dir=cache)
    except CompilerError as err:
        return {"skipped": str(err)}
    finally:
        shutil.rmtree(cache, ignore_errors=True)  # the library stays loaded
    for row in inputs[:200]:
        compiled.step(*row)
    compiled.reset()
    start = time.perf_counter()
    for row in inputs:
        compiled.step(*row)
    step_us = (time.perf_counter() - start) / len(inputs) * 1e6
    rows = np.array([[*row[:4], *row[4]] for row in inputs])
    log = np.resize(rows, (C_LOOP_SAMPLES, 8))
    walls = []
    for _ in range(max(3, repeats)):
        compiled.reset()
        start = time.perf_counter()
        compiled.run(log)
        walls.append(time.perf_counter() - start)
    return {
        "step_us": step_us,
        "loop_us": min(walls) / C_LOOP_SAMPLES * 1e6,
        "loop_us_runs": [w / C_LOOP_SAMPLES * 1e6 for w in walls],
    }


def measure_c_export(artifact, vehicle) -> dict:
    """What the float32 C export (``vvenv export --format c``) takes on a target, compiled here with ``cc -c -O2``
    (host code, x86-64 or so: an ECU compiler gives other but similar figures): the object's sections in bytes
    (``size -A``: code .text, constants .rodata*, writable data), the static RAM per car
    (sizeof(vvenv_state), from the compiled code) and the stack of the step (``-fstack-usage``: the sum of
    every function's frame, an upper bound of the deepest call chain); {"skipped": reason} without a compiler."""
    import ctypes
    import shutil
    import tempfile

    from vvenv.compiler import compile_shared, find_compiler
    from vvenv.errors import CompilerError
    from vvenv.estimation.export import COMPILE_FLAGS, c_source

    try:
        cc = find_compiler()
    except CompilerError as err:
        return {"skipped": str(err)}
    header, source = c_source(artifact, vehicle, real="float")
    work = Path(tempfile.mkdtemp(prefix="vvenv_bench_export_"))
    try:
        (work / "vvenv_estimator.h").write_text(header)
        (work / "vvenv_estimator.c").write_text(source)
        obj = work / "vvenv_estimator.o"
        cmd = [cc, "-std=c99", "-O2", "-fstack-usage", "-c", "-o", str(obj), str(work / "vvenv_estimator.c")]
        subprocess.run(cmd, check=True, capture_output=True, timeout=300)
        sections = {}
        if shutil.which("size"):
            listing = subprocess.run(["size", "-A", str(obj)], capture_output=True, text=True, timeout=60).stdout
            for line in listing.splitlines():
                fields = line.split()
                if len(fields) >= 2 and fields[0].startswith(".") and fields[1].isdigit():
                    sections[fields[0]] = int(fields[1])
        stack = 0
        for line in (
            (work / "vvenv_estimator.su").read_text().splitlines() if (work / "vvenv_estimator.su").exists() else []
        ):
            fields = line.split("\t")
            if len(fields) >= 2 and fields[1].isdigit():
                stack += int(fields[1])
        object_bytes = obj.stat().st_size
        library = ctypes.CDLL(
            str(compile_shared("vvenv_estimator", source, COMPILE_FLAGS, work, headers={"vvenv_estimator.h": header}))
        )
        library.vvenv_state_size.restype = ctypes.c_ulong
        state_bytes = int(library.vvenv_state_size())
    finally:
        shutil.rmtree(work, ignore_errors=True)
    code = sections.get(".text", object_bytes)  # without binutils' size: the whole object file, an upper bound
    const = sum(v for k, v in sections.items() if k.startswith(".rodata"))
    data = sum(v for k, v in sections.items() if k.startswith((".data", ".bss")))
    return {
        "code_bytes": code,
        "const_bytes": const if sections else None,
        "flash_bytes": code + const + data if sections else None,
        "object_file_bytes": object_bytes,
        "state_bytes": state_bytes,
        "stack_bytes_max": stack or None,
        "sections": sections,
        "source_bytes": len(header) + len(source),
        "compiler": cc,
    }


def _step_us(estimator, inputs) -> float:
    """Mean wall time [us] of ``estimator.step`` over ``inputs``, after 200 warm-up steps."""
    for row in inputs[:200]:
        estimator.step(*row)
    start = time.perf_counter()
    for row in inputs:
        estimator.step(*row)
    return (time.perf_counter() - start) / len(inputs) * 1e6


def bench_estimator(args: argparse.Namespace) -> dict:
    """The shipped estimator: one online step (features and both FNNs, numpy) beside the same networks run
    one sample at a time in torch eager, and batch inference of both networks on a million samples."""
    import torch

    from train.models import torch_fnn
    from vvenv.estimation import FNN_ESTIMATOR, EstimatorArtifact, OnlineEstimator, load_estimator
    from vvenv.simulator.vehicles import get_vehicle

    artifact = EstimatorArtifact.load(FNN_ESTIMATOR)
    online = OnlineEstimator(artifact, get_vehicle("e_class_suv"))
    rng = np.random.default_rng(0)
    n = max(2000, round(args.duration * 500))
    inputs = [
        (0.5 * rng.normal(), 2 * rng.normal(), 0.2 * rng.normal(), 0.3 * rng.normal(), 40 + rng.normal(size=4))
        for _ in range(n)
    ]
    step_us = _step_us(online, inputs)
    # The shipped ensemble (5 members and sigma) on the same inputs: what the uncertainty costs per step.
    ensemble_us = _step_us(OnlineEstimator(load_estimator("ensemble"), get_vehicle("e_class_suv")), inputs)

    torch.set_num_threads(1)
    nets = [torch_fnn(net) for net in (artifact.vx, artifact.vy)]
    fx = torch.as_tensor(rng.normal(size=(n, len(artifact.vx_maxima))), dtype=torch.float32)
    fy = torch.as_tensor(rng.normal(size=(n, len(artifact.vy_maxima))), dtype=torch.float32)
    with torch.no_grad():
        start = time.perf_counter()
        for a, b in zip(fx, fy, strict=True):
            nets[0](a[None])
            nets[1](b[None])
        torch_us = (time.perf_counter() - start) / n * 1e6
    batch = measure_batch(artifact, rng, args.repeats)
    compiled = measure_compiled_estimator(artifact, get_vehicle("e_class_suv"), inputs, args.repeats)
    export = measure_c_export(artifact, get_vehicle("e_class_suv"))
    # The shipped physics hybrid with the stiffness identification inside (issue 17: still < 10 us compiled).
    physics = load_estimator("physics")
    physics_numpy_us = _step_us(OnlineEstimator(physics, get_vehicle("e_class_suv")), inputs)
    physics_compiled = measure_compiled_estimator(physics, get_vehicle("e_class_suv"), inputs, args.repeats)
    physics_us = physics_compiled.get("step_us", physics_numpy_us)
    # The networks' step as the envs run them (estimator="fnn", VelocityEstimates' "auto" backend): the fused
    # compiled step where a C compiler is found, else the numpy reference.
    default_us = compiled.get("step_us", step_us)
    return {
        "estimator_step_us": default_us,
        "estimator_step_us_numpy": step_us,
        "estimator_step_us_torch": torch_us,
        "estimator_step_us_ensemble": ensemble_us,
        "estimator_step_us_c_loop": compiled.get("loop_us"),
        "estimator_step_us_physics": physics_us,
        "estimator_step_us_physics_numpy": physics_numpy_us,
        "estimator_c_code_bytes": export.get("code_bytes"),
        "estimator_c_const_bytes": export.get("const_bytes"),
        "estimator_c_state_bytes": export.get("state_bytes"),
        "estimator_batch_samples_per_s": batch["samples_per_s"],
        "estimator_batch_samples_per_s_numpy": batch["numpy_samples_per_s"],
        # The online step against torch in the same run (issue 12: at most 1/20), and under 10 us.
        "estimator_step_us_over_torch": default_us / torch_us,
        "targets": {
            "estimator_step_us_max": 10.0,
            "estimator_step_us_over_torch_max": 1 / 20,
            "estimator_batch_samples_per_s": BATCH_TARGET,
            "estimator_step_us_physics_max": 10.0,
        },
        "pass": {
            "estimator_step_us_max": default_us < 10.0,
            "estimator_step_us_over_torch_max": default_us <= torch_us / 20,
            "estimator_batch_samples_per_s": batch["samples_per_s"] >= BATCH_TARGET,
            "estimator_step_us_physics_max": physics_us < 10.0,
        },
        "details": {
            "estimator": {
                "estimator_step_us": "the networks' online step as the envs run them (estimator='fnn'; the default "
                "filter's is kalman.rear_axle_online_step_us): "
                + (
                    "CompiledEstimator.step from Python (the double C export via ctypes): filter, features, both FNNs"
                    if "step_us" in compiled
                    else "no C compiler: the numpy OnlineEstimator.step"
                ),
                "estimator_step_us_numpy": "OnlineEstimator.step, the numpy reference: causal filter, features, both "
                "FNNs, the same inputs",
                "estimator_step_us_torch": "both FNNs only, one sample at a time, torch eager, 1 thread",
                "estimator_step_us_ensemble": "OnlineEstimator.step of the shipped ensemble (5 members stacked, "
                "their mean and calibrated sigma), numpy, the same inputs",
                "estimator_step_us_physics": "the shipped physics hybrid's step with the online stiffness "
                "identification and the physics prior in it: CompiledEstimator.step where a C compiler is found",
                "estimator_step_us_physics_numpy": "the same, OnlineEstimator.step (numpy), the same inputs",
                "estimator_batch_samples_per_s": (
                    f"both heads (Eq. 7 scaling, clip, mirrored FNN, prior) on {BATCH_ROWS:.0e} rows each through "
                    f"BatchEstimator: {batch['backend']}, {batch['dtype']} layers, {batch['threads']} threads (CPU "
                    "pinning lifted), blocks of 256 rows, best of the repeats; batch.samples_per_s_pinned_one_thread "
                    "the same on the pinned core"
                ),
                "estimator_batch_samples_per_s_numpy": (
                    f"both FNNs alone (NumpyFNN, numpy float64, {artifact.vx.CHUNK}-row chunks, no scaling or "
                    "prior), the same rows, pinned to one core, one run"
                ),
                "batch": batch,
                "estimator_step_us_c_loop": f"CompiledEstimator.run over {C_LOOP_SAMPLES} samples in one C call, per "
                "sample (best of the repeats)",
                "estimator_c_code_bytes": "float32 C export (e_class_suv) compiled with cc -c -O2: .text of the object",
                "estimator_c_const_bytes": ".rodata* of that object: the weights, maxima and constants",
                "estimator_c_state_bytes": "static RAM per car: sizeof(vvenv_state) of the float32 export",
                "compiled": compiled,
                "c_export": export,
                "file": str(FNN_ESTIMATOR.name),
            }
        },
    }


LOG_ROWS = 1_000_000  # vvenv estimate on a long log: 10,000 s at 100 Hz (issue 20: under 30 s and 200 MB)
# vvenv's CLI in a child that prints its own peak resident memory at the end: VmHWM of /proc/self/status (Linux),
# which starts afresh at exec (RUSAGE_CHILDREN would count the bench's own memory, shared at the fork), else
# ru_maxrss (kB on Linux).
PEAK_WRAPPER = """
import resource, sys
from vvenv.cli import main
code = main(sys.argv[1:])
try:
    peak = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:"))
except OSError:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print("peak_kb", peak)
sys.exit(code)
"""


# every model of vvenv estimate -> its keys; the targets of each (issue 28: 1e6 rows < 30 s for every shipped model)
LOG_MODELS = {"default": "estimate_1e6_rows", "kf": "estimate_kf_1e6_rows", "fnn": "estimate_fnn_1e6_rows",
              "ensemble": "estimate_ensemble_1e6_rows", "physics": "estimate_physics_1e6_rows"}  # fmt: skip
LOG_TARGETS = {"s": 30.0, "peak_mb": 200.0}


def bench_logs(args: argparse.Namespace) -> dict:
    """``vvenv estimate`` on a CSV log of LOG_ROWS rows, in a child process (its wall time and peak RSS): a
    synthetic drive at 10-30 m/s with sine steering and sensor noise (plausible throughout, so nothing is masked)."""
    rng = np.random.default_rng(0)
    t = np.arange(LOG_ROWS) / 100.0
    speed = 20.0 + 10.0 * np.sin(2 * np.pi * t / 600.0)  # [m/s]
    swa = 0.8 * np.sin(2 * np.pi * t / 7.0)  # [rad]
    r = speed * swa / 16.0 / 2.9  # kinematic yaw rate of a 2.9 m car, ratio 16 [rad/s]
    columns = [t, 0.1 * rng.normal(size=LOG_ROWS), speed * r + 0.1 * rng.normal(size=LOG_ROWS), r, swa]
    columns += [speed / 0.35 + 0.05 * rng.normal(size=LOG_ROWS) for _ in range(4)]
    with tempfile.TemporaryDirectory() as folder:
        log, out = Path(folder) / "log.csv", Path(folder) / "estimates.csv"
        header = "time,ax,ay,yaw_rate,steering_wheel_angle,omega_fl,omega_fr,omega_rl,omega_rr"
        np.savetxt(log, np.column_stack(columns), delimiter=",", header=header, comments="", fmt="%.6f")
        del columns, t, speed, swa, r
        cmd = [sys.executable, "-c", PEAK_WRAPPER, "estimate", "--in", str(log), "--vehicle", "e_class_suv"]
        result, backend = {}, {}
        for model, key in LOG_MODELS.items():
            start = time.perf_counter()
            done = subprocess.run([*cmd, "--out", str(out), "--model", model], capture_output=True, text=True,
                                  timeout=3600)  # fmt: skip
            wall = time.perf_counter() - start
            if done.returncode != 0:
                raise RuntimeError(f"vvenv estimate --model {model} failed: {done.stderr[-2000:]}")
            result[f"{key}_s"] = round(wall, 2)
            result[f"{key}_peak_mb"] = round(float(done.stdout.rsplit("peak_kb ", 1)[1]) / 1024, 1)
            backend[model] = "compiled" if "compiled step" in done.stdout else "numpy"
    targets = {f"{key}_{what}_max": limit for key in LOG_MODELS.values() for what, limit in LOG_TARGETS.items()}
    return {
        **result,
        "targets": targets,
        "pass": {k: result[k[:-4]] < v for k, v in targets.items()},
        "details": {
            "logs": {
                "rows": LOG_ROWS,
                "backend": backend,  # per model
                "estimate_1e6_rows_s": "wall time of `vvenv estimate` (child process: imports, CSV parse, the step, "
                "the CSV written) on a synthetic 1e6-row 100 Hz log, e_class_suv, default model (the rear-axle "
                "filter)",
                "estimate_1e6_rows_peak_mb": "peak resident memory of that process [MiB]",
                "estimate_kf_1e6_rows_s": "the same with --model kf (the single-track Kalman filter)",
                "estimate_fnn_1e6_rows_s": "the same with --model fnn (the paper's networks)",
                "estimate_ensemble_1e6_rows_s": "the same with --model ensemble (its sigma: 2 more columns)",
                "estimate_physics_1e6_rows_s": "the same with --model physics (the stiffness: 4 more columns)",
            }
        },
    }


def bench_kalman(args: argparse.Namespace) -> dict:
    """Both filters' steps (kf: the single-track Kalman filter; rear_axle: the rear-axle filter, the default): the
    C (``run``, a whole log in one call, per sample) beside the numpy reference (``step``, per call), on a synthetic
    drive of e_class_suv."""
    from vvenv.estimation.kalman import CompiledKF, SingleTrackKF
    from vvenv.estimation.rear_axle import CompiledRearAxle, RearAxleFilter

    n = 200_000
    t = np.arange(n) / 100.0
    vx, swa = 20.0 + 5.0 * np.sin(t / 60.0), 0.8 * np.sin(2 * np.pi * t / 7.0)
    r, ay = vx * swa / 16.0 / 2.9, vx * vx * swa / 16.0 / 2.9
    result, targets, details = {}, {}, {}
    filters = {"kf": (CompiledKF, SingleTrackKF), "rear_axle": (CompiledRearAxle, RearAxleFilter)}
    for name, (compiled_type, reference_type) in filters.items():
        compiled, reference = compiled_type("e_class_suv"), reference_type("e_class_suv")
        c_us = []
        for _ in range(args.repeats):
            compiled.reset()
            start = time.perf_counter()
            compiled.run(vx, swa, r, ay)
            c_us.append((time.perf_counter() - start) / n * 1e6)
        m = 5000
        start = time.perf_counter()
        for k in range(m):
            reference.step(vx[k], swa[k], r[k], ay[k])
        numpy_us = (time.perf_counter() - start) / m * 1e6
        result[f"{name}_step_c_us"], result[f"{name}_step_numpy_us"] = round(min(c_us), 3), round(numpy_us, 1)
        result[f"{name}_numpy_over_c"] = round(numpy_us / min(c_us), 1)
        targets[f"{name}_step_c_us_max"] = 10.0
        details[f"{name}_step_c_us"] = f"best of {args.repeats} runs of {n} samples in one C call, per sample"
        details[f"{name}_step_numpy_us"] = f"{m} calls of the numpy reference's step"
    # The whole online step the envs run with estimator="default" (FilterEstimator.step: the plausibility gate, the
    # channel guard, vx from the wheels, the compiled filter, the Estimate), per call from Python.
    from vvenv.estimation.filter_estimator import FilterEstimator

    online = FilterEstimator("e_class_suv", core="rear_axle")
    omega = (vx / 0.35).tolist()
    m = 20_000
    online_us = []
    for _ in range(args.repeats):
        online.reset()
        start = time.perf_counter()
        for k in range(m):
            w = omega[k]
            online.step(0.0, float(ay[k]), float(r[k]), float(swa[k]), (w, w, w, w))
        online_us.append((time.perf_counter() - start) / m * 1e6)
    result["rear_axle_online_step_us"] = round(min(online_us), 1)
    result["rear_axle_online_over_c"] = round(min(online_us) / result["rear_axle_step_c_us"], 1)
    targets["rear_axle_online_step_us_max"] = 10.0
    details["rear_axle_online_step_us"] = (
        f"best of {args.repeats} runs of {m} calls of FilterEstimator.step (backend {online.backend}): the envs' step "
        "with everything in it; the gate, the guard and vx in Python around the C filter (a clean drive: the gate "
        "masks nothing)"
    )
    return {
        **result,
        "targets": targets,
        "pass": {k: result[k[:-4]] < v for k, v in targets.items()},
        "details": {"kalman": details},
    }


BENCHMARKS = {
    "sim": bench_sim,
    "env": bench_env,
    "dataset": bench_dataset,
    "fleet": bench_fleet,
    "estimator": bench_estimator,
    "logs": bench_logs,
    "kalman": bench_kalman,
}


def ratios(new: dict) -> dict:
    """The issue-19 figures that compare two measurements of this same run (so that the machine's speed and its
    load cancel), where both were measured: the env with its scripted driver, the campaigns per worker and the
    2-worker vector env, each against the bare sim (or the one env)."""
    out = {}
    sim = new.get("sim_rtf_single_core")
    if sim and "env_sim_s_per_wall_s" in new:
        out["env_over_sim"] = new["env_sim_s_per_wall_s"] / sim
    if "env_over_sim_per_turn" in new:  # the env and bench_sim's loop run in turn within each repeat
        out["env_over_sim_per_turn"] = new["env_over_sim_per_turn"]
    if "env_steps_per_s_async2" in new:
        out["async2_over_one_env"] = new["details"]["env"]["async2"]["speedup_vs_one_env"]
        for n in FARM_NUM_ENVS:
            out[f"farm{n}_over_one_env"] = new["details"]["env"]["farm"][f"num_envs_{n}"]["speedup_vs_one_env"]
        pair = new["details"]["env"]["async2"]["two_one_env_processes_over_one_env"]
        out["two_one_env_processes_over_one_env"] = pair
        for n in FARM_NUM_ENVS:  # the share of the machine's own 2-core ceiling that the farm reaches
            out[f"farm{n}_over_two_one_env_processes"] = out[f"farm{n}_over_one_env"] / pair
    for key in (
        "campaign_table2_sim_s_per_wall_s_per_worker",
        "campaign_table2_compact_sim_s_per_wall_s_per_worker",
        "fleet_sim_s_per_wall_s_per_worker",
    ):
        if sim and key in new:
            out[key.replace("_sim_s_per_wall_s_per_worker", "_per_worker_over_sim")] = new[key] / sim
    return {"ratios": out} if out else {}


def profile_sim(duration: float, top: int) -> None:
    """cProfile of one noisy-sensor run of the sim loop; prints the top entries by own time."""
    sim = VehicleSim(VEHICLE)
    commands = manoeuvre(sim, duration)
    profiler = cProfile.Profile()
    profiler.enable()
    drive(sim, commands, seed=0)
    profiler.disable()
    sim.close()
    print(f"\ncProfile of one sim run ({duration:g} s simulated), top {top} by own time:")
    pstats.Stats(profiler).sort_stats("tottime").print_stats(top)


# ---------------------------------------------------------------------------------------------- output
def merge(results: dict, new: dict) -> dict:
    """Update ``results`` with ``new``; dict values are merged one level deep, others replaced."""
    for key, value in new.items():
        if isinstance(value, dict) and isinstance(results.get(key), dict):
            results[key].update(value)
        else:
            results[key] = value
    return results


def print_summary(new: dict) -> None:
    if "sim_rtf_single_core" in new:
        us = new["us_per_substep"]
        rows = [
            ("sim, default sensors", new["sim_rtf_single_core"], new["sim_rtf_single_core_median"], us["sim"]),
            (
                "sim, ideal sensors",
                new["sim_rtf_ideal_sensors"],
                new["sim_rtf_ideal_sensors_median"],
                us["sim_ideal_sensors"],
            ),
            ("pybullet floor", new["pybullet_floor_rtf"], new["pybullet_floor_rtf_median"], us["pybullet_floor"]),
        ]
        print(f"\n{'real-time factor (sim s / wall s)':<34}{'best':>10}{'median':>10}{'us/substep':>12}")
        for name, best, median, per in rows:
            print(f"{name:<34}{best:>10.1f}{median:>10.1f}{per:>12.1f}")
        print(f"{'sim_overhead_ratio (floor / sim)':<34}{new['sim_overhead_ratio']:>10.2f}")
        print(f"{'  the same, median within a turn':<34}{new['sim_overhead_ratio_per_turn']:>10.2f}")
    if "env_steps_per_s" in new:
        env = new["details"]["env"]
        print(f"\n{'env throughput':<48}{'steps/s':>10}{'sim s/wall s':>14}")
        print(f"{ENV_ID + ' (scripted driver)':<48}{new['env_steps_per_s']:>10.0f}{new['env_sim_s_per_wall_s']:>14.1f}")
        one = env["async2"]["one_env_steps_per_s"]
        print(f"{ASYNC_ENV_ID + ' x1 (constant action)':<48}{one:>10.0f}{one * 0.01:>14.1f}")
        async2 = new["env_steps_per_s_async2"]
        print(f"{ASYNC_ENV_ID + ' AsyncVectorEnv x2 (total)':<48}{async2:>10.0f}{async2 * 0.01:>14.1f}")
        for n in FARM_NUM_ENVS:
            farm = new[f"env_steps_per_s_farm{n}"]
            print(f"{ASYNC_ENV_ID + f' FarmVectorEnv {n} envs, 2 workers':<48}{farm:>10.0f}{farm * 0.01:>14.1f}")
        pair = max(env["async2"]["two_one_env_processes_total_steps_per_s_runs"])
        print(f"{ASYNC_ENV_ID + ' two one-env processes (total)':<48}{pair:>10.0f}{pair * 0.01:>14.1f}")
        cart = env["async2"]["cartpole_async2_total_steps_per_s"]
        print(f"{'CartPole-v1 AsyncVectorEnv x2 (IPC ceiling)':<48}{cart:>10.0f}")
        for env_id, h in env["highway_env"].items():
            label = f"{env_id} (random, {h['simulation_frequency']:g}/{h['policy_frequency']:g} Hz)"
            print(f"{label:<48}{h['steps_per_s']:>10.1f}{h['sim_s_per_wall_s']:>14.1f}")
    if "campaign_table2_wall_s" in new:
        print(f"\n{'dataset':<48}")
        print(f"{'campaign_table2_wall_s (2 workers)':<48}{new['campaign_table2_wall_s']:>10.1f}")
        print(f"{'dataset_mb':<48}{new['dataset_mb']:>10.1f}")
        print(f"{'dataset_bytes_per_sample (Foxglove channels)':<48}{new['dataset_bytes_per_sample']:>10.0f}")
        if "dataset_compact_bytes_per_sample" in new:
            compact = new["dataset_compact_bytes_per_sample"]
            print(f"{'dataset_compact_bytes_per_sample (--compact)':<48}{compact:>10.0f}")
        print(
            f"{'campaign_table2_sim_s_per_wall_s_per_worker':<48}{new['campaign_table2_sim_s_per_wall_s_per_worker']:>10.1f}"
        )
        print(f"{'dataset_samples':<48}{new['dataset_samples']:>10d}")
        print(f"{'dataset_load_s (all episodes, CRCs checked)':<48}{new['dataset_load_s']:>10.2f}")
        print(f"{'train_fnn_wall_s (both FNNs, Table 2)':<48}{new['train_fnn_wall_s']:>10.1f}")
    if "fleet_wall_s" in new:
        print(f"\n{'fleet (vvenv record --campaign fleet --cars N)':<48}")
        print(f"{'fleet_cars':<48}{new['fleet_cars']:>10d}")
        print(f"{'fleet_wall_s (2 workers)':<48}{new['fleet_wall_s']:>10.1f}")
        print(f"{'fleet_bytes':<48}{new['fleet_bytes']:>10d}")
        print(f"{'fleet_bytes_per_sample':<48}{new['fleet_bytes_per_sample']:>10.0f}")
        print(f"{'fleet_sim_s_per_wall_s_per_worker':<48}{new['fleet_sim_s_per_wall_s_per_worker']:>10.1f}")
        rss = new["fleet_parent_rss_mb"]
        if rss["first"] is not None:
            print(f"{'fleet_parent_rss_mb (after 25 cars, last)':<48}{rss['first']:>10.0f}{rss['last']:>10.0f}")
    for name, value in new.get("ratios", {}).items():
        print(f"{'ratio ' + name:<48}{value:>10.2f}")
    if "estimator_step_us" in new:
        print(f"\n{'estimator':<48}")
        print(f"{'estimator_step_us (the networks, online step)':<48}{new['estimator_step_us']:>10.2f}")
        print(f"{'estimator_step_us_numpy (the reference)':<48}{new['estimator_step_us_numpy']:>10.1f}")
        print(f"{'estimator_step_us_torch (networks, eager)':<48}{new['estimator_step_us_torch']:>10.1f}")
        print(f"{'estimator_step_us_ensemble (5 members + sigma)':<48}{new['estimator_step_us_ensemble']:>10.1f}")
        print(f"{'estimator_batch_samples_per_s (BatchEstimator)':<48}{new['estimator_batch_samples_per_s']:>10.0f}")
        for key, label, fmt in (
            ("estimator_batch_samples_per_s_numpy", "estimator_batch_samples_per_s_numpy (float64)", ".0f"),
            ("estimator_step_us_c_loop", "estimator_step_us_c_loop (run(), per sample)", ".3f"),
            ("estimator_c_code_bytes", "estimator_c_code_bytes (float32, .text)", ".0f"),
            ("estimator_c_const_bytes", "estimator_c_const_bytes (weights, .rodata)", ".0f"),
            ("estimator_c_state_bytes", "estimator_c_state_bytes (sizeof(vvenv_state))", ".0f"),
        ):
            if new.get(key) is not None:
                print(f"{label:<48}{new[key]:>10{fmt}}")
    if "estimate_1e6_rows_s" in new:
        print(f"\n{'vvenv estimate, 1e6-row log (' + new['details']['logs']['backend']['default'] + ' step)':<48}")
        for key in (f"{k}_{what}" for k in LOG_MODELS.values() for what in LOG_TARGETS):
            print(f"{key:<48}{new[key]:>10.1f}")
    if "kf_step_c_us" in new:
        print(f"\n{'the filters (kf: single-track, rear_axle: the default)':<48}")
        whats = ("step_c_us", "step_numpy_us", "numpy_over_c")
        for key in (f"{name}_{what}" for name in ("kf", "rear_axle") for what in whats):
            print(f"{key:<48}{new[key]:>10.3f}")
        for key in ("rear_axle_online_step_us", "rear_axle_online_over_c"):  # the envs' whole step
            print(f"{key:<48}{new[key]:>10.1f}")
    for name, target in new.get("targets", {}).items():
        verdict = "PASS" if new["pass"][name] else "FAIL"
        if name.endswith("_max"):
            print(f"target {name[:-4]} < {target:g}: {new[name[:-4]]:.2f} -> {verdict}")
        else:
            print(f"target {name} >= {target:g}: {new[name]:.1f} -> {verdict}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="short runs (4 s simulated, 2 repeats) for a smoke test")
    parser.add_argument("--duration", type=float, help="simulated seconds per run (default 20, --quick 4)")
    parser.add_argument("--repeats", type=int, help="runs per figure (default 3, --quick 2)")
    parser.add_argument("--only", choices=sorted(BENCHMARKS), action="append", help="run only these (repeatable)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"results file (default {DEFAULT_OUT})")
    parser.add_argument("--no-pin", action="store_true", help="do not pin the process to one CPU")
    parser.add_argument("--profile", action="store_true", help="also print a cProfile of one sim run")
    parser.add_argument("--strict", action="store_true", help="exit with status 1 when a target is missed")
    args = parser.parse_args(argv)
    args.duration = args.duration or (4.0 if args.quick else 20.0)
    args.repeats = args.repeats or (2 if args.quick else 3)

    pinned = None if args.no_pin else pin_to_one_core()
    new = {"machine": machine_info(pinned)}
    for name in args.only or BENCHMARKS:
        print(f"running {name} ({args.duration:g} s simulated x {args.repeats}) ...", flush=True)
        merge(new, BENCHMARKS[name](args))
    merge(new, ratios(new))

    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    merge(results, new)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, sort_keys=True, indent=2) + "\n")

    m = new["machine"]
    print(f"\nmachine: {m['cpu_model']} ({m['machine']}, {m['cpu_count']} CPUs), pinned to CPU {m['pinned_cpu']}")
    print(f"python {m['python']}, pybullet {m['pybullet']}, numpy {m['numpy']}, commit {m['git_commit']}")
    print_summary(new)
    print(f"\nwrote {args.out}")
    if args.profile:
        profile_sim(args.duration, top=25)
    missed = [name for name, ok in new.get("pass", {}).items() if not ok]
    return 1 if args.strict and missed else 0


if __name__ == "__main__":
    sys.exit(main())
