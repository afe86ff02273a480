"""Writing an evaluation (``write_report``): ``report.json``, ``report.md`` (the analogues of the paper's tables)
and the trace PNGs of ``train.evaluate.evaluate_model``'s report; and the cell formats the other train/ reports
share."""

from __future__ import annotations

import json
from pathlib import Path

from train.evaluate import ESTIMATORS
from train.markdown import row, table
from vvenv.files import save_figure, write_atomic

__all__ = ["fmt_summary", "fmt_number", "write_report"]


def write_report(model_dir, report: dict, traces: dict, plots: bool = True) -> None:
    """Write ``report.json`` (strict JSON), ``report.md`` and, with ``plots``, one ``trace_*.png`` per entry of
    ``traces`` into ``model_dir``."""
    model_dir = Path(model_dir)
    write_atomic(model_dir / "report.json", json.dumps(report, indent=1, allow_nan=False))
    if plots:
        _plot_traces(model_dir, traces)
    write_atomic(model_dir / "report.md", markdown(report))


def _plot_traces(model_dir: Path, traces: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for key, (episode, s, estimates) in traces.items():
        t = episode["time"]
        fig, axes = plt.subplots(2, 2, figsize=(12, 6.5), sharex=True, dpi=100)
        for col, (sig, truth) in enumerate(zip(("vx", "vy"), s.truth, strict=True)):
            axes[0, col].plot(t, truth, "k", lw=2, label="truth")
            for est, (vx_hat, vy_hat) in estimates.items():
                hat = vx_hat if sig == "vx" else vy_hat
                axes[0, col].plot(t, hat, lw=1, label=est.upper())
                axes[1, col].plot(t, hat - truth, lw=1, label=est.upper())
            axes[0, col].set_ylabel(f"{sig} [m/s]")
            axes[1, col].set_ylabel(f"{sig} error [m/s]")
            axes[1, col].set_xlabel("time [s]")
        axes[0, 0].legend(fontsize=8)
        fig.suptitle(f"{key}: {episode.metadata.get('test_id', episode.path.name)} ({episode.metadata.get('vehicle')})")
        fig.tight_layout()
        name = key.replace(" ", "_").replace("(", "").replace(")", "")
        save_figure(fig, model_dir / f"trace_{name}.png")
        plt.close(fig)


def fmt_summary(entry: dict | None) -> str:
    """A per-episode NRMS summary as ``mean ± std (episodes)`` [%], ``-`` without episodes."""
    if not entry or entry.get("n", 0) == 0:
        return "-"
    return f"{entry['mean']:.2f} ± {entry['std']:.2f} ({entry['n']})"


def fmt_number(value, digits: int = 3) -> str:
    """``value`` to ``digits`` decimals, ``-`` for None (an undefined score)."""
    return "-" if value is None else f"{value:.{digits}f}"


METRIC_TABLES = (  # (title, how a cell is read from a group summary of one signal)
    ("per-episode NRMS [%], mean ± std (episodes)", lambda d: fmt_summary(d["nrms"])),
    ("pooled NRMS [%] (RMSE of all samples / max|y| of the group)", lambda d: fmt_number(d["pooled_nrms"], 2)),
    ("RMSE [m/s] (all samples of the group)", lambda d: fmt_number(d["rmse"])),
    ("per-episode NRMS [%] of the dynamic episodes (peak |vy| >= 0.3 m/s)", lambda d: fmt_summary(d["nrms_dynamic"])),
)


def _ratio(report: dict, est: str, ref: str, g: str, sig: str) -> str:
    a = report["scores"].get(est, {}).get(g, {}).get(sig, {}).get("rmse")
    b = report["scores"].get(ref, {}).get(g, {}).get(sig, {}).get("rmse")
    if a is None or not b:
        return "-"
    return f"{a / b:.2f}" + (" (no better)" if a >= b else "")


def markdown(report: dict) -> str:
    """``report.md``: per signal the tables of every metric (estimators as columns, groups as rows, the FNN's
    ratios to NAIVE and TEXTBOOK_GIVEN), the sideslip tables, the training budgets, latency and size."""
    present = [e for e in ESTIMATORS if e in report["scores"]]
    names = [e.upper() for e in present]
    groups, scores = report["groups"], report["scores"]
    lines = [
        "# Velocity estimators: evaluation",
        "",
        f"Split: {report.get('split')}. Truth: {report['truth']}.",
        "",
        "NAIVE: vx = mean of the four R_eff omega_i (raw wheel speeds, catalog R_eff), vy = 0: the bar every",
        "estimator must clear. LR_R: vy = l_r r. KF: the single-track Kalman filter with its prior stiffness",
        "(`--model kf`); KF_GIVEN: given the car's true dry effective axle cornering stiffness (a vehicle team does",
        "not know it); TEXTBOOK_GIVEN: the reference linear filter of ../shared/real/README.md given it.",
        "FNN/NAIVE and FNN/TEXTBOOK: ratios of the pooled RMSE; below 1 the FNN is better.",
        "",
    ]
    if "phys" in present:
        lines += [
            "A physics model: FNN runs with the rear-axle stiffness identified online (IMU, steering and its own vx",
            "estimate; per car from a cold start, warm over its tests in order); FNN_GIVEN with the car's true dry",
            "effective stiffness given; PHYS and PHYS_GIVEN are its physics prior alone (vvenv.estimation.identify).",
            "",
        ]
    for sig in ("vx", "vy"):
        lines += [f"## {sig}", ""]
        for title, cell in METRIC_TABLES:
            rows = []
            for g in groups:
                cells = [cell(scores[e][g][sig]) if g in scores[e] else "-" for e in present]
                ratios = [_ratio(report, "fnn", ref, g, sig) for ref in ("naive", "textbook_given")]
                rows.append([g, scores["fnn"][g]["episodes"], *cells, *ratios])
            header = ["group", "episodes", *names, "FNN/NAIVE", "FNN/TEXTBOOK"]
            lines += [f"{title}:", "", *table(header, rows), ""]
    beta = [
        [g] + [fmt_number(scores[e][g]["beta_rms_deg"], 2) if g in scores[e] else "-" for e in present] for g in groups
    ]
    lines += ["## Sideslip angle", "", "error RMS [deg] where vx > 5 m/s:", "", *table(["group", *names], beta)]
    lines += [
        "",
        "At the limit (true |sideslip| > 3 deg, vx > 5 m/s): sideslip error RMS [deg] / share of samples with the",
        "right sign [%] (samples):",
        "",
        *table(["group", "samples", *names]),
    ]
    for g in groups:
        limit = scores["naive"].get(g, {}).get("limit", {})
        if not limit.get("samples"):
            continue
        cells = []
        for e in present:
            at = scores[e].get(g, {}).get("limit", {})
            cells.append(f"{at['beta_rms_deg']:.2f} / {100 * at['sign_share']:.1f}" if at.get("samples") else "-")
        lines.append(row([g, limit["samples"], *cells]))
    if report["not_scored"]:
        lines += ["", "Episodes an estimator could not score (a car without the stiffness the given rows need):", ""]
        for est, by in report["not_scored"].items():
            lines.append(f"- {est.upper()}: " + ", ".join(f"{g} {n}" for g, n in by.items()))
    budgets = [
        (est.upper(), sig, b["epochs"], b["best_epoch"], b["samples_seen"], f"{b['wall_s']:.0f}")
        for est, by in report["budgets"].items()
        for sig, b in by.items()
    ]
    header = ["estimator", "network", "epochs run", "best epoch", "samples seen", "wall [s]"]
    lines += ["", "## Training budget (the same samples, stopping rule and epoch cap for every network)", ""]
    lines += table(header, budgets)
    sizes = []
    for est, us in report["latency_us_per_sample"].items():
        p = report["parameters"].get(est, {})
        sizes.append((est.upper(), f"{us:.1f}", p.get("vx", 0) + p.get("vy", 0)))
    lines += ["", "## Latency and size", ""]
    lines += table(["estimator", "us per sample (both networks)", "parameters (vx + vy)"], sizes)
    lines += ["", "Plots: `trace_*.png` (estimate vs truth and error, one episode per manoeuvre and campaign)."]
    return "\n".join(lines) + "\n"
