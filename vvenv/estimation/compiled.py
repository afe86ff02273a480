"""The generated C step compiled with the system C compiler and run through ctypes: ``CompiledEstimator``.

Why generated C through ``ctypes`` rather than numba, cython or a C extension: it adds no runtime dependency
(``ctypes`` is in the standard library; only a C compiler, and only for ``CompiledEstimator``), it needs no
build step at install time, and the code that runs fast in Python is the very code a vehicle team compiles
for its ECU (the same C, ``real`` = ``double`` instead of ``float``), so the fast path is also the test of the
export. numba would be a large dependency (llvmlite) tied to numpy versions, and would test a different
implementation than the one deployed.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
from pathlib import Path

import numpy as np

from vvenv.compiler import cache_dir as _cache_dir
from vvenv.compiler import compile_shared
from vvenv.errors import CompilerNotFoundError, InvalidParameterError
from vvenv.estimation.c_export import c_source
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.estimation.identify import PhysicsSigma, Stiffness, StiffnessIdentifier, guard_reason
from vvenv.estimation.loading import load_estimator
from vvenv.estimation.online import outputs_of_artifact
from vvenv.estimation.protocol import Estimate
from vvenv.estimation.vehicle import EstimatorVehicle

COMPILE_FLAGS = ("-std=c99", "-O3", "-ffp-contract=off")  # no FMA: the bits of numpy


class CompiledEstimator:
    """``OnlineEstimator`` as compiled C: the double-precision ``c_source`` of the artifact and the car, built
    with the system C compiler at first use (cached by the hash of the source) and called through ``ctypes``.

    ``step`` takes and returns what ``OnlineEstimator.step`` does (and equals it to rounding, ~1e-15 m/s);
    ``run`` does a whole log in one C call. The C code is the very code of the ECU export with ``double``.

    Args:
        artifact: an ``EstimatorArtifact``, ``"fnn"`` or the path of an estimator ``.npz``.
        vehicle: an ``EstimatorVehicle`` or what ``EstimatorVehicle.load`` takes, as for ``OnlineEstimator``.
        cache_dir: where compiled libraries are kept (``vvenv.compiler.cache_dir``: ~/.cache/vvenv/compiled,
            $VVENV_CACHE_DIR).
            $VVENV_CACHE_DIR).
        compiler: the C compiler (default $CC, else cc, gcc or clang on the PATH).

    Raises:
        CompilerNotFoundError: no C compiler (the message names the fix); CompilationError: it failed.
    """

    backend = "compiled"
    _built: dict = {}  # (artifact, car, cache, compiler) -> (artifact, header, source, library): built once a process

    def __init__(self, artifact, vehicle, cache_dir=None, compiler: str | None = None):
        if isinstance(artifact, str | Path):
            artifact = load_estimator(artifact)
        self.vehicle = vehicle = EstimatorVehicle.load(vehicle)
        folder = _cache_dir(cache_dir)  # (resolved now: $VVENV_CACHE_DIR may have changed since)
        key = (
            id(artifact),
            json.dumps(vehicle.to_dict(), sort_keys=True),
            str(folder),
            compiler,
            os.environ.get("CC"),
        )
        if key not in self._built or not self._built[key][3].exists():  # (a cache folder can be emptied)
            header, source = c_source(artifact, vehicle, real="double")  # refuses an ensemble
            try:
                library = compile_shared(
                    "vvenv_estimator", source, COMPILE_FLAGS, folder, compiler, {"vvenv_estimator.h": header}
                )
            except CompilerNotFoundError as err:
                hint = "or use vvenv.estimation.OnlineEstimator (numpy, no compiler)"
                raise CompilerNotFoundError(f"{err}; {hint}") from err
            self._built[key] = (artifact, header, source, library)  # the artifact kept alive: its id stays its own
        _, self.header, self.source, self.library_path = self._built[key]
        self.artifact = artifact
        self.spec = artifact.feature_spec
        self._extras = ExtraOutputs(artifact, vehicle)
        self.outputs = outputs_of_artifact(artifact)
        lib = ctypes.CDLL(str(self.library_path))
        state_p, real_p = ctypes.c_void_p, ctypes.POINTER(ctypes.c_double)
        lib.vvenv_state_size.restype = ctypes.c_ulong
        lib.vvenv_state_size.argtypes = []
        lib.vvenv_reset.restype = None
        lib.vvenv_reset.argtypes = [state_p]
        lib.vvenv_step.restype = ctypes.c_int
        lib.vvenv_step.argtypes = [state_p, real_p, real_p]
        lib.vvenv_run.restype = ctypes.c_long
        lib.vvenv_run.argtypes = [state_p, ctypes.c_long, real_p, real_p]
        lib.vvenv_run_extra.restype = ctypes.c_long
        lib.vvenv_run_extra.argtypes = [state_p, ctypes.c_long, real_p, real_p]
        lib.vvenv_extra.restype = None
        lib.vvenv_extra.argtypes = [state_p, real_p]
        lib.vvenv_masked.restype = ctypes.c_ulong
        lib.vvenv_masked.argtypes = [state_p, ctypes.c_int]
        self._lib = lib
        self.state_size = int(lib.vvenv_state_size())
        self._state = (ctypes.c_double * -(-self.state_size // 8))()  # 8-byte aligned, zeroed
        self._state_p = ctypes.cast(self._state, ctypes.c_void_p)
        self._in = (ctypes.c_double * 8)()
        self._out = (ctypes.c_double * 2)()
        self._extra = (ctypes.c_double * self._extras.width)()
        self._step = lib.vvenv_step
        self.reset()

    def reset(self) -> None:
        """Forget the past (a new episode): the identification starts again too (a new ``CompiledEstimator`` per
        car; ``OnlineEstimator.reset(keep_stiffness=True)`` carries it from log to log)."""
        self._lib.vvenv_reset(self._state_p)
        self.sigma: tuple[float, float] | None = None  # as OnlineEstimator's, after each step
        self.stiffness = None
        self.fault = ""
        self.faults: dict[str, int] = {}
        self._held = False

    def _read_extra(self, row, count: bool = True) -> None:
        """sigma, stiffness and the guard's reason from one row of ``vvenv_extra`` (``count``: in ``faults``)."""
        code = int(row[-1])
        self.fault = guard_reason(code)
        if code and count:
            self.faults[self.fault] = self.faults.get(self.fault, 0) + 1
        self.sigma, self.stiffness = self._extras.of_row(list(row))
        if self._extras.physics:
            self._held = bool(row[11])

    def step(self, ax: float, ay: float, r: float, steering_wheel_angle: float, omega) -> Estimate:
        """Estimates [m/s] for this sample; call once per sample, in order (as ``OnlineEstimator.step``)."""
        buf = self._in
        w0, w1, w2, w3 = omega
        buf[:] = (ax, ay, r, steering_wheel_angle, w0, w1, w2, w3)
        out = self._out
        if self._step(self._state_p, buf, out) == 1:
            raise InvalidParameterError(f"non-finite sensor values: {list(buf)}")
        self._lib.vvenv_extra(self._state_p, self._extra)
        self._read_extra(self._extra)
        return Estimate(out[0], out[1], self.sigma, self.stiffness, self.fault)

    @property
    def status(self) -> dict:
        """What the plausibility gate masked since ``reset``, per channel, and the guard's checks of the channels
        (as ``OnlineEstimator.status``: ``"gate"``, ``"channels"``, a physics model's ``"identification"``)."""
        counts = {n: int(self._lib.vvenv_masked(self._state_p, i)) for i, n in enumerate(INPUT_SIGNALS)}
        out = {"gate": {"masked": {n: c for n, c in counts.items() if c}}}
        out["channels"] = {"faults": dict(self.faults), "now": self.fault}
        if self._extras.physics:
            out["identification"] = {"faults": dict(self.faults), "now": self.fault, "held": self._held}
        return out

    def run(self, inputs) -> np.ndarray:
        """(n, 2) vx_hat, vy_hat [m/s] for (n, 8) inputs in the order of ``features.INPUT_SIGNALS``, in one C
        call, continuing from the current state (as n calls of ``step``; ``reset`` first for a new log)."""
        x = np.ascontiguousarray(inputs, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 8:
            raise InvalidParameterError(f"inputs must be (samples, 8) in the order {INPUT_SIGNALS}, got {x.shape}")
        return self.run_all(x)[0][:, :2]

    def run_all(self, inputs) -> tuple[np.ndarray, np.ndarray]:
        """``run`` with everything the model reports: ``(out, fault)``; out (n, k): vx_hat, vy_hat [m/s], then
        vx_std, vy_std [m/s] where the model carries a sigma and c_front, c_rear, c_front_std, c_rear_std [N/rad]
        for a physics model (the columns of ``vvenv estimate``); fault (n,) the guard's code per sample (0: none,
        else ``GUARD_REASONS[code - 1]``). ``sigma``, ``stiffness`` and ``status`` are then the last sample's."""
        x = np.ascontiguousarray(inputs, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 8:
            raise InvalidParameterError(f"inputs must be (samples, 8) in the order {INPUT_SIGNALS}, got {x.shape}")
        raw = np.empty((len(x), 2 + self._extras.width))
        real_p = ctypes.POINTER(ctypes.c_double)
        done = self._lib.vvenv_run_extra(self._state_p, len(x), x.ctypes.data_as(real_p), raw.ctypes.data_as(real_p))
        if done < len(x):
            raise InvalidParameterError(f"non-finite sensor values in sample {done}: {x[done]}")
        fault = raw[:, -1].astype(np.int64)
        for code, n in zip(*np.unique(fault[fault > 0], return_counts=True), strict=True):
            self.faults[guard_reason(code)] = self.faults.get(guard_reason(code), 0) + int(n)
        if len(x):
            self._read_extra(raw[-1, 2:], count=False)  # (counted above)
        columns = self._extras.columns(raw[:, 2:])
        names = self._extras.names
        return np.column_stack([raw[:, 0], raw[:, 1], *(columns[n] for n in names)]), fault


class ExtraOutputs:
    """What the C step's ``vvenv_extra`` gives, turned into what ``OnlineEstimator`` reports (its formulas:
    ``Calibration.sigma`` of the members' std, ``StiffnessIdentifier.value``, ``PhysicsSigma``)."""

    def __init__(self, artifact, vehicle: EstimatorVehicle):
        self.physics = artifact.feature_spec.physics
        self.width = 3 + 10 * self.physics
        self.calibration = artifact.calibration
        info = (artifact.info or {}).get("sigma") if self.calibration is None else None
        self.physics_sigma = PhysicsSigma(**info) if self.physics and info else None
        self.sigma = self.calibration is not None or self.physics_sigma is not None
        self.names = outputs_of_artifact(artifact).columns
        if self.physics:
            ident = StiffnessIdentifier(vehicle, artifact.feature_spec.rate_hz)
            self.theta_floor = 0.05 * np.asarray(ident.rls.theta0[:2])  # never infinite stiffness (value's floor)
            self.floor = self.theta_floor.tolist()
            self.source = "identified" if ident.given is None else "given"
            self.lr = vehicle.lr

    def columns(self, extra: np.ndarray) -> dict[str, np.ndarray]:
        """The columns of ``names`` for rows of ``vvenv_extra``."""
        out = {}
        if self.physics:
            theta = np.maximum(extra[:, 2:4], self.theta_floor)  # (rear, front)
            std = np.sqrt(np.maximum(extra[:, 5:7], 0.0)) / (theta * theta)
            out |= {"c_front": 1.0 / theta[:, 1], "c_rear": 1.0 / theta[:, 0]}
            out |= {"c_front_std": std[:, 1], "c_rear_std": std[:, 0]}
        if self.calibration is not None:
            out["vx_std"] = self.calibration["vx"].sigma(np.sqrt(extra[:, 0]))
            out["vy_std"] = self.calibration["vy"].sigma(np.sqrt(extra[:, 1]))
        elif self.physics_sigma is not None:
            slip = np.abs(extra[:, 8] - self.lr * extra[:, 9])
            rel = np.sqrt(np.maximum(extra[:, 5], 0.0)) / np.maximum(extra[:, 2], self.theta_floor[0])
            out["vx_std"] = np.full(len(extra), self.physics_sigma.vx_a)
            out["vy_std"] = self.physics_sigma.vy_std(slip, rel)
        return out

    def of_row(self, row: list[float]) -> tuple[tuple[float, float] | None, Stiffness | None]:
        """(sigma, stiffness) after the sample of one row: ``columns``' formulas on floats (the same IEEE
        operations, without the arrays: the envs' per-step path)."""
        sigma = stiffness = None
        if self.physics:
            rear, front = max(row[2], self.floor[0]), max(row[3], self.floor[1])
            stiffness = Stiffness(1.0 / front, 1.0 / rear, math.sqrt(max(row[6], 0.0)) / (front * front),
                                  math.sqrt(max(row[5], 0.0)) / (rear * rear), int(row[10]), self.source, row[4],
                                  math.sqrt(max(row[7], 0.0)))  # fmt: skip
        if self.calibration is not None:
            spread = (math.sqrt(row[0]), math.sqrt(row[1]))
            sigma = (float(self.calibration["vx"].sigma(spread[0])), float(self.calibration["vy"].sigma(spread[1])))
        elif self.physics_sigma is not None:
            slip = abs(row[8] - self.lr * row[9])
            rel = math.sqrt(max(row[5], 0.0)) / max(row[2], self.floor[0])
            sigma = (self.physics_sigma.vx_a, float(self.physics_sigma.vy_std(slip, rel)))
        return sigma, stiffness
