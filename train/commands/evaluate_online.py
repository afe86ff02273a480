"""vvenv evaluate-online: a campaign driven on the online estimates and on the truth (or what each sensor fault
costs the drivers)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from train.fault_costs import default_fault_tests, fault_control_table, format_control_table
from train.online_eval import evaluate_online, print_table
from vvenv.files import write_atomic
from vvenv.scenarios.campaigns import CAMPAIGNS, get_campaign, on_surface
from vvenv.simulator.surfaces import SURFACES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``vvenv evaluate-online``."""
    parser.add_argument(
        "--model",
        default="default",
        help="estimator: default (the rear-axle filter), fnn (the paper's networks), ensemble (the drivers then "
        "also get sigma), kf (the single-track Kalman filter) or an estimator.npz / ensemble.npz",
    )
    parser.add_argument(
        "--faults",
        action="store_true",
        help="instead: what each sensor fault costs the drivers (the pickup's lane change and step steer, each "
        "fault, on the truth, the paper's networks (fnn) and the ensemble with sigma and monitor); --surface moves "
        "the tests",
    )
    parser.add_argument("--campaign", default="unseen", choices=sorted(CAMPAIGNS), help="campaign to drive")
    parser.add_argument(
        "--surface",
        default=None,
        choices=sorted(SURFACES),
        help="drive the campaign on this surface at the speed each car can make there (near its limit)",
    )
    parser.add_argument("--limit", type=int, default=0, help="only the first N tests")
    parser.add_argument("--out", default="online_out", help="folder for parser.json and the plot")


def run(args: argparse.Namespace) -> int:
    if args.faults:
        if args.limit or args.model != "default" or args.campaign != "unseen":
            print(
                "error: --faults drives its own tests and estimators (see --help); only --surface and --out apply",
                file=sys.stderr,
            )
            return 2
        return fault_costs(args)
    specs = get_campaign(args.campaign)
    specs = specs[: args.limit] if args.limit else specs
    if args.surface:
        picked = on_surface(specs, args.surface)
        print(f"{args.surface}: the speed each test's car can make there (near its limit), km/h:")
        for before, spec in zip(specs, picked, strict=True):
            note = "" if spec.feasible else " (infeasible even at the floor)"
            print(f"  {spec.test_id}: {before.speed_kph:g} -> {spec.speed_kph:g}{note}")
        specs = picked
    result = evaluate_online(specs, model=args.model, out=args.out)
    print_table(result)
    print(f"wrote {Path(args.out) / 'online.json'} and {Path(args.out) / 'online_trace.png'}")
    return 0


def fault_costs(args: argparse.Namespace) -> int:
    specs = default_fault_tests()
    if args.surface:
        specs = on_surface(specs, args.surface)
    try:
        rows = fault_control_table(specs)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        write_atomic(out / "fault_costs.json", json.dumps(rows, indent=1))
    except OSError as err:  # the folder cannot be made (write errors are OutputError, a VvenvError, for main)
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(format_control_table(rows))
    print(f"wrote {out / 'fault_costs.json'}")
    return 0
