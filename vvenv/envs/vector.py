"""A vector env of many vvenv envs over a few worker processes: several envs per worker, one message per step.

``gym.make_vec("vvenv/StepSteer-v0", num_envs=8)`` (no ``vectorization_mode``: every vvenv id registers this
class as its ``vector_entry_point``) gives a ``FarmVectorEnv``; ``vectorization_mode="async"`` still gives
Gymnasium's ``AsyncVectorEnv``, one env per process.

Why a second async vector env: one vvenv step costs about 1 ms, and Gymnasium's ``AsyncVectorEnv`` adds, per env
and step, a pipe round trip with the pickled info (a ``Truth`` object among it), a write of each of the 8
observation keys to shared memory and the parent's merge of the infos; measured on a 2-core VM that is about as
long as the step itself, so 2 workers ran slower than one env (README, "Vector envs"). Here, as in a
simulation farm (EnvPool, SB3's ``SubprocVecEnv`` with several envs per process):

- each of ``workers`` processes (default: one per core the process may run on) steps its slice of the envs in
  a loop, on one message of one byte from the parent;
- actions, observations, rewards, flags and the numeric scalars of the infos go through one block of shared
  memory; nothing of them is pickled;
- the other info values (strings, the ``Truth`` object) travel pickled only on the steps where an episode of
  that env ends or restarts (where ``termination`` says why), or on every step with ``full_info=True``.

Semantics are Gymnasium's: next-step autoreset (the step after an end returns the reset observation, reward 0,
no flags, the reset info), ``reset(seed=s)`` seeds env i with ``s + i`` (or takes a list), the infos are
Gymnasium's vector infos (``info[key]`` an array over envs, ``info["_key"]`` which envs have it). With the same
seeds the episodes are bit for bit those of single envs (``tests/test_envs.py``).
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import time
import traceback
from functools import partial

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from vvenv.errors import InvalidCommandError, InvalidParameterError, ResetNeededError, VvenvError

STEP = b"s"  # the hot path's message: the actions are in shared memory already
SCALAR_KINDS = "biuf"  # numpy kinds of the info values carried in shared memory (bool, int, float)
MAX_INFO_SCALARS = 64  # shared slots per env for the infos' numeric scalars; more go pickled
SPIN_S = 1e-3  # default polling before a process blocks [s]: a step of a vvenv env takes 0.2-0.5 ms


class VectorEnvWorkerError(VvenvError, RuntimeError):
    """A worker process of a ``FarmVectorEnv`` died or stopped answering; make a new vector env."""


def _scalar_dtype(value) -> np.dtype | None:
    """The dtype of an info value carried in shared memory (a Python or numpy bool, int or float), else None."""
    if isinstance(value, bool | int | float | np.bool_ | np.number):
        dtype = np.asarray(value).dtype
        return dtype if dtype.kind in SCALAR_KINDS else None
    return None


class _Layout:
    """Where each array lives in the one shared block: actions, each observation key, rewards, flags, info slots."""

    def __init__(self, num_envs: int, single_observation_space: gym.spaces.Dict, single_action_space: gym.spaces.Box):
        fields = [("actions", np.float64, single_action_space.shape)]
        fields += [(f"obs/{k}", s.dtype, s.shape) for k, s in single_observation_space.spaces.items()]
        fields += [("reward", np.float64, ()), ("terminated", np.bool_, ()), ("truncated", np.bool_, ())]
        fields += [("info", np.float64, (MAX_INFO_SCALARS,))]
        self.fields, offset = {}, 0
        for name, dtype, shape in fields:
            offset = -(-offset // 8) * 8  # 8-byte aligned
            shape = (num_envs, *shape)
            self.fields[name] = (offset, np.dtype(dtype), shape)
            offset += int(np.prod(shape)) * np.dtype(dtype).itemsize
        self.nbytes = offset

    def views(self, buffer) -> dict[str, np.ndarray]:
        return {
            name: np.frombuffer(buffer, dtype, int(np.prod(shape)), offset).reshape(shape)
            for name, (offset, dtype, shape) in self.fields.items()
        }


class FarmVectorEnv(VectorEnv):
    """``num_envs`` copies of one vvenv env (``gym.make(env_id, **kwargs)`` each) stepped in ``workers`` processes.

    Args:
        env_id: a registered vvenv id (``"vvenv/StepSteer-v0"``).
        num_envs: number of envs (>= 1).
        workers: shares of the envs stepped in parallel (default: the cores this process may run on, at most
            ``num_envs``); env i is in share ``i * workers // num_envs``.
        caller_steps: the calling process steps the first share itself while worker processes step the others
            (``workers - 1`` processes): its core would otherwise wait, and its share skips the round trip.
            False: one worker process per share.
        full_info: send every info value of every env on every step (slower: pickled) instead of the numeric
            scalars every step and the rest at episode ends and restarts.
        context: the multiprocessing start method (default: the platform's).
        spin_s: how long [s] a process polls for its next message before it blocks on the pipe (the parent
            waiting for a worker's reply, a worker for its next command). A process that blocks for a step's
            time is slow to wake on a VM (30-60 us per wake-up measured on the bench's 2-vCPU VM, each step
            has two); polling keeps its CPU hot. Default ``SPIN_S`` when the busy processes fit the usable cores
            (``workers``, plus the caller with ``caller_steps=False``: it then polls while every worker steps),
            else 0: polling would take a core that another process needs.
        **kwargs: for ``gym.make`` of each env (``max_episode_steps``, ``speed_kph``, ``estimator``, ...).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        env_id: str,
        num_envs: int,
        workers: int | None = None,
        caller_steps: bool = True,
        full_info: bool = False,
        context: str | None = None,
        spin_s: float | None = None,
        **kwargs,
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise InvalidParameterError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
        workers = min(num_envs, cores) if workers is None else workers
        if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= num_envs:
            raise InvalidParameterError(f"workers must be an integer in [1, num_envs={num_envs}], got {workers!r}")
        if spin_s is None:
            busy = workers + (0 if caller_steps else 1)  # processes at work or polling while the workers step
            spin_s = SPIN_S if busy <= cores else 0.0
        if isinstance(spin_s, bool) or not isinstance(spin_s, int | float) or not 0.0 <= spin_s <= 1.0:
            raise InvalidParameterError(f"spin_s must be a number of seconds in [0, 1], got {spin_s!r}")
        self.env_id, self.num_envs, self.full_info, self.spin_s = env_id, num_envs, full_info, float(spin_s)
        probe = gym.make(env_id, **kwargs)  # the spaces and metadata, as AsyncVectorEnv reads them
        try:
            self.single_observation_space = probe.observation_space
            self.single_action_space = probe.action_space
            self.render_mode = probe.render_mode
            self.metadata = {**probe.metadata, **self.metadata}
        finally:
            probe.close()
        if not isinstance(self.single_observation_space, gym.spaces.Dict):
            raise InvalidParameterError(f"{env_id}: FarmVectorEnv needs a Dict observation space (vvenv's envs)")
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._layout = _Layout(num_envs, self.single_observation_space, self.single_action_space)
        ctx = multiprocessing.get_context(context)
        self._buffer = ctx.RawArray("b", self._layout.nbytes)
        self._shared = self._layout.views(self._buffer)
        self._obs_keys = list(self.single_observation_space.spaces)
        shares = [range(w * num_envs // workers, (w + 1) * num_envs // workers) for w in range(workers)]
        self._remote = shares[1:] if caller_steps else shares  # the shares of the worker processes
        self._pipes, self._processes, self._local = [], [], None
        for envs in self._remote:
            parent, child = ctx.Pipe()
            process = ctx.Process(
                target=_worker,
                args=(child, env_id, kwargs, envs, self._layout, self._buffer, full_info, self.spin_s),
                name=f"vvenv-farm-{envs.start}-{envs.stop - 1}",
                daemon=True,
            )
            process.start()
            child.close()
            self._pipes.append(parent)
            self._processes.append(process)
        if caller_steps:
            self._local = _Worker.make(env_id, kwargs, shares[0], self._shared, full_info)
        self._schema: list[tuple[str, np.dtype]] = []  # the info scalars in the shared slots, from the last reset
        self._needs_reset = True
        self._dead: str | None = None  # why a worker died, once one has
        self.closed = False

    # ------------------------------------------------------------------ messages
    def _request(self, message: bytes) -> list:
        """Send ``message`` to every worker; their replies, in worker order (every reply is read before an
        error of one is raised, so that the pipes stay in step)."""
        self._check_open()
        for w, pipe in enumerate(self._pipes):
            try:
                pipe.send_bytes(message)
            except OSError as err:  # BrokenPipeError: the worker is gone
                raise self._died(w) from err
        replies = [] if self._local is None else [self._local.handle(message)]  # while the workers work
        replies += [self._receive(w) for w in range(len(self._pipes))]
        for reply in replies:
            if isinstance(reply, tuple) and reply and reply[0] == "error":
                _, env_index, error, text = reply
                self._needs_reset = True
                if isinstance(error, BaseException):
                    error.add_note(f"(raised in env {env_index} of {self!r}; worker traceback:\n{text})")
                    raise error
                raise VectorEnvWorkerError(f"env {env_index} of {self!r} raised:\n{text}")
        return replies

    def _receive(self, w: int):
        try:
            _poll(self._pipes[w], self.spin_s)
            return pickle.loads(self._pipes[w].recv_bytes())
        except (EOFError, ConnectionError, OSError) as err:
            raise self._died(w) from err

    def _died(self, w: int) -> VectorEnvWorkerError:
        """The error of worker ``w``'s death, kept: every later call raises it again (its pipes are out of step)."""
        self._processes[w].join(timeout=1)
        envs = self._remote[w]
        self._dead = (
            f"worker process {w} of {self.env_id} (envs {envs.start}..{envs.stop - 1}) died (exit code "
            f"{self._processes[w].exitcode}); close() this vector env and make a new one"
        )
        return VectorEnvWorkerError(self._dead)

    def _check_open(self) -> None:
        if self.closed:
            raise ResetNeededError(f"{self!r} is closed; make a new vector env")
        if self._dead:
            raise VectorEnvWorkerError(self._dead)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        """Reset every env; ``seed`` an int (env i gets ``seed + i``), a list of one seed per env, or None."""
        if seed is None or isinstance(seed, int | np.integer):
            seeds = [None if seed is None else int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise InvalidParameterError(f"reset got {len(seeds)} seeds for {self.num_envs} envs")
        if seed is not None:
            self._np_random, self._np_random_seed = gym.utils.seeding.np_random(seeds[0])
        replies = self._request(pickle.dumps(("reset", seeds, options)))
        schemas = {tuple(schema) for schema, _ in replies}
        if len(schemas) != 1:
            raise VectorEnvWorkerError(f"the envs of {self!r} report different info keys: {schemas}")
        self._schema = replies[0][0]
        infos = self._merged_infos({}, [env_infos for _, env_infos in replies])
        self._needs_reset = False
        return self._observations(), infos

    def step(self, actions):
        """Step every env with its row of ``actions`` (next-step autoreset after an end)."""
        self._check_open()
        if self._needs_reset:
            raise ResetNeededError("call reset() before step() (or again after a worker raised)")
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != self._shared["actions"].shape:
            raise InvalidCommandError(f"actions must have shape {self._shared['actions'].shape}, got {a.shape}")
        if not np.isfinite(a).all():
            bad = sorted({int(i) for i in np.argwhere(~np.isfinite(a))[:, 0]})
            raise InvalidCommandError(f"actions of envs {bad} have NaN or infinite values; nothing was stepped")
        self._shared["actions"][:] = a
        extras = self._request(STEP)
        infos = self._merged_infos(self._scalar_infos(), extras)
        shared = self._shared
        return (
            self._observations(),
            shared["reward"].copy(),
            shared["terminated"].copy(),
            shared["truncated"].copy(),
            infos,
        )

    def _observations(self) -> dict[str, np.ndarray]:
        return {k: self._shared[f"obs/{k}"].copy() for k in self._obs_keys}

    def _scalar_infos(self) -> dict[str, np.ndarray]:
        # One copy of the slots in use and one block of masks: each key a row of them (this step's own arrays).
        values = self._shared["info"][:, : len(self._schema)].T.copy()
        masks = np.ones((len(self._schema), self.num_envs), dtype=bool)
        infos = {}
        for j, (key, dtype) in enumerate(self._schema):
            infos[key] = values[j] if dtype == values.dtype else values[j].astype(dtype)
            infos[f"_{key}"] = masks[j]
        return infos

    def _merged_infos(self, infos: dict, extras: list[list]) -> dict:
        """The scalar infos with each worker's pickled infos ``(env, info, scalars_written)`` merged in."""
        for worker_extras in extras:
            for i, info, scalars_written in worker_extras:
                if not scalars_written:  # its keys may differ from the schema: only what it has counts
                    for key, _dtype in self._schema:
                        if f"_{key}" in infos:
                            infos[f"_{key}"][i] = False
                infos = self._add_info(infos, info, i)
        return infos

    def call(self, name: str, *args, **kwargs) -> tuple:
        """``getattr(env, name)(*args, **kwargs)`` in every env (its value if not callable), in env order."""
        replies = self._request(pickle.dumps(("call", name, args, kwargs)))
        return tuple(value for reply in replies for value in reply)

    def get_attr(self, name: str) -> tuple:
        """``getattr(env, name)`` of every env, in env order."""
        return self.call(name)

    def render(self):
        """The frames of every env (``render_mode="rgb_array"``), in env order; None without a render mode."""
        return None if self.render_mode is None else self.call("render")

    def close_extras(self, **kwargs) -> None:
        for pipe, process in zip(self._pipes, self._processes, strict=True):
            try:
                pipe.send_bytes(pickle.dumps(("close",)))
            except OSError:
                pass  # already gone
            process.join(timeout=10)
            if process.is_alive():
                process.terminate()
                process.join()
            pipe.close()
        if self._local is not None:
            self._local.close()

    def __repr__(self) -> str:
        processes = len(self._remote)
        return f"FarmVectorEnv({self.env_id}, num_envs={self.num_envs}, worker_processes={processes})"

    def __del__(self):
        if "_pipes" in self.__dict__ and not self.closed:  # not when __init__ failed before the workers
            self.close()


def farm(env_id: str):
    """The ``vector_entry_point`` of ``env_id``: ``gym.make_vec`` calls it with ``num_envs`` and the spec kwargs."""
    return partial(FarmVectorEnv, env_id)


# ---------------------------------------------------------------------------------------------- worker side
def _poll(pipe, spin_s: float) -> None:
    """Poll ``pipe`` for up to ``spin_s`` seconds (returns as soon as a message is there; the caller then reads it,
    blocking if the time ran out)."""
    if spin_s > 0.0 and not pipe.poll(0):
        end = time.perf_counter() + spin_s
        while not pipe.poll(0) and time.perf_counter() < end:
            pass


def _worker(
    pipe, env_id: str, kwargs: dict, envs: range, layout: _Layout, buffer, full_info: bool, spin_s: float
) -> None:
    """A worker process: run the envs ``envs`` (their indices in the shared arrays) until told to close."""
    import vvenv  # noqa: F401  (registers the ids in a spawned process)

    worker = None
    try:
        worker = _Worker.make(env_id, kwargs, envs, layout.views(buffer), full_info)
        while True:
            _poll(pipe, spin_s)
            message = pipe.recv_bytes()
            if message != STEP and pickle.loads(message)[0] == "close":
                break
            reply = worker.handle(message)
            try:
                data = pickle.dumps(reply)
            except Exception:  # an exception that does not pickle: its traceback only
                data = pickle.dumps(("error", worker.index, None, reply[3] if reply[0] == "error" else repr(reply)))
            pipe.send_bytes(data)
    except (KeyboardInterrupt, EOFError, BrokenPipeError):
        pass  # the parent is gone or interrupted
    finally:
        if worker is not None:
            worker.close()
        pipe.close()


class _Worker:
    """The envs of one worker process and what it does with each command."""

    def __init__(self, envs: range, local: list, shared: dict, full_info: bool):
        self.envs, self.local, self.shared, self.full_info = envs, local, shared, full_info
        self.observations = [(k.removeprefix("obs/"), view) for k, view in shared.items() if k.startswith("obs/")]
        self.ended = [False] * len(local)  # the env's episode ended on the last step: reset on the next
        self.schema: list[tuple[str, np.dtype]] = []  # (key, dtype) of the numeric scalars of the reset info
        self.scalars: list[str] = []  # their keys
        self.keys: tuple | None = None  # every key of the reset info, in order
        self.index = envs.start  # the env being worked on (named in errors)

    @classmethod
    def make(cls, env_id: str, kwargs: dict, envs: range, shared: dict, full_info: bool) -> _Worker:
        return cls(envs, [gym.make(env_id, **kwargs) for _ in envs], shared, full_info)

    def handle(self, message: bytes):
        """The reply to one message; an exception is replied as ``("error", env, exception, traceback)``."""
        try:
            return self.step() if message == STEP else self.command(*pickle.loads(message))
        except Exception as err:  # raised by the parent, with this traceback
            return ("error", self.index, err, traceback.format_exc())

    def close(self) -> None:
        for env in self.local:
            env.close()

    def _write(self, i: int, obs: dict) -> None:
        for key, view in self.observations:
            view[i] = obs[key]

    def _scalars_fit(self, i: int, info: dict) -> bool:
        """Whether ``info`` has the reset info's keys (in order, so the same numeric scalars); those are then
        written to env i's slots."""
        if tuple(info) != self.keys:
            return False
        try:
            self.shared["info"][i, : len(self.scalars)] = [info[k] for k in self.scalars]
        except (TypeError, ValueError):  # a value that is no longer a number
            return False
        return True

    def step(self) -> list:
        """Step every env (or reset it, the step after its episode ended); the infos that travel pickled."""
        shared, extras = self.shared, []
        for j, env in enumerate(self.local):
            i = self.index = self.envs.start + j
            if self.ended[j]:  # next-step autoreset
                obs, info = env.reset()
                reward, terminated, truncated = 0.0, False, False
            else:
                obs, reward, terminated, truncated, info = env.step(shared["actions"][i].copy())
            self._write(i, obs)
            shared["reward"][i], shared["terminated"][i], shared["truncated"][i] = reward, terminated, truncated
            fits = self._scalars_fit(i, info)
            if self.full_info or self.ended[j] or terminated or truncated or not fits:
                extras.append((i, info, fits))
            self.ended[j] = terminated or truncated
        return extras

    def command(self, name: str, *args):
        if name == "reset":
            seeds, options = args
            infos = []
            for j, env in enumerate(self.local):
                i = self.index = self.envs.start + j
                obs, info = env.reset(seed=seeds[i], options=options)
                self._write(i, obs)
                infos.append((i, info, False))
                self.ended[j] = False
            first = infos[0][1]
            self.schema = [(k, d) for k, v in first.items() if (d := _scalar_dtype(v)) is not None]
            if len(self.schema) > MAX_INFO_SCALARS:  # more than the slots: every info travels pickled
                self.schema = []
            self.scalars, self.keys = [k for k, _ in self.schema], tuple(first) if self.schema else None
            for i, info, _ in infos:
                self._scalars_fit(i, info)
            return self.schema, infos
        if name == "call":
            attribute, call_args, call_kwargs = args
            values = []
            for j, env in enumerate(self.local):
                self.index = self.envs.start + j
                value = env.get_wrapper_attr(attribute)
                values.append(value(*call_args, **call_kwargs) if callable(value) else value)
            return values
        raise InvalidParameterError(f"unknown vector env command {name!r}")
