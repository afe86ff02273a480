"""The velocity estimator at run time (numpy only): the features of the paper's Eqs. (3), (4) and (7), the
FNN artifact, the causal online estimator, batch inference on many rows (``BatchEstimator``, compiled where a C
compiler is found) and the metrics. The envs, ``vvenv estimate``, the online loop and ``train/`` all use this one
implementation.
"""

from __future__ import annotations

from vvenv.estimation.batch import BatchEstimator
from vvenv.estimation.ensemble import EnsembleArtifact
from vvenv.estimation.fnn import ArtifactError, EstimatorArtifact, NumpyFNN
from vvenv.estimation.loading import (
    DEFAULT_ENSEMBLE,
    DEFAULT_MODEL,
    FNN_ESTIMATOR,
    load_estimator,
    resolve_estimator,
    resolve_model,
)
from vvenv.estimation.metrics import nrms, rmse
from vvenv.estimation.online import OnlineEstimator

__all__ = [
    "BatchEstimator",
    "DEFAULT_ENSEMBLE",
    "DEFAULT_MODEL",
    "FNN_ESTIMATOR",
    "ArtifactError",
    "EnsembleArtifact",
    "EstimatorArtifact",
    "NumpyFNN",
    "OnlineEstimator",
    "load_estimator",
    "nrms",
    "resolve_estimator",
    "resolve_model",
    "rmse",
]
