"""Finding and reading estimator files: the shipped ones by name, either kind of file (one estimator or an
ensemble) by its header. Below ``online`` so that the online estimator can take a name or a path too."""

from __future__ import annotations

from pathlib import Path

from vvenv.errors import InvalidParameterError
from vvenv.estimation.ensemble import ENSEMBLE_FORMAT, EnsembleArtifact
from vvenv.estimation.fnn import EstimatorArtifact, read_header, read_npz

DEFAULT_ESTIMATOR = Path(__file__).resolve().parent.parent / "data" / "default_estimator.npz"
# The shipped ensemble (``train.ensemble``): estimates with a calibrated standard deviation.
DEFAULT_ENSEMBLE = Path(__file__).resolve().parent.parent / "data" / "default_ensemble.npz"
# The shipped hybrid (``FeatureSpec.physics``): the vy network corrects the physics of the car's rear-axle
# stiffness, given in the vehicle parameters or identified while it drives.
PHYSICS_ESTIMATOR = Path(__file__).resolve().parent.parent / "data" / "default_physics.npz"
SHIPPED = {"default": DEFAULT_ESTIMATOR, "ensemble": DEFAULT_ENSEMBLE, "physics": PHYSICS_ESTIMATOR}


def resolve_estimator(model) -> Path:
    """``"default"`` (the estimator shipped in the package), ``"ensemble"`` (the shipped ensemble, with
    uncertainty), ``"physics"`` (the shipped hybrid that knows the car's axle stiffness) or a path to an
    ``estimator.npz`` / ``ensemble.npz``."""
    path = SHIPPED.get(str(model), Path(model))
    if not path.exists():
        raise InvalidParameterError(
            f"estimator file {path} does not exist; use 'default', 'ensemble', 'physics', 'kf', 'rear_axle' (vvenv "
            "estimate) or a trained estimator.npz / ensemble.npz"
        )
    return path


def load_estimator(model) -> EstimatorArtifact | EnsembleArtifact:
    """The artifact of ``model``: ``"default"``, ``"ensemble"``, a path (of either kind of file, told apart by
    its header; the file is read once), or an ``EstimatorArtifact`` / ``EnsembleArtifact`` (returned as is)."""
    if isinstance(model, EstimatorArtifact | EnsembleArtifact):
        return model
    path = resolve_estimator(model)
    arrays = read_npz(path)
    if read_header(arrays, path).get("format") == ENSEMBLE_FORMAT:
        return EnsembleArtifact.from_arrays(arrays, path)
    return EstimatorArtifact.from_arrays(arrays, path)
