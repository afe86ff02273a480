"""The ablations (``run_ablations``): the FNNs of the paper's configuration, then one change at a time, then the
architectures the paper's own ablation allows, each trained with the same stopping rule and epoch cap and scored
on the held-out Table 2 groups, the paper's unseen cars and the extended campaign (``ablations.json``, ``.md``)."""

from __future__ import annotations

import json
from pathlib import Path

from train.config import PAPER_FEATURES, TrainArgs
from train.evaluate import strict
from train.markdown import row, table
from train.pipeline import evaluate, train
from train.reporting import fmt_number, fmt_summary
from vvenv.files import write_atomic
from vvenv.provenance import source_commit

__all__ = ["ABLATIONS", "ABLATION_GROUPS", "PAPER_CONFIGURATION", "ablation_markdown", "run_ablations"]

_KR = {"robust_scaling": True, "kinematic": True}
_KRR = _KR | {"residual": True}
ABLATIONS = (  # (name, changes to the base arguments (the paper's configuration), train on the random fleet too)
    ("paper 10x10", {}, False),
    ("+ random fleet", {}, True),
    ("+ robust scaling", {"robust_scaling": True}, True),
    ("+ kinematic inputs", _KR, True),
    ("+ residual vx", _KRR, True),
    ("+ bias augmentation", _KRR | {"augment": 1}, True),
    ("  4 x 10", _KRR | {"layers": 4}, True),
    ("  12 x 10", _KRR | {"layers": 12}, True),
    ("  10 x 5", _KRR | {"width": 5}, True),
    ("  6 x 20", _KRR | {"layers": 6, "width": 20}, True),
    ("  10 x 20", _KRR | {"width": 20}, True),
    ("+ rear-axle stiffness", _KRR | {"axle_stiffness": True}, True),
)
PAPER_CONFIGURATION = PAPER_FEATURES | {"augment": 0, "layers": 10, "width": 10}  # the paper's first row
ABLATION_GROUPS = ("heldout", "unseen", "extended")


def run_ablations(base: TrainArgs, out_dir, fleet_data=(), unseen_data=(), extended_data=(), only=None) -> dict:
    """Train the FNNs of each variant (``ABLATIONS``: the paper's configuration, then one change at a time, then
    the architectures the paper's own ablation allows; no baselines) and evaluate each on the held-out Table 2
    groups, the paper's unseen cars and the extended campaign; writes ``ablations.json`` and
    ``ablations.md``. Every variant gets the same stopping rule and epoch cap."""

    out_dir = Path(out_dir)
    rows = []
    for name, change, with_fleet in ABLATIONS:
        if only and name.strip() not in only:
            continue
        folder = out_dir / "ablations" / name.strip().replace(" ", "_").replace("+", "plus")
        data = list(base.data) + (list(fleet_data) if with_fleet else [])
        args = base.replace(data=data, out=str(folder), baselines=(), **(PAPER_CONFIGURATION | change))
        summary = train(args)
        report = evaluate(args.out, data, unseen_data, extended_data, plots=False, progress=False)
        fnn = report["scores"]["fnn"]
        naive = report["scores"]["naive"]
        rows.append(
            {
                "variant": name.strip(),
                "commit": source_commit(),
                "change": change,
                "random_fleet": with_fleet,
                "fnn_wall_s": summary["fnn_wall_s"],
                "scores": {g: fnn[g] for g in ABLATION_GROUPS if g in fnn},
                "naive": {g: naive[g] for g in ABLATION_GROUPS if g in naive},
            }
        )
    path = out_dir / "ablations.json"
    if only and path.exists():  # a partial run replaces its rows of the last full one, in ABLATIONS' order
        kept = {r["variant"]: r for r in json.loads(path.read_text())["rows"]} | {r["variant"]: r for r in rows}
        rows = [kept[n.strip()] for n, _, _ in ABLATIONS if n.strip() in kept]
    result = {"commits": sorted({r.get("commit", "unknown") for r in rows}), "base": base.to_dict(), "rows": rows}
    write_atomic(path, json.dumps(strict(result), indent=1))
    write_atomic(out_dir / "ablations.md", ablation_markdown(result))
    return result


def ablation_markdown(result: dict) -> str:
    """``ablations.md``: a row per variant, the per-episode NRMS of vx and vy and the vy RMSE per group."""
    rows = result["rows"]
    groups = [g for g in ABLATION_GROUPS if any(g in r["scores"] for r in rows)]
    head = ["variant"] + [f"{sig} {g} NRMS [%]" for sig in ("vx", "vy") for g in groups]
    head += [f"vy {g} RMSE [m/s]" for g in groups] + ["FNN train [s]"]
    lines = [
        "## Ablations (FNN only; each variant with the same stopping rule and epoch cap)",
        "",
        "Each row adds one change to the one above it (indented rows: architectures on the residual variant). NRMS:",
        "per-episode mean ± std (episodes); RMSE pooled over the group. vy = 0 scores the RMSE in the last row.",
        "",
        *table(head),
    ]

    def cell(r, g, sig, key):
        d = r["scores"].get(g, {}).get(sig)
        return "-" if d is None else (fmt_summary(d[key]) if key == "nrms" else fmt_number(d[key]))

    for r in rows:
        cells = [cell(r, g, sig, "nrms") for sig in ("vx", "vy") for g in groups]
        cells += [cell(r, g, "vy", "rmse") for g in groups]
        lines.append(row([r["variant"], *cells, f"{r['fnn_wall_s']:.0f}"]))
    if rows:
        naive = {"scores": rows[0]["naive"]}
        cells = ["-"] * (2 * len(groups)) + [cell(naive, g, "vy", "rmse") for g in groups]
        lines.append(row(["vy = 0 (NAIVE)", *cells, "-"]))
    return "\n".join(lines) + "\n"
