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
import os
from pathlib import Path

import numpy as np

from vvenv.compiler import cache_dir as _cache_dir
from vvenv.compiler import compile_shared
from vvenv.errors import CompilerNotFoundError, InvalidParameterError
from vvenv.estimation.c_export import c_source
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.estimation.loading import load_estimator

COMPILE_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off")  # no FMA: the bits of numpy


class CompiledEstimator:
    """``OnlineEstimator`` as compiled C: the double-precision ``c_source`` of the artifact and the car, built
    with the system C compiler at first use (cached by the hash of the source) and called through ``ctypes``.

    ``step`` takes and returns what ``OnlineEstimator.step`` does (and equals it to rounding, ~1e-15 m/s);
    ``run`` does a whole log in one C call. The C code is the very code of the ECU export with ``double``.

    Args:
        artifact: an ``EstimatorArtifact``, ``"default"`` or the path of an estimator ``.npz``.
        vehicle: the car's parameters (``VehicleParams`` or a dict), as for ``OnlineEstimator``.
        cache_dir: where compiled libraries are kept (``vvenv.compiler.cache_dir``: ~/.cache/vvenv/compiled,
            $VVENV_CACHE_DIR).
            $VVENV_CACHE_DIR).
        compiler: the C compiler (default $CC, else cc, gcc or clang on the PATH).

    Raises:
        CompilerNotFoundError: no C compiler (the message names the fix); CompilationError: it failed.
    """

    backend = "compiled"
    sigma = None  # (the interface of OnlineEstimator: this step has neither sigma nor a stiffness to report)
    stiffness = None
    _built: dict = {}  # (artifact, car, cache, compiler) -> (artifact, header, source, library): built once a process

    def __init__(self, artifact, vehicle, cache_dir=None, compiler: str | None = None):
        if isinstance(artifact, str | Path):
            artifact = load_estimator(artifact)
        params = vehicle.to_dict() if hasattr(vehicle, "to_dict") else dict(vehicle)
        folder = _cache_dir(cache_dir)  # (resolved now: $VVENV_CACHE_DIR may have changed since)
        key = (
            id(artifact),
            json.dumps(params, sort_keys=True, default=str),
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
        lib.vvenv_masked.restype = ctypes.c_ulong
        lib.vvenv_masked.argtypes = [state_p, ctypes.c_int]
        self._lib = lib
        self.state_size = int(lib.vvenv_state_size())
        self._state = (ctypes.c_double * -(-self.state_size // 8))()  # 8-byte aligned, zeroed
        self._state_p = ctypes.cast(self._state, ctypes.c_void_p)
        self._in = (ctypes.c_double * 8)()
        self._out = (ctypes.c_double * 2)()
        self._step = lib.vvenv_step
        self.reset()

    def reset(self) -> None:
        """Forget the past (a new episode)."""
        self._lib.vvenv_reset(self._state_p)

    def step(self, ax: float, ay: float, r: float, steering_wheel_angle: float, omega) -> tuple[float, float]:
        """Estimates [m/s] for this sample; call once per sample, in order (as ``OnlineEstimator.step``)."""
        buf = self._in
        w0, w1, w2, w3 = omega
        buf[:] = (ax, ay, r, steering_wheel_angle, w0, w1, w2, w3)
        out = self._out
        if self._step(self._state_p, buf, out) == 1:
            raise InvalidParameterError(f"non-finite sensor values: {list(buf)}")
        return out[0], out[1]

    @property
    def status(self) -> dict:
        """What the plausibility gate masked since ``reset``, per channel (as ``OnlineEstimator.status``)."""
        counts = {n: int(self._lib.vvenv_masked(self._state_p, i)) for i, n in enumerate(INPUT_SIGNALS)}
        return {"gate": {"masked": {n: c for n, c in counts.items() if c}}}

    def run(self, inputs) -> np.ndarray:
        """(n, 2) vx_hat, vy_hat [m/s] for (n, 8) inputs in the order of ``features.INPUT_SIGNALS``, in one C
        call, continuing from the current state (as n calls of ``step``; ``reset`` first for a new log)."""
        x = np.ascontiguousarray(inputs, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 8:
            raise InvalidParameterError(f"inputs must be (samples, 8) in the order {INPUT_SIGNALS}, got {x.shape}")
        out = np.empty((len(x), 2))
        real_p = ctypes.POINTER(ctypes.c_double)
        done = self._lib.vvenv_run(self._state_p, len(x), x.ctypes.data_as(real_p), out.ctypes.data_as(real_p))
        if done < len(x):
            raise InvalidParameterError(f"non-finite sensor values in sample {done}: {x[done]}")
        return out
