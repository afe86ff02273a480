"""Does a network on top of the rear-axle filter help? A residual of its vy, trained on simulated campaigns, scored
on the real cars and the simulated campaigns, each log from a cold start (docs/design.md has the measured answer).

The residual network (2 x 32 tanh, torch, Adam 1e-3, 15 epochs, batches of 1024, seed 0) reads per sample the
filter's vy / vx, its slip term (l_r r - vy) / vx, l_r r / vx, r vx / g and, unless ``--gyro-only``, a_y / g, the
road-wheel angle delta, L r / vx - delta and (a_y - r vx) / g (vx floored at 3 m/s); its target is
(vy - vy_filter) / vx where vx > 3 m/s. It ships in no default: the rule of the design notes is that a learned part
goes into the default only if it improves both real cars and loses nothing on the campaigns.

    python -m train.filter_residual --train data/fleet --score data/unseen data/far
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from recorders import load_dataset
from train.real_filters import _pieces, real_folders
from train.real_logs import DEFAULT_REAL
from vvenv.estimation.filter_estimator import REAR_AXLE_MODEL, filter_log
from vvenv.estimation.vehicle import EstimatorVehicle
from vvenv.files import write_atomic

G = 9.81  # [m/s^2]
V_MIN = 3.0  # [m/s]: below it no residual (the filter is kinematic there)


def features(vehicle: EstimatorVehicle, c: dict, gyro_only: bool = False):
    """(features (n, k) float32, the filter's vy [m/s], its vx [m/s]) of one log from a cold start."""
    out = filter_log(vehicle, c, core=REAR_AXLE_MODEL)
    vx = np.maximum(out["vx"], V_MIN)
    r, ay = c["yaw_rate"], c["ay"]
    delta = c["steering_wheel_angle"] / vehicle.steering_ratio
    kinematic = vehicle.lr * r
    columns = [out["vy"] / vx, (kinematic - out["vy"]) / vx, kinematic / vx, r * vx / G]
    if not gyro_only:
        columns += [ay / G, delta, vehicle.wheelbase * r / vx - delta, (ay - r * vx) / G]
    return np.column_stack(columns).astype(np.float32), out["vy"], out["vx"]


def _campaign(folder, gyro_only: bool) -> list:
    logs = []
    for e in load_dataset(folder):
        c = {col: e.data[:, i] for i, col in enumerate(e.columns)}
        logs.append((*features(EstimatorVehicle.load(e.vehicle), c, gyro_only), c["vy"]))
    return logs


def _real(folder, gyro_only: bool) -> list:
    _name, vehicle, _given, pieces, _ids = _pieces(folder)
    return [(*features(vehicle, c, gyro_only), c["vy"]) for c in pieces]


def fit(logs, seed: int = 0, epochs: int = 15):
    """The residual network on (features, vy_filter, vx, vy truth) logs: (net, mean, std) of the features."""
    import torch

    torch.manual_seed(seed)
    x = np.concatenate([log[0] for log in logs])
    vx = np.concatenate([log[2] for log in logs])
    y = np.concatenate([(log[3] - log[1]) / np.maximum(log[2], V_MIN) for log in logs]).astype(np.float32)
    mean, std = x.mean(0), x.std(0) + 1e-6
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 32), torch.nn.Tanh(), torch.nn.Linear(32, 32),
                              torch.nn.Tanh(), torch.nn.Linear(32, 1))  # fmt: skip
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    xt, yt = torch.tensor((x - mean) / std), torch.tensor(y)
    wt = torch.tensor((vx > V_MIN).astype(np.float32))
    for _ in range(epochs):
        order = torch.randperm(len(xt))
        for k in range(0, len(xt), 1024):
            i = order[k : k + 1024]
            loss = (wt[i] * (net(xt[i]).squeeze(1) - yt[i]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    return net, mean, std


def score(model, logs) -> dict:
    """Pooled vy RMSE [m/s] of the filter alone and of the filter plus the residual."""
    import torch

    net, mean, std = model
    alone, with_net = [], []
    for x, vy_filter, vx, vy in logs:
        with torch.no_grad():
            residual = net(torch.tensor((x - mean) / std)).squeeze(1).numpy() * np.maximum(vx, V_MIN) * (vx > V_MIN)
        alone.append(vy_filter - vy)
        with_net.append(vy_filter + residual - vy)
    rms = lambda e: float(np.sqrt(np.mean(np.concatenate(e) ** 2)))  # noqa: E731
    return {"filter": rms(alone), "filter + residual": rms(with_net)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m train.filter_residual", description=__doc__.split("\n\n")[0])
    parser.add_argument("--train", nargs="+", required=True, help="recorded campaign folders to train on")
    parser.add_argument("--score", nargs="*", default=[], help="recorded campaign folders to score")
    parser.add_argument("--real", nargs="*", default=None, help="real-log folders (default: every ../shared/real)")
    parser.add_argument("--gyro-only", action="store_true", help="only the filter's and the gyro's features")
    parser.add_argument("--out", default=None, help="also write the scores as JSON here")
    args = parser.parse_args(argv)
    model = fit([log for folder in args.train for log in _campaign(folder, args.gyro_only)])
    sets = {str(f): _campaign(f, args.gyro_only) for f in args.score}
    sets |= {str(f): _real(f, args.gyro_only) for f in (args.real if args.real is not None else real_folders())}
    if not sets:
        sets[str(DEFAULT_REAL)] = _real(DEFAULT_REAL, args.gyro_only)
    results = {name: score(model, logs) for name, logs in sets.items()}
    for name, r in results.items():
        print(f"{name}: filter {r['filter']:.3f}, filter + residual {r['filter + residual']:.3f} m/s")
    if args.out:
        write_atomic(args.out, json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
