"""The torch side of the estimators, and the one module of ``train`` that imports torch: the paper's FNN (Eqs. (5)
and (6)), the RNN, GRU and 1-D CNN baselines, the one training loop of every network (``fit_network``), the
baselines' files and predictions, and the conversion of a trained FNN to the numpy network of
``vvenv.estimation.fnn``. Without torch (``pip install vvenv``: the runtime) importing it raises
``TrainingExtraError``, which names the extra to install."""

from __future__ import annotations

import math
import time

import numpy as np
from tqdm import tqdm

from train.features import DatasetError
from vvenv.errors import VvenvError
from vvenv.estimation.fnn import NumpyFNN
from vvenv.files import atomic_open

VALIDATION_SAMPLES = 20_000  # samples of the validation tests scored after every epoch (the same for every model)


class TrainingExtraError(VvenvError, ImportError):
    """Training needs a package the runtime install leaves out (torch); the message names the extra."""


try:
    import torch
    import torch.nn as nn
except ModuleNotFoundError as err:
    if err.name != "torch":
        raise
    raise TrainingExtraError(
        "training and evaluating the estimators needs torch, which `pip install vvenv` (the runtime: envs, "
        "recorders, estimator, export) leaves out: pip install 'vvenv[train]'"
    ) from err


def make_fnn(n_inputs: int, layers: int = 10, width: int = 10, slope: float = 0.01, dropout: float = 0.0):
    """The paper's FNN: ``layers`` hidden layers of ``width`` neurons with Leaky ReLU of negative ``slope``
    (Eq. 5), a linear output (Eq. 6 without the output activation, for regression)."""
    modules, size = [], n_inputs
    for _ in range(layers):
        modules += [nn.Linear(size, width), nn.LeakyReLU(slope)]
        if dropout > 0:
            modules.append(nn.Dropout(dropout))
        size = width
    modules.append(nn.Linear(size, 1))
    # He initialisation for Leaky ReLU: PyTorch's default shrinks the signal layer by layer, and a
    # 10-deep, 10-wide stack then barely trains.
    for m in modules:
        if isinstance(m, nn.Linear):
            nn.init.kaiming_normal_(m.weight, a=slope, nonlinearity="leaky_relu")
            nn.init.zeros_(m.bias)
    return nn.Sequential(*modules)


def make_sequence_model(kind: str, n_inputs: int, window: int, width: int = 10, layers: int = 10):
    """Baselines on windows (batch, window, features) of the same features: an Elman RNN or a GRU of
    ``layers`` x ``width`` (the paper's RNN mirrors its FNN), or a 1-D CNN (two convolutions of 16
    channels, kernel 5, then a linear layer)."""

    class Recurrent(nn.Module):
        def __init__(self, cell):
            super().__init__()
            self.rnn = cell(n_inputs, width, num_layers=layers, batch_first=True)
            self.head = nn.Linear(width, 1)

        def forward(self, x):
            out, _ = self.rnn(x)
            return self.head(out[:, -1])

    class Convolutional(nn.Module):
        def __init__(self):
            super().__init__()
            self.net = nn.Sequential(
                nn.Conv1d(n_inputs, 16, 5, padding=2),
                nn.LeakyReLU(0.01),
                nn.Conv1d(16, 16, 5, padding=2),
                nn.LeakyReLU(0.01),
            )
            self.head = nn.Linear(16 * window, 1)

        def forward(self, x):
            return self.head(torch.flatten(self.net(x.transpose(1, 2)), 1))

    if kind == "rnn":
        return Recurrent(nn.RNN)
    if kind == "gru":
        return Recurrent(nn.GRU)
    if kind == "cnn":
        return Convolutional()
    raise ValueError(f"unknown sequence model {kind!r}; valid: rnn, gru, cnn")


def parameter_count(model) -> int:
    return int(sum(p.numel() for p in model.parameters()))


def numpy_fnn(model, slope: float, mirror: tuple | None = None) -> NumpyFNN:
    """The numpy network of a trained torch FNN (``make_fnn``), in float64, symmetrised as it was trained
    (``mirror`` = (perm, sign, parity), see ``symmetrised``)."""
    linears = [m for m in model if isinstance(m, nn.Linear)]
    return NumpyFNN(
        tuple(m.weight.detach().double().numpy().copy() for m in linears),
        tuple(m.bias.detach().double().numpy().copy() for m in linears),
        slope,
        mirror,
    )


def torch_fnn(net: NumpyFNN):
    """The torch FNN (``make_fnn``, eval mode) carrying the weights of a numpy network: the inverse of
    ``numpy_fnn`` (the mirror is not applied: it is the network before its mirror symmetrisation)."""
    model = make_fnn(net.weights[0].shape[1], len(net.weights) - 1, net.weights[0].shape[0], net.slope)
    linears = [m for m in model if isinstance(m, nn.Linear)]
    with torch.no_grad():
        for m, w, b in zip(linears, net.weights, net.biases, strict=True):
            m.weight.copy_(torch.as_tensor(w))
            m.bias.copy_(torch.as_tensor(b))
    return model.eval()


def symmetrised(model, perm, sign, parity: float):
    """``model`` made even (parity +1) or odd (-1) under the features' mirror image x -> sign * x[perm]:
    y = (f(x) + parity f(M x)) / 2, trained as one network (what ``NumpyFNN`` with ``mirror`` computes)."""

    class Symmetrised(nn.Module):
        def __init__(self):
            super().__init__()
            self.net = model
            self.register_buffer("perm", torch.as_tensor(perm, dtype=torch.long))
            self.register_buffer("sign", torch.as_tensor(sign, dtype=torch.float32))

        def forward(self, x):
            return 0.5 * (self.net(x) + parity * self.net(x[:, self.perm] * self.sign))

    return Symmetrised()


class Windows:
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


def fit_network(model, x, y, x_val, y_val, args, seed: int, label: str, target_scale: float = 1.0) -> dict:
    """Train ``model`` by Adam on MSE with the one stopping rule of every estimator: epochs of
    ``args.samples_per_epoch`` samples, early stopping on the validation loss (``args.patience``), the best epoch
    kept. ``x``: an array (samples, features) or ``Windows``; targets [m/s] are divided by ``target_scale``;
    ``args``: a ``TrainArgs``. Returns the training log (losses [m^2/s^2], epochs, samples seen, wall time [s])."""
    # One thread: these networks are too small to gain from more, and the bits then do not depend on the machine.
    torch.set_num_threads(1)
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


def fit_fnn(x, y, x_val, y_val, args, seed: int, label: str, mirror: tuple | None = None) -> tuple[NumpyFNN, dict]:
    """The FNN of ``args`` (``TrainArgs``: layers, width, slope, dropout) trained by ``fit_network``, symmetrised
    under ``mirror`` = (perm, sign, parity) when given; returns its numpy network and the training log."""
    torch.manual_seed(seed)
    net = make_fnn(x.shape[1], args.layers, args.width, args.slope, args.dropout)
    model = net if mirror is None else symmetrised(net, *mirror)
    log = fit_network(model, x, y, x_val, y_val, args, seed, f"FNN {label}")
    return numpy_fnn(net, args.slope, mirror), log


def fit_sequence(kind: str, windows: Windows, y, val: Windows, y_val, args, seed: int, label: str):
    """The ``kind`` baseline (rnn, gru, cnn) trained by ``fit_network`` on ``windows``; returns it and its log."""
    torch.manual_seed(seed)
    model = make_sequence_model(kind, windows.data.shape[1], args.window, width=args.width, layers=args.layers)
    # Targets scaled to unit spread: the recurrent layers' tanh states then work in their range. The spread,
    # not the maximum: a few spin-outs (|vy| up to ~10 m/s) would squash every ordinary vy to ~0.01 and the
    # networks would learn vy = 0.
    model.output_scale = float(np.std(y)) or 1.0
    log = fit_network(model, windows, y, val, y_val, args, seed, f"{kind.upper()} {label}", model.output_scale)
    return model, log


def predict_sequence(model, features: np.ndarray, window: int) -> np.ndarray:
    """A sequence baseline's estimate [m/s] at every sample of one episode's scaled ``features``."""
    x = Windows([features], window)[np.arange(len(features))]
    with torch.no_grad():
        return model(torch.as_tensor(x))[:, 0].double().numpy() * model.output_scale


def save_baselines(path, baselines: dict) -> None:
    """Write the sequence baselines {kind: (vx model, vy model)} to ``path`` (``baselines.pt``)."""
    state = {
        kind: {"vx": mx.state_dict(), "vy": my.state_dict(), "scale": torch.tensor([mx.output_scale, my.output_scale])}
        for kind, (mx, my) in baselines.items()
    }
    with atomic_open(path, "wb") as f:  # complete or absent (vvenv.files)
        torch.save(state, f)


def load_baselines(path, n_vx: int, n_vy: int, window: int, width: int, layers: int) -> dict:
    """The sequence baselines of ``save_baselines`` ({} without the file), for ``n_vx`` / ``n_vy`` features."""
    if not path.exists():
        return {}
    models = {}
    for kind, parts in torch.load(path, weights_only=True).items():
        mx = make_sequence_model(kind, n_vx, window, width=width, layers=layers)
        my = make_sequence_model(kind, n_vy, window, width=width, layers=layers)
        mx.load_state_dict(parts["vx"])
        my.load_state_dict(parts["vy"])
        mx.output_scale, my.output_scale = (float(v) for v in parts["scale"])
        models[kind] = (mx.eval(), my.eval())
    return models


def sequence_latency_us(mx, my, fx: np.ndarray, fy: np.ndarray, window: int, repeats: int = 100) -> float:
    """Inference time [us] of one window through both networks of a sequence baseline (as online)."""
    xs = torch.as_tensor(fx[None, :window], dtype=torch.float32)
    ys = torch.as_tensor(fy[None, :window], dtype=torch.float32)
    with torch.no_grad():
        start = time.perf_counter()
        for _ in range(repeats):
            mx(xs)
            my(ys)
    return (time.perf_counter() - start) / repeats * 1e6
