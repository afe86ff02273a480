"""Batch inference of the estimator's heads on many feature rows: ``BatchEstimator``.

What it computes is ``Head.__call__`` (``vvenv.estimation.head``) row by row:

    estimate = prior(x) + sym(MLP(clip(x / maxima)))                                   (Eqs. 5-7 and ours)

through ``c/vvenv_batch.c``, compiled at first use with the system C compiler (``vvenv.compiler``, one build per
network shape, the sizes as compile-time constants) and run through ``ctypes`` on all the CPUs this process may
use (one thread per CPU, each a contiguous share of the rows; ctypes releases the GIL). The layers run in
``dtype``: float32 (the default; twice the samples per vector of float64) or float64; the Eq. (7) scaling, the
clip, the mirrored combination and the prior are computed in float64 from the float64 rows either way.

Agreement with the float64 numpy heads (tested): float64 to ~1e-15 relative (the order of the sums of a BLAS
product differs); float32 to the rounding of the weights and of 11 layers in float32 (measured ~8 float32 eps of
the output's scale, 5e-6 m/s on outputs of ~10 m/s; the tests allow 256 eps, 1.5e-4 m/s at 10 m/s). Results
are deterministic: the same rows give the same bits whatever the thread count, the block a row falls in or the
CPU's vector width (SSE2, AVX2, AVX-512F: each sample's arithmetic is the same sequence of IEEE operations; built
without -ffast-math and without FMA contraction, no -march=native).

No C compiler (or a failed build): the numpy heads themselves (float64), ``backend == "numpy"``.
"""

from __future__ import annotations

import ctypes
import math
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from vvenv.compiler import cache_dir as _cache_dir
from vvenv.compiler import compile_shared
from vvenv.errors import CompilerError, InvalidParameterError
from vvenv.estimation.c_files import c_file
from vvenv.estimation.head import Head
from vvenv.estimation.loading import load_estimator

COMPILE_FLAGS = ("-std=c99", "-O3", "-ffp-contract=off")  # no FMA, no -ffast-math: the same bits on every CPU
# The kernel is built for the widest vectors the CPU runs (``vector_flags``); the bits are those of the baseline.
VECTOR_FLAGS = {0: (), 1: ("-mavx2",), 2: ("-mavx512f",)}  # vvenv_cpu.c's levels: SSE2 (x86-64) or the arch's own
DTYPES = {"float32": "float", "float64": "double"}
BACKENDS = ("auto", "numpy", "compiled")
MIN_ROWS_PER_THREAD = 16384  # fewer rows than this per CPU: fewer threads (a thread costs ~50 us to start)


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity; all of them where the OS does not tell)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def vector_flags(cache_dir=None, compiler: str | None = None) -> tuple[str, ...]:
    """The flags that build the kernel for this CPU's widest vectors (``VECTOR_FLAGS`` of ``c/vvenv_cpu.c``'s
    level; the build cache is keyed by them, so machines sharing a cache folder each get their own build)."""
    folder = _cache_dir(cache_dir)
    key = (str(folder), compiler, os.environ.get("CC"))
    if key not in _LEVELS:
        path = compile_shared("vvenv_cpu", c_file("vvenv_cpu.c"), ("-std=c99", "-O2"), folder, compiler)
        _LEVELS[key] = int(ctypes.CDLL(str(path)).vvenv_vector_level())
    return VECTOR_FLAGS.get(_LEVELS[key], ())


_LEVELS: dict = {}  # (cache folder, compiler, $CC) -> the CPU's vector level, probed once a process


def net_header(head: Head, real: str) -> str:
    """``vvenv_batch_net.h`` for one head's network: its sizes as constants, the layer list ``LAYERS``."""
    net = head.net
    sizes = [net.weights[0].shape[1]] + [w.shape[0] for w in net.weights]
    last = len(net.weights) - 1
    layers, at = [], 0
    for i, (n_in, n_out) in enumerate(zip(sizes, sizes[1:], strict=False)):
        layers.append(f"L({i}, {n_in}, {n_out}, {int(i < last)}, {at})")
        at += n_out * (n_in + 1)
    return "\n".join(
        [
            f"/* vvenv_batch_net.h (vvenv.estimation.batch): network {' x '.join(map(str, sizes))}. Generated. */",
            f"typedef {real} vvenv_real;",
            f"#define NIN {sizes[0]}",
            f"#define MAXW {max(sizes[1:])} /* widest layer */",
            f"#define PARAMS {at} /* weights and biases, layer by layer */",
            f"#define LAYERS(L) {' '.join(layers)}",
            "",
        ]
    )


class _Kernel:
    """One head's compiled kernel: the library of its shape and its parameters in the kernel's layout
    (``flags``: the vector flags to build with, default ``vector_flags()``, those of this CPU)."""

    _libraries: dict = {}  # (header, flags, cache folder, compiler, $CC) -> ctypes library: loaded once a process

    def __init__(self, head: Head, dtype: str, cache_dir, compiler: str | None, flags: tuple[str, ...] | None = None):
        real = DTYPES[dtype]
        header = net_header(head, real)
        folder = _cache_dir(cache_dir)
        flags = (*COMPILE_FLAGS, *(vector_flags(folder, compiler) if flags is None else flags))
        key = (header, flags, str(folder), compiler, os.environ.get("CC"))
        if key not in self._libraries:
            path = compile_shared(
                "vvenv_batch", c_file("vvenv_batch.c"), flags, folder, compiler, {"vvenv_batch_net.h": header}
            )
            lib = ctypes.CDLL(str(path))
            lib.vvenv_batch.restype = None
            real_t, pointer = (ctypes.c_float if real == "float" else ctypes.c_double), ctypes.c_void_p
            lib.vvenv_batch.argtypes = (
                [ctypes.c_long, *[pointer] * 4]  # n, features, out, params, maxima
                + [ctypes.c_double, real_t, ctypes.c_int]  # clip, slope, parity
                + [pointer, pointer, ctypes.c_int, ctypes.c_int]  # perm, sign, prior_first, prior_count
            )
            self._libraries[key] = lib
        self._run = self._libraries[key].vvenv_batch
        net, dt = head.net, np.dtype(dtype)
        self.n_in = net.weights[0].shape[1]
        self.params = np.concatenate([np.r_[w.ravel(), b] for w, b in zip(net.weights, net.biases, strict=True)])
        self.params = self.params.astype(dt)
        self.maxima = np.ascontiguousarray(head.maxima, dtype=np.float64)
        self.clip, self.slope, self.parity = head.clip, net.slope, int(net.parity)
        perm, sign = (net.mirror[0], net.mirror[1]) if net.mirror is not None else (np.arange(self.n_in), 1.0)
        self.perm = np.ascontiguousarray(perm, dtype=np.intc)
        self.sign = np.broadcast_to(np.asarray(sign, dtype=dt), (self.n_in,)).copy()
        columns = head.prior_columns
        self.prior = (columns[0] if columns else 0, len(columns))

    def __call__(self, rows: np.ndarray, out: np.ndarray) -> None:
        """Estimates of ``rows`` (n, NIN) float64 C-contiguous into ``out`` (n,) float64."""
        self._run(
            len(rows),
            rows.ctypes.data,
            out.ctypes.data,
            self.params.ctypes.data,
            self.maxima.ctypes.data,
            self.clip,
            self.slope,
            self.parity,
            self.perm.ctypes.data,
            self.sign.ctypes.data,
            *self.prior,
        )


class BatchEstimator:
    """The heads of an estimator (or of every member of an ensemble) on many feature rows at once.

    Args:
        model: an ``EstimatorArtifact`` / ``EnsembleArtifact`` or what ``load_estimator`` takes (``"fnn"``,
            ``"ensemble"``, ``"physics"``, a path).
        dtype: ``"float32"`` (default) or ``"float64"``: what the layers are computed in (see the module).
        threads: threads per call (default: the CPUs this process may use, ``usable_cpus``; fewer for small
            batches, at least ``MIN_ROWS_PER_THREAD`` rows each). The results do not depend on it.
        backend: ``"auto"`` (compiled where a C compiler builds it, else numpy), ``"compiled"`` (raise instead)
            or ``"numpy"`` (the float64 heads, ``Head.__call__``).
        cache_dir, compiler: where the build is cached and which C compiler builds it (``vvenv.compiler``).

    Attributes:
        backend: ``"compiled"`` or ``"numpy"``, what runs; dtype: ``"float32"`` / ``"float64"`` (numpy: float64).

    Raises:
        InvalidParameterError: an unknown dtype or backend; CompilerNotFoundError / CompilationError: backend
        ``"compiled"`` and no compiler, or it failed.
    """

    def __init__(self, model, dtype: str = "float32", threads: int | None = None, backend: str = "auto",
                 cache_dir=None, compiler: str | None = None):  # fmt: skip
        if dtype not in DTYPES:
            raise InvalidParameterError(f"unknown batch dtype {dtype!r}; valid dtypes: {', '.join(DTYPES)}")
        if backend not in BACKENDS:
            raise InvalidParameterError(f"unknown batch backend {backend!r}; valid backends: {', '.join(BACKENDS)}")
        if threads is not None and (not isinstance(threads, int) or threads < 1):
            raise InvalidParameterError(f"threads must be a positive integer or None, got {threads!r}")
        artifact = load_estimator(model)
        self.artifact = artifact
        self.threads = threads
        members = getattr(artifact, "members", (artifact,))
        self.heads = {name: [m.heads[name] for m in members] for name in ("vx", "vy")}
        self.kernels, self.backend, self.dtype = None, "numpy", "float64"
        if backend != "numpy":
            try:
                self.kernels = {n: [_Kernel(h, dtype, cache_dir, compiler) for h in hs] for n, hs in self.heads.items()}
                self.backend, self.dtype = "compiled", dtype
            except (CompilerError, OSError):  # no compiler, it failed, no cache: the numpy heads compute the same
                if backend == "compiled":
                    raise

    def members(self, output: str, features) -> np.ndarray:
        """Every member's estimate [m/s] of ``output`` (``"vx"``: from unscaled Eq. (3) features, ``"vy"``: Eq. (4)
        and ours) for feature rows (..., n): shape (members, ...); one estimator is one member."""
        if output not in self.heads:
            raise InvalidParameterError(f"unknown output {output!r}; valid outputs: vx, vy")
        n_in = len(self.heads[output][0].features)
        x = np.asarray(features, dtype=np.float64)
        if x.ndim == 0 or x.shape[-1] != n_in:
            raise InvalidParameterError(f"{output} takes feature rows of {n_in} columns, got shape {x.shape}")
        if self.kernels is None:
            return np.stack([head(x) for head in self.heads[output]])
        rows = np.ascontiguousarray(x.reshape(-1, n_in))
        out = np.empty((len(self.heads[output]), len(rows)))
        parts = self._parts(len(rows))
        jobs = [
            (kernel, rows[part], o[part]) for kernel, o in zip(self.kernels[output], out, strict=True) for part in parts
        ]
        if len(parts) == 1:
            for kernel, share, into in jobs:
                kernel(share, into)
        else:
            with ThreadPoolExecutor(len(parts)) as pool:
                list(pool.map(lambda job: job[0](job[1], job[2]), jobs))
        return out.reshape((len(out), *x.shape[:-1]))

    def estimate(self, output: str, features) -> np.ndarray:
        """The estimate [m/s] of ``output`` for feature rows (..., n): the one estimator's (``Head.__call__``), or
        the mean of an ensemble's members."""
        members = self.members(output, features)
        return members[0] if len(members) == 1 else members.mean(axis=0)

    def _parts(self, n: int) -> list[slice]:
        """Contiguous shares of n rows, one per thread."""
        threads = self.threads or max(1, min(usable_cpus(), n // MIN_ROWS_PER_THREAD))
        edges = [math.floor(n * k / threads) for k in range(threads + 1)]
        return [slice(a, b) for a, b in zip(edges, edges[1:], strict=False) if b > a] or [slice(0, n)]
