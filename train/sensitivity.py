"""The paper's input sensitivity analysis (Section 2.1, Table 1 and Figure 1) on recorded episodes.

A gradient boosting regression tree (GBRT: 300 estimators, learning rate 0.05, maximum depth 5) is fitted
from the measurable signals and their histories to the true vx or vy; its impurity-based feature importances,
normalised so the largest is 100, rank the candidate inputs.

Candidates per sample k (``candidate_signals``), each at k and at k - q for q in ``q_values`` (the paper:
q in [2, 4, 6]; causal delays, the first value held):

    omega       the mean of the four wheel angular speeds [rad/s] (raw, not times R_eff)
    ax, r, SWA, ay
    a_ycorner   ay - r vx with the true vx (the paper's model-based augmented signal; vy only, since
                it contains the vx label)

The signals are those of ``train.features.episode_signals`` (the 10 Hz causal low pass on the inputs and the
zero-phase low pass on the labels by default, as in training). The samples are drawn uniformly (seeded) from
all samples of all episodes; R^2 is measured on a held-out 20 % of them: by default whole episodes (the
subsampled samples of randomly chosen episodes), since neighbouring samples of one episode are nearly
identical and a sample-wise hold-out mostly measures interpolation (``holdout="sample"`` gives that).

``python -m train.sensitivity --data DIR --out DIR`` writes ``sensitivity.md`` (Table 1 beside the paper's
numbers, the vy ranking), ``sensitivity.json`` and the bar charts ``sensitivity_vx.png``, ``sensitivity_vy.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from train.data import load_episodes
from train.features import DatasetError, FeatureSpec, delayed
from train.features import episode_signals as _episode_signals
from train.markdown import table
from vvenv.files import save_figure, write_atomic

TARGETS = ("vx", "vy")
Q_VALUES = (2, 4, 6)
BASE_SIGNALS = ("omega", "ax", "r", "SWA", "ay")  # Table 1's order
CORNER = "a_ycorner"
GBRT_DEFAULTS = {"n_estimators": 300, "learning_rate": 0.05, "max_depth": 5}
PAPER_TABLE1 = {"omega": 100.0, "ax": 20.0, "r": 18.5, "SWA": 10.6, "ay": 3.1}  # vx, current samples (k)
SELECT_THRESHOLD = 10.0  # the paper keeps features with normalised importance >= 0.1 (10 on the 0..100 scale)


def _base_arrays(s) -> dict[str, np.ndarray]:
    omega = np.asarray(s.omega, dtype=float)
    return {
        "omega": omega.mean(axis=1) if omega.ndim == 2 else omega,
        "ax": np.asarray(s.ax, dtype=float),
        "r": np.asarray(s.r, dtype=float),
        "SWA": np.asarray(s.swa, dtype=float),
        "ay": np.asarray(s.ay, dtype=float),
    }


def _check_q(q_values) -> tuple[int, ...]:
    q_values = tuple(int(q) for q in q_values)
    if any(q < 1 for q in q_values) or len(set(q_values)) != len(q_values):
        raise DatasetError(f"history offsets must be distinct positive sample counts, got {q_values}")
    return q_values


def candidate_signals(episode_signals, q_values=Q_VALUES, target: str = "vy") -> tuple[np.ndarray, list[str]]:
    """The candidate inputs of one episode: ``(X (samples, features), names)``.

    ``episode_signals``: a ``train.features.EpisodeSignals`` (or anything with its ``ax, ay, r, swa, omega,
    vx`` arrays; ``omega`` (samples, 4) or already averaged). Each of omega, ax, r, SWA, ay (and, for
    ``target="vy"``, a_ycorner = ay - r vx with the true vx) at k and k - q: names ``"omega(k)"``,
    ``"ax(k-4)"``, ... grouped by signal.
    """
    if target not in TARGETS:
        raise DatasetError(f"target must be one of {TARGETS}, got {target!r}")
    q_values = _check_q(q_values)
    signals = _base_arrays(episode_signals)
    if target == "vy":
        signals[CORNER] = signals["ay"] - signals["r"] * np.asarray(episode_signals.vx, dtype=float)
    n = len(signals["ax"])
    if any(len(x) != n for x in signals.values()):
        raise DatasetError("candidate signals of one episode must have the same length")
    columns, names = [], []
    for name, x in signals.items():
        columns.append(x)
        names.append(f"{name}(k)")
        for q in q_values:
            columns.append(delayed(x, q) if n > q else np.full_like(x, x[0] if n else 0.0))
            names.append(f"{name}(k-{q})")
    return np.column_stack(columns), names


def base_signal(name: str) -> str:
    """``"ax(k-4)"`` -> ``"ax"``."""
    return name.split("(", 1)[0]


def _normalise(values: dict[str, float]) -> dict[str, float]:
    """Scaled so the maximum is 100, sorted descending (ties: in the given order)."""
    peak = max(values.values(), default=0.0)
    scale = 100.0 / peak if peak > 0 else 0.0
    ordered = sorted(values.items(), key=lambda kv: -kv[1])
    return {k: float(v * scale) for k, v in ordered}


def aggregate_by_signal(importances: dict[str, float]) -> dict[str, float]:
    """The importances summed over each base signal's histories (omega(k), omega(k-2), ... -> omega),
    normalised to a maximum of 100 and sorted descending: the Table 1 style view."""
    sums: dict[str, float] = {}
    for name, value in importances.items():
        sums[base_signal(name)] = sums.get(base_signal(name), 0.0) + float(value)
    return _normalise(sums)


def current_samples(importances: dict[str, float]) -> dict[str, float]:
    """Only the features at k (``"omega(k)"`` -> ``"omega"``), renormalised to a maximum of 100."""
    return _normalise({base_signal(k): v for k, v in importances.items() if k.endswith("(k)")})


def _as_signals(episode, spec: FeatureSpec):
    if all(hasattr(episode, a) for a in ("ax", "ay", "r", "swa", "omega", "vx", "vy")):
        return episode  # already an EpisodeSignals (or alike)
    return _episode_signals(episode, spec)


def _holdout_mask(episode_of: np.ndarray, share: float, holdout: str, rng: np.random.Generator):
    """(held-out mask, "episode" or "sample"): whole episodes until ``share`` is reached where there are 2+."""
    n = len(episode_of)
    episodes = np.unique(episode_of)
    if holdout == "episode" and len(episodes) >= 2:
        test = np.zeros(n, dtype=bool)
        for e in rng.permutation(episodes):
            if test.sum() >= share * n:
                break
            test |= episode_of == e
        if test.sum() < n:  # never hold out everything
            return test, "episode"
    test = np.zeros(n, dtype=bool)
    test[rng.permutation(n)[: max(1, int(round(share * n)))]] = True
    return test, "sample"


def sensitivity(
    episodes,
    target: str = "vx",
    max_samples: int = 20000,
    seed: int = 0,
    *,
    q_values=Q_VALUES,
    spec: FeatureSpec | None = None,
    holdout: str = "episode",
    test_share: float = 0.2,
    **gbrt,
) -> dict:
    """GBRT sensitivity of ``target`` ("vx" or "vy") to the candidate signals of ``episodes``.

    ``episodes``: recorded episodes (``recorders.Episode``; their signals per ``spec``, default
    ``FeatureSpec()``) or ``EpisodeSignals``. At most ``max_samples`` samples are drawn uniformly (seeded)
    from all of them; ``test_share`` of those (whole episodes with ``holdout="episode"``, random samples with
    ``"sample"``) are held out for R^2, the rest fit ``GradientBoostingRegressor(n_estimators=300,
    learning_rate=0.05, max_depth=5, random_state=seed)``; ``gbrt`` overrides its arguments.

    Returns a JSON-serialisable dict: ``importances`` (name -> normalised importance, max 100, descending),
    ``by_signal`` (``aggregate_by_signal``), ``current`` (the (k) features only, renormalised),
    ``selected`` (features with importance >= 10, the paper's rule), ``r2`` (held out), ``r2_train``,
    ``n_samples``, ``n_train``, ``n_test``, ``n_available``, ``n_episodes``, ``holdout``, ``seconds`` (all),
    ``fit_seconds``, ``params``, ``q_values``, ``target``.
    """
    from sklearn.ensemble import GradientBoostingRegressor
    from sklearn.metrics import r2_score

    start = time.perf_counter()
    if target not in TARGETS:
        raise DatasetError(f"target must be one of {TARGETS}, got {target!r}")
    if holdout not in ("episode", "sample"):
        raise DatasetError(f"holdout must be 'episode' or 'sample', got {holdout!r}")
    if not (0 < test_share < 1):
        raise DatasetError(f"test_share must be in (0, 1), got {test_share}")
    if max_samples < 10:
        raise DatasetError(f"max_samples must be at least 10, got {max_samples}")
    q_values = _check_q(q_values)
    spec = spec or FeatureSpec()
    episodes = list(episodes)
    if not episodes:
        raise DatasetError("no episodes for the sensitivity analysis")
    xs, ys, owners, names = [], [], [], None
    for i, episode in enumerate(episodes):
        s = _as_signals(episode, spec)
        x, names = candidate_signals(s, q_values, target=target)
        xs.append(x)
        ys.append(np.asarray(getattr(s, target), dtype=float))
        owners.append(np.full(len(x), i))
    x, y, owner = np.concatenate(xs), np.concatenate(ys), np.concatenate(owners)
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise DatasetError("non-finite candidate signals or labels")
    rng = np.random.default_rng(seed)
    n_available = len(x)
    if n_available > max_samples:
        keep = np.sort(rng.choice(n_available, size=max_samples, replace=False))
        x, y, owner = x[keep], y[keep], owner[keep]
    test, holdout = _holdout_mask(owner, test_share, holdout, rng)
    params = {**GBRT_DEFAULTS, "random_state": seed, **gbrt}
    model = GradientBoostingRegressor(**params)
    fit_start = time.perf_counter()
    model.fit(x[~test], y[~test])
    fit_seconds = time.perf_counter() - fit_start
    importances = _normalise(dict(zip(names, model.feature_importances_.tolist(), strict=True)))
    return {
        "target": target,
        "importances": importances,
        "by_signal": aggregate_by_signal(importances),
        "current": current_samples(importances),
        "selected": [k for k, v in importances.items() if v >= SELECT_THRESHOLD],
        "r2": float(r2_score(y[test], model.predict(x[test]))),
        "r2_train": float(r2_score(y[~test], model.predict(x[~test]))),
        "n_samples": int(len(x)),
        "n_train": int((~test).sum()),
        "n_test": int(test.sum()),
        "n_available": int(n_available),
        "n_episodes": len(episodes),
        "holdout": holdout,
        "seconds": time.perf_counter() - start,
        "fit_seconds": fit_seconds,
        "params": params,
        "q_values": list(q_values),
    }


# ---------------------------------------------------------------------------------------------- the report
_COLOURS = {
    "omega": "tab:blue",
    "ax": "tab:orange",
    "r": "tab:green",
    "SWA": "tab:red",
    "ay": "tab:purple",
    CORNER: "tab:brown",
}


def _bar_chart(result: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result["importances"])[::-1]  # largest on top
    values = [result["importances"][n] for n in names]
    fig, ax = plt.subplots(figsize=(7.0, 0.28 * len(names) + 1.4))
    ax.barh(names, values, color=[_COLOURS.get(base_signal(n), "tab:gray") for n in names])
    ax.axvline(SELECT_THRESHOLD, color="k", lw=0.8, ls="--", label=f"selection threshold ({SELECT_THRESHOLD:g})")
    ax.set_xlabel("normalised importance [%]")
    ax.set_xlim(0, 105)
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def _summary(result: dict) -> str:
    return (
        f"{result['n_samples']} of {result['n_available']} samples from {result['n_episodes']} episodes, "
        f"{result['n_train']} train / {result['n_test']} held out (by {result['holdout']}); "
        f"R^2 held out {result['r2']:.4f} (train {result['r2_train']:.4f}); "
        f"fit {result['fit_seconds']:.1f} s, total {result['seconds']:.1f} s"
    )


def _ranking_table(result: dict) -> list[str]:
    rows = [(i, name, f"{value:.1f}") for i, (name, value) in enumerate(result["importances"].items(), 1)]
    return table(["rank", "feature", "importance [%]"], rows, align="rlr")


def write_report(result_vx: dict, result_vy: dict, out_dir) -> dict[str, Path]:
    """Write ``sensitivity.md``, ``sensitivity.json``, ``sensitivity_vx.png`` and ``sensitivity_vy.png``
    into ``out_dir``; returns their paths by kind ("md", "json", "vx", "vy")."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "md": out / "sensitivity.md",
        "json": out / "sensitivity.json",
        "vx": out / "sensitivity_vx.png",
        "vy": out / "sensitivity_vy.png",
    }
    params = result_vx["params"]
    lines = [
        "# Input sensitivity analysis (paper Section 2.1)",
        "",
        f"GBRT: {params.get('n_estimators')} estimators, learning rate {params.get('learning_rate')}, "
        f"maximum depth {params.get('max_depth')}; impurity-based importances normalised to a maximum of 100; "
        f"histories q = {result_vx['q_values']} samples.",
        "",
        "## vx (Table 1)",
        "",
        _summary(result_vx),
        "",
        *table(
            ["signal", "paper Table 1 [%]", "measured, at k [%]", "measured, summed over k and histories [%]"],
            align="lrrr",
        ),
    ]
    for name in BASE_SIGNALS:
        lines.append(
            f"| {name} | {PAPER_TABLE1[name]:g} | {result_vx['current'].get(name, float('nan')):.1f} "
            f"| {result_vx['by_signal'].get(name, float('nan')):.1f} |"
        )
    lines += [
        "",
        "'at k': the importances of the five (k) features, renormalised to their maximum; 'summed': each "
        "signal's (k) and (k-q) importances summed, then normalised. Selected (importance >= "
        f"{SELECT_THRESHOLD:g}): {', '.join(result_vx['selected'])}.",
        "",
        "All vx features:",
        "",
        *_ranking_table(result_vx),
        "",
        "## vy (Figure 1)",
        "",
        _summary(result_vy),
        "",
        *table(["signal", "measured, at k [%]", "measured, summed over k and histories [%]"], align="lrr"),
    ]
    for name, value in result_vy["by_signal"].items():
        lines.append(f"| {name} | {result_vy['current'].get(name, float('nan')):.1f} | {value:.1f} |")
    lines += [
        "",
        f"Selected (importance >= {SELECT_THRESHOLD:g}): {', '.join(result_vy['selected'])}.",
        "",
        "All vy features:",
        "",
        *_ranking_table(result_vy),
        "",
        f"![vx]({paths['vx'].name}) ![vy]({paths['vy'].name})",
        "",
    ]
    write_atomic(paths["md"], "\n".join(lines))
    write_atomic(paths["json"], json.dumps({"vx": result_vx, "vy": result_vy}, indent=2))
    _bar_chart(result_vx, paths["vx"], "GBRT input importance for vx (Table 1 analogue)")
    _bar_chart(result_vy, paths["vy"], "GBRT input importance for vy (Figure 1 analogue)")
    return paths


# ---------------------------------------------------------------------------------------------- command line
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m train.sensitivity",
        description="GBRT input sensitivity analysis of the paper's Section 2.1 (Table 1, Figure 1) on recordings.",
    )
    parser.add_argument("--data", nargs="+", required=True, help="folders of recordings (vvenv record)")
    parser.add_argument("--out", required=True, help="folder for sensitivity.md / .json / _vx.png / _vy.png")
    parser.add_argument("--max-samples", type=int, default=20000, help="samples drawn for each fit (default 20000)")
    parser.add_argument("--seed", type=int, default=0, help="seeds the subsample, the hold-out and the GBRT")
    parser.add_argument("--n-estimators", type=int, default=300, help="GBRT estimators (the paper: 300)")
    parser.add_argument(
        "--q", type=int, nargs="*", default=list(Q_VALUES), help="history offsets [samples] (none: k only)"
    )
    parser.add_argument("--holdout", choices=("episode", "sample"), default="episode", help="R^2 hold-out unit")
    parser.add_argument("--raw", action="store_true", help="no 10 Hz low pass on the signals")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from recorders import RecordingError

    try:
        episodes, excluded = load_episodes(args.data)
        for item in excluded:
            print(f"excluded {item['file']}: {item['reason']}", file=sys.stderr)
        spec = FeatureSpec(filter_inputs=not args.raw)
        signals = [_episode_signals(e, spec) for e in episodes]
        results = {}
        for target in TARGETS:
            results[target] = sensitivity(
                signals,
                target,
                max_samples=args.max_samples,
                seed=args.seed,
                q_values=args.q,
                holdout=args.holdout,
                n_estimators=args.n_estimators,
            )
            r = results[target]
            print(f"{target}: {_summary(r)}")
            print("  by signal: " + ", ".join(f"{k} {v:.1f}" for k, v in r["by_signal"].items()))
            print("  top: " + ", ".join(f"{k} {v:.1f}" for k, v in list(r["importances"].items())[:8]))
        paths = write_report(results["vx"], results["vy"], args.out)
    except (DatasetError, RecordingError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {paths['md']}")
    return 0


__all__ = [
    "PAPER_TABLE1",
    "aggregate_by_signal",
    "candidate_signals",
    "current_samples",
    "main",
    "sensitivity",
    "write_report",
]

if __name__ == "__main__":
    sys.exit(main())
