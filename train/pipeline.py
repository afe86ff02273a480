"""Training and evaluation of the paper's estimators and the baselines on recorded campaigns.

``train(TrainArgs(...))`` loads the recordings, holds out whole test groups (``split_groups``) and a
validation share of the rest, builds the features (``train.features``), trains the vx FNN, then the vy FNN
on the vx FNN's estimate (Section 2.3), the RNN / GRU / CNN baselines on the same features and the samples,
with the same stopping rule, and tunes the EKF observer (OBS), and writes
the model folder: ``estimator.npz`` (both FNNs, numpy), ``baselines.pt``, ``split.json``, ``training.json``.
``evaluate(model_dir, data)`` writes ``report.md``, ``report.json`` and PNG plots.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import time
import zlib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from train.features import (
    WHEELS,
    DatasetError,
    FeatureSpec,
    Scaler,
    episode_signals,
    online_identification,
    physics_vy,
    vx_feature_names,
    vx_features,
    vy_feature_names,
    vy_features,
    with_true_stiffness,
)
from train.models import make_fnn, make_sequence_model, numpy_fnn, parameter_count, symmetrised
from train.observer import ObserverTuning, identify_stiffness, run_ekf, true_stiffness, tune_ekf
from vvenv.estimation import EstimatorArtifact
from vvenv.estimation.features import AXLE_STIFFNESS, mirror_map, physics_prior, wheel_velocity
from vvenv.estimation.identify import FRONT_KEY, REAR_KEY
from vvenv.estimation.metrics import nrms, score_episode, summarise
from vvenv.files import save_figure, write_atomic
from vvenv.simulator.analysis import effective_axle_stiffness
from vvenv.simulator.vehicles import UNSEEN_VEHICLES, vehicle_from_dict

# naive: vx = mean R_eff w_i, vy = 0 (the bar); obs: the EKF given the car's true dry axle stiffness (an upper
# bound); obs_id: the EKF with the stiffness identified from the car's own dry step / sine steer tests.
# fnn_id: an FNN with the rear-axle stiffness input given the identified stiffness instead of the true one.
# A physics model (``FeatureSpec.physics``): fnn runs with the stiffness identified online (what a new car gets),
# fnn_given with the car's true dry effective axle stiffness given; phys and phys_given are its prior alone
# (``vvenv.estimation.identify.PhysicsVy``), the physics without the network.
# naive_undriven: vx from the undriven axle's wheels (the rear of a front-drive car, the front of a rear-drive
# one; all four of an all-wheel drive), vy = 0: the trivial vx a vehicle team would try first.
ESTIMATORS = (
    "fnn", "fnn_id", "fnn_given", "phys", "phys_given", "naive", "naive_undriven", "obs", "obs_id", "rnn", "gru", "cnn"
)  # fmt: skip


ROBUST_PERCENTILE = 99.9  # robust scaling: the 99.9th percentile of |x| replaces the maximum of Eq. (7) ...
ROBUST_CLIP = 4.0  # ... and scaled features beyond 4 such percentiles (spikes) are clipped
VALIDATION_SAMPLES = 20_000  # samples of the validation tests scored after every epoch (the same for every model)


@dataclass
class TrainArgs:
    """Arguments of ``vvenv train``.

    Attributes:
        data: folders of recordings (``vvenv record``) to train on.
        out: the model folder to write.
        seed: seeds the split, the weight initialisation and the batches.
        epochs: the most epochs of any model (FNN, RNN, GRU, CNN alike); an epoch is ``samples_per_epoch``
            samples drawn from the training tests; training stops when the validation loss has not improved
            for ``patience`` epochs, and the best epoch's weights are kept (the same rule for every model).
        layers, width: FNN depth and width (the paper: 10 x 10; the baselines use the same); slope: Leaky
            ReLU slope.
        l2: weight decay (L2 regularisation); dropout: FNN dropout probability.
        lr: Adam learning rate (divided by 3 when the validation loss stalls for patience / 2 epochs).
        batch: batch size.
        q: history offset [samples]; history: past vy-input samples (``FeatureSpec.history``);
            normalized: vehicle-parameter normalisation; filter_inputs: 10 Hz Butterworth on the inputs
            (and zero-phase on the labels); kinematic: the kinematic lateral-velocity inputs
            (``FeatureSpec.kinematic``); residual: the vx network corrects the wheel velocity
            (``FeatureSpec.residual``); axle_stiffness: the rear-axle lateral velocity input, from the car's
            true dry rear-axle stiffness in training (``FeatureSpec.axle_stiffness``); physics: the hybrid, the vy
            network corrects the physics lateral velocity computed with the rear-axle stiffness identified online
            (warm over each car's training tests, never its truth: it learns to live with the identification's
            error; ``FeatureSpec.physics``); symmetric: both FNNs
            built mirror symmetric (vx even, vy odd under a left-right mirror image of the features; False: the
            paper's).
        robust_scaling: Eq. (7) with the ROBUST_PERCENTILE of |x| and clipping at ROBUST_CLIP (False: maxima).
        augment: extra copies of each training test with a constant IMU bias drawn per copy (a_x, a_y: 0.1
            m/s^2 std, r: 0.003 rad/s std, the constant-bias scale of the sensor model) and white noise.
        test_share: share of the test groups held out (per row); validation_share: share of the remaining
            groups used for early stopping. A group is the tests sharing (row, vehicle, speed, surface, grade).
        window: input window [samples] of the sequence baselines.
        baselines: which of rnn, gru, cnn, obs to train as well.
    """

    data: list[str]
    out: str
    seed: int = 0
    epochs: int = 40
    patience: int = 6
    samples_per_epoch: int = 100_000
    layers: int = 10
    width: int = 10
    slope: float = 0.01
    l2: float = 1e-5
    dropout: float = 0.0
    lr: float = 3e-3
    batch: int = 1024
    q: int = 8
    history: int = 4
    normalized: bool = True
    filter_inputs: bool = True
    kinematic: bool = True
    residual: bool = True
    axle_stiffness: bool = False
    physics: bool = False
    symmetric: bool = True
    robust_scaling: bool = True
    augment: int = 0
    test_share: float = 0.1
    validation_share: float = 0.1
    window: int = 10
    baselines: tuple[str, ...] = ("obs", "rnn", "gru", "cnn")
    progress: bool = True
    exclude_vehicles: tuple[str, ...] = field(default_factory=tuple)


def source_commit() -> str:
    """The git commit of the code that runs (``+dirty`` when tracked files have changes), or ``unknown``."""
    here = Path(__file__).resolve().parent
    try:
        run = dict(capture_output=True, text=True, check=True, cwd=here)
        sha = subprocess.run(["git", "rev-parse", "HEAD"], **run).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], **run).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine() -> str:
    """The CPU model, its core count and the Python version: what every report names."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def car_of(episode) -> str:
    """The name of an episode's car (what the online stiffness identification is kept per)."""
    return str(episode.metadata.get("vehicle") or episode.vehicle.get("name"))


def episode_id(episode) -> str:
    """A recording's identity across machines and folders: its test id, else its file name."""
    return str(episode.metadata.get("test_id") or episode.path.name)


def load_episodes(folders, exclude_vehicles=(), rate_hz: float = 100.0) -> tuple[list, list[dict]]:
    """All recordings of ``folders``; episodes that cannot be used (corrupt files, missing channels or
    parameters, NaN, another sample rate) are excluded and reported, never used."""
    from recorders import CorruptRecordingError, read_episode, recording_files
    from train.features import check_episode

    episodes, excluded = [], []
    for folder in folders:
        if not Path(folder).exists():
            raise DatasetError(f"data folder {folder} does not exist (record one with `vvenv record`)")
        for path in recording_files(folder):
            try:
                episode = read_episode(path)
                if episode.metadata.get("vehicle") in exclude_vehicles:
                    continue
                check_episode(episode, rate_hz)
            except (DatasetError, CorruptRecordingError) as err:
                excluded.append({"file": str(path), "reason": str(err)})
                continue
            episodes.append(episode)
    if not episodes:
        raise DatasetError(f"no usable episodes in {list(folders)}")
    return episodes, excluded


def group_key(episode) -> tuple:
    """The tests that are twins of each other: same (row, vehicle, speed, surface, grade); only the noise
    seed, the run-up speed or the turning direction differ. A split never separates a group."""
    m = episode.metadata
    return (m.get("row", "?"), m.get("vehicle", "?"), m.get("speed_kph"), m.get("surface"), m.get("grade"))


def split_groups(episodes, share: float, seed: int) -> tuple[list, list]:
    """(kept, held out): per campaign and row, whole test groups are held out, drawn at random until they hold
    ``share`` of the row's tests (at least one group where the row has 3+ groups, none with ``share`` 0). Each
    row draws from its own generator, so adding another campaign's tests leaves this one's split alone. A small
    campaign whose rows all have fewer than 3 groups (the demo's) is stratified by manoeuvre instead."""
    kept, held = _split_by(episodes, share, seed, "row")
    if share > 0 and not held:
        kept, held = _split_by(episodes, share, seed, "maneuver")
    return kept, held


def _split_by(episodes, share: float, seed: int, stratum: str) -> tuple[list, list]:
    by_row: dict[str, dict[tuple, list]] = {}
    for e in episodes:
        campaign = str(e.metadata.get("test_id") or "").split("/")[0]  # "" for a recording without a test id
        key = group_key(e)[0] if stratum == "row" else e.metadata.get("maneuver", "?")
        by_row.setdefault(f"{campaign}/{key}", {}).setdefault(group_key(e), []).append(e)
    kept, held = [], []
    for row in sorted(by_row):
        rng = np.random.default_rng([seed, zlib.crc32(row.encode())])
        groups = sorted(by_row[row].values(), key=lambda g: sorted(str(e.path) for e in g))
        total = sum(len(g) for g in groups)
        order = rng.permutation(len(groups))
        wanted = 0 if share <= 0 or len(groups) < 3 else max(1, math.floor(share * total + 0.5))
        taken = 0
        for i in order:
            if taken < wanted:
                held += groups[i]
                taken += len(groups[i])
            else:
                kept += groups[i]
    return kept, held


def _biased(s, rng: np.random.Generator):
    """A copy of an episode's signals with a constant IMU bias and white noise added (augmentation)."""

    n = len(s.ax)
    return replace(
        s,
        ax=s.ax + rng.normal(0.0, 0.1) + rng.normal(0.0, 0.05, n),
        ay=s.ay + rng.normal(0.0, 0.1) + rng.normal(0.0, 0.05, n),
        r=s.r + rng.normal(0.0, 0.003) + rng.normal(0.0, 0.002, n),
    )


class _Windows:
    """Input windows (window, features) ending at every sample of a set of episodes (each padded with its first
    sample), cut on demand so that a million windows need no more memory than the features."""

    def __init__(self, features: list[np.ndarray], window: int):
        padded, starts, offset = [], [], 0
        for f in features:
            padded.append(np.concatenate((np.repeat(f[:1], window - 1, axis=0), f), axis=0))
            starts.append(offset + np.arange(len(f)))
            offset += len(f) + window - 1
        self.data = np.concatenate(padded).astype(np.float32)
        self.starts = np.concatenate(starts)
        self.window = window

    def __len__(self) -> int:
        return len(self.starts)

    def __getitem__(self, idx) -> np.ndarray:
        return self.data[self.starts[idx][:, None] + np.arange(self.window)[None, :]]


def _fit(model, x, y, x_val, y_val, args: TrainArgs, seed: int, label: str, target_scale: float = 1.0):
    """Train ``model`` by Adam on MSE with the one stopping rule of every estimator: epochs of
    ``samples_per_epoch`` samples, early stopping on the validation loss (patience), the best epoch kept.
    ``x``: an array (samples, features) or ``_Windows``; targets are divided by ``target_scale``.
    Returns the training log (losses, epochs, samples seen, wall time)."""
    import torch
    from tqdm import tqdm

    torch.manual_seed(seed)
    optimiser = torch.optim.Adam(model.parameters(), lr=args.lr, weight_decay=args.l2)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(optimiser, factor=1 / 3, patience=max(1, args.patience // 2))
    yt = torch.as_tensor(y / target_scale, dtype=torch.float32)[:, None]
    rng = np.random.default_rng(seed)
    val_idx = rng.permutation(len(y_val))[:VALIDATION_SAMPLES]
    xv = torch.as_tensor(x_val[val_idx], dtype=torch.float32)
    yv = torch.as_tensor(y_val[val_idx] / target_scale, dtype=torch.float32)[:, None]
    best, best_state, stale, log = math.inf, None, 0, {"train_loss": [], "val_loss": []}
    start = time.perf_counter()
    per_epoch = min(args.samples_per_epoch, len(y))
    bar = tqdm(range(args.epochs), desc=label, unit="epoch", disable=not args.progress)
    for _epoch in bar:
        order = rng.permutation(len(y))[:per_epoch]
        total = 0.0
        model.train()
        for b in range(0, per_epoch, args.batch):
            idx = order[b : b + args.batch]
            xb = torch.as_tensor(x[idx], dtype=torch.float32)
            optimiser.zero_grad()
            loss = torch.nn.functional.mse_loss(model(xb), yt[idx])
            loss.backward()
            optimiser.step()
            total += float(loss.detach()) * len(idx)
        model.eval()
        with torch.no_grad():
            val = float(torch.nn.functional.mse_loss(model(xv), yv)) * target_scale**2
        log["train_loss"].append(total / per_epoch * target_scale**2)
        log["val_loss"].append(val)
        scheduler.step(val)
        if val < best:
            best, stale = val, 0
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        else:
            stale += 1
            if stale >= args.patience:
                break
        bar.set_postfix(val=f"{val:.2e}")
    if best_state is None:
        raise DatasetError(f"{label}: the validation loss was never finite (NaN or inf in the data or a diverged run)")
    model.load_state_dict(best_state)
    model.eval()
    epochs = len(log["val_loss"])
    log |= {
        "epochs": epochs,
        "best_epoch": int(np.argmin(log["val_loss"])) + 1,
        "samples_seen": epochs * per_epoch,
        "wall_s": time.perf_counter() - start,
        "best_val_mse": best,
    }
    return log


def _fit_fnn(x, y, x_val, y_val, args: TrainArgs, seed: int, label: str, mirror: tuple | None = None):
    """The FNN (symmetrised under ``mirror`` = (perm, sign, parity) when given); returns the inner network
    and the training log."""
    import torch

    torch.manual_seed(seed)
    net = make_fnn(x.shape[1], args.layers, args.width, args.slope, args.dropout)
    model = net if mirror is None else symmetrised(net, *mirror)
    return net, _fit(model, x, y, x_val, y_val, args, seed, f"FNN {label}")


def _fit_sequence(kind: str, windows: _Windows, y, val: _Windows, y_val, args: TrainArgs, seed: int, label: str):
    import torch

    torch.manual_seed(seed)
    model = make_sequence_model(kind, windows.data.shape[1], args.window, width=args.width, layers=args.layers)
    # Targets scaled to unit spread: the recurrent layers' tanh states then work in their range. The spread,
    # not the maximum: a few spin-outs (|vy| up to ~10 m/s) would squash every ordinary vy to ~0.01 and the
    # networks would learn vy = 0.
    model.output_scale = float(np.std(y)) or 1.0
    log = _fit(model, windows, y, val, y_val, args, seed, f"{kind.upper()} {label}", model.output_scale)
    return model, log


def _predict_sequence(model, features: np.ndarray, window: int) -> np.ndarray:
    import torch

    x = _Windows([features], window)[np.arange(len(features))]
    with torch.no_grad():
        return model(torch.as_tensor(x))[:, 0].double().numpy() * model.output_scale


def spec_of(args: TrainArgs) -> FeatureSpec:
    return FeatureSpec(
        q=args.q,
        history=args.history,
        normalized=args.normalized,
        filter_inputs=args.filter_inputs,
        kinematic=args.kinematic,
        residual=args.residual,
        axle_stiffness=args.axle_stiffness,
        physics=args.physics,
    )


def _scaler(features: np.ndarray, mirror, args: TrainArgs) -> Scaler:
    perm = mirror[0] if mirror else None
    if args.robust_scaling:
        return Scaler.fit(features, perm, ROBUST_PERCENTILE, ROBUST_CLIP)
    return Scaler.fit(features, perm)


def _stiffness_sources(episodes) -> dict[str, list]:
    """Per vehicle name, its dry step-steer and sine-steer tests: what the observer's identification may use."""
    out: dict[str, list] = {}
    for e in episodes:
        m = e.metadata
        if m.get("surface") == "dry" and m.get("maneuver") in ("step_steer", "sine_steer") and not m.get("grade"):
            out.setdefault(m.get("vehicle"), []).append(e)
    return out


def train(args: TrainArgs, episodes: list | None = None) -> dict:
    """Train everything; returns the training summary (also written to ``out/training.json``). ``episodes``:
    the recordings of ``args.data`` already loaded (``load_episodes``), to train several models on one load."""
    import torch

    # One thread: these networks are too small to gain from more, and the bits then do not depend on the machine.
    torch.set_num_threads(1)
    start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    spec = spec_of(args)
    if episodes is None:
        episodes, excluded = load_episodes(args.data, args.exclude_vehicles)
    else:
        episodes, excluded = [e for e in episodes if e.metadata.get("vehicle") not in args.exclude_vehicles], []
    fit_eps, test_eps = split_groups(episodes, args.test_share, args.seed)
    train_eps, val_eps = split_groups(fit_eps, args.validation_share, args.seed + 1)
    if not val_eps:
        raise DatasetError(f"too few test groups for a validation split ({len(fit_eps)} training tests)")
    rng = np.random.default_rng(args.seed)
    base = [episode_signals(e, spec) for e in train_eps]
    signals = base + [_biased(s, rng) for _ in range(args.augment) for s in base]
    val_signals = [episode_signals(e, spec) for e in val_eps]

    # Mirror symmetry: vx even, vy odd under the mirror image of the features (a left turn and the same
    # turn to the right give the same vx and opposite vy), built into both networks.
    mirror_x = (*mirror_map(vx_feature_names(spec)), 1.0) if args.symmetric else None
    mirror_y = (*mirror_map(vy_feature_names(spec)), -1.0) if args.symmetric else None
    # vx network, Eq. (3).
    fx = [vx_features(s, spec) for s in signals]
    fx_val = [vx_features(s, spec) for s in val_signals]
    vx_scaler = _scaler(np.concatenate(fx), mirror_x, args)
    y_vx, y_vx_val = np.concatenate([s.vx for s in signals]), np.concatenate([s.vx for s in val_signals])
    x_vx, x_vx_val = vx_scaler(np.concatenate(fx)), vx_scaler(np.concatenate(fx_val))
    # A residual vx network learns vx - mean(R_eff w_i) (the wheel velocity is added back at inference).
    prior = wheel_velocity if args.residual else (lambda f: 0.0)
    target, target_val = y_vx - prior(np.concatenate(fx)), y_vx_val - prior(np.concatenate(fx_val))
    vx_model, vx_log = _fit_fnn(x_vx, target, x_vx_val, target_val, args, args.seed, "vx", mirror_x)
    vx_net = numpy_fnn(vx_model, args.slope, mirror_x)

    def vx_estimate(f):
        return vx_net(vx_scaler(f)) + prior(f)

    # vy network, Eq. (4), on the vx network's estimate (Section 2.3).
    vx_hats, vx_hats_val = [vx_estimate(f) for f in fx], [vx_estimate(f) for f in fx_val]
    phys, phys_val = [None] * len(signals), [None] * len(val_signals)
    if spec.physics:  # the prior with the stiffness identified online per car (augmented copies: cars of their own)
        names = [car_of(e) for e in train_eps] + [f"{car_of(e)}#{j}" for j in range(args.augment) for e in train_eps]
        keys = [episode_id(e) for e in train_eps] * (1 + args.augment)
        ident = online_identification(signals, vx_hats, names, keys)
        ident_val = online_identification(
            val_signals, vx_hats_val, [car_of(e) for e in val_eps], [episode_id(e) for e in val_eps]
        )
        phys = [physics_vy(s, v, c) for s, v, c in zip(signals, vx_hats, ident, strict=True)]
        phys_val = [physics_vy(s, v, c) for s, v, c in zip(val_signals, vx_hats_val, ident_val, strict=True)]
    fy = [vy_features(s, v, spec, p) for s, v, p in zip(signals, vx_hats, phys, strict=True)]
    fy_val = [vy_features(s, v, spec, p) for s, v, p in zip(val_signals, vx_hats_val, phys_val, strict=True)]
    vy_scaler = _scaler(np.concatenate(fy), mirror_y, args)
    y_vy, y_vy_val = np.concatenate([s.vy for s in signals]), np.concatenate([s.vy for s in val_signals])
    x_vy, x_vy_val = vy_scaler(np.concatenate(fy)), vy_scaler(np.concatenate(fy_val))
    if spec.physics:  # a physics network learns vy - vy_phys (the prior is added back at inference)
        y_vy, y_vy_val = y_vy - np.concatenate(phys), y_vy_val - np.concatenate(phys_val)
    vy_model, vy_log = _fit_fnn(x_vy, y_vy, x_vy_val, y_vy_val, args, args.seed + 1, "vy", mirror_y)
    vy_net = numpy_fnn(vy_model, args.slope, mirror_y)
    vehicles = sorted({e.metadata.get("vehicle") for e in train_eps})
    artifact = EstimatorArtifact(
        vx_net,
        vy_net,
        vx_scaler.maxima,
        vy_scaler.maxima,
        spec=asdict(spec)
        | {
            "vx_features": vx_feature_names(spec),
            "vy_features": vy_feature_names(spec),
            "clip": ROBUST_CLIP if args.robust_scaling else None,
        },
        info={"training_vehicles": vehicles, "train_episodes": len(train_eps), "seed": args.seed},
    )
    artifact.save(out / "estimator.npz")
    budgets = {"fnn": {"vx": vx_log, "vy": vy_log}}

    # Baselines on the same samples (the same features, scaled alike), with the same stopping rule.
    baselines, baseline_state = {}, {}
    for kind in (k for k in args.baselines if k in ("rnn", "gru", "cnn")):
        wx, wx_val = (
            _Windows([vx_scaler(f) for f in fx], args.window),
            _Windows([vx_scaler(f) for f in fx_val], args.window),
        )
        mx, log_x = _fit_sequence(kind, wx, target, wx_val, target_val, args, args.seed, "vx")  # as the FNN's
        wy, wy_val = (
            _Windows([vy_scaler(f) for f in fy], args.window),
            _Windows([vy_scaler(f) for f in fy_val], args.window),
        )
        my, log_y = _fit_sequence(kind, wy, y_vy, wy_val, y_vy_val, args, args.seed + 1, "vy")
        baselines[kind] = (mx, my)
        budgets[kind] = {"vx": log_x, "vy": log_y}
        baseline_state[kind] = {
            "vx": mx.state_dict(),
            "vy": my.state_dict(),
            "scale": torch.tensor([mx.output_scale, my.output_scale]),
        }
    torch.save(baseline_state, out / "baselines.pt")
    observer = {}
    if "obs" in args.baselines:
        t0 = time.perf_counter()
        subset = [base[i] for i in rng.permutation(len(base))[: min(40, len(base))]]
        tuning, report = tune_ekf(subset, [true_stiffness(s.vehicle) for s in subset], nrms)
        observer = {"tuning": asdict(tuning), "report": report, "wall_s": time.perf_counter() - t0}
    summary = {
        "commit": source_commit(),
        "args": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(args).items()},
        "split": "by test group: no held-out or validation test shares (row, vehicle, speed, surface, grade) "
        "with a training test",
        "train_episodes": [str(e.path) for e in train_eps],
        "validation_episodes": [str(e.path) for e in val_eps],
        "test_episodes": [str(e.path) for e in test_eps],
        "test_ids": [episode_id(e) for e in test_eps],
        "train_ids": [episode_id(e) for e in train_eps],
        "excluded": excluded,
        "samples": int(len(y_vx)),
        "fnn_wall_s": vx_log["wall_s"] + vy_log["wall_s"],
        "wall_s": time.perf_counter() - start,
        "budgets": budgets,
        "observer": observer,
        "parameters": {
            "fnn": {"vx": vx_net.parameters, "vy": vy_net.parameters},
            **{k: {"vx": parameter_count(a), "vy": parameter_count(b)} for k, (a, b) in baselines.items()},
        },
        "training_vehicles": vehicles,
    }
    write_atomic(
        out / "split.json",
        json.dumps(
            {
                "train": summary["train_episodes"],
                "validation": summary["validation_episodes"],
                "test": summary["test_episodes"],
            },
            indent=1,
        ),
    )
    write_atomic(out / "training.json", json.dumps(summary, indent=1))
    return summary


# ---------------------------------------------------------------------------------------------- evaluation
def estimate_episode(
    episode, artifact: EstimatorArtifact, baselines: dict, observer: dict, window: int, identification=None
):
    """Estimates of every estimator for one episode, {name: (vx_hat, vy_hat)} [m/s], and its signals.
    ``observer``: {"tuning": ObserverTuning, "identified": {vehicle: (C_f, C_r)}, "left_out": {episode id:
    (C_f, C_r) or None}} (or empty: no OBS); an episode of a vehicle without identified stiffness gets no
    OBS_ID estimate (it is counted, not guessed). ``identification``: for a physics model, {"identified",
    "given"}: (C_r, g k) per sample of the online identification (``online_stiffness``) without and with the
    car's stiffness given (None, or a key missing: identified on this episode alone); "given" is the car's true
    dry effective stiffness for a recording, the vehicle parameters' for a car that carries it."""
    spec = FeatureSpec.from_dict(artifact.spec)
    s = episode_signals(episode, spec)
    fx = vx_features(s, spec)
    vx_hat = artifact.estimate_vx(fx)
    out = {}
    if spec.physics:
        ident = identification or {}
        phys = physics_vy(without_stiffness(s), vx_hat, ident.get("identified"))
        given = given_signals(s)
        if given is not None:
            phys_given = physics_vy(given, vx_hat, ident.get("given"))
            out["fnn_given"] = (vx_hat, artifact.estimate_vy(vy_features(s, vx_hat, spec, phys_given)))
            out["phys_given"] = (vx_hat, phys_given)
        out["phys"] = (vx_hat, phys)
    fy = vy_features(s, vx_hat, spec, phys if spec.physics else None)
    out["fnn"] = (vx_hat, artifact.estimate_vy(fy))
    out["naive"] = (naive_vx(episode), np.zeros_like(s.vy))
    out["naive_undriven"] = (undriven_vx(episode), np.zeros_like(s.vy))
    # the baselines learn what the FNN does: the same residuals
    prior = wheel_velocity(fx) if artifact.spec.get("residual") else 0.0
    prior_y = physics_prior(fy) if spec.physics else 0.0
    fx, fy = artifact.scale_vx(fx), artifact.scale_vy(fy)
    for kind, (mx, my) in baselines.items():
        out[kind] = (_predict_sequence(mx, fx, window) + prior, _predict_sequence(my, fy, window) + prior_y)
    if observer:
        out["obs"] = run_ekf(s, true_stiffness(s.vehicle), observer["tuning"])
        identified = observer["identified"].get(episode.metadata.get("vehicle"))
        identified = observer.get("left_out", {}).get(episode_id(episode), identified)
        if identified is not None:
            out["obs_id"] = run_ekf(s, identified, observer["tuning"])
            if spec.axle_stiffness:
                s_id = replace(s, vehicle={**s.vehicle, AXLE_STIFFNESS: identified[1]})
                out["fnn_id"] = (vx_hat, artifact.estimate_vy(vy_features(s_id, vx_hat, spec)))
    return out, s


def naive_vx(episode) -> np.ndarray:
    """The trivial vx [m/s] every table stands beside (with vy = 0): the wheel speeds' mean times the catalog
    R_eff."""
    return episode.select([f"omega_{w}" for w in WHEELS]).mean(axis=1) * episode.vehicle["tire_radius"]


UNDRIVEN_WHEELS = {"fwd": ("rl", "rr"), "rwd": ("fl", "fr")}  # other drivetrains: all four


def undriven_vx(episode) -> np.ndarray:
    """vx [m/s] from the undriven axle's wheel speeds times the catalog R_eff (all four without one)."""
    wheels = UNDRIVEN_WHEELS.get(str(episode.vehicle.get("drivetrain")), WHEELS)
    return episode.select([f"omega_{w}" for w in wheels]).mean(axis=1) * episode.vehicle["tire_radius"]


SURFACE_GROUP = {"dry": "dry", "wet": "wet", "snow": "snow", "ice": "icy"}


def report_groups(episode, kind: str) -> list[str]:
    """The report groups of an episode; ``kind``: heldout, unseen (the paper's protocol) or extended."""
    m = episode.metadata
    surface = SURFACE_GROUP.get(m.get("surface"), str(m.get("surface")))
    if kind == "unseen":
        return ["unseen"]
    if kind == "extended":
        cars = "extended/unseen cars" if m.get("vehicle") in UNSEEN_VEHICLES else "extended/random cars"
        return ["extended", f"extended/{surface}", cars]
    if kind == "far":
        drive = str(episode.vehicle.get("drivetrain", "?")).upper()
        return ["far", f"far/{surface}", f"far/rear {stiffness_band(episode.vehicle)}", f"far/{drive}"]
    if kind == "outside":
        end = "soft" if str(m.get("vehicle", "")).startswith("soft") else "stiff"
        return ["outside", f"outside/{surface}", f"outside/{end} ({stiffness_band(episode.vehicle)})"]
    if not str(m.get("test_id", "")).startswith("table2/"):
        return ["heldout (fleet)"]
    maneuver = m.get("maneuver", "")
    groups = ["heldout", f"heldout/{surface}"]
    if "lane_change" in maneuver:
        groups.append("heldout/dlc")
    if maneuver in ("step_steer", "sine_steer"):
        groups.append(f"heldout/{maneuver}")
    if m.get("grade"):
        groups.append("heldout/grade")
    return groups


STIFFNESS_BANDS = (10.0, 15.0, 20.0)  # [1/rad]: edges of the report's bands of effective rear stiffness per load


def stiffness_band(vehicle: dict) -> str:
    """The band of a recorded car's effective dry rear-axle cornering stiffness per unit of static axle load
    (compliance included; ``vvenv.simulator.analysis.effective_axle_stiffness``), e.g. ``"10-15 /rad"``."""
    v = vehicle_from_dict(vehicle)
    per_load = effective_axle_stiffness(v, "dry")[1] / (2.0 * v.static_axle_load()[1])
    edges = (0.0, *STIFFNESS_BANDS, math.inf)
    for lo, hi in zip(edges, edges[1:], strict=False):
        if per_load < hi:
            return f"< {hi:g} /rad" if lo == 0 else (f">= {lo:g} /rad" if math.isinf(hi) else f"{lo:g}-{hi:g} /rad")
    return "?"


def _load_baselines(model_dir: Path, artifact: EstimatorArtifact, args: dict) -> dict:
    import torch

    path = model_dir / "baselines.pt"
    if not path.exists():
        return {}
    state = torch.load(path, weights_only=True)
    n_vx, n_vy = len(artifact.vx_maxima), len(artifact.vy_maxima)
    models = {}
    for kind, parts in state.items():
        mx = make_sequence_model(kind, n_vx, args["window"], width=args["width"], layers=args["layers"])
        my = make_sequence_model(kind, n_vy, args["window"], width=args["width"], layers=args["layers"])
        mx.load_state_dict(parts["vx"])
        my.load_state_dict(parts["vy"])
        mx.output_scale, my.output_scale = (float(v) for v in parts["scale"])
        models[kind] = (mx.eval(), my.eval())
    return models


def without_stiffness(s):
    """The signals with the vehicle parameters' stiffness keys taken out: the identification starts cold."""
    return replace(s, vehicle={k: v for k, v in s.vehicle.items() if k not in (FRONT_KEY, REAR_KEY)})


def given_signals(s):
    """The signals with the stiffness a vehicle team would give: the vehicle parameters' own (a real car's
    published values), else a recording's true dry effective axle stiffness; None without either."""
    if REAR_KEY in s.vehicle:
        return s
    return with_true_stiffness(s) if "tire" in s.vehicle else None


def online_stiffness(artifact: EstimatorArtifact, episodes) -> dict[str, dict]:
    """For a physics model, {episode id: {"identified": (C_r, g k), "given": (C_r, g k)}} per sample as the
    online identifier has them, per car warm over that car's evaluated episodes in test-id order from a cold
    start (``online_identification``), without and with the stiffness given (``given_signals``); {} else."""
    spec = FeatureSpec.from_dict(artifact.spec)
    if not spec.physics:
        return {}
    signals = [episode_signals(e, spec) for e in episodes]
    vx_hats = [artifact.estimate_vx(vx_features(s, spec)) for s in signals]
    ids, cars = [episode_id(e) for e in episodes], [car_of(e) for e in episodes]
    out = {i: {} for i in ids}
    cold = online_identification([without_stiffness(s) for s in signals], vx_hats, cars, ids)
    for i, trace in zip(ids, cold, strict=True):
        out[i]["identified"] = trace
    given = [
        (i, g, v, c)
        for i, g, v, c in zip(ids, map(given_signals, signals), vx_hats, cars, strict=True)
        if g is not None
    ]
    if given:
        traces = online_identification([g for _, g, _, _ in given], [v for *_, v, _ in given], [c for *_, c in given],
                                       [i for i, *_ in given])  # fmt: skip
        for (i, *_), trace in zip(given, traces, strict=True):
            out[i]["given"] = trace
    return out


def _identify(episodes, spec: FeatureSpec, scored) -> tuple[dict, dict]:
    """The axle stiffness [N/rad] the observer identifies per vehicle from that car's dry step and sine steer
    tests among ``episodes`` (sensor signals only; vehicles without such tests are left out), and for each
    ``scored`` episode that is itself one of those tests, the stiffness identified from the others (an
    episode is never scored with a stiffness fitted to it): ({vehicle: (C_f, C_r)}, {episode id: ...})."""
    by_vehicle = {
        v: [(episode_id(e), episode_signals(e, spec)) for e in tests]
        for v, tests in sorted(_stiffness_sources(episodes).items())
    }
    identified = {
        v: tuple(float(c) for c in identify_stiffness([s for _, s in tests])) for v, tests in by_vehicle.items()
    }
    left_out = {}
    for e in scored:
        tests = by_vehicle.get(e.metadata.get("vehicle"), [])
        if any(i == episode_id(e) for i, _ in tests):
            others = [s for i, s in tests if i != episode_id(e)]
            left_out[episode_id(e)] = tuple(float(c) for c in identify_stiffness(others)) if others else None
    return identified, left_out


def evaluate(
    model_dir,
    data: list[str],
    unseen_data: list[str] = (),
    extended_data: list[str] = (),
    plots: bool = True,
    progress: bool = True,
    far_data: list[str] = (),
    outside_data: list[str] = (),
    observer: bool = True,
) -> dict:
    """Evaluate every estimator of ``model_dir`` on the held-out test groups of ``data`` (the split saved with
    the model), on all episodes of ``unseen_data`` (the paper's unseen-vehicle protocol), of ``extended_data``
    (the extended unseen campaign), of ``far_data`` (the ``far`` campaign of the wide population: groups per
    surface and band of rear stiffness) and of ``outside_data`` (stiffness beyond the training range); writes
    report.json, report.md and PNG plots. ``observer=False`` leaves OBS and OBS_ID out (they do not depend on
    the networks: a comparison of several models runs them once)."""
    model_dir = Path(model_dir)
    training = json.loads((model_dir / "training.json").read_text())
    artifact = EstimatorArtifact.load(model_dir / "estimator.npz")
    args = training["args"]
    baselines = _load_baselines(model_dir, artifact, args)
    test_ids = set(training["test_ids"])
    found, _ = load_episodes(data)
    episodes = [(e, "heldout") for e in found if episode_id(e) in test_ids]
    if len(episodes) != len(test_ids):
        raise DatasetError(f"{len(test_ids) - len(episodes)} held-out episodes of {model_dir} are not in {list(data)}")
    every = list(found)
    for kind, folders in (
        ("unseen", unseen_data),
        ("extended", extended_data),
        ("far", far_data),
        ("outside", outside_data),
    ):
        if folders:
            more, _ = load_episodes(folders)
            episodes += [(e, kind) for e in more]
            every += more
    use_observer, observer = observer, {}
    if use_observer and training.get("observer"):
        # Identification may use any car's own dry step / sine tests: a vehicle team drives them on every
        # new car. Held-out Table 2 tests are not used, and no episode is scored with a fit to itself.
        sources = [e for e in every if episode_id(e) not in test_ids]
        identified, left_out = _identify(sources, FeatureSpec.from_dict(artifact.spec), [e for e, _ in episodes])
        observer = {
            "tuning": ObserverTuning(**training["observer"]["tuning"]),
            "identified": identified,
            "left_out": left_out,
        }
    scores: dict[str, dict[str, list]] = {est: {} for est in ESTIMATORS}
    missing: dict[str, dict[str, int]] = {est: {} for est in ESTIMATORS}
    per_episode, traces = [], {}
    from tqdm import tqdm

    c_rear = online_stiffness(artifact, [e for e, _ in episodes])
    for episode, kind in tqdm(episodes, desc="evaluate", unit="episode", disable=not progress):
        estimates, s = estimate_episode(
            episode, artifact, baselines, observer, args["window"], c_rear.get(episode_id(episode))
        )
        vx, vy = s.truth
        groups = report_groups(episode, kind)
        row = {"file": str(episode.path), "test_id": episode_id(episode), "groups": groups}
        row["maneuver"], row["vehicle"] = episode.metadata.get("maneuver"), episode.metadata.get("vehicle")
        for est in ESTIMATORS:
            if est not in estimates:
                for g in groups:
                    missing[est][g] = missing[est].get(g, 0) + 1
                continue
            score = score_episode(vx, vy, *estimates[est])
            row[est] = {sig: {k: score[sig][k] for k in ("nrms", "rmse")} for sig in ("vx", "vy")}
            for g in groups:
                scores[est].setdefault(g, []).append(score)
        per_episode.append(row)
        key = episode.metadata.get("maneuver", "?") + ("" if kind == "heldout" else f" ({kind})")
        if key not in traces:
            traces[key] = (episode, s, estimates)
    # The estimators this evaluation runs; any episode one of them could not score is reported.
    applicable = {"fnn", "naive", "naive_undriven", *baselines} | ({"obs", "obs_id"} if observer else set())
    applicable |= {"fnn_id"} if observer and artifact.spec.get("axle_stiffness") else set()
    applicable |= {"fnn_given", "phys", "phys_given"} if artifact.spec.get("physics") else set()
    order = {g: i for i, g in enumerate(dict.fromkeys(g for r in per_episode for g in r["groups"]))}
    groups = sorted(order, key=lambda g: (g.split("/")[0] != "heldout", g.split("/")[0], "/" in g, order[g]))
    report = {
        "commit": source_commit(),
        "model_commit": training.get("commit", "unknown"),
        "truth": "the simulator's unfiltered CG velocity (vvenv.estimation.metrics); scores never use filtered truth",
        "split": training.get("split"),
        "groups": groups,
        "scores": {est: {g: summarise(v) for g, v in by.items()} for est, by in scores.items() if by},
        "not_scored": {est: m for est, m in missing.items() if m and est in applicable},
        "episodes": per_episode,
        "latency_us_per_sample": _latency(artifact, baselines, args["window"]),
        "parameters": training["parameters"],
        "budgets": {
            est: {
                sig: {k: log[k] for k in ("epochs", "best_epoch", "samples_seen", "wall_s")} for sig, log in by.items()
            }
            for est, by in training.get("budgets", {}).items()
        },
        "observer": {
            "tuning": training.get("observer", {}).get("tuning"),
            "identified_stiffness": {k: list(v) for k, v in observer.get("identified", {}).items()},
            "left_out_stiffness": {k: v and list(v) for k, v in observer.get("left_out", {}).items()},
        },
        "training": {
            "fnn_wall_s": training["fnn_wall_s"],
            "samples": training["samples"],
            "vehicles": training["training_vehicles"],
            "train_episodes": len(training["train_episodes"]),
            "validation_episodes": len(training.get("validation_episodes", [])),
            "test_episodes": len(training["test_episodes"]),
        },
    }
    report = _strict(report)
    write_atomic(model_dir / "report.json", json.dumps(report, indent=1, allow_nan=False))
    if plots:
        _plot_traces(model_dir, traces)
    _write_markdown(model_dir, report)
    return report


def _strict(value):
    """``value`` with every non-finite float as None (strict JSON: an undefined NRMS is null, not NaN)."""
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_strict(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _latency(artifact: EstimatorArtifact, baselines: dict, window: int) -> dict:
    """Inference time per sample [us], one sample at a time (as online), both networks of each estimator."""
    import torch

    fx = np.random.default_rng(0).normal(size=(200, len(artifact.vx_maxima)))
    fy = np.random.default_rng(1).normal(size=(200, len(artifact.vy_maxima)))
    out = {}
    start = time.perf_counter()
    for a, b in zip(fx, fy, strict=True):
        artifact.vx(a)
        artifact.vy(b)
    out["fnn"] = (time.perf_counter() - start) / len(fx) * 1e6
    for kind, (mx, my) in baselines.items():
        xs = torch.as_tensor(fx[None, :window], dtype=torch.float32)
        ys = torch.as_tensor(fy[None, :window], dtype=torch.float32)
        with torch.no_grad():
            start = time.perf_counter()
            for _ in range(100):
                mx(xs)
                my(ys)
        out[kind] = (time.perf_counter() - start) / 100 * 1e6
    return out


def _plot_traces(model_dir: Path, traces: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for key, (episode, s, estimates) in traces.items():
        t = episode["time"]
        fig, axes = plt.subplots(2, 2, figsize=(12, 6.5), sharex=True, dpi=100)
        for col, (sig, truth) in enumerate(zip(("vx", "vy"), s.truth, strict=True)):
            axes[0, col].plot(t, truth, "k", lw=2, label="truth")
            for est, (vx_hat, vy_hat) in estimates.items():
                hat = vx_hat if sig == "vx" else vy_hat
                axes[0, col].plot(t, hat, lw=1, label=est.upper())
                axes[1, col].plot(t, hat - truth, lw=1, label=est.upper())
            axes[0, col].set_ylabel(f"{sig} [m/s]")
            axes[1, col].set_ylabel(f"{sig} error [m/s]")
            axes[1, col].set_xlabel("time [s]")
        axes[0, 0].legend(fontsize=8)
        fig.suptitle(f"{key}: {episode.metadata.get('test_id', episode.path.name)} ({episode.metadata.get('vehicle')})")
        fig.tight_layout()
        name = key.replace(" ", "_").replace("(", "").replace(")", "")
        save_figure(fig, model_dir / f"trace_{name}.png")
        plt.close(fig)


def _fmt(entry: dict | None) -> str:
    if not entry or entry.get("n", 0) == 0:
        return "-"
    return f"{entry['mean']:.2f} ± {entry['std']:.2f} ({entry['n']})"


def _num(value, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


METRIC_TABLES = (  # (title, how a cell is read from a group summary of one signal)
    ("per-episode NRMS [%], mean ± std (episodes)", lambda d: _fmt(d["nrms"])),
    ("pooled NRMS [%] (RMSE of all samples / max|y| of the group)", lambda d: _num(d["pooled_nrms"], 2)),
    ("RMSE [m/s] (all samples of the group)", lambda d: _num(d["rmse"])),
    ("per-episode NRMS [%] of the dynamic episodes (peak |vy| >= 0.3 m/s)", lambda d: _fmt(d["nrms_dynamic"])),
)


def _ratio(report: dict, est: str, ref: str, g: str, sig: str) -> str:
    a = report["scores"].get(est, {}).get(g, {}).get(sig, {}).get("rmse")
    b = report["scores"].get(ref, {}).get(g, {}).get(sig, {}).get("rmse")
    if a is None or not b:
        return "-"
    return f"{a / b:.2f}" + (" (no better)" if a >= b else "")


def _write_markdown(model_dir: Path, report: dict) -> None:
    present = [e for e in ESTIMATORS if e in report["scores"]]
    groups = report["groups"]
    lines = [
        "# Velocity estimators: evaluation",
        "",
        f"Split: {report.get('split')}. Truth: {report['truth']}.",
        "",
        "NAIVE: vx = mean of the four R_eff omega_i (raw wheel speeds, catalog R_eff), vy = 0: the bar every",
        "estimator must clear. OBS: an EKF on the single-track model (wheel-speed and lateral-acceleration updates)",
        "given the car's true dry axle cornering stiffness (an upper bound: a vehicle team does not know it);",
        "OBS_ID: the same EKF with the stiffness identified from the car's own dry step / sine steer tests (yaw",
        "rate and steering only). FNN/NAIVE and FNN/OBS: ratios of the pooled RMSE; below 1 the FNN is better.",
        "",
    ]
    if "phys" in present:
        lines += [
            "A physics model: FNN runs with the rear-axle stiffness identified online (IMU, steering and its own vx",
            "estimate; per car from a cold start, warm over its tests in order); FNN_GIVEN with the car's true dry",
            "effective stiffness given; PHYS and PHYS_GIVEN are its physics prior alone (vvenv.estimation.identify).",
            "",
        ]
    header = "| group | episodes | " + " | ".join(e.upper() for e in present) + " | FNN/NAIVE | FNN/OBS | FNN/OBS_ID |"
    rule = "|---" * (len(present) + 5) + "|"
    for sig in ("vx", "vy"):
        lines += [f"## {sig}", ""]
        for title, cell in METRIC_TABLES:
            lines += [f"{title}:", "", header, rule]
            for g in groups:
                cells = [cell(report["scores"][e][g][sig]) if g in report["scores"][e] else "-" for e in present]
                n = report["scores"]["fnn"][g]["episodes"]
                ratios = [_ratio(report, "fnn", ref, g, sig) for ref in ("naive", "obs", "obs_id")]
                lines.append(f"| {g} | {n} | " + " | ".join(cells + ratios) + " |")
            lines.append("")
    lines += [
        "## Sideslip angle",
        "",
        "error RMS [deg] where vx > 5 m/s:",
        "",
        "| group | " + " | ".join(e.upper() for e in present) + " |",
        "|---" * (len(present) + 1) + "|",
    ]
    for g in groups:
        cells = [_num(report["scores"][e][g]["beta_rms_deg"], 2) if g in report["scores"][e] else "-" for e in present]
        lines.append(f"| {g} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "At the limit (true |sideslip| > 3 deg, vx > 5 m/s): sideslip error RMS [deg] / share of samples with the",
        "right sign [%] (samples):",
        "",
        "| group | samples | " + " | ".join(e.upper() for e in present) + " |",
        "|---" * (len(present) + 2) + "|",
    ]
    for g in groups:
        limit = report["scores"]["naive"].get(g, {}).get("limit", {})
        if not limit.get("samples"):
            continue
        cells = []
        for e in present:
            at = report["scores"][e].get(g, {}).get("limit", {})
            cells.append(f"{at['beta_rms_deg']:.2f} / {100 * at['sign_share']:.1f}" if at.get("samples") else "-")
        lines.append(f"| {g} | {limit['samples']} | " + " | ".join(cells) + " |")
    if report["not_scored"]:
        lines += ["", "Episodes an estimator could not score (no identification tests of that car):", ""]
        for est, by in report["not_scored"].items():
            lines.append(f"- {est.upper()}: " + ", ".join(f"{g} {n}" for g, n in by.items()))
    lines += [
        "",
        "## Training budget (the same samples, stopping rule and epoch cap for every network)",
        "",
        "| estimator | network | epochs run | best epoch | samples seen | wall [s] |",
        "|---|---|---|---|---|---|",
    ]
    for est, by in report["budgets"].items():
        for sig, b in by.items():
            cells = (est.upper(), sig, b["epochs"], b["best_epoch"], b["samples_seen"], f"{b['wall_s']:.0f}")
            lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    lines += [
        "",
        "## Latency and size",
        "",
        "| estimator | us per sample (both networks) | parameters (vx + vy) |",
        "|---|---|---|",
    ]
    for est, us in report["latency_us_per_sample"].items():
        p = report["parameters"].get(est, {})
        lines.append(f"| {est.upper()} | {us:.1f} | {p.get('vx', 0) + p.get('vy', 0)} |")
    lines += ["", "Plots: `trace_*.png` (estimate vs truth and error, one episode per manoeuvre and campaign)."]
    write_atomic(model_dir / "report.md", "\n".join(lines) + "\n")


_KR = {"robust_scaling": True, "kinematic": True}
_KRR = _KR | {"residual": True}
ABLATIONS = (  # (name, changes to the base arguments (the paper's configuration), train on the random fleet too)
    ("paper 10x10", {}, False),
    ("+ random fleet", {}, True),
    ("+ robust scaling", {"robust_scaling": True}, True),
    ("+ kinematic inputs", _KR, True),
    ("+ residual vx", _KRR, True),
    ("+ bias augmentation", _KRR | {"augment": 1}, True),
    ("  4 x 10", _KRR | {"layers": 4}, True),
    ("  12 x 10", _KRR | {"layers": 12}, True),
    ("  10 x 5", _KRR | {"width": 5}, True),
    ("  6 x 20", _KRR | {"layers": 6, "width": 20}, True),
    ("  10 x 20", _KRR | {"width": 20}, True),
    ("+ rear-axle stiffness", _KRR | {"axle_stiffness": True}, True),
)
PAPER_CONFIGURATION = {
    "robust_scaling": False,
    "kinematic": False,
    "residual": False,
    "augment": 0,
    "layers": 10,
    "width": 10,
}
ABLATION_GROUPS = ("heldout", "unseen", "extended")


def run_ablations(base: TrainArgs, out_dir, fleet_data=(), unseen_data=(), extended_data=(), only=None) -> dict:
    """Train the FNNs of each variant (``ABLATIONS``: the paper's configuration, then one change at a time, then
    the architectures the paper's own ablation allows; no baselines) and evaluate each on the held-out Table 2
    groups, the paper's unseen cars and the extended campaign; writes ``ablations.json`` and
    ``ablations.md``. Every variant gets the same stopping rule and epoch cap."""

    out_dir = Path(out_dir)
    rows = []
    for name, change, with_fleet in ABLATIONS:
        if only and name.strip() not in only:
            continue
        folder = out_dir / "ablations" / name.strip().replace(" ", "_").replace("+", "plus")
        data = list(base.data) + (list(fleet_data) if with_fleet else [])
        args = replace(base, data=data, out=str(folder), baselines=(), **(PAPER_CONFIGURATION | change))
        summary = train(args)
        report = evaluate(args.out, data, unseen_data, extended_data, plots=False, progress=False)
        fnn = report["scores"]["fnn"]
        naive = report["scores"]["naive"]
        rows.append(
            {
                "variant": name.strip(),
                "commit": source_commit(),
                "change": change,
                "random_fleet": with_fleet,
                "fnn_wall_s": summary["fnn_wall_s"],
                "scores": {g: fnn[g] for g in ABLATION_GROUPS if g in fnn},
                "naive": {g: naive[g] for g in ABLATION_GROUPS if g in naive},
            }
        )
    path = out_dir / "ablations.json"
    if only and path.exists():  # a partial run replaces its rows of the last full one, in ABLATIONS' order
        kept = {r["variant"]: r for r in json.loads(path.read_text())["rows"]} | {r["variant"]: r for r in rows}
        rows = [kept[n.strip()] for n, _, _ in ABLATIONS if n.strip() in kept]
    result = {"commits": sorted({r.get("commit", "unknown") for r in rows}), "base": asdict(base), "rows": rows}
    write_atomic(path, json.dumps(_strict(result), indent=1, default=list))
    write_atomic(out_dir / "ablations.md", ablation_markdown(result))
    return result


def ablation_markdown(result: dict) -> str:
    rows = result["rows"]
    groups = [g for g in ABLATION_GROUPS if any(g in r["scores"] for r in rows)]
    head = ["variant"] + [f"{sig} {g} NRMS [%]" for sig in ("vx", "vy") for g in groups]
    head += [f"vy {g} RMSE [m/s]" for g in groups] + ["FNN train [s]"]
    lines = [
        "## Ablations (FNN only; each variant with the same stopping rule and epoch cap)",
        "",
        "Each row adds one change to the one above it (indented rows: architectures on the residual variant). NRMS:",
        "per-episode mean ± std (episodes); RMSE pooled over the group. vy = 0 scores the RMSE in the last row.",
        "",
        "| " + " | ".join(head) + " |",
        "|---" * len(head) + "|",
    ]

    def cell(r, g, sig, key):
        d = r["scores"].get(g, {}).get(sig)
        return "-" if d is None else (_fmt(d[key]) if key == "nrms" else _num(d[key]))

    for r in rows:
        cells = [cell(r, g, sig, "nrms") for sig in ("vx", "vy") for g in groups]
        cells += [cell(r, g, "vy", "rmse") for g in groups]
        lines.append(f"| {r['variant']} | " + " | ".join(cells) + f" | {r['fnn_wall_s']:.0f} |")
    if rows:
        naive = {"scores": rows[0]["naive"]}
        cells = ["-"] * (2 * len(groups)) + [cell(naive, g, "vy", "rmse") for g in groups]
        lines.append("| vy = 0 (NAIVE) | " + " | ".join(cells) + " | - |")
    return "\n".join(lines) + "\n"
