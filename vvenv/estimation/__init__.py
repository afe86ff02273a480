"""The velocity estimator at run time (numpy only): the features of the paper's Eqs. (3), (4) and (7), the
FNN artifact, the causal online estimator and the metrics. The envs, ``vvenv estimate``, the online loop and
``train/`` all use this one implementation.
"""

from __future__ import annotations

from pathlib import Path

from vvenv.errors import InvalidParameterError
from vvenv.estimation.ensemble import ENSEMBLE_FORMAT, EnsembleArtifact, file_format
from vvenv.estimation.fnn import ArtifactError, EstimatorArtifact, NumpyFNN
from vvenv.estimation.metrics import nrms, rmse
from vvenv.estimation.online import OnlineEstimator

DEFAULT_ESTIMATOR = Path(__file__).resolve().parent.parent / "data" / "default_estimator.npz"
# The shipped ensemble (``train.ensemble``): estimates with a calibrated standard deviation.
DEFAULT_ENSEMBLE = Path(__file__).resolve().parent.parent / "data" / "default_ensemble.npz"
SHIPPED = {"default": DEFAULT_ESTIMATOR, "ensemble": DEFAULT_ENSEMBLE}

__all__ = [
    "DEFAULT_ENSEMBLE",
    "DEFAULT_ESTIMATOR",
    "ArtifactError",
    "EnsembleArtifact",
    "EstimatorArtifact",
    "NumpyFNN",
    "OnlineEstimator",
    "load_estimator",
    "nrms",
    "resolve_estimator",
    "rmse",
]


def resolve_estimator(model) -> Path:
    """``"default"`` (the estimator shipped in the package), ``"ensemble"`` (the shipped ensemble, with
    uncertainty) or a path to an ``estimator.npz`` / ``ensemble.npz``."""
    path = SHIPPED.get(str(model), Path(model))
    if not path.exists():
        raise InvalidParameterError(
            f"estimator file {path} does not exist; use 'default', 'ensemble' or a trained estimator.npz / ensemble.npz"
        )
    return path


def load_estimator(model) -> EstimatorArtifact | EnsembleArtifact:
    """The artifact of ``model``: ``"default"``, ``"ensemble"``, a path (of either kind of file), or an
    ``EstimatorArtifact`` / ``EnsembleArtifact`` (returned as is)."""
    if isinstance(model, EstimatorArtifact | EnsembleArtifact):
        return model
    path = resolve_estimator(model)
    if file_format(path) == ENSEMBLE_FORMAT:
        return EnsembleArtifact.load(path)
    return EstimatorArtifact.load(path)
