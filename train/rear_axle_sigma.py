"""The rear-axle filter's ``slip_std`` (``RearAxleTuning``): its maximum-likelihood value on a simulated fleet.

vy_std^2 = V0 + k^2 u slip^2 per sample: V0 the filter's variance without the slip share, slip its slip term and u
the share of the high-passed data the model leaves unexplained. k maximises the Gaussian likelihood of the
filter's vy errors against the recording's truth, on a grid of 0.01 (each episode from a cold start).
``python -m train.rear_axle_sigma <fleet recording>`` (``vvenv record --campaign fleet --cars 60``) prints it;
the shipped value is what it printed (docs/design.md).
"""

from __future__ import annotations

import argparse

import numpy as np
from tqdm import tqdm

from recorders import load_dataset
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.estimation.filter_estimator import REAR_AXLE_MODEL, filter_log
from vvenv.estimation.rear_axle import RearAxleTuning
from vvenv.estimation.vehicle import EstimatorVehicle

GRID = np.round(np.arange(0.01, 3.0, 0.01), 2)


def fit_slip_std(folders, show_progress: bool = True) -> tuple[float, int]:
    """(the maximum-likelihood slip_std, the samples it rests on) over every episode of ``folders``."""
    errors, base, slip2 = [], [], []
    episodes = [e for folder in folders for e in load_dataset(folder)]
    for e in tqdm(episodes, desc="episodes", unit="episode", disable=not show_progress):
        signals = {c: e.select([c])[:, 0] for c in INPUT_SIGNALS}
        car = EstimatorVehicle.load(e.vehicle)
        # slip_std enters only vy_std: two runs give V0 (a share of 1e-12) and u slip^2 (the difference at 1)
        none = filter_log(car, signals, RearAxleTuning(slip_std=1e-12), core=REAR_AXLE_MODEL)
        full = filter_log(car, signals, RearAxleTuning(slip_std=1.0), core=REAR_AXLE_MODEL)
        errors.append(none["vy"] - e.select(["vy"])[:, 0])
        base.append(none["vy_std"] ** 2)
        slip2.append(full["vy_std"] ** 2 - none["vy_std"] ** 2)
    e, v0, s2 = (np.concatenate(x) for x in (errors, base, slip2))
    nll = [float(np.mean(np.log(v0 + k * k * s2) + e * e / (v0 + k * k * s2))) for k in GRID]
    return float(GRID[int(np.argmin(nll))]), int(e.size)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m train.rear_axle_sigma", description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", help="recorded fleet folders (vvenv record --campaign fleet)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    k, n = fit_slip_std(args.folders, not args.no_progress)
    print(f"maximum-likelihood slip_std: {k:.2f} ({n} samples; shipped: {RearAxleTuning().slip_std})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
