"""One way to get an online estimator for one car: ``make_estimator`` picks the backend and keeps its cache.

Both backends take the same samples and give the same estimates (tested within 1e-9 m/s):

- ``"numpy"``: ``OnlineEstimator``, the reference; every model (one estimator or an ensemble, physics models
  with the stiffness identified online, the fault monitor and the bias compensation);
- ``"compiled"``: ``CompiledEstimator``, the generated C step through ctypes (~30x faster per sample), for every
  model (one estimator or an ensemble, with its sigma; a physics model with its identification) without the
  monitor or the bias compensation, which are numpy only.

``"auto"`` takes the compiled step where it covers the model and a C compiler builds it, else numpy. The model
``"kf"`` is the single-track Kalman filter (``FilterEstimator``, compiled or numpy alike), ``"rear_axle"`` the
rear-axle filter with its stiffness identified online (``vvenv.estimation.rear_axle``, numpy). Every estimator it
returns is an ``Estimator`` (``vvenv.estimation.protocol``): ``reset()``, ``step(ax, ay, r, steering_wheel_angle,
omega) -> (vx_hat, vy_hat)``, ``run_all(inputs)``, ``sigma``, ``stiffness``, ``fault``, ``status``, ``backend``
and ``outputs``, what it reports besides the velocities (``outputs_of(model)`` before one is made).
"""

from __future__ import annotations

from vvenv.errors import CompilerError, InvalidParameterError
from vvenv.estimation.export import CompiledEstimator, ExportError
from vvenv.estimation.filter_estimator import FILTER_MODELS, FILTER_OUTPUTS, FilterEstimator
from vvenv.estimation.loading import load_estimator, resolve_model
from vvenv.estimation.online import OnlineEstimator, outputs_of_artifact
from vvenv.estimation.protocol import Outputs, check_backend_name
from vvenv.estimation.vehicle import EstimatorVehicle


def compiled_covers(monitor: bool = False, bias_compensation: bool = False) -> bool:
    """Whether the compiled step computes everything the numpy estimator would report: every model, without the
    monitor and the bias compensation (numpy only)."""
    return not (monitor or bias_compensation)


def check_backend(backend: str, monitor: bool = False, bias_compensation: bool = False) -> None:
    """``InvalidParameterError`` for an unknown backend, or ``"compiled"`` where it does not cover the model."""
    check_backend_name(backend)
    if backend == "compiled" and not compiled_covers(monitor, bias_compensation):
        raise InvalidParameterError(
            "the compiled step covers every model but not the monitor or the bias compensation; use backend='numpy' "
            "or 'auto'"
        )


def check_safeguards(model, monitor: bool = False, bias_compensation: bool = False) -> None:
    """``InvalidParameterError`` naming the fix when the monitor or the bias compensation is asked of a filter
    (``"default"`` is the rear-axle filter): they run with the trained networks only."""
    name = resolve_model(model)
    if str(name) in FILTER_MODELS and (monitor or bias_compensation):
        told = f"{model!r} (the rear-axle filter)" if model == "default" else repr(model)
        raise InvalidParameterError(
            f"the monitor and the bias compensation run with a trained network, not {told}: use the model 'fnn' or "
            "'ensemble' with them"
        )


def make_estimator(
    model,
    vehicle,
    backend: str = "auto",
    monitor: bool = False,
    bias_compensation: bool = False,
    flat_road: bool = False,
):
    """A fresh online estimator of ``model`` for ``vehicle`` (a new episode's state).

    Args:
        model: ``"default"`` (``loading.DEFAULT_MODEL``: the rear-axle filter), ``"rear_axle"`` or ``"kf"`` (a
            filter: ``FilterEstimator``, no artifact, the car's parameters), or an artifact or what
            ``load_estimator`` takes (``"fnn"``, ``"ensemble"``, ``"physics"``, a path).
        vehicle: an ``EstimatorVehicle`` or what ``EstimatorVehicle.load`` takes (a catalog name, a params.json, a
            dict, a ``VehicleParams``).
        backend: ``"auto"``, ``"numpy"`` or ``"compiled"`` (see the module docstring).
        monitor, bias_compensation, flat_road: the safeguards of ``OnlineEstimator`` (numpy only).

    Raises:
        InvalidParameterError: an unknown backend, or ``"compiled"`` for a model or safeguards it does not cover;
        CompilerNotFoundError / CompilationError: ``"compiled"`` and no compiler, or it failed.
    """
    check_backend(backend, monitor, bias_compensation)
    vehicle = EstimatorVehicle.load(vehicle)  # read and checked once: every part takes this record
    model = resolve_model(model)
    if str(model) in FILTER_MODELS:
        check_safeguards(model, monitor, bias_compensation)
        return FilterEstimator(vehicle, backend=backend, core=str(model))
    artifact = load_estimator(model)
    if backend != "numpy" and compiled_covers(monitor, bias_compensation):
        try:
            return CompiledEstimator(artifact, vehicle)
        except (CompilerError, ExportError, OSError):  # no compiler, it failed, no cache: numpy computes the same
            if backend == "compiled":
                raise
    return OnlineEstimator(artifact, vehicle, monitor, bias_compensation, flat_road=flat_road)


def outputs_of(model) -> Outputs:
    """What ``make_estimator(model, ...)``'s estimators report besides the velocities (before one is made)."""
    model = resolve_model(model)
    if str(model) in FILTER_MODELS:
        return FILTER_OUTPUTS[str(model)]
    return outputs_of_artifact(load_estimator(model))
