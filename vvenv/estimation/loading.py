"""Finding and reading estimator files: the shipped ones by name, either kind of file (one estimator or an
ensemble) by its header. Below ``online`` so that the online estimator can take a name or a path too."""

from __future__ import annotations

from pathlib import Path

from vvenv.errors import InvalidParameterError
from vvenv.estimation.ensemble import ENSEMBLE_FORMAT, EnsembleArtifact
from vvenv.estimation.fnn import EstimatorArtifact, read_header, read_npz

# The shipped FNN pair of the paper (``--model fnn``; the file keeps the name of the time it was the default).
FNN_ESTIMATOR = Path(__file__).resolve().parent.parent / "data" / "default_estimator.npz"
# The shipped ensemble (``train.ensemble``): estimates with a calibrated standard deviation.
DEFAULT_ENSEMBLE = Path(__file__).resolve().parent.parent / "data" / "default_ensemble.npz"
# The shipped hybrid (``FeatureSpec.physics``): the vy network corrects the physics of the car's rear-axle
# stiffness, given in the vehicle parameters or identified while it drives.
PHYSICS_ESTIMATOR = Path(__file__).resolve().parent.parent / "data" / "default_physics.npz"
SHIPPED = {"fnn": FNN_ESTIMATOR, "ensemble": DEFAULT_ENSEMBLE, "physics": PHYSICS_ESTIMATOR}
# What ``"default"`` means everywhere (make_estimator, the envs, vvenv estimate, the demo): the rear-axle filter
# (``vvenv.estimation.rear_axle``): on both real cars of ../shared/real it beats every shipped network and the
# single-track filter, one log at a time from a cold start (docs/design.md, docs/real.md).
FILTER_MODEL = "kf"  # the single-track Kalman filter (``vvenv.estimation.kalman``)
REAR_AXLE_MODEL = "rear_axle"  # the rear-axle filter (``vvenv.estimation.rear_axle``)
FILTERS = (FILTER_MODEL, REAR_AXLE_MODEL)  # the models without an estimator file (``FilterEstimator``'s cores)
DEFAULT_MODEL = REAR_AXLE_MODEL


def resolve_model(model):
    """``model`` with ``"default"`` replaced by ``DEFAULT_MODEL`` (anything else as it is)."""
    return DEFAULT_MODEL if isinstance(model, str) and model == "default" else model


def resolve_estimator(model) -> Path:
    """The file of a trained model: ``"fnn"`` (the paper's networks shipped in the package), ``"ensemble"`` (the
    shipped ensemble, with uncertainty), ``"physics"`` (the shipped hybrid that knows the car's axle stiffness)
    or a path to an ``estimator.npz`` / ``ensemble.npz``.

    Raises:
        InvalidParameterError: a filter (``"default"``, ``"kf"``, ``"rear_axle"``: no file; ``make_estimator``
            takes them) or a file that does not exist, naming what is valid.
    """
    name = resolve_model(str(model))
    if name in FILTERS:
        raise InvalidParameterError(
            f"{str(model)!r} is a filter ({name}), not a trained estimator file; make_estimator, the envs and vvenv "
            f"estimate take it; the shipped networks are {', '.join(repr(k) for k in SHIPPED)}"
        )
    path = SHIPPED.get(name, Path(name))
    if not path.exists():
        raise InvalidParameterError(
            f"estimator file {path} does not exist; use 'default', 'rear_axle', 'kf' (the filters), "
            f"{', '.join(repr(k) for k in SHIPPED)} (the shipped networks) or a trained estimator.npz / ensemble.npz"
        )
    return path


def load_estimator(model) -> EstimatorArtifact | EnsembleArtifact:
    """The artifact of ``model``: ``"fnn"``, ``"ensemble"``, ``"physics"``, a path (of either kind of file, told
    apart by its header; the file is read once), or an ``EstimatorArtifact`` / ``EnsembleArtifact`` (as is)."""
    if isinstance(model, EstimatorArtifact | EnsembleArtifact):
        return model
    path = resolve_estimator(model)
    arrays = read_npz(path)
    if read_header(arrays, path).get("format") == ENSEMBLE_FORMAT:
        return EnsembleArtifact.from_arrays(arrays, path)
    return EstimatorArtifact.from_arrays(arrays, path)
