"""vvenv identify: a car's axle cornering stiffness from its ordinary logs, into its params.json."""

from __future__ import annotations

import argparse
import sys
import warnings

from vvenv.logs import LogsDisagreeWarning, identify_logs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``vvenv identify``."""
    parser.description = (
        "Runs the physics estimator's online identification (recursive least squares on the single-track "
        "model: IMU, steering and the vx estimate, never vy) over the logs in the order given and writes the "
        "vehicle's parameters with front_axle_stiffness, rear_axle_stiffness [N/rad] and their _std added; "
        "vvenv estimate --model physics then uses them instead of identifying them again. Logs as for vvenv "
        "estimate; they need curves, lane changes or steering above 5 m/s."
    )
    parser.add_argument("--in", dest="inputs", nargs="+", required=True, help="logs of the car: .mcap, .csv or .csv.gz")
    parser.add_argument("--vehicle", required=True, help="catalog vehicle name, or the car's params.json")
    parser.add_argument("--out", required=True, help="params.json to write (may be the --vehicle file itself)")
    parser.add_argument(
        "--model",
        default="physics",
        help="a physics estimator ('physics' or one trained with --physics), or 'rear_axle' (the default "
        "estimator's identification: C_r from each log's cold start, pooled; C_f at the prior's per-load ratio)",
    )


def run(args: argparse.Namespace) -> int:
    info: dict = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogsDisagreeWarning)  # printed below
        out = identify_logs(args.inputs, args.vehicle, args.out, model=args.model, info=info)
    for message in info.get("warnings", []):
        print(f"warning: {message}", file=sys.stderr)
    print(
        f"identified from {info['logs']} log(s), {info['seconds']:.0f} s of driving, {info['updates']} updates: "
        f"C_f = {out['front_axle_stiffness']:.0f} +- {out['front_axle_stiffness_std']:.0f} N/rad, "
        f"C_r = {out['rear_axle_stiffness']:.0f} +- {out['rear_axle_stiffness_std']:.0f} N/rad; wrote {args.out}"
    )
    return 0
