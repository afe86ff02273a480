"""vvenv export: the estimator for deployment (a C99 step for one car, or ONNX)."""

from __future__ import annotations

import argparse
from pathlib import Path

from vvenv.errors import InvalidParameterError
from vvenv.estimation import rear_axle, resolve_estimator, resolve_model
from vvenv.estimation.export import c_source, onnx_model
from vvenv.estimation.loading import FILTERS, REAR_AXLE_MODEL
from vvenv.estimation.onnx_export import rear_axle_onnx_model
from vvenv.estimation.vehicle_file import vehicle_params
from vvenv.files import write_files
from vvenv.simulator.vehicles import CATALOG, get_vehicle


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``vvenv export``."""
    parser.description = (
        "The default (the rear-axle filter): c: vvenv_rear_axle.h/.c, the filter for this car in float32 C99, its "
        "constants baked in, no malloc (libm's sqrt); onnx: vvenv_rear_axle.onnx, its float32 step (state and one "
        "sample in, the next state and vx, vy, vy_std out; the cold-start state in the metadata). A network ('fnn' "
        "or a trained estimator.npz): c: vvenv_estimator.h/.c, the whole online step (filter, features, both "
        "networks) in float32 C99, "
        "the car's parameters baked in, no malloc, no libm; onnx: vvenv_estimator.onnx, both networks "
        "(scaling, clip, mirror symmetry, residual inside) as one float32 graph, unscaled features in."
    )
    parser.add_argument(
        "--model",
        default="default",
        help="'default' (= 'rear_axle', the rear-axle filter), 'fnn' (the paper's networks) or a trained "
        "estimator.npz (not an ensemble)",
    )
    parser.add_argument(
        "--vehicle", required=True, help="catalog vehicle name, or a params.json (as for vvenv estimate)"
    )
    parser.add_argument("--format", required=True, choices=("c", "onnx"), help="what to write")
    parser.add_argument("--out", required=True, help="folder to write into")


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    name = resolve_model(args.model)
    # the one vehicle loader of vvenv estimate / identify: validated, a given axle stiffness kept
    vehicle = get_vehicle(args.vehicle) if args.vehicle in CATALOG else vehicle_params(args.vehicle)
    if name in FILTERS:
        if name != REAR_AXLE_MODEL:
            raise InvalidParameterError(
                "vvenv export writes the rear-axle filter (--model default or rear_axle) and the networks, not "
                f"{name!r}"
            )
        if args.format == "c":
            header, source = rear_axle.c_source(vehicle, real="float")
            files = {"vvenv_rear_axle.h": header.encode(), "vvenv_rear_axle.c": source.encode()}
        else:
            files = {"vvenv_rear_axle.onnx": rear_axle_onnx_model(vehicle, "float32").SerializeToString()}
        write_files({out / n: data for n, data in files.items()})
        for n, data in files.items():
            print(f"wrote {out / n} ({len(data)} bytes)")
        what = "C99: vvenv_ra_reset / vvenv_ra_step (see the header)" if args.format == "c" else "ONNX step graph"
        print(f"float32 rear-axle filter for this car, {what}")
        return 0
    model = resolve_estimator(name)
    if args.format == "c":
        header, source = c_source(model, vehicle, real="float")
        files = {"vvenv_estimator.h": header.encode(), "vvenv_estimator.c": source.encode()}
    else:
        files = {"vvenv_estimator.onnx": onnx_model(model, dtype="float32").SerializeToString()}
    write_files({out / name: data for name, data in files.items()})  # both files or neither
    for name, data in files.items():
        print(f"wrote {out / name} ({len(data)} bytes)")
    if args.format == "c":
        print("float32 C99 online step for this car: vvenv_reset / vvenv_step / vvenv_run (see the header)")
    else:
        print("float32 ONNX graph of both networks: unscaled features in, vx_hat, vy_hat [m/s] out")
    return 0
