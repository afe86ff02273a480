"""vvenv identify: a car's axle cornering stiffness from its ordinary logs, into its params.json."""

from __future__ import annotations

import argparse
import sys
import warnings

from vvenv.logs import LogsDisagreeWarning, identify_logs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``vvenv identify``."""
    parser.description = (
        "Identifies a car's axle cornering stiffness from its ordinary logs (IMU, steering and the wheels, never "
        "vy) and writes the vehicle's parameters with front_axle_stiffness, rear_axle_stiffness [N/rad] and their "
        "_std added; vvenv estimate then starts from them instead of identifying them again. The default "
        "model's (the rear-axle filter's): C_r from each log's cold start, their evidence pooled, C_f at the "
        "prior's per-load ratio; refused under 30 s of driving above 3 m/s or 10 s of cornering. That C_r is the "
        "small-slip stiffness of the filter's saturating rear axle (some 20 % above a linear axle's fit at the "
        "limit): for --model kf or physics identify with --model physics, the physics estimator's recursive "
        "least squares over the logs in order. Logs as for vvenv estimate; they need curves, lane changes or "
        "steering above 5 m/s."
    )
    parser.add_argument("--in", dest="inputs", nargs="+", required=True, help="logs of the car: .mcap, .csv or .csv.gz")
    parser.add_argument("--vehicle", required=True, help="catalog vehicle name, or the car's params.json")
    parser.add_argument("--out", required=True, help="params.json to write (may be the --vehicle file itself)")
    parser.add_argument(
        "--model",
        default="default",
        help="'default' / 'rear_axle' (the default estimator's identification: C_r from each log's cold start, "
        "pooled; C_f at the prior's per-load ratio), or a physics estimator ('physics' or one trained with "
        "--physics: both axles, warm from log to log)",
    )


def run(args: argparse.Namespace) -> int:
    info: dict = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogsDisagreeWarning)  # printed below
        out = identify_logs(args.inputs, args.vehicle, args.out, model=args.model, info=info)
    for message in info.get("warnings", []):
        print(f"warning: {message}", file=sys.stderr)
    front = "" if info["front_identified"] else " (not identified: the prior's per-load ratio to C_r)"
    print(
        f"identified from {info['logs_used']} of {info['logs']} log(s), {info['seconds']:.0f} s of driving, "
        f"{info['updates']} updates: "
        f"C_f = {out['front_axle_stiffness']:.0f} +- {out['front_axle_stiffness_std']:.0f} N/rad{front}, "
        f"C_r = {out['rear_axle_stiffness']:.0f} +- {out['rear_axle_stiffness_std']:.0f} N/rad; wrote {args.out}"
    )
    return 0
