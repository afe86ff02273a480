"""Real-car logs in the evaluation: the estimators on logs the project never simulated, beside vy = 0, l_r r and the
reference textbook Kalman filter given the published stiffness.

A real-log folder (``tests/fixtures/real/revs_ferrari_250lm``, its README: source, licence, what is
synthesized) holds pieces ``*.csv.gz`` of one car with the columns ``t`` (or ``time``) [s], the estimator's
inputs (``vvenv.logs.SIGNALS``) and the GNSS-INS truth ``vx``, ``vy`` [m/s], and one ``*.json`` with the
car's parameters (``EstimatorVehicle.load``); ``stiffness.json`` beside them, when present, holds the
published axle stiffness {"front_axle_stiffness": ..., "rear_axle_stiffness": ...} [N/rad] (the "given" rows).

Estimators (pooled over all samples, per-piece NRMS, sideslip error):
- NAIVE: vx = mean of the four R_eff omega_i, vy = 0.
- the model (FNN), run by the same code as the offline evaluation; a physics model (``FeatureSpec.physics``)
  with the rear-axle stiffness identified online, from a cold start at the first piece and warm over the
  pieces in order (they are consecutive parts of one session); FNN_ID given the stiffness identified from the
  other pieces (what ``vvenv identify`` on the car's earlier logs gives; a piece never sees its own fit);
  FNN_GIVEN with the published stiffness; PHYS / PHYS_GIVEN its physics prior alone.
- LR_R: vy = l_r r; KF: the single-track Kalman filter from its prior stiffness; KF_GIVEN and TEXTBOOK_GIVEN:
  the same and the reference filter of ``../shared/real/README.md`` given the published stiffness
  (``train.evaluate.kalman_rows``).
"""

from __future__ import annotations

import gzip
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from recorders.mcap_io import Episode
from train.evaluate import ESTIMATORS, estimate_episode, online_stiffness, without_stiffness
from train.features import DatasetError, online_identification, physics_vy, vy_features
from train.markdown import table
from vvenv.estimation import EstimatorArtifact, load_estimator
from vvenv.estimation.features import FeatureSpec
from vvenv.estimation.metrics import DYNAMIC_PEAK, SIDESLIP_MIN_SPEED, nrms
from vvenv.estimation.vehicle_file import FRONT_KEY, REAR_KEY, ROLL_KEY, vehicle_params
from vvenv.logs import SIGNALS, time_named

DEFAULT_REAL = Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "real" / "revs_ferrari_250lm"


def _read_piece(path: Path) -> dict[str, np.ndarray]:
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as f:
        header = f.readline().strip().split(",")
        data = np.loadtxt(f, delimiter=",", ndmin=2)
    if data.shape[1] != len(header):
        raise DatasetError(f"{path}: {data.shape[1]} values per row for {len(header)} columns")
    columns = {c: data[:, i] for i, c in enumerate(time_named(header))}
    missing = [c for c in ("time", *SIGNALS, "vx", "vy") if c not in columns]
    if missing:
        raise DatasetError(f"{path}: missing columns {missing}")
    return columns


def load_real_logs(folder=DEFAULT_REAL) -> tuple[list[Episode], dict | None]:
    """The pieces of a real-log folder as ``Episode`` objects (in file-name order) and the published stiffness
    (or None)."""
    folder = Path(folder)
    params = sorted(p for p in folder.glob("*.json") if p.name != "stiffness.json")
    pieces = sorted(folder.glob("*.csv.gz")) + sorted(folder.glob("*.csv"))
    if len(params) != 1 or not pieces:
        raise DatasetError(
            f"{folder}: expected one vehicle .json and *.csv(.gz) pieces, found {len(params)} and {len(pieces)}"
        )
    vehicle = vehicle_params(params[0])
    vehicle["name"] = params[0].stem
    stiffness_file = folder / "stiffness.json"
    stiffness = json.loads(stiffness_file.read_text()) if stiffness_file.exists() else None
    columns = ("time", *SIGNALS, "vx", "vy")
    episodes = []
    for path in pieces:
        c = _read_piece(path)
        meta = {"test_id": f"real/{path.name.split('.')[0]}", "vehicle": vehicle["name"], "surface": "dry"}
        data = np.stack([c[k] for k in columns], axis=1)
        episodes.append(Episode(path, meta, dict(vehicle), {}, columns, ("",) * len(columns), data))
    return episodes, stiffness


def evaluate_real(model="fnn", folder=DEFAULT_REAL):
    """Scores of every estimator on a real-log folder: {estimator: {"vy_rmse", "vx_rmse" [m/s], "vy_nrms" [%]
    (per-piece mean), "vy_nrms_pieces", "beta_rms_deg", "pieces"}} plus "identified" (the physics model's rear
    stiffness after each piece [N/rad]) and "left_out_stiffness" (FNN_ID's)."""
    episodes, published = load_real_logs(folder)
    artifact = load_estimator(model)
    if not isinstance(artifact, EstimatorArtifact):
        raise DatasetError("evaluate_real takes one estimator (an estimator.npz), not an ensemble")
    spec = FeatureSpec.from_dict(artifact.spec)
    if published:  # the "given" rows read the published values from the vehicle parameters
        given = {FRONT_KEY: float(published[FRONT_KEY]), REAR_KEY: float(published[REAR_KEY])}
        episodes = [
            Episode(e.path, e.metadata, {**e.vehicle, **given}, {}, e.columns, e.units, e.data) for e in episodes
        ]
    identification = online_stiffness(artifact, episodes)  # {} for a model without physics
    estimates, signals = [], []
    for episode in episodes:
        ident = identification.get(episode.metadata["test_id"])
        out, s = estimate_episode(episode, artifact, {}, 1, ident)
        estimates.append(out)
        signals.append(s)
    loo_stiffness = []
    if spec.physics and len(signals) > 1:  # FNN_ID: held at what the other pieces identify (vvenv identify)
        cold = [without_stiffness(s) for s in signals]
        vx_hats = [out["fnn"][0] for out in estimates]
        for i, (s, out) in enumerate(zip(cold, estimates, strict=True)):
            others = [j for j in range(len(signals)) if j != i]
            traces = online_identification(
                [cold[j] for j in others], [vx_hats[j] for j in others], ["car"] * len(others),
                [episodes[j].metadata["test_id"] for j in others],
            )  # fmt: skip
            c_rear, roll = float(traces[-1][0][-1]), float(traces[-1][1][-1])  # after the last of the others
            loo_stiffness.append(c_rear)
            held = replace(s, vehicle={**s.vehicle, REAR_KEY: c_rear, ROLL_KEY: math.degrees(roll)})
            fy = vy_features(s, out["fnn"][0], spec, physics_vy(held, out["fnn"][0]))
            out["fnn_id"] = (out["fnn"][0], artifact.estimate_vy(fy))
    result = {}
    for est in ESTIMATORS:
        if not all(est in out for out in estimates):
            continue
        result[est] = scores([s.truth for s in signals], [out[est] for out in estimates])
    result["identified"] = [float(i["identified"][0][-1]) for i in identification.values()]
    result["left_out_stiffness"] = loo_stiffness
    result["published"] = published
    result["pieces"] = [e.metadata["test_id"] for e in episodes]
    result["vehicle"] = episodes[0].vehicle["name"]
    return result


def scores(truths, estimates) -> dict:
    """Pooled vy / vx RMSE [m/s], per-piece vy NRMS [%], sideslip error RMS [deg] of (vx_hat, vy_hat) per piece
    against its (vx, vy) truth."""
    err_vx, err_vy, beta, per_piece = [], [], [], []
    for (vx, vy), (vx_hat, vy_hat) in zip(truths, estimates, strict=True):
        err_vx.append(np.asarray(vx_hat) - vx)
        err_vy.append(np.asarray(vy_hat) - vy)
        per_piece.append(nrms(vy, vy_hat))
        moving = vx > SIDESLIP_MIN_SPEED
        beta.append(
            np.degrees(
                np.arctan2(np.asarray(vy_hat)[moving], np.asarray(vx_hat)[moving]) - np.arctan2(vy[moving], vx[moving])
            )
        )
    rms = lambda parts: float(np.sqrt(np.mean(np.concatenate(parts) ** 2)))  # noqa: E731
    finite = [v for v in per_piece if math.isfinite(v)]
    return {
        "vy_rmse": rms(err_vy),
        "vx_rmse": rms(err_vx),
        "vy_nrms": float(np.mean(finite)) if finite else None,
        "vy_nrms_max": float(np.max(finite)) if finite else None,
        "vy_nrms_pieces": per_piece,
        "beta_rms_deg": rms(beta),
        "pieces": len(truths),
        "dynamic_pieces": int(sum(np.max(np.abs(vy)) >= DYNAMIC_PEAK for _vx, vy in truths)),
    }


def real_markdown(result: dict) -> list[str]:
    """The real-log table (Markdown lines), estimators as rows."""
    names = [e for e in ESTIMATORS if e in result]
    header = [f"estimator ({result['vehicle']}, {len(result['pieces'])} pieces)", "vy RMSE [m/s]",
              "vy NRMS per piece mean / max [%]", "sideslip error RMS [deg]", "vx RMSE [m/s]"]  # fmt: skip
    rows = []
    for e in names:
        r = result[e]
        rows.append(
            (e.upper(), f"{r['vy_rmse']:.3f}", f"{r['vy_nrms']:.1f} / {r['vy_nrms_max']:.1f}",
             f"{r['beta_rms_deg']:.2f}", f"{r['vx_rmse']:.3f}")
        )  # fmt: skip
    return table(header, rows)
