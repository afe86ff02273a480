"""Does the estimator transfer to cars it never saw? The paper's FNN, the shipped configuration and the physics
hybrid (``FeatureSpec.physics``), trained on the same data (Table 2 and the wide training fleet), scored side by
side on the held-out tests, the paper's unseen-vehicle protocol, the extended campaign, ``far`` (the wide
population's unseen cars, by surface and band of rear stiffness), ``outside`` (stiffness beyond the training
range) and the real race-car log, each beside vy = 0 and the reference textbook Kalman filter given the car's true
stiffness (TEXTBOOK_GIVEN). ``python -m train.transfer --help``.

Writes ``<out>/transfer.json`` and ``<out>/transfer.md`` (and each model's own report in ``<out>/<variant>/``).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from recorders import read_episode
from train.config import TrainArgs
from train.data import car_of, episode_id, load_episodes
from train.evaluate import estimate_episode, online_stiffness, report_groups, without_stiffness
from train.features import episode_signals, online_identification, physics_vy, vx_features, vy_features
from train.markdown import row, table
from train.pipeline import evaluate, train
from train.real_logs import DEFAULT_REAL, evaluate_real, load_real_logs, real_markdown
from vvenv.estimation import EstimatorArtifact, load_estimator
from vvenv.estimation.features import FeatureSpec
from vvenv.estimation.identify import PhysicsSigma
from vvenv.estimation.metrics import coverage, score_episode, summarise
from vvenv.files import save_figure, write_atomic
from vvenv.provenance import machine, source_commit
from vvenv.simulator.analysis import effective_axle_stiffness
from vvenv.simulator.vehicles import vehicle_from_dict

# (name, TrainArgs changes): the paper's first row, the shipped configuration, the physics hybrid
VARIANTS = (
    ("paper", {"kinematic": False, "residual": False, "robust_scaling": False}),
    ("shipped", {}),
    ("physics", {"physics": True}),
)
GROUPS = ("heldout", "unseen", "extended", "far", "outside")
LABELS = {"paper": "paper's FNN", "shipped": "default config (retrained)", "physics": "physics hybrid"}


def run(data, unseen, extended, far, outside, out, real=DEFAULT_REAL, variants=None, reuse=False, **train_kwargs):
    """Train (unless ``reuse`` and the model exists) and evaluate each variant; returns the summary."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    episodes = None  # loaded once, when a variant is trained
    for name, changes in VARIANTS:
        if variants and name not in variants:
            continue
        started = time.time()
        args = TrainArgs(data=list(data), out=str(out / name), baselines=(), progress=False).replace(**changes)
        args = args.replace(**train_kwargs)
        if not (reuse and (out / name / "training.json").exists()):
            episodes = episodes or load_episodes(data)[0]
            train(args, episodes)
        if args.features.physics and "sigma" not in EstimatorArtifact.load(out / name / "estimator.npz").info:
            calibrate_physics_sigma(out / name)  # its uncertainty, on its validation tests
        report = evaluate(args.out, args.data, unseen, extended, plots=False, progress=False, far_data=far,
                          outside_data=outside)  # fmt: skip
        result = {
            "scores": report["scores"],
            "groups": report["groups"],
            "real": evaluate_real(str(out / name / "estimator.npz"), real),
            "wall_s": time.time() - started,
            "commit": report["commit"],
            "model_commit": report["model_commit"],
        }
        write_atomic(out / name / "variant.json", json.dumps(result, allow_nan=False))
    if not variants or "previous" in variants:  # the estimator shipped before this work, as it was
        previous = {
            "scores": score_model("fnn", {"unseen": unseen, "extended": extended, "far": far, "outside": outside}),
            "real": evaluate_real("fnn", real),
        }
        previous["commit"] = source_commit()
        write_atomic(out / "previous.json", json.dumps(previous, allow_nan=False))
    if (out / "physics" / "variant.json").exists() and (not variants or "physics" in variants):
        model = str(out / "physics" / "estimator.npz")
        curves = {
            kind + suffix: identification_curve(model, folders, out / f"identification_{kind}{suffix}.png", surfaces)
            for kind, folders in (("far", far), ("outside", outside))
            for suffix, surfaces in (("", None), ("_dry", ("dry",)))
            if folders
        }
        write_atomic(out / "identification.json", json.dumps(curves, allow_nan=False))
        kinds = {"unseen": unseen, "extended": extended, "far": far, "outside": outside}
        write_atomic(out / "coverage.json", json.dumps(sigma_coverage(model, kinds, real), allow_nan=False))
    return merge(out)


def merge(out) -> dict:
    """The summary of every result a folder holds (variants evaluated in this run, or apart and in parallel;
    the previous default, the identification curves, the coverage), written as transfer.json and transfer.md."""
    out = Path(out)
    summary = {"commit": source_commit(), "machine": machine(), "variants": {}}
    for name, _ in VARIANTS:
        if (out / name / "variant.json").exists():
            summary["variants"][name] = json.loads((out / name / "variant.json").read_text())
    for key in ("previous", "identification", "coverage"):
        if (out / f"{key}.json").exists():
            summary[key] = json.loads((out / f"{key}.json").read_text())
    write_atomic(out / "transfer.json", json.dumps(summary, indent=1, allow_nan=False))
    write_atomic(out / "transfer.md", "\n".join(markdown(summary)) + "\n")
    return summary


CURVE_TIMES = (15.0, 30.0, 60.0, 120.0, 300.0)  # [s] of driving where the identification curve is read


def identification_curve(model, folders, out_png=None, surfaces=None) -> dict:
    """The online identification against driving time on unseen cars: per car (its tests in test-id order, the
    identifier warm from one to the next from a cold start, as in ``evaluate``; only the tests on ``surfaces``
    when given), C_r(t) / C_r,true (the simulator's effective dry value) over the car's cumulative driving time;
    the median and the quartiles over the cars at ``CURVE_TIMES``; a PNG of every car's curve with the median.
    On every surface the identification follows the secant stiffness of the surface and of the slides (lower
    than the dry small-slip value it is compared with), by design: what the physics prior needs."""
    artifact = load_estimator(model)
    spec = FeatureSpec.from_dict(artifact.spec)
    episodes, _ = load_episodes(folders)
    if surfaces:
        episodes = [e for e in episodes if e.metadata.get("surface") in surfaces]
    episodes.sort(key=lambda e: (car_of(e), episode_id(e)))
    signals = [episode_signals(e, spec) for e in episodes]
    vx_hats = [artifact.estimate_vx(vx_features(s, spec)) for s in signals]
    cars = [car_of(e) for e in episodes]
    traces = online_identification(signals, vx_hats, cars, [episode_id(e) for e in episodes])
    curves: dict[str, list] = {}
    for e, (c_r, *_), car in zip(episodes, traces, cars, strict=True):
        truth = effective_axle_stiffness(vehicle_from_dict(e.vehicle), "dry")[1]
        t0 = curves[car][-1][0][-1] + 0.01 if car in curves else 0.0
        t = t0 + np.arange(len(c_r)) / spec.rate_hz
        curves.setdefault(car, []).append((t, c_r / truth))
    joined = {
        car: (np.concatenate([t for t, _ in parts]), np.concatenate([r for _, r in parts]))
        for car, parts in curves.items()
    }
    at = {}
    for when in CURVE_TIMES:
        ratios = [float(np.interp(when, t, r)) for t, r in joined.values() if t[-1] >= when]
        if ratios:
            q = np.percentile(ratios, [25, 50, 75])
            at[f"{when:g}"] = {"median": float(q[1]), "q25": float(q[0]), "q75": float(q[2]), "cars": len(ratios)}
    final = [float(r[-1]) for _t, r in joined.values()]
    result = {"at_s": at, "final_median": float(np.median(final)), "final": final, "cars": len(joined)}
    if out_png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(8, 4.5))
        for t, r in joined.values():
            ax.plot(t, r, lw=0.8, alpha=0.6)
        grid = np.linspace(0, min(t[-1] for t, _ in joined.values()), 400)
        ax.plot(grid, np.median([np.interp(grid, t, r) for t, r in joined.values()], axis=0), "k", lw=2.5,
                label="median over cars")  # fmt: skip
        ax.axhspan(0.9, 1.1, color="g", alpha=0.1, label="within 10 %")
        ax.set(xlabel="driving time [s] (the car's tests in order)", ylabel="identified / true effective C_r [-]")
        ax.set(ylim=(0, 2.5), title=f"Online identification of the rear axle stiffness, {len(joined)} unseen cars")
        ax.legend()
        fig.tight_layout()
        save_figure(fig, out_png, dpi=110)
        plt.close(fig)
    return result


def physics_errors(artifact, episodes) -> dict[str, list[np.ndarray]]:
    """Per episode (lists of arrays, in order): the vx and vy errors [m/s] of a physics model identifying the
    stiffness online (per car warm, as ``evaluate``), the tire share s = |vy_phys - l_r r| [m/s] and C_r's
    relative std [-]: what ``PhysicsSigma`` is calibrated and checked on."""
    spec = FeatureSpec.from_dict(artifact.spec)
    identification = online_stiffness(artifact, episodes)
    out: dict[str, list] = {"vx": [], "vy": [], "slip": [], "rel": []}
    for e in episodes:
        s = episode_signals(e, spec)
        ident = identification[episode_id(e)]["identified"]
        vx_hat = artifact.estimate_vx(vx_features(s, spec))
        vy_phys = physics_vy(without_stiffness(s), vx_hat, ident)
        vy_hat = artifact.estimate_vy(vy_features(s, vx_hat, spec, vy_phys))
        out["vx"].append(vx_hat - s.truth[0])
        out["vy"].append(vy_hat - s.truth[1])
        out["slip"].append(np.abs(vy_phys - s.vehicle["lr"] * s.r))
        out["rel"].append(ident[2])
    return out


def fit_physics_sigma(errors: dict) -> PhysicsSigma:
    """``PhysicsSigma``'s vx floor (the RMS vx error) and the (a, c) of vy_std^2 = a^2 + (c s)^2 + (s rel)^2 that
    maximise the Gaussian likelihood of the vy errors (Nelder-Mead on log a, log c)."""
    e2, s2 = (np.concatenate(errors[k]) ** 2 for k in ("vy", "slip"))
    t2 = s2 * np.concatenate(errors["rel"]) ** 2

    def nll(p):
        var = math.exp(2 * p[0]) + math.exp(2 * p[1]) * s2 + t2
        return float(np.mean(np.log(var) + e2 / var))

    rms = math.sqrt(float(np.mean(e2)))
    best = minimize(nll, [math.log(0.5 * rms + 1e-9), math.log(0.3)], method="Nelder-Mead",
                    options={"xatol": 1e-6, "fatol": 1e-10, "maxiter": 2000})  # fmt: skip
    vx_a = math.sqrt(float(np.mean(np.concatenate(errors["vx"]) ** 2)))
    return PhysicsSigma(vx_a, float(math.exp(best.x[0])), float(math.exp(best.x[1])))


def calibrate_physics_sigma(model_dir) -> PhysicsSigma:
    """Fit ``PhysicsSigma`` on the physics model's validation tests (split.json: tests its weights were not fitted
    to, used for early stopping only) and write it into its estimator.npz (``info["sigma"]``)."""
    model_dir = Path(model_dir)
    artifact = EstimatorArtifact.load(model_dir / "estimator.npz")
    validation = json.loads((model_dir / "split.json").read_text())["validation"]
    episodes = [read_episode(path) for path in validation]
    sigma = fit_physics_sigma(physics_errors(artifact, episodes))
    info = {**artifact.info, "sigma": {"vx_a": sigma.vx_a, "a": sigma.a, "c": sigma.c}}
    replace(artifact, info=info).save(model_dir / "estimator.npz")
    return sigma


def sigma_coverage(model, folders_by_kind: dict, real=DEFAULT_REAL) -> dict:
    """Share of the vy samples within 1 and 2 sigma [%] (Gaussian: 68.3 / 95.4), the RMS sigma and the RMSE
    [m/s], per report group of every campaign and on the real log, for a physics model with its
    ``PhysicsSigma``."""
    artifact = load_estimator(model)
    sigma = PhysicsSigma(**artifact.info["sigma"])
    groups: dict[str, dict[str, list]] = {}
    sources = [(kind, load_episodes(f)[0]) for kind, f in folders_by_kind.items() if f]
    sources.append(("real", load_real_logs(real)[0]))
    for kind, episodes in sources:
        errors = physics_errors(artifact, episodes)
        for i, e in enumerate(episodes):
            std = sigma.vy_std(errors["slip"][i], errors["rel"][i])
            for g in ["real"] if kind == "real" else report_groups(e, kind):
                entry = groups.setdefault(g, {"error": [], "std": []})
                entry["error"].append(errors["vy"][i])
                entry["std"].append(std)
    out = {}
    for g, entry in groups.items():
        error, std = np.concatenate(entry["error"]), np.concatenate(entry["std"])
        out[g] = {
            "within_1sigma": 100 * coverage(error, std, 1.0),
            "within_2sigma": 100 * coverage(error, std, 2.0),
            "rms_sigma": float(np.sqrt(np.mean(std**2))),
            "rmse": float(np.sqrt(np.mean(error**2))),
            "samples": int(error.size),
        }
    return {"sigma": artifact.info["sigma"], "groups": out}


def score_model(model, folders_by_kind: dict) -> dict:
    """The scores of a model file that was not trained here (e.g. the previously shipped default, whose split is
    not known: no held-out group) on whole campaigns, {estimator: {group: summary}} for its FNN and vy = 0, by
    the evaluation's own code (``estimate_episode``, ``report_groups``, ``summarise``)."""
    artifact = load_estimator(model)
    scores: dict = {"fnn": {}, "naive": {}}
    for kind, folders in folders_by_kind.items():
        if not folders:
            continue
        episodes, _ = load_episodes(folders)
        c_rear = online_stiffness(artifact, episodes)
        for e in episodes:
            estimates, s = estimate_episode(e, artifact, {}, 1, c_rear.get(episode_id(e)))
            for est in scores:
                score = score_episode(*s.truth, *estimates[est])
                for g in report_groups(e, kind):
                    scores[est].setdefault(g, []).append(score)
    return {est: {g: summarise(v) for g, v in by.items()} for est, by in scores.items()}


def _cell(scores: dict, est: str, group: str, key=("vy", "rmse")) -> str:
    entry = scores.get(est, {}).get(group)
    if entry is None:
        return "-"
    value = entry[key[0]][key[1]] if len(key) == 2 else entry[key[0]]
    return "-" if value is None else f"{value:.3f}"


def markdown(summary: dict) -> list[str]:
    """The transfer tables: pooled vy RMSE [m/s] per group for each variant's FNN beside the trivial estimates
    and the textbook filter, then the real log."""
    lines = [
        "# Transfer: the estimators on cars they never saw",
        "",
        f"Commit `{summary['commit']}`, {summary['machine']}. Pooled vy RMSE [m/s] over all samples of the group "
        "(vx: pooled RMSE in the second table). FNN: each variant's network; a physics variant runs with the rear "
        "axle stiffness identified online (per car from a cold start, warm over its tests) and FNN_GIVEN with the "
        "true one; PHYS: its physics prior alone; NAIVE: vy = 0 (vx: wheel-speed mean); TEXTBOOK_GIVEN: the "
        "reference linear single-track Kalman filter of ../shared/real/README.md given the true axle stiffness.",
        "",
    ]
    variants = summary["variants"]
    first = next(iter(variants.values()))
    runs = [f"{LABELS.get(n, n)}: trained at `{v.get('model_commit', '?')}`, scored at `{v.get('commit', '?')}`"
            for n, v in variants.items()]  # fmt: skip
    if "previous" in summary:
        runs.append(
            f"previous default (vvenv/data/default_estimator.npz): scored at `{summary['previous'].get('commit')}`"
        )
    lines += ["Runs: " + "; ".join(runs) + ".", ""]
    groups = [g for g in first["groups"] if g.split("/")[0] in GROUPS]
    ests = ("fnn", "fnn_given", "phys", "naive", "naive_undriven", "textbook_given")
    previous = summary.get("previous", {}).get("scores", {}).get("fnn", {})
    # each estimator beside the networks from the first variant that ran it (FNN_GIVEN, PHYS: the physics variant)
    owners = {e: v for e in ests[1:] for v in reversed(list(variants.values())) if e in v["scores"]}
    for sig in ("vy", "vx"):
        header = ["group"] + (["previous default"] if previous else []) + [LABELS.get(v, v) for v in variants]
        header += [e.upper() for e in owners]
        lines += [f"## {sig} RMSE [m/s]", "", *table(header)]
        for g in groups:
            cells = [_cell({"fnn": previous}, "fnn", g, (sig, "rmse"))] if previous else []
            cells += [_cell(v["scores"], "fnn", g, (sig, "rmse")) for v in variants.values()]
            cells += [_cell(owner["scores"], e, g, (sig, "rmse")) for e, owner in owners.items()]
            lines.append(row([g, *cells]))
        lines.append("")
    lines += ["## At the limit (true |sideslip| > 3 deg): sideslip error RMS [deg] / right sign [%]", ""]
    references = [(owners[e], e) for e in ("naive", "textbook_given") if e in owners]
    header = ["group", "samples"] + [LABELS.get(v, v) for v in variants] + [e.upper() for _, e in references]
    lines += [*table(header)]
    for g in groups:
        limit = first["scores"]["naive"].get(g, {}).get("limit", {})
        if not limit.get("samples"):
            continue
        cells = []
        for v, est in [(v, "fnn") for v in variants.values()] + references:
            at = v["scores"].get(est, {}).get(g, {}).get("limit", {})
            cells.append(f"{at['beta_rms_deg']:.2f} / {100 * at['sign_share']:.1f}" if at.get("samples") else "-")
        lines.append(row([g, limit["samples"], *cells]))
    lines.append("")
    for kind, curve in summary.get("identification", {}).items():
        lines += [
            f"## Online identification on {kind} ({curve['cars']} cars): identified / true effective C_r",
            "",
            *table(["driving time [s]", "median", "quartiles", "cars"]),
        ]
        for when, q in curve["at_s"].items():
            lines.append(f"| {when} | {q['median']:.3f} | {q['q25']:.3f}-{q['q75']:.3f} | {q['cars']} |")
        lines += ["", f"After all the tests of each car: median {curve['final_median']:.3f} "
                  f"(`identification_{kind}.png`).", ""]  # fmt: skip
    if "coverage" in summary:
        cal = summary["coverage"]["sigma"]
        lines += [
            "## Uncertainty of the physics hybrid: share of vy samples within 1 / 2 sigma [%] (Gaussian 68.3 / 95.4)",
            "",
            f"vy_std^2 = a^2 + (c s)^2 + (s rel)^2 (vvenv.estimation.identify.PhysicsSigma), a = {cal['a']:.4f} m/s, "
            f"c = {cal['c']:.3f}, fitted on the model's validation tests; vx_std = {cal['vx_a']:.4f} m/s.",
            "",
            *table(["group", "within 1 sigma", "within 2 sigma", "RMS sigma [m/s]", "RMSE [m/s]", "samples"]),
        ]
        for g, c in summary["coverage"]["groups"].items():
            lines.append(
                f"| {g} | {c['within_1sigma']:.1f} | {c['within_2sigma']:.1f} | {c['rms_sigma']:.3f} | "
                f"{c['rmse']:.3f} | {c['samples']} |"
            )
        lines.append("")
    if "previous" in summary:
        lines += ["## Real log, the previous default estimator", ""] + real_markdown(summary["previous"]["real"]) + [""]
    for name, v in variants.items():
        lines += [f"## Real log, {LABELS.get(name, name)}", ""] + real_markdown(v["real"]) + [""]
        if v["real"].get("identified"):
            ident = ", ".join(f"{c / 1e3:.1f}" for c in v["real"]["identified"])
            lines += [f"Rear-axle stiffness identified online after each piece [kN/rad]: {ident}.", ""]
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m train.transfer", description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", nargs="+", default=[], help="training recordings (table2 and the fleet)")
    parser.add_argument("--unseen", nargs="*", default=[], help="the paper's unseen-vehicle recordings")
    parser.add_argument("--extended", nargs="*", default=[], help="the extended campaign's recordings")
    parser.add_argument("--far", nargs="*", default=[], help="the far campaign's recordings")
    parser.add_argument("--outside", nargs="*", default=[], help="the outside group's recordings")
    parser.add_argument("--real", default=str(DEFAULT_REAL), help="a real-log folder (train.real_logs)")
    parser.add_argument("--out", required=True, help="folder of the models and transfer.md / .json")
    parser.add_argument(
        "--variants",
        nargs="*",
        choices=[v for v, _ in VARIANTS] + ["previous"],
        help="only these variants ('previous': the estimator shipped as default, scored as it is)",
    )
    parser.add_argument("--reuse", action="store_true", help="evaluate models already trained in --out")
    parser.add_argument(
        "--merge", action="store_true", help="only merge the variants already evaluated in --out into transfer.md"
    )
    args = parser.parse_args(argv)
    if not (args.merge or args.data):
        parser.error("--data is required (unless --merge)")
    if args.merge:
        summary = merge(args.out)
    else:
        summary = run(args.data, args.unseen, args.extended, args.far, args.outside, args.out, args.real, args.variants,
                      args.reuse)  # fmt: skip
    print("\n".join(markdown(summary)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
