"""The whole chain on a small campaign (``vvenv demo``, ``make demo``): a step steer on each surface, the first two
tests of each Table 2 row recorded to MCAP, the paper's two FNNs trained and evaluated on them, the controllers
on the shipped default estimator beside the truth on the unseen cars, the single-track Kalman filter on the real
cars of ../shared/real and the shipped estimators on the real race-car log. Needs the training extra
(``pip install 'vvenv[train]'``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from recorders import build_dataset
from train.online_eval import evaluate_online, print_table
from train.pipeline import TrainArgs, evaluate, train
from train.real_filters import filters_markdown, real_folders, score_folder
from train.real_logs import DEFAULT_REAL, evaluate_real
from vvenv.commands.drive import drive_png
from vvenv.scenarios.campaigns import TestSpec, table2, unseen_vehicles
from vvenv.simulator.analysis import steer_for_lateral_acceleration
from vvenv.simulator.drive import step_steer
from vvenv.simulator.sensors import SensorConfig
from vvenv.simulator.sim import VehicleSim
from vvenv.simulator.track import flat_track

__all__ = ["DemoArgs", "run_demo"]


@dataclass(frozen=True)
class DemoArgs:
    """Arguments of ``vvenv demo`` (its defaults: ``vvenv demo --help``).

    Attributes:
        vehicle: catalog vehicle of the step steer; speed_kph: its speed [km/h]; ay: the lateral acceleration
            [m/s^2] the steering is sized for on dry asphalt; surfaces: the surfaces it is driven on.
        out: folder for the demo's data, model and plots; epochs: the most FNN epochs of its training.
    """

    vehicle: str
    speed_kph: float
    ay: float
    surfaces: tuple[str, ...]
    out: str
    epochs: int


def step_steer_table(args: DemoArgs) -> None:
    """Print the state after 6 s of a step steer of ``args.vehicle`` on each surface (ideal sensors)."""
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


def demo_campaign() -> list[TestSpec]:
    """The first two tests of each Table 2 row."""
    picked, counts = [], {}
    for spec in table2():
        if counts.get(spec.row, 0) < 2:
            picked.append(spec)
            counts[spec.row] = counts.get(spec.row, 0) + 1
    return picked


def _mean(entry: dict) -> str:
    return "   -  " if entry["mean"] is None else f"{entry['mean']:6.2f}"


def run_demo(args: DemoArgs) -> int:
    """The demo (the module docstring), printing as it goes; writes into ``args.out``. Returns 0."""
    step_steer_table(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print("\n1. Record a small campaign: the first two tests of each Table 2 row (MCAP, 2 processes)")
    picked = demo_campaign()
    manifest = build_dataset(picked, out / "data", workers=2, campaign="demo")
    t = manifest["totals"]
    print(f"   {t['episodes']} episodes, {t['samples']} samples, {t['bytes'] / 1e6:.1f} MB in {out / 'data'}")
    print("\n2. Train the paper's two FNNs on it (10 x 10 Leaky ReLU, mirror symmetric; vy on the vx estimate)")
    summary = train(TrainArgs(data=[str(out / "data")], out=str(out / "model"), epochs=args.epochs, baselines=()))
    print(f"   {summary['samples']} samples, FNNs trained in {summary['fnn_wall_s']:.0f} s")
    report = evaluate(out / "model", [str(out / "data")], plots=True, progress=False)
    print("   held-out NRMS [%] (a small demo campaign; `vvenv train` on all 203 tests does far better):")
    for est in ("fnn", "naive", "lr_r", "kf", "kf_given", "textbook_given"):
        group = report["scores"].get(est, {}).get("heldout")
        if group:
            vx, vy = group["vx"], group["vy"]
            print(
                f"   {est.upper():14} vx {_mean(vx['nrms'])}  vy {_mean(vy['nrms'])}  vy RMSE {vy['rmse']:.3f} m/s "
                f"({group['episodes']} episodes)"
            )
    print("\n3. Online: the controllers on the shipped default estimator vs on the truth, unseen vehicles")
    online = evaluate_online(unseen_vehicles()[::3], model="default", out=out / "online")
    print_table(online)
    print("\n4. Real cars (GNSS-INS truth), one log at a time from a cold start: the default estimator, the rear-axle")
    print("   filter (REAR_AXLE), and the single-track Kalman filter (KF) beside vy = 0, l_r r, the textbook filter")
    print("   given the published stiffness and the paper's networks (FNN)")
    for folder in real_folders() or [DEFAULT_REAL]:
        print("\n".join("   " + line for line in filters_markdown(score_folder(folder))) + "\n")
    print("   The race car's logs, the shipped networks beside the textbook filter:")
    for name in ("fnn", "physics"):
        real = evaluate_real(name)
        print(
            f"   {name:8} vy RMSE {real['fnn']['vy_rmse']:.3f} m/s (vy = 0: {real['naive']['vy_rmse']:.3f}, "
            f"the textbook filter with the published stiffness: {real['textbook_given']['vy_rmse']:.3f})"
        )
    dlc = next(s for s in picked if s.row == "high_speed_dlc_dry")
    drive_png(dlc, out / "dlc.png")
    print(f"\nwrote {out / 'dlc.png'}, {out / 'model' / 'report.md'} (+ trace PNGs),")
    print(f"      {out / 'online' / 'online_trace.png'} and {out / 'online' / 'online.json'}")
    return 0
