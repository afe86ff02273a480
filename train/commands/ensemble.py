"""vvenv ensemble: train the estimator ensemble, calibrate its sigma, measure it on unseen cars."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``vvenv ensemble``."""
    parser.description = (
        "Train the estimator ensemble (members bagged by vehicle), calibrate sigma = sqrt(a^2 + (c spread)^2) on "
        "fleet cars no member saw, and measure on the unseen-vehicle campaigns the share of samples within 1 "
        "and 2 sigma (table, uncertainty.json / .md / .png). See train/ensemble.py."
    )
    parser.add_argument("--data", nargs="+", required=True, help="training recordings: Table 2 and the fleet")
    parser.add_argument("--unseen", nargs="*", default=[], help="recordings of the paper's unseen protocol")
    parser.add_argument("--extended", nargs="*", default=[], help="recordings of the extended campaign")
    parser.add_argument("--out", default="ensemble_out", help="folder for ensemble.npz, the members and the report")
    parser.add_argument("--members", type=int, default=5, help="number of members")
    parser.add_argument("--seed", type=int, default=0, help="seeds the draw of the cars and the members")
    parser.add_argument("--reuse", action="store_true", help="measure the existing OUT/ensemble.npz, do not train")
    parser.add_argument(
        "--reference-report",
        default="docs/report.json",
        help="report.json of vvenv evaluate on the same campaigns: its TEXTBOOK_GIVEN column goes into the table",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    # torch (the train extra) is imported here, when the command runs: --help works without it
    from train import ensemble

    return ensemble.run(args)
