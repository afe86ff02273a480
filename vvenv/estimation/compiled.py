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
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from vvenv.errors import InvalidParameterError
from vvenv.estimation.c_export import ExportError, c_source
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.estimation.loading import load_estimator

COMPILE_FLAGS = ("-std=c99", "-O2", "-shared", "-fPIC", "-ffp-contract=off")  # no FMA: the bits of numpy
COMPILERS = ("cc", "gcc", "clang")


class CompilerNotFoundError(ExportError):
    """``CompiledEstimator`` found no C compiler."""


class CompilationError(ExportError):
    """The C compiler failed on the generated source."""


def _cache_dir(cache_dir=None) -> Path:
    """``cache_dir``, else $VVENV_CACHE_DIR, else $XDG_CACHE_HOME/vvenv/compiled (~/.cache/vvenv/compiled); a
    per-user temporary folder when that cannot be written."""
    if cache_dir is None:
        env = os.environ.get("VVENV_CACHE_DIR")
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        cache_dir = Path(env) if env else base / "vvenv" / "compiled"
    path = Path(cache_dir)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=path, delete=True)
        probe.close()
        return path
    except OSError:
        fallback = Path(tempfile.gettempdir()) / f"vvenv-compiled-{os.getuid() if hasattr(os, 'getuid') else 'user'}"
        fallback.mkdir(parents=True, exist_ok=True)
        return fallback


def find_compiler(compiler: str | None = None) -> str:
    """The C compiler's path: ``compiler``, else $CC, else the first of cc, gcc, clang on the PATH;
    ``CompilerNotFoundError`` naming the fix when there is none."""
    wanted = [compiler] if compiler else [os.environ["CC"]] if os.environ.get("CC") else list(COMPILERS)
    for name in wanted:
        found = shutil.which(name)
        if found:
            return found
    raise CompilerNotFoundError(
        f"no C compiler found (looked for {', '.join(wanted)} on the PATH); CompiledEstimator compiles the generated "
        "C step at first use: install one (Debian/Ubuntu: apt-get install gcc; Fedora: dnf install gcc; macOS: "
        "xcode-select --install; Windows: MinGW-w64 gcc), or set CC / pass compiler= to its path, or use "
        "vvenv.estimation.OnlineEstimator (numpy, no compiler)"
    )


def compile_shared(header: str, source: str, cache_dir=None, compiler: str | None = None) -> Path:
    """The shared library of the generated C (header + source), compiled once per source, compiler and flags
    into the cache (``cc -O2 -shared -fPIC``) and reused after."""
    folder = _cache_dir(cache_dir)
    key_text = "\0".join((header, source, " ".join(COMPILE_FLAGS), compiler or os.environ.get("CC", "")))
    key = hashlib.sha256(key_text.encode()).hexdigest()[:20]
    library = folder / f"vvenv_{key}.so"
    if library.exists():
        return library
    cc = find_compiler(compiler)
    work = None
    try:
        work = Path(tempfile.mkdtemp(prefix="build_", dir=folder))
        (work / "vvenv_estimator.h").write_text(header)
        (work / "vvenv_estimator.c").write_text(source)
    except OSError as err:
        if work is not None:
            shutil.rmtree(work, ignore_errors=True)
        raise CompilationError(f"cannot write the C source to build in {folder}: {err.strerror or err}") from err
    try:
        built = work / library.name
        cmd = [cc, *COMPILE_FLAGS, "-o", str(built), str(work / "vvenv_estimator.c")]
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        except (OSError, subprocess.SubprocessError) as err:
            raise CompilationError(f"{' '.join(cmd)} could not run: {err}") from err
        if done.returncode != 0:
            raise CompilationError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr.strip()[-4000:]}")
        os.replace(built, library)  # atomic: a concurrent process sees the whole library or none
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return library


class CompiledEstimator:
    """``OnlineEstimator`` as compiled C: the double-precision ``c_source`` of the artifact and the car, built
    with the system C compiler at first use (cached by the hash of the source) and called through ``ctypes``.

    ``step`` takes and returns what ``OnlineEstimator.step`` does (and equals it to rounding, ~1e-15 m/s);
    ``run`` does a whole log in one C call. The C code is the very code of the ECU export with ``double``.

    Args:
        artifact: an ``EstimatorArtifact``, ``"default"`` or the path of an estimator ``.npz``.
        vehicle: the car's parameters (``VehicleParams`` or a dict), as for ``OnlineEstimator``.
        cache_dir: where compiled libraries are kept (default ``~/.cache/vvenv/compiled``, $VVENV_CACHE_DIR).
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
            library = compile_shared(header, source, folder, compiler)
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
