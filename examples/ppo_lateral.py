"""PPO on a cornering task where the lateral velocity matters: throttle through a snow curve under a sideslip limit.

The task (``LateralCornering``, a wrapper around ``vvenv/LoopRoad-v0`` on ``surface="snow"`` with the
rear-wheel-drive ``e_class_sedan``): the loop's first 40 m half circle, counter-clockwise. A scripted lateral
controller (``vvenv.scenarios.drivers.PathFollower`` fed by the shipped ensemble's online estimates ``vx_hat``,
``vy_hat`` and their sigma, the same in every variant) steers at 100 Hz. Each episode it first drives the
straight from the start at a handover speed v0 drawn uniformly from ``SPEED_RANGE`` (7-9 m/s) and hands the
longitudinal command over to the agent ``HANDOVER_DISTANCE`` (70 m) along the path, 5 m before the curve. The
agent then has ``HORIZON`` (8 s) in the curve; it acts at 25 Hz (each action is held for ``ACTION_REPEAT`` = 4
simulator steps).

- Action: ``Box(-1, 1, (1,))``, the env's normalised longitudinal command (> 0 drive torque on the rear
  wheels, full throttle at 1; < 0 brake, full brake at -1).
- Reward of one simulator step (an agent step sums its ``ACTION_REPEAT`` steps), from the ground truth in
  ``info`` (the reward may use the truth, the observation may not, except in the 'truth' variant)::

      r = (s - s_prev) - W_SIDESLIP * dt * max(0, |beta| - BETA_MAX)        beta = atan2(vy, vx) [deg]

  with s the distance along the path [m] (so the return is about the metres driven in 8 s), dt = 0.01 s,
  BETA_MAX = 1.5 deg and W_SIDESLIP = 20 per degree-second of excess sideslip; a failure of the env
  (off road: |lateral error| > 3 m, spin out, rollover) adds ``-FAILURE_PENALTY`` (-50) and ends the episode.
- Episode end: ``terminated`` on a failure; ``truncated`` after the 8 s horizon (the car is still in the curve
  at any feasible speed: 8 s at 11 m/s is 88 m of the 126 m half circle).
- Observation variants (``VARIANTS``), all a ``Dict`` of float32 arrays:

  * ``sensors``: the onboard sensors ``SENSOR_KEYS`` (IMU acceleration and angular rate, four wheel speeds,
    steering-wheel angle, drive and brake torques; no GNSS, no velocity).
  * ``estimates``: the sensors plus ``vx_hat``, ``vy_hat`` and their standard deviations ``vx_std``,
    ``vy_std`` [m/s] from the shipped ensemble (``vvenv.envs.wrappers.VelocityEstimates(env, "ensemble")``).
  * ``truth``: the sensors plus the ground truth ``vx``, ``vy`` [m/s] from ``info``.

Going faster drives further, but on snow the rear axle of the RWD car saturates under throttle in the curve
(power oversteer: a constant 0.2 throttle from the handover reaches 15-30 deg of sideslip) and the car
understeers off the road above about 10.8 m/s, so the best policy accelerates gently towards 10-11 m/s
without letting the rear break away. A policy that sees vy (estimated or true) sees the sideslip directly; one
that sees only the sensors must infer it (from the rear wheels' spin, the yaw rate, ...). beta includes the
kinematic sideslip of cornering, atan(l_r / R) = 1.9 deg at walking pace on the 40 m radius (0.5-1.2 deg at
7-10 m/s), so crawling below about 6.5 m/s is penalised too. References on ``EVAL_SEEDS``: holding the
env's planned curve speed 8.4 m/s (0.6 mu g) returns 66.9; holding 10 m/s about 76.

The script trains PPO (``MultiInputPolicy``: the same 64-64 MLP on the concatenated keys as ``MlpPolicy``,
fixed hyperparameters, one torch thread, deterministic for a seed) for each variant and seed on the same
budget, evaluates the deterministic policy on the fixed episodes ``EVAL_SEEDS`` and writes to ``--out``:
``learning_curves.png`` (training episode return vs timesteps, mean +- std over seeds, with the scripted
references), ``results.json`` and per run a folder with ``monitor.csv`` and the model.

Usage::

    python examples/ppo_lateral.py --timesteps 10240 --seeds 0 1 2 --out runs_a
    python examples/ppo_lateral.py --timesteps 10240 --seeds 3 4 5 --out runs_b
    python examples/ppo_lateral.py --merge runs_a runs_b --out ppo_lateral_out   # docs/ppo_lateral.*
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import vvenv  # noqa: F401  (registers the vvenv/... env ids)
from vvenv.envs.base import OBS_KEYS
from vvenv.envs.wrappers import ESTIMATE_SPACE, SIGMA_KEYS, VelocityEstimates, estimated_velocity_with_sigma
from vvenv.scenarios.drivers import PathFollower, SpeedController
from vvenv.simulator.surfaces import get_surface
from vvenv.simulator.vehicles import G

ENV_ID = "vvenv/LoopRoad-v0"
SURFACE = "snow"
VEHICLE = "e_class_sedan"  # rear-wheel drive: throttle in a curve loads the rear tires (power oversteer)
VARIANTS = ("sensors", "estimates", "truth")
ESTIMATOR = "ensemble"  # the estimates (with sigma) the steering reads in every variant
SENSOR_KEYS = tuple(k for k in OBS_KEYS if k not in ("position", "heading"))
VARIANT_KEYS = {
    "sensors": SENSOR_KEYS,
    "estimates": (*SENSOR_KEYS, "vx_hat", "vy_hat", *SIGMA_KEYS),
    "truth": (*SENSOR_KEYS, "vx", "vy"),
}
HANDOVER_DISTANCE = 70.0  # [m] along the path where the agent takes over (the curve starts at 75 m)
SPEED_RANGE = (7.0, 9.0)  # [m/s] handover speed v0, uniform per episode
HORIZON = 8.0  # [s] of agent control per episode
ACTION_REPEAT = 4  # simulator steps (100 Hz) per agent step: the agent acts at 25 Hz
BETA_MAX = 1.5  # [deg] sideslip allowed without penalty
W_SIDESLIP = 20.0  # penalty per degree-second of sideslip beyond BETA_MAX
FAILURE_PENALTY = 50.0  # off road, spin-out or rollover
EVAL_SEEDS = (1000, 1001, 1002, 1003)
REFERENCE_LATERAL_SHARE = 0.6  # the env's scripted driver plans curves at v^2 kappa <= 0.6 mu g
CURVE_RADIUS = 40.0  # [m] vvenv.scenarios.roads.LOOP_RADIUS
PPO_KWARGS = {
    "n_steps": 1024,
    "batch_size": 64,
    "n_epochs": 10,
    "gamma": 0.99,  # 25 Hz decisions: a horizon of about 4 s
    "gae_lambda": 0.95,
    "learning_rate": 3e-4,
    "ent_coef": 0.0,
    "clip_range": 0.2,
}
POLICY_KWARGS = {"log_std_init": -1.0}  # std 0.37 at the start: full-throttle bursts spin the car on snow
CURVE_FILE = "learning_curves.png"
RESULTS_FILE = "results.json"


def sideslip_deg(vx: float, vy: float) -> float:
    """beta = atan2(vy, vx) [deg]."""
    return math.degrees(math.atan2(vy, vx))


def step_reward(ds: float, beta_deg: float, dt: float, failure: bool) -> float:
    """The reward of one simulator step (see the module docstring)."""
    r = ds - W_SIDESLIP * dt * max(0.0, abs(beta_deg) - BETA_MAX)
    return r - FAILURE_PENALTY if failure else r


class LateralCornering(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Throttle/brake through the snow curve of the loop road under a sideslip limit (module docstring).

    Args:
        env: ``VelocityEstimates`` around a ``vvenv/LoopRoad-v0`` env (the steering controller reads the
            estimates in every variant).
        variant: ``"sensors"``, ``"estimates"`` or ``"truth"``: what the observation holds (``VARIANT_KEYS``).
        action_repeat: simulator steps per agent step.
        horizon: seconds of agent control.
        handover_distance: where along the path [m] the run-up hands over to the agent (a shorter run-up only
            makes tests faster: the task is defined with the default, 5 m before the curve).

    ``info`` is the env's (ground truth ``vx``, ``vy``, ``distance``, ``lateral_error``, ``termination``,
    ...) plus ``beta_deg`` (the last step's sideslip), ``v0`` (the episode's handover speed) and
    ``agent_time`` [s].
    """

    def __init__(
        self,
        env: gym.Env,
        variant: str = "estimates",
        action_repeat: int = ACTION_REPEAT,
        horizon: float = HORIZON,
        handover_distance: float = HANDOVER_DISTANCE,
    ):
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
        if not isinstance(env.observation_space, gym.spaces.Dict) or "vy_hat" not in env.observation_space.spaces:
            raise ValueError("LateralCornering needs VelocityEstimates under it (the steering reads vx_hat, vy_hat)")
        gym.utils.RecordConstructorArgs.__init__(
            self, variant=variant, action_repeat=action_repeat, horizon=horizon, handover_distance=handover_distance
        )
        gym.Wrapper.__init__(self, env)
        self.variant, self.action_repeat, self.horizon = variant, int(action_repeat), float(horizon)
        self.handover_distance = float(handover_distance)
        spaces = env.observation_space.spaces
        self.observation_space = gym.spaces.Dict(
            {k: spaces[k] if k in spaces else ESTIMATE_SPACE for k in VARIANT_KEYS[variant]}
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._rng = np.random.default_rng()
        self.full_obs: dict | None = None  # the last observation of the env below (all keys)
        self.driver: PathFollower | None = None

    def _observation(self, obs: dict, info: dict) -> dict:
        out = {}
        for k in self.observation_space.spaces:
            out[k] = np.array([info[k]], np.float32) if k in ("vx", "vy") else obs[k]
        return out

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = dict(options or {})
        v0 = float(options.pop("v0", self._rng.uniform(*SPEED_RANGE)))
        options.setdefault("initial_speed_kph", v0 * 3.6)
        obs, info = self.env.reset(seed=seed, options=options)
        u = self.env.unwrapped
        # The lateral controller (the speed part is used in the run-up only): constant target v0.
        self.driver = PathFollower(
            u.vehicle, u.course.path, v0, estimated_velocity_with_sigma, surface=u.config.surface
        )
        self.driver.reset(obs, info)
        dt = u.sample_dt
        while info["distance"] < self.handover_distance:
            obs, _, terminated, truncated, info = self.env.step(self.driver(obs, info, dt))
            if terminated or truncated:
                raise RuntimeError(f"the scripted run-up failed ({info['termination']!r}) at v0 = {v0:.2f} m/s")
        self.full_obs, self._info, self.v0, self.agent_time = obs, info, v0, 0.0
        return self._observation(obs, info), self._extra(info)

    def _extra(self, info: dict) -> dict:
        beta = sideslip_deg(info["vx"], info["vy"])
        return {**info, "beta_deg": beta, "v0": self.v0, "agent_time": self.agent_time}

    def step(self, action):
        a = np.asarray(action, np.float32).reshape(-1)
        if a.shape != (1,) or not np.isfinite(a).all():
            raise ValueError(f"action must be one finite value, got {action!r}")
        longitudinal = float(np.clip(a[0], -1.0, 1.0))
        u = self.env.unwrapped
        dt = u.sample_dt
        obs, info = self.full_obs, self._info
        reward, terminated = 0.0, False
        for _ in range(self.action_repeat):
            steer = float(self.driver(obs, info, dt)[0])
            s_prev = info["distance"]
            obs, _, env_terminated, env_truncated, info = self.env.step(np.array([steer, longitudinal], np.float32))
            self.agent_time += dt
            failure = bool(info["termination"])
            reward += step_reward(info["distance"] - s_prev, sideslip_deg(info["vx"], info["vy"]), dt, failure)
            if failure or env_terminated or env_truncated:
                terminated = True
                break
        self.full_obs, self._info = obs, info
        truncated = not terminated and self.agent_time >= self.horizon - 1e-9
        return self._observation(obs, info), float(reward), terminated, truncated, self._extra(info)


def make_env(variant: str = "estimates", monitor=None, **kwargs) -> gym.Env:
    """LoopRoad (snow, RWD sedan) -> VelocityEstimates -> LateralCornering(variant) (-> ``Monitor`` writing
    the episode returns to the csv file ``monitor`` when given). ``kwargs`` go to ``LateralCornering``."""
    env = gym.make(ENV_ID, surface=SURFACE, vehicle=VEHICLE)
    env = LateralCornering(VelocityEstimates(env, ESTIMATOR), variant, **kwargs)
    if monitor is not None:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(env, filename=str(monitor))
    return env


def reference_speed() -> float:
    """The curve speed of the env's scripted driver: v^2 / R = 0.6 mu g [m/s] (8.4 m/s on snow)."""
    return math.sqrt(REFERENCE_LATERAL_SHARE * get_surface(SURFACE).mu * G * CURVE_RADIUS)


class _Progress:
    """SB3 callback printing a line every ``every`` steps (long runs)."""

    def __new__(cls, tag: str, total: int, every: int):
        from stable_baselines3.common.callbacks import BaseCallback

        class Progress(BaseCallback):
            def __init__(self):
                super().__init__()
                self.t0, self.next = time.time(), every

            def _on_step(self) -> bool:
                if self.num_timesteps >= self.next:
                    self.next += every
                    buf = [e["r"] for e in self.model.ep_info_buffer]
                    mean = f"{np.mean(buf[-10:]):7.1f}" if buf else "    n/a"
                    elapsed = time.time() - self.t0
                    print(
                        f"[{tag}] {self.num_timesteps:7d}/{total} steps, last-10 episode return {mean}, "
                        f"{elapsed:5.0f} s",
                        flush=True,
                    )
                return True

        return Progress()


def train(variant: str, timesteps: int, seed: int, out: Path, threads=1, progress_every=0, verbose=0):
    """PPO on ``variant`` for ``timesteps`` agent steps; returns ``(model, venv)``, both saved in ``out``."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    if threads:
        torch.set_num_threads(threads)
    out.mkdir(parents=True, exist_ok=True)
    venv = DummyVecEnv([lambda: make_env(variant, monitor=out / "monitor.csv")])
    venv = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=PPO_KWARGS["gamma"])
    kwargs = {**PPO_KWARGS, "n_steps": min(PPO_KWARGS["n_steps"], max(timesteps, 64))}
    kwargs["batch_size"] = min(kwargs["batch_size"], kwargs["n_steps"])
    model = PPO(
        "MultiInputPolicy", venv, policy_kwargs=POLICY_KWARGS, seed=seed, device="cpu", verbose=verbose, **kwargs
    )
    callback = _Progress(f"{variant} seed {seed}", timesteps, progress_every) if progress_every else None
    model.learn(total_timesteps=timesteps, callback=callback)
    model.save(out / "ppo_model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    return model, venv


def rollout(env: gym.Env, policy, seed: int) -> dict:
    """One episode of ``policy(obs, env)``: return, failure, mean speed, max |beta| [deg]."""
    obs, info = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset()
    total, done, speeds, betas = 0.0, False, [], []
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs, env))
        total += float(reward)
        speeds.append(info["vx"])
        betas.append(abs(info["beta_deg"]))
        done = terminated or truncated
    return {
        "return": total,
        "failure": info["termination"],
        "mean_vx": float(np.mean(speeds)),
        "max_abs_beta_deg": float(np.max(betas)),
        "v0": float(info["v0"]),
    }


class PPOPolicy:
    def __init__(self, model, venv):
        self.model, self.venv = model, venv

    def __call__(self, obs, env):
        return self.model.predict(self.venv.normalize_obs(obs), deterministic=True)[0]


class SpeedHold:
    """Scripted reference: hold ``speed`` [m/s] with the drivers' PI speed controller (TCS/ABS on) on the
    estimate ``vx_hat`` (read from the wrapper's full observation, whatever the variant)."""

    def __init__(self, speed: float):
        self.speed = speed

    def reset(self):
        self.controller = None

    def __call__(self, obs, env):
        core = env.unwrapped
        if self.controller is None:
            self.controller = SpeedController(core.vehicle)
        wrapper = _find(env, LateralCornering)
        full = wrapper.full_obs
        dt = core.sample_dt * wrapper.action_repeat
        u = self.controller(float(full["vx_hat"][0]), self.speed, dt, full["wheel_speed"], float(full["vx_std"][0]))
        return np.array([u], np.float32)


def _find(env, cls):
    while not isinstance(env, cls):
        env = env.env
    return env


def evaluate(policy, variant: str, seeds=EVAL_SEEDS) -> dict:
    env = make_env(variant)
    try:
        episodes = [rollout(env, policy, s) for s in seeds]
    finally:
        env.close()
    returns = [e["return"] for e in episodes]
    return {"mean_return": float(np.mean(returns)), "episodes": episodes}


def _run(job: dict) -> dict:
    """Train and evaluate one (variant, seed); the worker of the process pool."""
    variant, seed, out = job["variant"], job["seed"], Path(job["out"])
    t0 = time.time()
    model, venv = train(variant, job["timesteps"], seed, out, progress_every=job["progress_every"])
    train_s = time.time() - t0
    result = evaluate(PPOPolicy(model, venv), variant, job["eval_seeds"])
    venv.close()
    print(
        f"[{variant} seed {seed}] done: eval mean return {result['mean_return']:.1f}, "
        f"train {train_s:.0f} s, total {time.time() - t0:.0f} s",
        flush=True,
    )
    return {"variant": variant, "seed": seed, "train_s": train_s, "wall_s": time.time() - t0, **result}


def _run_reference(job: dict) -> dict:
    result = evaluate(SpeedHold(job["speed"]), "estimates", job["eval_seeds"])
    return {"name": job["name"], "speed": job["speed"], **result}


def learning_curves(out: Path, runs: list[dict], timesteps: int, points: int = 25) -> dict:
    """Per variant: the training episode returns of each seed (``monitor.csv``), a moving mean over 5
    episodes sampled on a common timestep grid, then the mean and std over the seeds."""
    from stable_baselines3.common.monitor import load_results

    grid = np.linspace(timesteps / points, timesteps, points)
    curves = {}
    for variant in VARIANTS:
        per_seed = []
        for run in (r for r in runs if r["variant"] == variant):
            df = load_results(str(out / f"{variant}_seed{run['seed']}"))
            steps, returns = np.cumsum(df["l"].to_numpy()), df["r"].to_numpy()
            if not len(steps):
                continue
            smooth = np.array([returns[max(0, i - 4) : i + 1].mean() for i in range(len(returns))])
            idx = np.searchsorted(steps, grid, side="right") - 1
            per_seed.append(np.where(idx >= 0, smooth[np.clip(idx, 0, None)], np.nan))
        if per_seed:
            a = np.array(per_seed)
            curves[variant] = {"steps": grid, "mean": np.nanmean(a, 0), "std": np.nanstd(a, 0)}
    return curves


def plot(out: Path, curves: dict, references: dict, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    colors = {"sensors": "tab:gray", "estimates": "tab:blue", "truth": "tab:green"}
    for variant, c in curves.items():
        ax.plot(c["steps"], c["mean"], color=colors[variant], lw=1.8, label=f"PPO, {variant}")
        ax.fill_between(c["steps"], c["mean"] - c["std"], c["mean"] + c["std"], color=colors[variant], alpha=0.2)
    for (name, value), style in zip(references.items(), ("--", ":", "-."), strict=False):
        ax.axhline(value, ls=style, color="k", lw=1, label=f"{name} (eval)")
    ax.set_xlabel("agent timesteps (25 Hz)")
    ax.set_ylabel("training episode return (moving mean of 5)")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = out / CURVE_FILE
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _machine() -> dict:
    import stable_baselines3
    import torch

    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_average_at_start": load,
        "python": sys.version.split()[0],
        "torch": torch.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "gymnasium": gym.__version__,
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=10_240, help="PPO agent steps per run (default 10240)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds (default 0 1 2)")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS, help="default: all")
    parser.add_argument("--out", type=Path, default=Path("ppo_lateral_out"), help="output folder")
    parser.add_argument("--eval-episodes", type=int, default=len(EVAL_SEEDS), help="evaluation episodes (max 4)")
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel, one process each (default 2)")
    parser.add_argument("--progress-every", type=int, default=5000, help="progress line every N steps (0: off)")
    parser.add_argument(
        "--merge", nargs="+", type=Path, help="instead of training: one table and plot of these earlier --out folders"
    )
    args = parser.parse_args(argv)
    if args.merge:
        return merge(args.out, args.merge)

    t0 = time.time()
    machine = _machine()
    eval_seeds = list(EVAL_SEEDS[: max(1, args.eval_episodes)])
    args.out.mkdir(parents=True, exist_ok=True)
    jobs = [
        {
            "variant": v,
            "seed": s,
            "timesteps": args.timesteps,
            "out": str(args.out / f"{v}_seed{s}"),
            "progress_every": args.progress_every,
            "eval_seeds": eval_seeds,
        }
        for s in args.seeds
        for v in args.variants
    ]
    v_ref = reference_speed()
    ref_jobs = [{"name": f"scripted speed hold {v_ref:.1f} m/s (0.6 mu g)", "speed": v_ref, "eval_seeds": eval_seeds}]
    print(f"{len(jobs)} runs of {args.timesteps} steps, {args.jobs} in parallel", flush=True)
    if args.jobs > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(args.jobs) as pool:
            refs = pool.map_async(_run_reference, ref_jobs)
            runs = pool.map(_run, jobs, chunksize=1)
            refs = refs.get()
    else:
        refs = [_run_reference(j) for j in ref_jobs]
        runs = [_run(j) for j in jobs]
    return write_results(
        args.out,
        runs,
        refs,
        args.variants,
        args.seeds,
        args.timesteps,
        eval_seeds,
        machine,
        args.jobs,
        time.time() - t0,
    )


def write_results(out: Path, runs, refs, variants, seeds, timesteps, eval_seeds, machine, jobs, wall) -> dict:
    """The learning curves (PNG), the final-return table and ``results.json`` of ``runs`` (each run's folder
    ``<variant>_seed<seed>`` with its ``monitor.csv`` under ``out``)."""
    references = {r["name"]: r["mean_return"] for r in refs}
    curves = learning_curves(out, runs, timesteps)
    title = (
        f"PPO throttle through a snow curve, |beta| <= {BETA_MAX:g} deg ({len(seeds)} seeds, {timesteps} steps each)"
    )
    curve = plot(out, curves, references, title)

    summary = {}
    for v in variants:
        finals = [r["mean_return"] for r in runs if r["variant"] == v]
        fails = sum(e["failure"] != "" for r in runs if r["variant"] == v for e in r["episodes"])
        summary[v] = {
            "mean": float(np.mean(finals)),
            "std": float(np.std(finals)),
            "per_seed": finals,
            "eval_failures": f"{fails}/{len(finals) * len(eval_seeds)}",
        }
    results = {
        "task": {
            "env": ENV_ID,
            "surface": SURFACE,
            "vehicle": VEHICLE,
            "handover_distance_m": HANDOVER_DISTANCE,
            "speed_range_mps": SPEED_RANGE,
            "horizon_s": HORIZON,
            "action_repeat": ACTION_REPEAT,
            "beta_max_deg": BETA_MAX,
            "w_sideslip": W_SIDESLIP,
            "failure_penalty": FAILURE_PENALTY,
            "observation_keys": {v: list(VARIANT_KEYS[v]) for v in VARIANTS},
        },
        "budget": {
            "timesteps_per_run": timesteps,
            "simulator_steps_per_run_approx": timesteps * ACTION_REPEAT,
            "seeds": seeds,
            "eval_seeds": eval_seeds,
        },
        "ppo": {"policy": "MultiInputPolicy", **PPO_KWARGS, **POLICY_KWARGS, "vecnormalize": "obs and reward"},
        "final_returns": summary,
        "references": refs,
        "runs": [{k: v for k, v in r.items()} for r in runs],
        "learning_curves": {
            v: {k: np.asarray(c[k]).tolist() for k in ("steps", "mean", "std")} for v, c in curves.items()
        },
        "machine": machine,
        "jobs": jobs,
        "wall_time_s": wall,
    }
    (out / RESULTS_FILE).write_text(json.dumps(results, indent=1))
    for v, s in summary.items():
        print(f"{v:9s} final eval return {s['mean']:7.1f} +- {s['std']:5.1f}  failures {s['eval_failures']}")
    for name, value in references.items():
        print(f"{name}: {value:.1f}")
    print(f"wall time {wall:.0f} s\ncurves: {curve}\nresults: {out / RESULTS_FILE}")
    return {"results": results, "curve": curve, "json": out / RESULTS_FILE}


def merge(out: Path, folders) -> dict:
    """One table and plot of several runs of this script on the same budget (e.g. seeds 0-2 and 3-5 run apart):
    their run folders are copied under ``out`` and the results recomputed as if they had run together."""
    import shutil

    parts = [json.loads((Path(f) / RESULTS_FILE).read_text()) for f in folders]
    budgets = {(p["budget"]["timesteps_per_run"], tuple(p["budget"]["eval_seeds"])) for p in parts}
    if len(budgets) != 1:
        raise ValueError(f"the runs of {list(folders)} have different budgets or evaluation seeds: {budgets}")
    ((timesteps, eval_seeds),) = budgets
    out.mkdir(parents=True, exist_ok=True)
    runs = [r for p in parts for r in p["runs"]]
    for folder, p in zip(folders, parts, strict=True):
        for r in p["runs"]:
            name = f"{r['variant']}_seed{r['seed']}"
            if Path(folder).resolve() != out.resolve():
                shutil.copytree(Path(folder) / name, out / name, dirs_exist_ok=True)
    seeds = sorted({r["seed"] for r in runs})
    variants = [v for v in VARIANTS if any(r["variant"] == v for r in runs)]
    wall = sum(p["wall_time_s"] for p in parts)
    return write_results(
        out, runs, parts[0]["references"], variants, seeds, timesteps, list(eval_seeds), parts[0]["machine"],
        parts[0]["jobs"], wall,
    )  # fmt: skip


if __name__ == "__main__":
    main()
