"""The estimator out of Python, in three modules (this one gathers their names):

- ``vvenv.estimation.c_export``: ``c_source(artifact, vehicle, real="float")``, a header and a source of the
  *whole* online step of ``OnlineEstimator`` for one car (the fixed C of ``vvenv/estimation/c`` and the constants
  of the model): an ECU export, dependency-free C99, no malloc, no libm, the state one caller-owned struct;
- ``vvenv.estimation.onnx_export``: ``onnx_model(artifact)``, the two networks as one ONNX graph;
- ``vvenv.estimation.compiled``: ``CompiledEstimator(artifact, vehicle)``, the double-precision C compiled with
  the system compiler and run through ``ctypes`` (``step`` like ``OnlineEstimator``, equal to it to ~1e-15 m/s,
  and ``run`` for a whole log in one call).
"""

from __future__ import annotations

from vvenv.compiler import compile_shared, find_compiler
from vvenv.errors import CompilationError, CompilerNotFoundError
from vvenv.estimation.c_export import ExportError, c_source, model_header
from vvenv.estimation.compiled import COMPILE_FLAGS, CompiledEstimator
from vvenv.estimation.onnx_export import onnx_model

__all__ = [
    "COMPILE_FLAGS",
    "CompilationError",
    "CompiledEstimator",
    "CompilerNotFoundError",
    "ExportError",
    "c_source",
    "compile_shared",
    "find_compiler",
    "model_header",
    "onnx_model",
]
