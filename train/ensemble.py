"""The estimator ensemble (``vvenv.estimation.ensemble``): train its members, calibrate its sigma on cars no
member saw, and measure the calibration on the unseen-vehicle campaigns (``vvenv ensemble``).

Members: the shipped configuration (``TrainArgs`` defaults), each with its own seed and each leaving out
``DROPPED_CARS`` random fleet cars besides the calibration cars (bagging by vehicle: the members then disagree
where the cars they saw disagree). Every member keeps the paper's three simulation cars and trains on all of
their test groups but its validation split (there is no held-out split: the ensemble is scored on cars that
none of its members saw).

Calibration: ``CALIBRATION_CARS`` fleet cars, drawn by the seed, are left out of every member; on their
recordings, ``sigma^2 = a^2 + (c spread)^2`` is fitted per output by the Gaussian likelihood of the ensemble's
errors against the simulator's unfiltered truth.

Measured (``measure``): on the calibration cars, the paper's unseen protocol and the extended campaign (per
surface, unseen vs random cars): share of samples with |error| < 1 and 2 sigma, mean sigma, RMSE of the
ensemble's mean, of the single shipped model and of the trivial estimates, and a PNG of sigma against the error.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from train.config import TrainArgs
from train.data import load_episodes, split
from train.evaluate import naive_vx, report_groups
from train.features import DatasetError, episode_signals, vx_features, vy_features
from train.fit import fit, save_model
from train.markdown import table
from vvenv.estimation import EnsembleArtifact, EstimatorArtifact, load_estimator
from vvenv.estimation.ensemble import Calibration
from vvenv.estimation.features import FeatureSpec
from vvenv.estimation.metrics import coverage, rmse
from vvenv.files import save_figure, write_atomic
from vvenv.provenance import source_commit
from vvenv.simulator.vehicles import SIMULATION_FLEET, UNSEEN_VEHICLES

MEMBERS = 5
CALIBRATION_CARS = 4  # fleet cars no member trains on: the unseen cars the sigma is fitted on
DROPPED_CARS = 4  # further fleet cars each member leaves out (bagging by vehicle)
CALIBRATION_SAMPLES = 200_000  # samples of the calibration cars the likelihood is evaluated on


def choose_cars(
    vehicles, members: int, seed: int, calibration_cars: int = CALIBRATION_CARS, dropped_cars: int = DROPPED_CARS
) -> tuple[list[str], list[list[str]]]:
    """(calibration cars, per member the cars it leaves out besides them), drawn among the fleet cars of
    ``vehicles`` (every car but the paper's three), reproducibly from ``seed``."""
    unseen = sorted({v for v in vehicles if v in UNSEEN_VEHICLES})
    if unseen or None in vehicles:
        raise DatasetError(
            f"the training data hold {'recordings without a vehicle name' if None in vehicles else unseen}: the "
            "paper's unseen cars are what the ensemble is measured on; give --data the Table 2 and fleet recordings"
        )
    fleet = sorted(v for v in set(vehicles) if v not in SIMULATION_FLEET)
    if len(fleet) < calibration_cars + dropped_cars + 1:
        raise DatasetError(
            f"an ensemble needs at least {calibration_cars + dropped_cars + 1} fleet cars besides the paper's three "
            f"(found {len(fleet)}); record them with `vvenv record --campaign fleet`"
        )
    rng = np.random.default_rng([seed, 7])
    calibration = sorted(rng.choice(fleet, calibration_cars, replace=False).tolist())
    rest = [v for v in fleet if v not in calibration]
    dropped = [sorted(rng.choice(rest, dropped_cars, replace=False).tolist()) for _ in range(members)]
    return calibration, dropped


def ensemble_estimates(artifact: EnsembleArtifact | EstimatorArtifact, episode) -> dict:
    """Offline estimates of one recording (equal to the online ones, as for one estimator): the truth ``vx``,
    ``vy``, the estimates ``vx_hat``, ``vy_hat`` and, for an ensemble, ``vx_std``, ``vy_std`` [m/s]."""
    spec = FeatureSpec.from_dict(artifact.spec)
    s = episode_signals(episode, spec)
    fx = vx_features(s, spec)
    vx, vy = s.truth
    if isinstance(artifact, EstimatorArtifact):
        vx_hat = artifact.estimate_vx(fx)
        return {"vx": vx, "vy": vy, "vx_hat": vx_hat, "vy_hat": artifact.estimate_vy(vy_features(s, vx_hat, spec))}
    members_vx = artifact.members_vx(fx)
    vx_hat = members_vx.mean(axis=0)
    members_vy = artifact.members_vy(vy_features(s, vx_hat, spec))
    return {
        "vx": vx,
        "vy": vy,
        "vx_hat": vx_hat,
        "vy_hat": members_vy.mean(axis=0),
        "vx_spread": members_vx.std(axis=0),
        "vy_spread": members_vy.std(axis=0),
        "vx_std": artifact.sigma("vx", members_vx),
        "vy_std": artifact.sigma("vy", members_vy),
    }


def calibrate(error: np.ndarray, spread: np.ndarray) -> Calibration:
    """The (a, c) of sigma^2 = a^2 + (c spread)^2 that maximise the Gaussian likelihood of ``error`` [m/s]
    given the members' ``spread`` [m/s] (Nelder-Mead on log a, log c)."""
    from scipy.optimize import minimize

    e2, s2 = error * error, spread * spread

    def nll(p):
        a2, c2 = math.exp(2 * p[0]), math.exp(2 * p[1])
        var = a2 + c2 * s2
        return float(np.mean(np.log(var) + e2 / var))

    rms_e, rms_s = math.sqrt(float(np.mean(e2))), math.sqrt(float(np.mean(s2))) or 1e-6
    start = [math.log(0.5 * rms_e + 1e-9), math.log(max(rms_e / rms_s, 1e-3))]
    best = minimize(nll, start, method="Nelder-Mead", options={"xatol": 1e-6, "fatol": 1e-10, "maxiter": 2000})
    return Calibration(float(math.exp(best.x[0])), float(math.exp(best.x[1])))


def train_ensemble(
    data,
    out,
    members: int = MEMBERS,
    seed: int = 0,
    progress: bool = True,
    calibration_cars: int = CALIBRATION_CARS,
    dropped_cars: int = DROPPED_CARS,
    **train_args,
) -> dict:
    """Train ``members`` members on the recordings of ``data`` (Table 2 and the fleet), calibrate on
    ``calibration_cars`` fleet cars none of them saw (each member also leaves out ``dropped_cars``), write
    ``out/ensemble.npz`` and ``out/ensemble_training.json``; returns the summary. ``train_args``: further
    ``TrainArgs`` fields for every member (e.g. ``epochs`` for a quick run)."""
    if members < 2:
        raise DatasetError(f"an ensemble needs at least 2 members, got {members}")
    start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    episodes, excluded = load_episodes(data)
    names = [e.metadata.get("vehicle") for e in episodes]
    calibration_cars, dropped = choose_cars(names, members, seed, calibration_cars, dropped_cars)
    summaries = []
    artifacts = []
    for i in range(members):
        args = TrainArgs(
            data=[str(d) for d in data],
            out=str(out / f"member_{i}"),
            seed=seed + i,
            test_share=0.0,
            baselines=(),
            progress=progress,
            exclude_vehicles=tuple(calibration_cars + dropped[i]),
            **train_args,
        )
        kept = [e for e in episodes if e.metadata.get("vehicle") not in args.exclude_vehicles]
        member = fit(args, split(kept, args.test_share, args.validation_share, args.seed))
        summary = save_model(member, args.out)  # the member's own model folder, as `vvenv train` writes it
        summaries.append({k: summary[k] for k in ("fnn_wall_s", "samples", "training_vehicles")})
        artifacts.append(member.artifact)
    uncalibrated = EnsembleArtifact(tuple(artifacts), {"vx": Calibration(0, 1), "vy": Calibration(0, 1)}, {})
    held = [e for e in episodes if e.metadata.get("vehicle") in calibration_cars]
    parts = [ensemble_estimates(uncalibrated, e) for e in held]
    rng = np.random.default_rng(seed)
    calibration = {}
    for sig in ("vx", "vy"):
        error = np.concatenate([p[f"{sig}_hat"] - p[sig] for p in parts])
        spread = np.concatenate([p[f"{sig}_spread"] for p in parts])
        pick = rng.permutation(len(error))[:CALIBRATION_SAMPLES]
        calibration[sig] = calibrate(error[pick], spread[pick])
    info = {
        "commit": source_commit(),
        "seed": seed,
        "calibration_cars": calibration_cars,
        "calibration_episodes": len(held),
        "members": [{"seed": seed + i, "left_out": dropped[i]} for i in range(members)],
        "method": "bagging by vehicle; sigma^2 = a^2 + (c spread)^2 fitted by Gaussian likelihood on cars no "
        "member saw",
    }
    ensemble = EnsembleArtifact(tuple(artifacts), calibration, info)
    ensemble.save(out / "ensemble.npz")
    result = {
        **info,
        "calibration": {k: {"a": v.a, "c": v.c} for k, v in calibration.items()},
        "member_training": summaries,
        "excluded": excluded,
        "wall_s": time.perf_counter() - start,
    }
    write_atomic(out / "ensemble_training.json", json.dumps(result, indent=1))
    return result


def measure(ensemble, unseen=(), extended=(), calibration_data=(), single="fnn", progress: bool = True) -> dict:
    """Calibration and accuracy per group (see the module docstring) of ``ensemble`` (a path or an
    ``EnsembleArtifact``) on the recordings of ``unseen`` (the paper's protocol), ``extended`` and, of
    ``calibration_data``, the ensemble's calibration cars (in-sample for the two calibration constants, unseen
    by the members). ``single``: the one estimator it is compared with."""
    from tqdm import tqdm

    ensemble = load_estimator(ensemble)
    single = load_estimator(single)
    sources = []
    if calibration_data:
        cars = set(ensemble.info.get("calibration_cars", []))
        found, _ = load_episodes(calibration_data)
        sources += [(e, ["calibration cars"]) for e in found if e.metadata.get("vehicle") in cars]
    for kind, folders in (("unseen", unseen), ("extended", extended)):
        if folders:
            found, _ = load_episodes(folders)
            sources += [(e, report_groups(e, kind)) for e in found]
    pooled: dict[str, dict[str, list]] = {}
    traces = {}
    for episode, groups in tqdm(sources, desc="ensemble", unit="episode", disable=not progress):
        p = ensemble_estimates(ensemble, episode)
        one = ensemble_estimates(single, episode)
        for g in groups:
            bucket = pooled.setdefault(g, {})
            for sig in ("vx", "vy"):
                bucket.setdefault(f"{sig}_err", []).append(p[f"{sig}_hat"] - p[sig])
                bucket.setdefault(f"{sig}_std", []).append(p[f"{sig}_std"])
                bucket.setdefault(f"{sig}_single", []).append(one[f"{sig}_hat"] - p[sig])
            bucket.setdefault("vy_zero", []).append(-p["vy"])
            bucket.setdefault("vx_naive", []).append(naive_vx(episode) - p["vx"])
            bucket.setdefault("episodes", []).append(1)
        m = episode.metadata
        unseen_car = "unseen" in groups or "extended/unseen cars" in groups
        if unseen_car and "lane_change" in str(m.get("maneuver")) and m.get("surface") in ("dry", "ice"):
            peak = float(np.max(np.abs(p["vy"])))  # per surface, the unseen car's most dynamic lane change
            if peak > traces.get(m["surface"], (None, None, -1.0))[2]:
                traces[m["surface"]] = (episode_label(episode), p, peak)
    groups = {}
    for g, b in pooled.items():
        row = {"episodes": len(b["episodes"])}
        for sig in ("vx", "vy"):
            err, std = np.concatenate(b[f"{sig}_err"]), np.concatenate(b[f"{sig}_std"])
            row[sig] = {
                "samples": int(len(err)),
                "within_1_sigma": coverage(err, std, 1.0),
                "within_2_sigma": coverage(err, std, 2.0),
                "mean_sigma": float(np.mean(std)),
                "rms_sigma": float(np.sqrt(np.mean(std * std))),
                "rmse": rmse(np.zeros_like(err), err),
                "rmse_single": rmse(np.zeros_like(err), np.concatenate(b[f"{sig}_single"])),
            }
        row["vy"]["rmse_vy_zero"] = rmse(np.zeros(1), np.concatenate(b["vy_zero"]))
        row["vx"]["rmse_naive"] = rmse(np.zeros(1), np.concatenate(b["vx_naive"]))
        groups[g] = row
    reliability = {}
    for g in ("unseen", "extended"):
        if g in pooled:
            reliability[g] = {
                sig: reliability_bins(np.concatenate(pooled[g][f"{sig}_err"]), np.concatenate(pooled[g][f"{sig}_std"]))
                for sig in ("vx", "vy")
            }
    return {
        "commit": source_commit(),
        "ensemble": ensemble.info,
        "calibration": {k: {"a": v.a, "c": v.c} for k, v in ensemble.calibration.items()},
        "groups": groups,
        "reliability": reliability,
        "targets": {"within_1_sigma": "68 +- 10 %", "within_2_sigma": "95 +- 5 %"},
    }, traces


def reliability_bins(error: np.ndarray, sigma: np.ndarray, bins: int = 10) -> dict:
    """Samples in ``bins`` bins of equal count by sigma: per bin the RMS sigma and the RMS error [m/s] (equal
    for a calibrated Gaussian sigma: the reliability diagram's diagonal)."""
    order = np.argsort(sigma)
    parts = np.array_split(order, bins)
    return {
        "rms_sigma": [float(np.sqrt(np.mean(sigma[i] ** 2))) for i in parts],
        "rms_error": [float(np.sqrt(np.mean(error[i] ** 2))) for i in parts],
    }


def reference_rmse(report_path) -> dict:
    """{group: (vx, vy) RMSE [m/s] of the reference textbook filter given the true stiffness (TEXTBOOK_GIVEN)}
    from an evaluation's ``report.json`` (``vvenv evaluate``, the same campaigns: its groups are the same
    episodes); {} without one."""
    if not report_path or not Path(report_path).exists():
        return {}
    scores = json.loads(Path(report_path).read_text())["scores"].get("textbook_given", {})
    return {g: (v["vx"]["rmse"], v["vy"]["rmse"]) for g, v in scores.items()}


def episode_label(episode) -> str:
    m = episode.metadata
    return f"{m.get('vehicle')}, {m.get('maneuver')}, {m.get('speed_kph')} km/h, {m.get('surface')}"


def markdown(result: dict, reference: dict | None = None) -> str:
    """The calibration table of ``measure`` as Markdown; ``reference``: ``reference_rmse`` of the same groups."""
    reference = reference or {}
    lines = [
        f"# Uncertainty of the estimator ensemble (measured at {result['commit'][:7]}, "
        f"{len(result['ensemble'].get('members', []))} members, calibration cars "
        f"{', '.join(result['ensemble'].get('calibration_cars', []))})",
        "",
        "Share of samples with |error| below 1 and 2 sigma per group (targets 68 ± 10 % and 95 ± 5 %), RMS sigma, "
        "and the RMSE of the ensemble's mean beside the single estimator, the trivial estimates and the textbook "
        "filter.",
        "",
        *table(
            [
                "group",
                "episodes",
                "vx within 1σ / 2σ [%]",
                "vx RMS σ",
                "vx RMSE: ensemble / single / wheels / TEXTBOOK_GIVEN",
                "vy within 1σ / 2σ [%]",
                "vy RMS σ",
                "vy RMSE: ensemble / single / vy = 0 / TEXTBOOK_GIVEN",
            ]
        ),  # fmt: skip
    ]
    for g, r in result["groups"].items():
        x, y = r["vx"], r["vy"]
        ref = reference.get(g)
        ox, oy = (f"{ref[0]:.3f}", f"{ref[1]:.3f}") if ref else ("-", "-")
        lines.append(
            f"| {g} | {r['episodes']} | {100 * x['within_1_sigma']:.1f} / {100 * x['within_2_sigma']:.1f} | "
            f"{x['rms_sigma']:.3f} | {x['rmse']:.3f} / {x['rmse_single']:.3f} / {x['rmse_naive']:.3f} / {ox} | "
            f"{100 * y['within_1_sigma']:.1f} / {100 * y['within_2_sigma']:.1f} | {y['rms_sigma']:.3f} | "
            f"{y['rmse']:.3f} / {y['rmse_single']:.3f} / {y['rmse_vy_zero']:.3f} / {oy} |"
        )
    lines.append("")
    lines.append(
        "RMSE [m/s] against the simulator's unfiltered truth. single: the shipped estimator (trained on every "
        "training car, the calibration cars included); wheels: mean R_eff w_i; TEXTBOOK_GIVEN: the reference "
        "textbook Kalman filter given the true axle stiffness, from the evaluation's report.json (same episodes; "
        "'-': not in it)."
    )
    cal = result["calibration"]
    lines.append("")
    lines.append(
        f"sigma = sqrt(a^2 + (c spread)^2): vx a = {cal['vx']['a']:.4f} m/s, c = {cal['vx']['c']:.3f}; "
        f"vy a = {cal['vy']['a']:.4f} m/s, c = {cal['vy']['c']:.3f}. Targets: 68 ± 10 % within 1σ, 95 ± 5 % within 2σ."
    )
    return "\n".join(lines) + "\n"


def plot(result: dict, traces: dict, path) -> None:
    """PNG: per group the RMSE of the estimate beside its RMS sigma (vx, vy) and the share within 1 and 2
    sigma against the targets; the reliability diagram (RMS error against RMS sigma in bins of sigma); the most
    dynamic lane change of an unseen car on dry and on ice with its 2-sigma band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result["groups"])
    pos = np.arange(len(names))
    fig, axes = plt.subplots(2, 3, figsize=(17, 9), dpi=100)
    for col, sig in enumerate(("vx", "vy")):
        ax = axes[0, col]
        ax.bar(pos - 0.2, [result["groups"][g][sig]["rmse"] for g in names], 0.4, label="RMSE of the estimate")
        ax.bar(pos + 0.2, [result["groups"][g][sig]["rms_sigma"] for g in names], 0.4, label="RMS sigma")
        ax.set_xticks(pos, names, rotation=35, ha="right", fontsize=8)
        ax.set_ylabel(f"{sig} [m/s]")
        ax.set_title(f"{sig}: error and sigma per group")
        ax.legend(fontsize=8)
    ax = axes[0, 2]
    for g, by in result["reliability"].items():
        for sig, style in (("vx", "o-"), ("vy", "s--")):
            ax.loglog(by[sig]["rms_sigma"], by[sig]["rms_error"], style, ms=4, label=f"{sig}, {g}")
    lo, hi = ax.get_xlim()
    ax.loglog([lo, hi], [lo, hi], "k:", lw=1, label="calibrated")
    ax.set_xlabel("RMS sigma in the bin [m/s]")
    ax.set_ylabel("RMS error in the bin [m/s]")
    ax.set_title("reliability: 10 bins of sigma")
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    for k, (sig, shift) in enumerate((("vx", -0.3), ("vy", 0.1))):
        for level, hatch in ((1, ""), (2, "//")):
            share = [100 * result["groups"][g][sig][f"within_{level}_sigma"] for g in names]
            ax.bar(pos + shift + 0.1 * (level - 1), share, 0.1 if level == 1 else 0.1, hatch=hatch,
                   color=f"C{k}", alpha=0.5 + 0.25 * level, label=f"{sig} within {level} sigma")  # fmt: skip
    for target, band in ((68, 10), (95, 5)):
        ax.axhspan(target - band, target + band, color="grey", alpha=0.15)
    ax.set_xticks(pos, names, rotation=35, ha="right", fontsize=8)
    ax.set_ylim(40, 100)
    ax.set_ylabel("share of samples [%]")
    ax.set_title("calibration (grey: the targets 68 ± 10 %, 95 ± 5 %)")
    ax.legend(fontsize=7, ncol=2)
    for i, surface in enumerate(("dry", "ice")):
        ax = axes[1, 1 + i]
        if surface not in traces:
            ax.set_axis_off()
            continue
        label, p, _ = traces[surface]
        t = np.arange(len(p["vy"])) / 100.0
        ax.fill_between(t, p["vy_hat"] - 2 * p["vy_std"], p["vy_hat"] + 2 * p["vy_std"], alpha=0.3, label="±2 sigma")
        ax.plot(t, p["vy"], "k", lw=1.5, label="vy truth")
        ax.plot(t, p["vy_hat"], lw=1, label="vy_hat (ensemble)")
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("vy [m/s]")
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def run(args) -> int:
    """``vvenv ensemble`` (its arguments: ``vvenv ensemble --help``)."""
    out = Path(args.out)
    try:
        if not args.reuse:
            summary = train_ensemble(args.data, out, args.members, args.seed, progress=not args.no_progress)
            print(f"trained {args.members} members in {summary['wall_s']:.0f} s; calibration {summary['calibration']}")
        result, traces = measure(
            out / "ensemble.npz", args.unseen, args.extended, args.data, progress=not args.no_progress
        )
    except (ValueError, OSError) as err:  # DatasetError, ArtifactError, a missing folder or file
        print(f"error: {err}", file=sys.stderr)
        return 2
    write_atomic(out / "uncertainty.json", json.dumps(result, indent=1))
    text = markdown(result, reference_rmse(args.reference_report))
    write_atomic(out / "uncertainty.md", text)
    plot(result, traces, out / "uncertainty.png")
    print(text)
    print(f"wrote {out / 'ensemble.npz'}, uncertainty.json, uncertainty.md and uncertainty.png in {out}")
    return 0
