"""Training and evaluation of the paper's estimators and the baselines on recorded campaigns: the two edges that
read and write model folders, composed of the parts that do not.

``train(TrainArgs(...))`` loads the recordings (``train.data``), holds out whole test groups and a validation
share of the rest (``train.data.split``), fits the FNNs and the RNN / GRU / CNN baselines
(``train.fit.fit``) and writes the model folder (``train.fit.save_model``: ``estimator.npz``, ``baselines.pt``,
``split.json``, ``training.json``). ``evaluate(model_dir, data)`` scores every estimator
(``train.evaluate.evaluate_model``) and writes ``report.md``, ``report.json`` and PNG plots
(``train.reporting.write_report``).
"""

from __future__ import annotations

import time
from pathlib import Path

from train.config import TrainArgs
from train.data import load_episodes, split
from train.evaluate import evaluate_model
from train.fit import fit, save_model
from train.reporting import write_report

__all__ = ["TrainArgs", "evaluate", "train"]


def train(args: TrainArgs, episodes: list | None = None) -> dict:
    """Train everything of ``args`` and write the model folder ``args.out``; returns the training summary (what
    ``training.json`` holds). ``episodes``: the recordings of ``args.data`` already loaded (``load_episodes``),
    to train several models on one load."""
    start = time.perf_counter()
    if episodes is None:
        episodes, excluded = load_episodes(args.data, args.exclude_vehicles)
    else:
        episodes, excluded = [e for e in episodes if e.metadata.get("vehicle") not in args.exclude_vehicles], []
    model = fit(args, split(episodes, args.test_share, args.validation_share, args.seed))
    return save_model(model, args.out, excluded, time.perf_counter() - start)


def evaluate(
    model_dir,
    data: list[str],
    unseen_data: list[str] = (),
    extended_data: list[str] = (),
    plots: bool = True,
    progress: bool = True,
    far_data: list[str] = (),
    outside_data: list[str] = (),
) -> dict:
    """Evaluate every estimator of ``model_dir`` (``train.evaluate.evaluate_model``: the held-out test groups of
    ``data``, the unseen, extended, far and outside campaigns) and write ``report.json``, ``report.md`` and, with
    ``plots``, the trace PNGs into it; returns the report."""
    report, traces = evaluate_model(model_dir, data, unseen_data, extended_data, progress, far_data, outside_data)
    write_report(Path(model_dir), report, traces, plots)
    return report
