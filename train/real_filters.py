"""The single-track Kalman filter on real-car logs, one log at a time from a cold start, beside what trivial
methods get (``vvenv evaluate-real --filters``; ``make report`` writes docs/real.md from it).

Rows, every one on the same pieces of a real-log folder (``train.real_logs.load_real_logs``):
- VY0: vy = 0 (vx from the mean of the four wheel speeds).
- LR_R: vy = l_r r, the kinematic single-track model's lateral velocity (no tire slip).
- TEXTBOOK_GIVEN: the linear single-track Kalman filter of ``../shared/real/README.md`` (states vy, r;
  measurements r and a_y; ``kalman.TEXTBOOK``) given the published axle stiffness.
- KF_GIVEN: ``kalman.SingleTrackKF`` (default tuning) given the published stiffness.
- KF: the same without it: the per-load prior stiffness, nothing learnt from the logs (what ``vvenv estimate
  --model kf`` does on one log of a car whose params.json has no stiffness).
- KF_LOO (``--loo``): KF given what ``vvenv identify`` finds on the car's other logs (leave one out; the prior
  where it refuses).
- KF_AY: KF with the a_y measurement and its offset state (``ay_std`` = 1 m/s^2): the ablation of a_y.
- REAR_AXLE: the rear-axle filter (``vvenv.estimation.rear_axle``: vy from the gyro and the rear axle's slip, C_r
  identified online from its prior), what ``vvenv estimate`` (its default model) does on one log.
- REAR_AXLE_LOO: the same, its prior the C_r (and std) that the car's other logs identified, pooled
  (``rear_axle.pooled_rear_stiffness``; leave one out).
- FNN: the paper's networks shipped in the package (``vvenv estimate --model fnn``; the default before the rear-axle
  filter).

Scores: pooled vy RMSE [m/s] over all samples, NRMS per piece (mean) [%], sideslip error RMS [deg] where
vx > 5 m/s, vx RMSE [m/s], and for the filters the share of samples within 1 and 2 of their sigma.

The published stiffnesses (only the *_GIVEN rows read them):
- ferrari_250lm: C_f = 0.7e5, C_r = 1.2e5 N/rad, the published estimators of MBDS/sideslip-angle-vehicle-
  estimation (MIT licence), as ``../shared/real/README.md`` cites them;
- hyundai_genesis: C_f = 152,838, C_r = 269,702 N/rad, "Genesis parameters from HCE" of
  MPC-Berkeley/genesis_path_follower (MIT licence), as ``../shared/real/README.md`` cites them.
A folder's ``stiffness.json`` overrides them.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import warnings
from pathlib import Path

import numpy as np

from train.markdown import table
from train.real_logs import load_real_logs, scores
from vvenv.errors import LogError
from vvenv.estimation import load_estimator
from vvenv.estimation.filter_estimator import REAR_AXLE_MODEL, filter_log
from vvenv.estimation.kalman import TEXTBOOK, KalmanTuning, with_stiffness
from vvenv.estimation.rear_axle import pooled_rear_stiffness, with_rear_stiffness
from vvenv.estimation.vehicle import EstimatorVehicle
from vvenv.estimation.vehicle_file import FRONT_KEY, REAR_KEY
from vvenv.estimation.wheel_speed import mean_wheel_vx
from vvenv.files import write_atomic
from vvenv.logs import SIGNALS, identify_logs, run_estimator
from vvenv.provenance import machine, source_commit
from vvenv.simulator.vehicles import WHEELS

PUBLISHED_STIFFNESS = {"ferrari_250lm": (0.7e5, 1.2e5), "hyundai_genesis": (152_838.0, 269_702.0)}  # module doc
ROWS = ("VY0", "LR_R", "TEXTBOOK_GIVEN", "KF_GIVEN", "KF", "KF_LOO", "KF_AY", "REAR_AXLE", "REAR_AXLE_LOO", "FNN")
SHARED_REAL = Path(__file__).resolve().parent.parent.parent / "shared" / "real"


def published(name: str, stiffness_file: dict | None) -> tuple[float, float] | None:
    """(C_f, C_r) [N/rad] published for the car, or None."""
    if stiffness_file:
        return float(stiffness_file[FRONT_KEY]), float(stiffness_file[REAR_KEY])
    return PUBLISHED_STIFFNESS.get(name)


def _pieces(folder):
    """The car (its name, ``EstimatorVehicle``, published stiffness or None) and each piece's columns (dicts)."""
    episodes, stiffness_file = load_real_logs(folder)
    name = episodes[0].vehicle["name"]
    vehicle = EstimatorVehicle.load(episodes[0].vehicle)
    pieces = [{col: e.data[:, i] for i, col in enumerate(e.columns)} for e in episodes]
    return name, vehicle, published(name, stiffness_file), pieces, [e.metadata["test_id"] for e in episodes]


def score_folder(folder, network: bool = True) -> dict:
    """{row: scores} of the module docstring for one real-log folder, plus "vehicle", "pieces", "published"."""
    name, vehicle, given, pieces, ids = _pieces(folder)
    variants = {"KF": (vehicle, None), "KF_AY": (vehicle, KalmanTuning(ay_std=1.0))}
    if given:
        variants["TEXTBOOK_GIVEN"] = (with_stiffness(vehicle, *given), TEXTBOOK)
        variants["KF_GIVEN"] = (with_stiffness(vehicle, *given), None)
    estimates: dict[str, list] = {row: [] for row in ROWS}
    artifact = load_estimator("fnn") if network else None
    for c in pieces:
        vx = mean_wheel_vx(np.stack([c[f"omega_{w}"] for w in WHEELS], axis=1), vehicle.tire_radius)
        estimates["VY0"].append((vx, np.zeros_like(vx), None))
        estimates["LR_R"].append((vx, vehicle.lr * c["yaw_rate"], None))
        for row, (v, tuning) in variants.items():
            out = filter_log(v, c, tuning)
            estimates[row].append((out["vx"], out["vy"], out["vy_std"]))
        if artifact is not None:
            out, _masked, _backend, _fault = run_estimator(artifact, vehicle, {s: c[s] for s in SIGNALS})
            estimates["FNN"].append((out[:, 0], out[:, 1], None))
    estimates["REAR_AXLE"], estimates["REAR_AXLE_LOO"], rear_loo = _rear_axle(vehicle, pieces)
    truths = [(c["vx"], c["vy"]) for c in pieces]
    result = {row: _scores(truths, est) for row, est in estimates.items() if est}
    result.update(vehicle=name, pieces=ids, published=given, rear_axle_stiffness_loo=rear_loo)
    return result


def _rear_axle(vehicle, pieces):
    """The REAR_AXLE and REAR_AXLE_LOO rows' estimates per piece, and the (C_r, std) [N/rad] each LOO run started
    from: each log once from the per-load prior (its identified C_r and its evidence), then each again with the
    other logs' evidence pooled into its prior."""
    cold, evidence, loo, priors = [], [], [], []
    for c in pieces:
        out = filter_log(vehicle, c, core=REAR_AXLE_MODEL)
        cold.append((out["vx"], out["vy"], out["vy_std"]))
        evidence.append(out["estimator"].kf.evidence)
    for i, c in enumerate(pieces):
        rear, std = pooled_rear_stiffness(vehicle, [e for j, e in enumerate(evidence) if j != i])
        priors.append((rear, std))
        out = filter_log(with_rear_stiffness(vehicle, rear, std), c, core=REAR_AXLE_MODEL)
        loo.append((out["vx"], out["vy"], out["vy_std"]))
    return cold, loo, priors


def leave_one_out(folder) -> dict:
    """The second protocol: for each log, ``vvenv identify`` on the car's other logs (``vvenv.logs.
    identify_logs``, the shipped physics model's identification), then the filter with the stiffness it wrote;
    where identify refuses, the filter keeps its prior (what a user then has). Returns {"KF_LOO": scores,
    "identified": [(C_f, C_r) or the refusal per log]}. Slow: one identification per log (about 30 s per log of
    the race car's, 3.5 min per log of the sedan's, on 2 cores)."""
    _name, vehicle, _given, pieces, _ids = _pieces(folder)
    columns = ["time", *SIGNALS]
    estimates, identified = [], []
    with tempfile.TemporaryDirectory() as work:
        paths = [Path(work) / f"log{i:02d}.csv" for i in range(len(pieces))]
        for path, c in zip(paths, pieces, strict=True):
            np.savetxt(path, np.stack([c[k] for k in columns], axis=1), delimiter=",", fmt="%.9g",
                       header=",".join(columns), comments="")  # fmt: skip
        for i, c in enumerate(pieces):
            others = [p for j, p in enumerate(paths) if j != i]
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    found = identify_logs(others, vehicle.to_dict(), Path(work) / "params.json", model="physics")
                car = with_stiffness(vehicle, found[FRONT_KEY], found[REAR_KEY])
                identified.append((found[FRONT_KEY], found[REAR_KEY]))
            except LogError as err:
                car = vehicle
                identified.append(str(err))
            out = filter_log(car, c)
            estimates.append((out["vx"], out["vy"], out["vy_std"]))
    return {"KF_LOO": _scores([(c["vx"], c["vy"]) for c in pieces], estimates), "identified": identified}


def _scores(truths, estimates) -> dict:
    """``train.real_logs.scores`` of (vx_hat, vy_hat, vy_std or None) per piece, plus the share of samples within
    1 and 2 of the filter's sigma where it gives one."""
    out = scores(truths, [(vx_hat, vy_hat) for vx_hat, vy_hat, _std in estimates])
    z = [
        np.abs(vy_hat - vy) / std
        for (_vx, vy), (_, vy_hat, std) in zip(truths, estimates, strict=True)
        if std is not None
    ]
    if z:
        zz = np.concatenate(z)
        out.update(within_1_sigma=float(np.mean(zz < 1.0)), within_2_sigma=float(np.mean(zz < 2.0)))
    return out


def filters_markdown(result: dict) -> list[str]:
    """One folder's table (Markdown lines), rows as in the module docstring."""
    header = [f"{result['vehicle']} ({len(result['pieces'])} logs, cold start each)", "vy RMSE [m/s]",
              "vy NRMS mean [%]", "sideslip RMS [deg]", "vx RMSE [m/s]", "within 1 / 2 sigma"]  # fmt: skip
    rows = []
    for row in ROWS:
        if row not in result:
            continue
        r = result[row]
        cover = f"{r['within_1_sigma']:.2f} / {r['within_2_sigma']:.2f}" if "within_1_sigma" in r else "-"
        nrms_text = "-" if r["vy_nrms"] is None else f"{r['vy_nrms']:.1f}"
        # four decimals: the targets (e.g. the sedan's 0.043, its vx 0.008 beside the filters' 0.001) sit there
        rows.append((row, f"{r['vy_rmse']:.4f}", nrms_text, f"{r['beta_rms_deg']:.2f}", f"{r['vx_rmse']:.4f}", cover))
    return table(header, rows)


def real_folders(root=SHARED_REAL) -> list[Path]:
    """The real-log folders under ``root`` (each with one vehicle .json and *.csv.gz pieces); none if it is not
    there."""
    if not Path(root).is_dir():
        return []
    return sorted(p for p in Path(root).iterdir() if p.is_dir() and any(p.glob("*.csv*")))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m train.real_filters",
        description="Score the single-track Kalman filter on real-car logs beside vy = 0, l_r r, the textbook "
        "filter given the published stiffness and the shipped network; one log at a time from a cold start.",
    )
    parser.add_argument(
        "--logs", nargs="*", default=None, help="real-log folders (default: every one under ../shared/real)"
    )
    parser.add_argument("--out", default=None, help="also write the scores as JSON here")
    parser.add_argument("--no-network", action="store_true", help="leave out the shipped network's row")
    parser.add_argument("--md", default=None, help="also write the tables as Markdown here (e.g. docs/real.md)")
    parser.add_argument(
        "--loo", action="store_true",
        help="also the leave-one-out protocol: vvenv identify on the other logs, then the filter (minutes per log)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    folders = [Path(f) for f in args.logs] if args.logs else real_folders()
    results = {}
    for folder in folders:
        result = score_folder(folder, network=not args.no_network)
        if args.loo:
            loo = leave_one_out(folder)
            result["KF_LOO"], result["loo_identified"] = loo["KF_LOO"], loo["identified"]
        results[result["vehicle"]] = result
        print("\n".join(filters_markdown(result)) + "\n")
    if args.out:
        write_atomic(args.out, json.dumps(results, indent=1) + "\n")
    if args.md:
        write_atomic(args.md, real_report(results))
    return 0


def real_report(results: dict) -> str:
    """docs/real.md: the tables of ``results`` (vehicle -> ``score_folder``), naming the commit and the machine."""
    lines = [
        "# The single-track Kalman filter on real cars",
        "",
        f"Written by `python -m train.real_filters --md docs/real.md` (`make report`) at commit {source_commit()} on "
        f"{machine()}. Each log from a cold start; the rows are described in `train/real_filters.py`. NRMS = "
        "100 RMSE / max |vy| per log; sigma: the filter's own std of vy (P[0, 0]).",
        "",
    ]
    for result in results.values():
        lines += [*filters_markdown(result), ""]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
