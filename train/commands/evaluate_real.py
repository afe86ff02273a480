"""vvenv evaluate-real: an estimator on real-car logs with GNSS-INS truth."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from train.real_filters import filters_markdown, real_folders, score_folder
from train.real_logs import DEFAULT_REAL, evaluate_real, real_markdown
from vvenv.errors import LogError
from vvenv.files import write_atomic


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``vvenv evaluate-real``."""
    parser.description = (
        "A folder of *.csv(.gz) pieces (t or time, the estimate columns, vx, vy truth) and one vehicle .json "
        "(optional stiffness.json: the published axle stiffness). Prints pooled vy RMSE, per-piece NRMS, "
        "sideslip error and vx RMSE of the model, vy = 0 (NAIVE), l_r r (LR_R), the single-track Kalman filter "
        "(KF; KF_GIVEN and the reference TEXTBOOK_GIVEN with the published stiffness); a physics model also with "
        "the stiffness given (FNN_GIVEN) and its physics alone (PHYS). Default folder: the Ferrari 250 LM log of "
        "tests/fixtures/real."
    )
    parser.add_argument("--model", default="physics", help="'fnn', 'physics' or a trained estimator.npz")
    parser.add_argument("--logs", default=None, help="the real-log folder (default: the shipped Ferrari 250 LM log)")
    parser.add_argument("--out", default=None, help="also write the scores as JSON here")
    parser.add_argument(
        "--filters",
        action="store_true",
        help="the filters (the default rear-axle filter and the single-track Kalman filter, --model kf) one log at a "
        "time from a cold start, beside "
        "vy = 0, l_r r, the textbook filter and the filter given the published stiffness, and the shipped network; "
        "every folder under ../shared/real unless --logs",
    )


def run(args: argparse.Namespace) -> int:
    if args.filters:
        folders = [Path(args.logs)] if args.logs else real_folders()
        if not folders:
            raise LogError("no real-log folders under ../shared/real: give --logs FOLDER")
        results = {}
        for folder in folders:
            results[folder.name] = result = score_folder(folder)
            print("\n".join(filters_markdown(result)) + "\n")
        if args.out:
            write_atomic(Path(args.out), json.dumps(results, indent=1))
        return 0
    result = evaluate_real(args.model, args.logs or DEFAULT_REAL)
    print("\n".join(real_markdown(result)))
    if args.out:
        write_atomic(Path(args.out), json.dumps(result, indent=1))
    return 0
