"""The transfer tables (train.transfer.markdown) against the scores they are written from (docs/transfer.json)."""

from __future__ import annotations

import json
from pathlib import Path

from train import transfer

SUMMARY = Path(__file__).resolve().parents[2] / "docs" / "transfer.json"


def _cells(header: str, row: str) -> dict[str, str]:
    split = lambda line: [c.strip() for c in line.strip().strip("|").split("|")]  # noqa: E731
    return dict(zip(split(header), split(row), strict=True))


def test_the_limit_table_takes_each_reference_from_the_variant_that_ran_it():
    """Each at-the-limit reference cell (vy = 0, the textbook filter) is the score in the JSON of the first variant
    that ran it (before, a reference that only one variant ran read "-" in every row: it was looked up in the
    first variant)."""
    summary = json.loads(SUMMARY.read_text())
    lines = transfer.markdown(summary)
    start = next(i for i, line in enumerate(lines) if line.startswith("## At the limit"))
    header = lines[start + 2]
    for group in ("far", "outside", "extended"):
        cells = _cells(header, next(line for line in lines[start:] if line.startswith(f"| {group} |")))
        for column, est in (("NAIVE", "naive"), ("TEXTBOOK_GIVEN", "textbook_given")):
            owner = next(v for v in summary["variants"].values() if est in v["scores"])
            at = owner["scores"][est][group]["limit"]
            assert cells[column] == f"{at['beta_rms_deg']:.2f} / {100 * at['sign_share']:.1f}", (group, column)
