"""The ``vvenv`` command line. Sub-commands: ``demo`` (more are added by later parts of the project)."""

from __future__ import annotations

import argparse
import math
import sys


def _demo(args: argparse.Namespace) -> int:
    from vvenv.analysis import steer_for_lateral_acceleration
    from vvenv.drive import step_steer
    from vvenv.sensors import SensorConfig
    from vvenv.sim import VehicleSim
    from vvenv.track import flat_track

    print(f"Step steer of the {args.vehicle} at {args.speed_kph:g} km/h, sized for {args.ay:g} m/s^2 on dry asphalt;")
    print("state after 6 s (vx, vy at the CG, body frame; noise-free sensors):\n")
    speed = args.speed_kph / 3.6
    delta = steer_for_lateral_acceleration(args.vehicle, speed, args.ay, "dry")
    print(f"{'surface':8} {'vx [m/s]':>9} {'vy [m/s]':>9} {'r [deg/s]':>10} {'beta [deg]':>11} {'ay [m/s^2]':>11}")
    for surface in args.surfaces:
        sim = VehicleSim(args.vehicle, flat_track(surface), sensors=SensorConfig.ideal())
        last = step_steer(sim, speed, delta, duration=6.0)[-1]
        sim.close()
        t = last.truth
        print(
            f"{surface:8} {t.vx:9.3f} {t.vy:9.3f} {math.degrees(t.yaw_rate):10.2f} "
            f"{math.degrees(t.sideslip):11.2f} {last.sensor('ay'):11.3f}"
        )
    return 0


def build_parser() -> argparse.ArgumentParser:
    from vvenv.surfaces import SURFACES
    from vvenv.vehicles import CATALOG

    parser = argparse.ArgumentParser(
        prog="vvenv", description="Vehicle velocity estimation environments (pybullet cars, slip tires, sensors)."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="a short drive: step steer on dry and on ice, with a table of the result")
    demo.add_argument("--vehicle", default="e_class_sedan", choices=sorted(CATALOG), help="catalog vehicle")
    demo.add_argument("--speed-kph", type=float, default=60.0, help="test speed [km/h]")
    demo.add_argument("--ay", type=float, default=4.0, help="target lateral acceleration on dry [m/s^2]")
    demo.add_argument("--surfaces", nargs="+", default=["dry", "ice"], choices=sorted(SURFACES), help="surfaces")
    demo.set_defaults(func=_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
