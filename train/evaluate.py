"""Evaluation: every estimator of a trained model (the FNNs, the trivial estimates, the RNN / GRU / CNN baselines,
the single-track Kalman filters, the reference textbook filter given the stiffness) scored against the unfiltered
truth on the held-out test groups and the unseen-vehicle campaigns (``evaluate_model``: the scores, nothing
written; ``train.reporting`` writes them)."""

from __future__ import annotations

import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from train.data import car_of, episode_id, load_episodes
from train.features import (
    WHEELS,
    DatasetError,
    FeatureSpec,
    episode_signals,
    online_identification,
    physics_vy,
    vx_features,
    vy_features,
    with_true_stiffness,
)
from train.models import load_baselines, predict_sequence, sequence_latency_us
from vvenv.estimation import EstimatorArtifact
from vvenv.estimation.features import INPUT_SIGNALS, physics_prior, wheel_velocity
from vvenv.estimation.filter_estimator import filter_log
from vvenv.estimation.kalman import TEXTBOOK, with_stiffness
from vvenv.estimation.metrics import score_episode, summarise
from vvenv.estimation.vehicle_file import FRONT_KEY, REAR_KEY, VEHICLE_PARAMS
from vvenv.provenance import source_commit
from vvenv.simulator.analysis import effective_axle_stiffness
from vvenv.simulator.vehicles import UNSEEN_VEHICLES, vehicle_from_dict

# naive: vx = mean R_eff w_i, vy = 0 (the bar); lr_r: vy = l_r r; kf, kf_given, textbook_given: ``kalman_rows``.
# fnn_id (real logs, a physics model): the stiffness held at what the car's other logs identify.
# A physics model (``FeatureSpec.physics``): fnn runs with the stiffness identified online (what a new car gets),
# fnn_given with the car's true dry effective axle stiffness given; phys and phys_given are its prior alone
# (``vvenv.estimation.identify.PhysicsVy``), the physics without the network.
# naive_undriven: vx from the undriven axle's wheels (the rear of a front-drive car, the front of a rear-drive
# one; all four of an all-wheel drive), vy = 0: the trivial vx a vehicle team would try first.
ESTIMATORS = (
    "fnn", "fnn_id", "fnn_given", "phys", "phys_given", "naive", "naive_undriven", "lr_r", "kf", "kf_given",
    "textbook_given", "rnn", "gru", "cnn"
)  # fmt: skip


def estimate_episode(episode, artifact: EstimatorArtifact, baselines: dict, window: int, identification=None):
    """Estimates of every estimator for one episode, {name: (vx_hat, vy_hat)} [m/s], and its signals.
    ``identification``: for a physics model, {"identified",
    "given"}: (C_r, g k) per sample of the online identification (``online_stiffness``) without and with the
    car's stiffness given (None, or a key missing: identified on this episode alone); "given" is the car's true
    dry effective stiffness for a recording, the vehicle parameters' for a car that carries it."""
    spec = FeatureSpec.from_dict(artifact.spec)
    s = episode_signals(episode, spec)
    fx = vx_features(s, spec)
    vx_hat = artifact.estimate_vx(fx)
    out = {}
    if spec.physics:
        ident = identification or {}
        phys = physics_vy(without_stiffness(s), vx_hat, ident.get("identified"))
        given = given_signals(s)
        if given is not None:
            phys_given = physics_vy(given, vx_hat, ident.get("given"))
            out["fnn_given"] = (vx_hat, artifact.estimate_vy(vy_features(s, vx_hat, spec, phys_given)))
            out["phys_given"] = (vx_hat, phys_given)
        out["phys"] = (vx_hat, phys)
    fy = vy_features(s, vx_hat, spec, phys if spec.physics else None)
    out["fnn"] = (vx_hat, artifact.estimate_vy(fy))
    out["naive"] = (naive_vx(episode), np.zeros_like(s.vy))
    out["naive_undriven"] = (undriven_vx(episode), np.zeros_like(s.vy))
    out["lr_r"] = (out["naive"][0], s.vehicle["lr"] * episode.select(["yaw_rate"])[:, 0])  # the raw gyro
    out.update(kalman_rows(episode, s))
    # the baselines learn what the FNN does: the same residuals
    prior = wheel_velocity(fx) if artifact.spec.get("residual") else 0.0
    prior_y = physics_prior(fy) if spec.physics else 0.0
    fx, fy = artifact.scale_vx(fx), artifact.scale_vy(fy)
    for kind, (mx, my) in baselines.items():
        out[kind] = (predict_sequence(mx, fx, window) + prior, predict_sequence(my, fy, window) + prior_y)
    return out, s


def kalman_rows(episode, s) -> dict:
    """The single-track Kalman filter's rows (``vvenv.estimation.kalman``) of one episode: "kf" from its prior
    stiffness, as ``vvenv estimate --model kf`` on a params.json without one, "kf_given" with the stiffness a
    vehicle team would give (``given_signals``: a real car's published values, a recording's true dry effective
    axle stiffness) and "textbook_given" the reference filter of ``../shared/real/README.md`` (``kalman.TEXTBOOK``)
    given the same, where the car has one."""
    car = {k: s.vehicle[k] for k in VEHICLE_PARAMS}
    signals = {c: episode.select([c])[:, 0] for c in INPUT_SIGNALS}
    kf = filter_log(car, signals)
    out = {"kf": (kf["vx"], kf["vy"])}
    given = given_signals(s)
    if given is None:
        return out
    given_car = with_stiffness(car, given.vehicle[FRONT_KEY], given.vehicle[REAR_KEY])
    for name, tuning in (("kf_given", None), ("textbook_given", TEXTBOOK)):
        given = filter_log(given_car, signals, tuning)
        out[name] = (given["vx"], given["vy"])
    return out


def naive_vx(episode) -> np.ndarray:
    """The trivial vx [m/s] every table stands beside (with vy = 0): the wheel speeds' mean times the catalog
    R_eff."""
    return episode.select([f"omega_{w}" for w in WHEELS]).mean(axis=1) * episode.vehicle["tire_radius"]


UNDRIVEN_WHEELS = {"fwd": ("rl", "rr"), "rwd": ("fl", "fr")}  # other drivetrains: all four


def undriven_vx(episode) -> np.ndarray:
    """vx [m/s] from the undriven axle's wheel speeds times the catalog R_eff (all four without one)."""
    wheels = UNDRIVEN_WHEELS.get(str(episode.vehicle.get("drivetrain")), WHEELS)
    return episode.select([f"omega_{w}" for w in wheels]).mean(axis=1) * episode.vehicle["tire_radius"]


SURFACE_GROUP = {"dry": "dry", "wet": "wet", "snow": "snow", "ice": "icy"}


def report_groups(episode, kind: str) -> list[str]:
    """The report groups of an episode; ``kind``: heldout, unseen (the paper's protocol) or extended."""
    m = episode.metadata
    surface = SURFACE_GROUP.get(m.get("surface"), str(m.get("surface")))
    if kind == "unseen":
        return ["unseen"]
    if kind == "extended":
        cars = "extended/unseen cars" if m.get("vehicle") in UNSEEN_VEHICLES else "extended/random cars"
        return ["extended", f"extended/{surface}", cars]
    if kind == "far":
        drive = str(episode.vehicle.get("drivetrain", "?")).upper()
        return ["far", f"far/{surface}", f"far/rear {stiffness_band(episode.vehicle)}", f"far/{drive}"]
    if kind == "outside":
        end = "soft" if str(m.get("vehicle", "")).startswith("soft") else "stiff"
        return ["outside", f"outside/{surface}", f"outside/{end} ({stiffness_band(episode.vehicle)})"]
    if not str(m.get("test_id", "")).startswith("table2/"):
        return ["heldout (fleet)"]
    maneuver = m.get("maneuver", "")
    groups = ["heldout", f"heldout/{surface}"]
    if "lane_change" in maneuver:
        groups.append("heldout/dlc")
    if maneuver in ("step_steer", "sine_steer"):
        groups.append(f"heldout/{maneuver}")
    if m.get("grade"):
        groups.append("heldout/grade")
    return groups


STIFFNESS_BANDS = (10.0, 15.0, 20.0)  # [1/rad]: edges of the report's bands of effective rear stiffness per load


def stiffness_band(vehicle: dict) -> str:
    """The band of a recorded car's effective dry rear-axle cornering stiffness per unit of static axle load
    (compliance included; ``vvenv.simulator.analysis.effective_axle_stiffness``), e.g. ``"10-15 /rad"``."""
    v = vehicle_from_dict(vehicle)
    per_load = effective_axle_stiffness(v, "dry")[1] / (2.0 * v.static_axle_load()[1])
    edges = (0.0, *STIFFNESS_BANDS, math.inf)
    for lo, hi in zip(edges, edges[1:], strict=False):
        if per_load < hi:
            return f"< {hi:g} /rad" if lo == 0 else (f">= {lo:g} /rad" if math.isinf(hi) else f"{lo:g}-{hi:g} /rad")
    return "?"


def load_model(model_dir) -> tuple[dict, EstimatorArtifact, dict]:
    """A model folder (``vvenv train --out``): its ``training.json``, its estimator and its sequence baselines
    ({kind: (vx model, vy model)})."""
    model_dir = Path(model_dir)
    if not (model_dir / "training.json").is_file():
        raise DatasetError(f"{model_dir} is not a model folder (no training.json): `vvenv train --out` writes one")
    training = json.loads((model_dir / "training.json").read_text())
    artifact = EstimatorArtifact.load(model_dir / "estimator.npz")
    args = training["args"]
    baselines = load_baselines(
        model_dir / "baselines.pt", len(artifact.vx_maxima), len(artifact.vy_maxima), args["window"], args["width"],
        args["layers"],
    )  # fmt: skip
    return training, artifact, baselines


def without_stiffness(s):
    """The signals with the vehicle parameters' stiffness keys taken out: the identification starts cold."""
    return replace(s, vehicle={k: v for k, v in s.vehicle.items() if k not in (FRONT_KEY, REAR_KEY)})


def given_signals(s):
    """The signals with the stiffness a vehicle team would give: the vehicle parameters' own (a real car's
    published values), else a recording's true dry effective axle stiffness; None without either."""
    if REAR_KEY in s.vehicle and FRONT_KEY in s.vehicle:
        return s
    return with_true_stiffness(s) if "tire" in s.vehicle else None


def online_stiffness(artifact: EstimatorArtifact, episodes) -> dict[str, dict]:
    """For a physics model, {episode id: {"identified": (C_r, g k), "given": (C_r, g k)}} per sample as the
    online identifier has them, per car warm over that car's evaluated episodes in test-id order from a cold
    start (``online_identification``), without and with the stiffness given (``given_signals``); {} else."""
    spec = FeatureSpec.from_dict(artifact.spec)
    if not spec.physics:
        return {}
    signals = [episode_signals(e, spec) for e in episodes]
    vx_hats = [artifact.estimate_vx(vx_features(s, spec)) for s in signals]
    ids, cars = [episode_id(e) for e in episodes], [car_of(e) for e in episodes]
    out = {i: {} for i in ids}
    cold = online_identification([without_stiffness(s) for s in signals], vx_hats, cars, ids)
    for i, trace in zip(ids, cold, strict=True):
        out[i]["identified"] = trace
    given = [
        (i, g, v, c)
        for i, g, v, c in zip(ids, map(given_signals, signals), vx_hats, cars, strict=True)
        if g is not None
    ]
    if given:
        traces = online_identification([g for _, g, _, _ in given], [v for *_, v, _ in given], [c for *_, c in given],
                                       [i for i, *_ in given])  # fmt: skip
        for (i, *_), trace in zip(given, traces, strict=True):
            out[i]["given"] = trace
    return out


def evaluate_model(
    model_dir,
    data: list[str],
    unseen_data: list[str] = (),
    extended_data: list[str] = (),
    progress: bool = True,
    far_data: list[str] = (),
    outside_data: list[str] = (),
) -> tuple[dict, dict]:
    """Evaluate every estimator of ``model_dir`` on the held-out test groups of ``data`` (the split saved with
    the model), on all episodes of ``unseen_data`` (the paper's unseen-vehicle protocol), of ``extended_data``
    (the extended unseen campaign), of ``far_data`` (the ``far`` campaign of the wide population: groups per
    surface and band of rear stiffness) and of ``outside_data`` (stiffness beyond the training range). Returns
    (the report: what ``report.json`` holds, with every non-finite number as None; {trace name: (episode,
    signals, estimates)}: the first episode of each manoeuvre and campaign, for the plots); writes nothing."""
    training, artifact, baselines = load_model(model_dir)
    args = training["args"]
    test_ids = set(training["test_ids"])
    found, _ = load_episodes(data)
    episodes = [(e, "heldout") for e in found if episode_id(e) in test_ids]
    if len(episodes) != len(test_ids):
        raise DatasetError(f"{len(test_ids) - len(episodes)} held-out episodes of {model_dir} are not in {list(data)}")
    for kind, folders in (
        ("unseen", unseen_data),
        ("extended", extended_data),
        ("far", far_data),
        ("outside", outside_data),
    ):
        if folders:
            more, _ = load_episodes(folders)
            episodes += [(e, kind) for e in more]
    scores: dict[str, dict[str, list]] = {est: {} for est in ESTIMATORS}
    missing: dict[str, dict[str, int]] = {est: {} for est in ESTIMATORS}
    per_episode, traces = [], {}
    c_rear = online_stiffness(artifact, [e for e, _ in episodes])
    for episode, kind in tqdm(episodes, desc="evaluate", unit="episode", disable=not progress):
        estimates, s = estimate_episode(episode, artifact, baselines, args["window"], c_rear.get(episode_id(episode)))
        vx, vy = s.truth
        groups = report_groups(episode, kind)
        row = {"file": str(episode.path), "test_id": episode_id(episode), "groups": groups}
        row["maneuver"], row["vehicle"] = episode.metadata.get("maneuver"), episode.metadata.get("vehicle")
        for est in ESTIMATORS:
            if est not in estimates:
                for g in groups:
                    missing[est][g] = missing[est].get(g, 0) + 1
                continue
            score = score_episode(vx, vy, *estimates[est])
            row[est] = {sig: {k: score[sig][k] for k in ("nrms", "rmse")} for sig in ("vx", "vy")}
            for g in groups:
                scores[est].setdefault(g, []).append(score)
        per_episode.append(row)
        key = episode.metadata.get("maneuver", "?") + ("" if kind == "heldout" else f" ({kind})")
        if key not in traces:
            traces[key] = (episode, s, estimates)
    # The estimators this evaluation runs; any episode one of them could not score is reported.
    applicable = {"fnn", "naive", "naive_undriven", "lr_r", "kf", "kf_given", "textbook_given", *baselines}
    applicable |= {"fnn_given", "phys", "phys_given"} if artifact.spec.get("physics") else set()
    order = {g: i for i, g in enumerate(dict.fromkeys(g for r in per_episode for g in r["groups"]))}
    groups = sorted(order, key=lambda g: (g.split("/")[0] != "heldout", g.split("/")[0], "/" in g, order[g]))
    report = {
        "commit": source_commit(),
        "model_commit": training.get("commit", "unknown"),
        "truth": "the simulator's unfiltered CG velocity (vvenv.estimation.metrics); scores never use filtered truth",
        "split": training.get("split"),
        "groups": groups,
        "scores": {est: {g: summarise(v) for g, v in by.items()} for est, by in scores.items() if by},
        "not_scored": {est: m for est, m in missing.items() if m and est in applicable},
        "episodes": per_episode,
        "latency_us_per_sample": _latency(artifact, baselines, args["window"]),
        "parameters": training["parameters"],
        "budgets": {
            est: {
                sig: {k: log[k] for k in ("epochs", "best_epoch", "samples_seen", "wall_s")} for sig, log in by.items()
            }
            for est, by in training.get("budgets", {}).items()
        },
        "training": {
            "fnn_wall_s": training["fnn_wall_s"],
            "samples": training["samples"],
            "vehicles": training["training_vehicles"],
            "train_episodes": len(training["train_episodes"]),
            "validation_episodes": len(training.get("validation_episodes", [])),
            "test_episodes": len(training["test_episodes"]),
        },
    }
    return strict(report), traces


def strict(value):
    """``value`` with every non-finite float as None (strict JSON: an undefined NRMS is null, not NaN)."""
    if isinstance(value, dict):
        return {k: strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _latency(artifact: EstimatorArtifact, baselines: dict, window: int) -> dict:
    """Inference time per sample [us], one sample at a time (as online), both networks of each estimator."""
    fx = np.random.default_rng(0).normal(size=(200, len(artifact.vx_maxima)))
    fy = np.random.default_rng(1).normal(size=(200, len(artifact.vy_maxima)))
    out = {}
    start = time.perf_counter()
    for a, b in zip(fx, fy, strict=True):
        artifact.vx(a)
        artifact.vy(b)
    out["fnn"] = (time.perf_counter() - start) / len(fx) * 1e6
    for kind, (mx, my) in baselines.items():
        out[kind] = sequence_latency_us(mx, my, fx, fy, window)
    return out
