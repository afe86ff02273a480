"""vvenv estimate: the velocity estimators on a recorded (.mcap) or real (.csv) log of any car."""

from __future__ import annotations

import argparse
import sys
import warnings

from vvenv.logs import (
    InconsistentLogWarning,
    StiffnessAtBoundWarning,
    VehicleMismatchWarning,
    columns_help,
    estimate_log,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``vvenv estimate``."""
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.description = "Estimate vx, vy [m/s] (body frame, centre of gravity) sample by sample, causally, from a log."
    parser.epilog = (
        "CSV input: a header row with at least these columns (any order, extra columns ignored):\n"
        f"{columns_help()}\n"
        "ax, ay: specific force (accelerometer), body frame x forward, y left; yaw rate and steering-wheel\n"
        "angle positive turning left. Logs not at the estimator's rate (100 Hz) are put on a 100 Hz grid from\n"
        "their first time: slower ones linearly interpolated, faster ones through an anti-alias low pass\n"
        "(scipy.signal.resample_poly); irregular logs (step ratio > 1.5, gaps > 0.1 s) and logs slower than\n"
        "20 Hz are refused. Physically implausible samples (a wheel at 1e30 rad/s, a CAN invalid marker) are\n"
        "held at the last plausible value and counted.\n\n"
        "Output CSV: header time,vx_hat,vy_hat; time [s] (6 decimals), vx_hat, vy_hat [m/s] (5 decimals);\n"
        "with the default (the rear-axle filter), --model rear_axle or kf also vy_std [m/s];\n"
        "with --model ensemble (or an ensemble.npz) also vx_std,vy_std: their standard deviations [m/s];\n"
        "with --model physics also c_front,c_rear,c_front_std,c_rear_std: the axle cornering stiffness in\n"
        "use [N/rad], from the params.json (front_axle_stiffness, rear_axle_stiffness) or identified while\n"
        "the log runs. Last, every model: fault, the code of the channel fault seen in the sample (0 none,\n"
        "1 an input masked by the gate, 2 a wheel dropped out,\n"
        "3 the yaw rate stuck while the steering moves, 4 frozen inputs, 5 a yaw rate whose unit contradicts\n"
        "a_y / vx (deg/s?), 6 a steering sign opposite to the yaw rate's)."
    )
    parser.add_argument("--in", dest="input", required=True, help="log: a .mcap recording or a .csv (or .csv.gz) file")
    parser.add_argument(
        "--vehicle",
        default=None,
        help="catalog vehicle name, or a params.json with mass [kg], yaw_inertia [kg m^2], track_front, "
        "track_rear [m], tire_radius [m], steering_ratio [-], lf, lr [m] (CG to front / rear axle); needed for a "
        "CSV log; a .mcap recording's own car by default (a warning when the one given differs)",
    )
    parser.add_argument(
        "--backend",
        choices=("auto", "numpy", "compiled"),
        default="auto",
        help="auto (default): the compiled C step where a C compiler is found, else numpy; numpy: the reference "
        "implementation; compiled: the C step or an error",
    )
    parser.add_argument("--out", required=True, help="CSV file to write (time, vx_hat, vy_hat, ..., fault)")
    parser.add_argument(
        "--model",
        default="default",
        help="'default' (= 'rear_axle': the rear-axle filter, its stiffness identified while the log runs from the "
        "per-load prior, or from the params.json's rear_axle_stiffness with its rear_axle_stiffness_std; held "
        "where given without a std: adds vy_std), 'kf' (the single-track Kalman filter: "
        "adds vy_std), 'fnn' (the paper's networks), 'ensemble' (shipped ensemble: adds vx_std, vy_std), "
        "'physics' (shipped hybrid that knows the car's axle stiffness: adds c_front, c_rear and their std) or a "
        "trained estimator.npz / ensemble.npz",
    )


def run(args: argparse.Namespace) -> int:
    info: dict = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", VehicleMismatchWarning)  # printed below, in the user's terms
        warnings.simplefilter("ignore", InconsistentLogWarning)
        warnings.simplefilter("ignore", StiffnessAtBoundWarning)
        rows = estimate_log(
            args.input, args.vehicle, args.out, model=args.model, info=info, backend=args.backend, progress=True
        )
    for message in info.get("warnings", []):
        print(f"warning: {message}", file=sys.stderr)
    if info["masked"]:
        counts = ", ".join(f"{n} {c}" for c, n in info["masked"].items())
        print(
            f"warning: implausible inputs masked by the plausibility gate (held): {counts}",
            file=sys.stderr,
        )
    how = (
        f"resampled from {info['rate_hz']:.4g} Hz to {info['estimator_rate_hz']:g} Hz"
        if info["resampled"]
        else f"at {info['estimator_rate_hz']:g} Hz"
    )
    if info["faults"]:
        counts = ", ".join(f"{reason} {n}" for reason, n in info["faults"].items())
        print(f"warning: channel faults (samples; the fault column names them per row): {counts}", file=sys.stderr)
    columns = ", ".join(info["columns"][1:])
    print(f"wrote {rows} rows (time [s], {columns}; {how}; {info['backend']} step) to {args.out}")
    return 0
