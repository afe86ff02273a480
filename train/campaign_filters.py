"""The filters on recorded simulated campaigns, in the protocol of the real-car tables (``train.real_filters``):
every episode from a cold start, beside vy = 0, l_r r and the textbook filter given the car's stiffness.

Rows (vy; vx in the second table):
- VY0: vy = 0, vx the four wheels' mean (``wheel_speed.mean_wheel_vx``, the naive vx); LR_R: vy = l_r r.
- TEXTBOOK_GIVEN: ``kalman.TEXTBOOK`` (the filter of ``../shared/real/README.md``) given the car's true dry
  effective axle stiffness (compliance included; ``train.features.true_stiffness``); KF_GIVEN the default-tuned
  single-track filter given it; KF without it (the per-load prior).
- REAR_AXLE: the default estimator (``--model default``), cold per episode; REAR_AXLE_CAR: the same with the
  evidence of the car's other tests pooled into its prior (``rear_axle.pooled_rear_stiffness``: leave one out,
  the REAR_AXLE_LOO of the real tables; the car's own test never informs its prior); REAR_AXLE_EARLIER: with the
  evidence of the car's earlier tests only, in the campaign's order (causal: the protocol of the physics hybrid's
  column in docs/transfer.md, warm over the car's earlier tests).
- vx: MEAN (the four wheels), UNDRIVEN (the undriven axle's wheels, all four of an all-wheel drive;
  ``train.evaluate.undriven_vx``) and FILTER (the filters' vx: ``wheel_speed.wheel_vx``).

A Table 2 recording (``vvenv record --campaign table2``) is scored on its held-out tests only: the 29 tests
(whole test groups) that the training holds out (``train.data.split_groups`` with ``TrainArgs``' share and seed,
the split of every model the report trains), the "heldout" groups of docs/transfer.md; the car's other and earlier
tests of the REAR_AXLE_CAR and _EARLIER rows are then its other held-out ones (the physics column's protocol: warm
over the car's evaluated tests).

Groups are the evaluation's (``train.evaluate.report_groups``) plus one per drive layout. ``python -m
train.campaign_filters --help``; ``make report`` writes ``docs/campaign_filters.md``.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from recorders import load_dataset
from train.config import TrainArgs
from train.data import split_groups
from train.evaluate import report_groups, undriven_vx
from train.features import DatasetError, true_stiffness
from train.markdown import table
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.estimation.filter_estimator import REAR_AXLE_MODEL, filter_log
from vvenv.estimation.kalman import TEXTBOOK, with_stiffness
from vvenv.estimation.metrics import score_episode, summarise
from vvenv.estimation.rear_axle import pooled_rear_stiffness, with_rear_stiffness
from vvenv.estimation.vehicle import EstimatorVehicle
from vvenv.estimation.wheel_speed import mean_wheel_vx
from vvenv.files import write_atomic
from vvenv.provenance import machine, source_commit

VY_ROWS = ("VY0", "LR_R", "TEXTBOOK_GIVEN", "KF_GIVEN", "KF", "REAR_AXLE", "REAR_AXLE_CAR", "REAR_AXLE_EARLIER")
VX_ROWS = ("MEAN", "UNDRIVEN", "FILTER")
KINDS = ("table2", "unseen", "extended", "far", "outside")
GROUP_KIND = {"table2": "heldout"}  # the evaluation's name of a campaign's groups where it differs


def _kind(folder: Path) -> str:
    """The campaign a folder holds (its manifest's, else the folder's name), one of ``KINDS``."""
    manifest = Path(folder) / "manifest.json"
    name = json.loads(manifest.read_text()).get("campaign") if manifest.exists() else None
    for candidate in (name, Path(folder).name, Path(folder).parent.name):
        if candidate in KINDS:
            return candidate
    raise SystemExit(f"{folder}: not a recording of a campaign this table knows ({', '.join(KINDS)})")


def score_campaign(folder, show_progress: bool = True) -> dict:
    """{group: {row: [score per episode]}} (``metrics.score_episode``) of one recorded campaign folder, rows of the
    module doc."""
    kind = _kind(Path(folder))
    episodes = load_dataset(folder)
    if kind == "table2":
        episodes = held_out(episodes)
        if not episodes:
            raise DatasetError(f"{folder}: a Table 2 recording without held-out tests (the split holds out whole test "
                               "groups of rows that have 3 or more): record the whole campaign")  # fmt: skip
    kind = GROUP_KIND.get(kind, kind)
    by_car = defaultdict(list)
    for i, e in enumerate(episodes):
        by_car[e.metadata.get("vehicle")].append(i)
    evidence = {}
    scores: dict = defaultdict(lambda: defaultdict(list))
    for i, e in enumerate(tqdm(episodes, desc=f"{kind}: filters", unit="episode", disable=not show_progress)):
        signals = {c: e.select([c])[:, 0] for c in INPUT_SIGNALS}
        truth_vx, truth_vy = e.select(["vx"])[:, 0], e.select(["vy"])[:, 0]
        car = EstimatorVehicle.load(e.vehicle)
        given = with_stiffness(car, *true_stiffness(e.vehicle))
        mean_vx = mean_wheel_vx(np.stack([signals[f"omega_{w}"] for w in ("fl", "fr", "rl", "rr")], axis=1),
                                car.tire_radius)  # fmt: skip
        rear = filter_log(car, signals, core=REAR_AXLE_MODEL)
        evidence[i] = rear["estimator"].kf.evidence
        estimates = {
            "VY0": (mean_vx, np.zeros_like(mean_vx)),
            "LR_R": (mean_vx, car.lr * signals["yaw_rate"]),
            "TEXTBOOK_GIVEN": _vx_vy(filter_log(given, signals, TEXTBOOK)),
            "KF_GIVEN": _vx_vy(filter_log(given, signals)),
            "KF": _vx_vy(filter_log(car, signals)),
            "REAR_AXLE": _vx_vy(rear),
        }
        groups = _groups(e, kind)
        for row, (vx_hat, vy_hat) in estimates.items():
            score = score_episode(truth_vx, truth_vy, vx_hat, vy_hat)
            for g in groups:
                scores[g][row].append(score)
        for row, vx_hat in (("MEAN", mean_vx), ("UNDRIVEN", undriven_vx(e)), ("FILTER", rear["vx"])):
            score = score_episode(truth_vx, truth_vy, vx_hat, np.zeros_like(vx_hat))
            for g in groups:
                scores[g]["vx_" + row].append(score)
    for i, e in enumerate(episodes):  # the car's other (earlier) tests as the prior of each
        signals = {c: e.select([c])[:, 0] for c in INPUT_SIGNALS}
        same_car = by_car[e.metadata.get("vehicle")]
        for row, tests in (
            ("REAR_AXLE_CAR", [j for j in same_car if j != i]),
            ("REAR_AXLE_EARLIER", [j for j in same_car if j < i]),
        ):
            car = EstimatorVehicle.load(e.vehicle)
            if tests:
                car = with_rear_stiffness(car, *pooled_rear_stiffness(car, [evidence[j] for j in tests]))
            vx_hat, vy_hat = _vx_vy(filter_log(car, signals, core=REAR_AXLE_MODEL))
            score = score_episode(e.select(["vx"])[:, 0], e.select(["vy"])[:, 0], vx_hat, vy_hat)
            for g in _groups(e, kind):
                scores[g][row].append(score)
    return scores


def held_out(episodes) -> list:
    """The episodes that every model the report trains holds out (``train.data.split_groups`` with ``TrainArgs``'
    test share and seed): the "heldout" groups of docs/transfer.md."""
    defaults = TrainArgs(data=[], out="")
    return split_groups(episodes, defaults.test_share, defaults.seed)[1]


def _groups(episode, kind: str) -> list[str]:
    """The evaluation's groups of an episode and its drive layout's (``far`` has that one already)."""
    groups = report_groups(episode, kind)
    drive = f"{kind}/{str(episode.vehicle.get('drivetrain', '?')).upper()}"
    return groups if drive in groups else [*groups, drive]


def _vx_vy(out: dict) -> tuple[np.ndarray, np.ndarray]:
    return out["vx"], out["vy"]


def markdown(result: dict) -> list[str]:
    """The two tables (vy with the limit's sideslip, vx) of ``run``'s result, Markdown lines."""
    lines = [
        "# The filters on the simulated campaigns",
        "",
        f"Written by `python -m train.campaign_filters` at commit {result['commit']} on {result['machine']}. Each "
        "episode from a cold start; rows in `train/campaign_filters.py`. Pooled RMSE [m/s] over all samples of the "
        "group; at the limit (true |sideslip| > 3 deg): sideslip error RMS [deg] / share of samples with the right "
        "sign.",
        "",
        "## vy RMSE [m/s]",
        "",
    ]
    groups = result["groups"]
    lines += table(["group", "episodes", *VY_ROWS])
    for g, rows in groups.items():
        lines.append(f"| {g} | {rows['VY0']['episodes']} | " + " | ".join(
            _fmt(rows[r]["vy"]["rmse"]) for r in VY_ROWS) + " |")  # fmt: skip
    lines += ["", "## At the limit: sideslip error RMS [deg] / right sign [%]", ""]
    lines += table(["group", "samples", *VY_ROWS])
    for g, rows in groups.items():
        n = rows["VY0"]["limit"]["samples"]
        if n:
            cells = [f"{rows[r]['limit']['beta_rms_deg']:.2f} / {100 * rows[r]['limit']['sign_share']:.0f}"
                     for r in VY_ROWS]  # fmt: skip
            lines.append(f"| {g} | {n} | " + " | ".join(cells) + " |")
    lines += ["", "## vx RMSE [m/s]", ""]
    lines += table(["group", *VX_ROWS])
    for g, rows in groups.items():
        # four decimals: the filters' vx and the undriven wheels' differ in the fourth on some layouts
        lines.append(f"| {g} | " + " | ".join(_fmt(rows["vx_" + r]["vx"]["rmse"], 4) for r in VX_ROWS) + " |")
    return lines


def _fmt(value, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def run(folders, show_progress: bool = True) -> dict:
    """The summaries of every folder's groups (folders of one campaign pooled), with the commit and the machine."""
    scores: dict = defaultdict(lambda: defaultdict(list))
    for folder in folders:
        for g, rows in score_campaign(folder, show_progress).items():
            for row, episode_scores in rows.items():
                scores[g][row] += episode_scores
    groups = {g: {row: summarise(s) for row, s in rows.items()} for g, rows in scores.items()}
    return {"commit": source_commit(), "machine": machine(), "groups": groups}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m train.campaign_filters", description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", help="recorded campaign folders (vvenv record --campaign table2: "
                        "its held-out tests; unseen, extended, far or outside)")  # fmt: skip
    parser.add_argument("--md", help="also write the tables as Markdown here (e.g. docs/campaign_filters.md)")
    parser.add_argument("--out", help="also write the scores as JSON here")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    result = run(args.folders, not args.no_progress)
    text = "\n".join(markdown(result)) + "\n"
    print(text)
    if args.md:
        write_atomic(args.md, text)
    if args.out:
        write_atomic(args.out, json.dumps(result, indent=1, allow_nan=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
