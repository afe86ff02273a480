"""Fitting: the estimator of a ``TrainArgs`` trained on a split's episodes, returned with everything its training
produced (``TrainedModel``); nothing is written here (``save_model`` writes the model folder).

The vx FNN first (Eq. 3), then the vy FNN on the vx FNN's estimate (Eq. 4, Section 2.3), the RNN / GRU / CNN
baselines on the same features and samples with the same stopping rule.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from train.config import ROBUST_CLIP, ROBUST_PERCENTILE, TrainArgs
from train.data import Split, car_of, episode_id
from train.features import (
    Scaler,
    episode_signals,
    online_identification,
    physics_vy,
    vx_feature_names,
    vx_features,
    vy_feature_names,
    vy_features,
)
from train.models import Windows, fit_fnn, fit_sequence, parameter_count, save_baselines
from vvenv.estimation import EstimatorArtifact
from vvenv.estimation.features import mirror_map, wheel_velocity
from vvenv.files import write_atomic
from vvenv.provenance import source_commit

__all__ = ["SPLIT_RULE", "TrainedModel", "fit", "save_model", "training_summary"]

SPLIT_RULE = (
    "by test group: no held-out or validation test shares (row, vehicle, speed, surface, grade) with a training test"
)


@dataclass
class TrainedModel:
    """What ``fit`` returns.

    Attributes:
        artifact: the two FNNs with their feature spec and Eq. (7) scales (what ``estimator.npz`` holds).
        baselines: {kind: (vx model, vy model)} of the sequence baselines (torch modules; rnn, gru, cnn).
        history: per network the training log {estimator: {"vx": log, "vy": log}} (``models.fit_network``).
        args: the arguments it was trained with; split: the episodes by role.
        samples: training samples (augmented copies included).
    """

    artifact: EstimatorArtifact
    baselines: dict
    history: dict
    args: TrainArgs
    split: Split
    samples: int


def _biased(s, rng: np.random.Generator):
    """A copy of an episode's signals with a constant IMU bias and white noise added (augmentation)."""

    n = len(s.ax)
    return replace(
        s,
        ax=s.ax + rng.normal(0.0, 0.1) + rng.normal(0.0, 0.05, n),
        ay=s.ay + rng.normal(0.0, 0.1) + rng.normal(0.0, 0.05, n),
        r=s.r + rng.normal(0.0, 0.003) + rng.normal(0.0, 0.002, n),
    )


def _scaler(features: np.ndarray, mirror, args: TrainArgs) -> Scaler:
    perm = mirror[0] if mirror else None
    if args.robust_scaling:
        return Scaler.fit(features, perm, ROBUST_PERCENTILE, ROBUST_CLIP)
    return Scaler.fit(features, perm)


def fit(args: TrainArgs, split: Split) -> TrainedModel:
    """Train the estimator of ``args`` on ``split.train`` with early stopping on ``split.validation``
    (``split.test`` is not touched), and the baselines ``args.baselines``; returns them, writes nothing."""
    spec = args.features
    train_eps, val_eps = split.train, split.validation
    rng = np.random.default_rng(args.seed)
    base = [episode_signals(e, spec) for e in train_eps]
    signals = base + [_biased(s, rng) for _ in range(args.augment) for s in base]
    val_signals = [episode_signals(e, spec) for e in val_eps]

    # Mirror symmetry: vx even, vy odd under the mirror image of the features (a left turn and the same
    # turn to the right give the same vx and opposite vy), built into both networks.
    mirror_x = (*mirror_map(vx_feature_names(spec)), 1.0) if args.symmetric else None
    mirror_y = (*mirror_map(vy_feature_names(spec)), -1.0) if args.symmetric else None
    # vx network, Eq. (3).
    fx = [vx_features(s, spec) for s in signals]
    fx_val = [vx_features(s, spec) for s in val_signals]
    vx_scaler = _scaler(np.concatenate(fx), mirror_x, args)
    y_vx, y_vx_val = np.concatenate([s.vx for s in signals]), np.concatenate([s.vx for s in val_signals])
    x_vx, x_vx_val = vx_scaler(np.concatenate(fx)), vx_scaler(np.concatenate(fx_val))
    # A residual vx network learns vx - mean(R_eff w_i) (the wheel velocity is added back at inference).
    prior = wheel_velocity if spec.residual else (lambda f: 0.0)
    target, target_val = y_vx - prior(np.concatenate(fx)), y_vx_val - prior(np.concatenate(fx_val))
    vx_net, vx_log = fit_fnn(x_vx, target, x_vx_val, target_val, args, args.seed, "vx", mirror_x)

    def vx_estimate(f):
        return vx_net(vx_scaler(f)) + prior(f)

    # vy network, Eq. (4), on the vx network's estimate (Section 2.3).
    vx_hats, vx_hats_val = [vx_estimate(f) for f in fx], [vx_estimate(f) for f in fx_val]
    phys, phys_val = [None] * len(signals), [None] * len(val_signals)
    if spec.physics:  # the prior with the stiffness identified online per car (augmented copies: cars of their own)
        names = [car_of(e) for e in train_eps] + [f"{car_of(e)}#{j}" for j in range(args.augment) for e in train_eps]
        keys = [episode_id(e) for e in train_eps] * (1 + args.augment)
        ident = online_identification(signals, vx_hats, names, keys)
        ident_val = online_identification(
            val_signals, vx_hats_val, [car_of(e) for e in val_eps], [episode_id(e) for e in val_eps]
        )
        phys = [physics_vy(s, v, c) for s, v, c in zip(signals, vx_hats, ident, strict=True)]
        phys_val = [physics_vy(s, v, c) for s, v, c in zip(val_signals, vx_hats_val, ident_val, strict=True)]
    fy = [vy_features(s, v, spec, p) for s, v, p in zip(signals, vx_hats, phys, strict=True)]
    fy_val = [vy_features(s, v, spec, p) for s, v, p in zip(val_signals, vx_hats_val, phys_val, strict=True)]
    vy_scaler = _scaler(np.concatenate(fy), mirror_y, args)
    y_vy, y_vy_val = np.concatenate([s.vy for s in signals]), np.concatenate([s.vy for s in val_signals])
    x_vy, x_vy_val = vy_scaler(np.concatenate(fy)), vy_scaler(np.concatenate(fy_val))
    if spec.physics:  # a physics network learns vy - vy_phys (the prior is added back at inference)
        y_vy, y_vy_val = y_vy - np.concatenate(phys), y_vy_val - np.concatenate(phys_val)
    vy_net, vy_log = fit_fnn(x_vy, y_vy, x_vy_val, y_vy_val, args, args.seed + 1, "vy", mirror_y)
    artifact = EstimatorArtifact(
        vx_net,
        vy_net,
        vx_scaler.maxima,
        vy_scaler.maxima,
        spec=asdict(spec)
        | {
            "vx_features": vx_feature_names(spec),
            "vy_features": vy_feature_names(spec),
            "clip": ROBUST_CLIP if args.robust_scaling else None,
        },
        info={"training_vehicles": _vehicles(train_eps), "train_episodes": len(train_eps), "seed": args.seed},
    )
    history = {"fnn": {"vx": vx_log, "vy": vy_log}}

    # Baselines on the same samples (the same features, scaled alike), with the same stopping rule.
    baselines = {}
    for kind in args.baselines:
        wx = Windows([vx_scaler(f) for f in fx], args.window)
        wx_val = Windows([vx_scaler(f) for f in fx_val], args.window)
        mx, log_x = fit_sequence(kind, wx, target, wx_val, target_val, args, args.seed, "vx")  # as the FNN's
        wy = Windows([vy_scaler(f) for f in fy], args.window)
        wy_val = Windows([vy_scaler(f) for f in fy_val], args.window)
        my, log_y = fit_sequence(kind, wy, y_vy, wy_val, y_vy_val, args, args.seed + 1, "vy")
        baselines[kind] = (mx, my)
        history[kind] = {"vx": log_x, "vy": log_y}
    return TrainedModel(artifact, baselines, history, args, split, int(len(y_vx)))


def _vehicles(episodes) -> list:
    return sorted({e.metadata.get("vehicle") for e in episodes})


def training_summary(model: TrainedModel, excluded: list[dict] = (), wall_s: float = 0.0) -> dict:
    """What ``training.json`` holds: the arguments, the split, the excluded recordings (``excluded``), the
    samples, the training logs and times (``wall_s`` [s]: the whole run), the parameter counts and the training
    vehicles."""
    split, history = model.split, model.history
    vx, vy = model.artifact.vx, model.artifact.vy
    return {
        "commit": source_commit(),
        "args": model.args.to_dict(),
        "split": SPLIT_RULE,
        "train_episodes": [str(e.path) for e in split.train],
        "validation_episodes": [str(e.path) for e in split.validation],
        "test_episodes": [str(e.path) for e in split.test],
        "test_ids": [episode_id(e) for e in split.test],
        "train_ids": [episode_id(e) for e in split.train],
        "excluded": list(excluded),
        "samples": model.samples,
        "fnn_wall_s": history["fnn"]["vx"]["wall_s"] + history["fnn"]["vy"]["wall_s"],
        "wall_s": wall_s,
        "budgets": history,
        "parameters": {
            "fnn": {"vx": vx.parameters, "vy": vy.parameters},
            **{k: {"vx": parameter_count(a), "vy": parameter_count(b)} for k, (a, b) in model.baselines.items()},
        },
        "training_vehicles": _vehicles(split.train),
    }


def save_model(model: TrainedModel, out, excluded: list[dict] = (), wall_s: float = 0.0) -> dict:
    """Write the model folder ``out``: ``estimator.npz`` (both FNNs, numpy), ``baselines.pt``, ``split.json`` and
    ``training.json`` (``training_summary``, returned)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model.artifact.save(out / "estimator.npz")
    save_baselines(out / "baselines.pt", model.baselines)
    summary = training_summary(model, excluded, wall_s)
    split = {"train": summary["train_episodes"], "validation": summary["validation_episodes"]}
    write_atomic(out / "split.json", json.dumps(split | {"test": summary["test_episodes"]}, indent=1))
    write_atomic(out / "training.json", json.dumps(summary, indent=1))
    return summary
