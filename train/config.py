"""The arguments of a training run (``TrainArgs``): one place for each default and its help, from which the
``vvenv train`` flags are made (``add_arguments``, ``from_namespace``). Imports neither torch nor the simulator,
so that ``vvenv --help`` stays fast and works where only the runtime is installed."""

from __future__ import annotations

import argparse
import typing
from dataclasses import MISSING, dataclass, field, fields, replace

from vvenv.errors import UnknownNameError
from vvenv.estimation.features import FeatureSpec

__all__ = ["FEATURE_FLAGS", "PAPER_FEATURES", "SHIPPED_FEATURES", "TrainArgs", "add_arguments", "from_namespace"]

BASELINES = ("rnn", "gru", "cnn")  # the sequence baselines (train.models) trained on the FNNs' features
ROBUST_PERCENTILE = 99.9  # robust scaling: the 99.9th percentile of |x| replaces the maximum of Eq. (7) ...
ROBUST_CLIP = 4.0  # ... and scaled features beyond 4 such percentiles (spikes) are clipped

# The shipped configuration's features: the paper's Eqs. (3), (4) plus the kinematic vy inputs and the residual vx.
SHIPPED_FEATURES = FeatureSpec(kinematic=True, residual=True)
# The paper's formulation (``--paper``), as changes to TrainArgs (feature fields included).
PAPER_FEATURES = {"kinematic": False, "residual": False, "robust_scaling": False}


def _arg(default, help: str, flag: str | None = None, **kw):
    """A TrainArgs field with its command-line help (``flag``: the option's name where it is not ``--<name>``;
    for a bool, the option that flips the default)."""
    make = {"default_factory": default} if callable(default) else {"default": default}
    return field(**make, metadata={"help": help, "flag": flag, **kw})


# The FeatureSpec fields that are training flags: (option, help). cutoff_hz and rate_hz are the recordings' own.
FEATURE_FLAGS = {
    "q": (None, "history offset q [samples] (paper: 2, 4, 6, 8)"),
    "history": (None, "further past samples of the vy inputs"),
    "normalized": ("--no-normalization", "ablation: no vehicle-parameter normalisation"),
    "filter_inputs": ("--raw", "ablation: no 10 Hz input filter"),
    "kinematic": ("--no-kinematic", "without the kinematic vy inputs l_r r, vx delta l_r/L"),
    "residual": ("--no-residual", "the vx FNN outputs vx, not a wheel-velocity correction"),
    "axle_stiffness": (None, "add the rear-axle vy input (needs C_r: rear_axle_stiffness)"),
    "physics": (
        None,
        "the hybrid: the vy network corrects the physics vy of the rear-axle stiffness identified online",
    ),
}


@dataclass
class TrainArgs:
    """Arguments of ``vvenv train`` (each field's ``metadata["help"]`` is its flag's help).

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
        features: how the inputs are made (``vvenv.estimation.features.FeatureSpec``: history offset q [samples],
            history, normalisation, the 10 Hz input filter, the kinematic and rear-axle vy inputs, the residual vx
            network, the physics hybrid whose vy network corrects the physics lateral velocity of the rear-axle
            stiffness identified online, warm over each car's training tests, never its truth). Default: the
            shipped configuration ``SHIPPED_FEATURES``.
        symmetric: both FNNs built mirror symmetric (vx even, vy odd under a left-right mirror image of the
            features; False: the paper's).
        robust_scaling: Eq. (7) with the ROBUST_PERCENTILE of |x| and clipping at ROBUST_CLIP (False: maxima).
        augment: extra copies of each training test with a constant IMU bias drawn per copy (a_x, a_y: 0.1
            m/s^2 std, r: 0.003 rad/s std, the constant-bias scale of the sensor model) and white noise.
        test_share: share of the test groups held out (per row); validation_share: share of the remaining
            groups used for early stopping. A group is the tests sharing (row, vehicle, speed, surface, grade).
        window: input window [samples] of the sequence baselines.
        baselines: which of the sequence baselines (rnn, gru, cnn) to train as well.
        progress: progress bars.
        exclude_vehicles: vehicle names whose recordings are left out.
    """

    data: list[str] = _arg(MISSING, "folders of recordings (vvenv record)")
    out: str = _arg(MISSING, "model folder to write")
    seed: int = _arg(0, "split, initialisation and batch seed")
    epochs: int = _arg(40, "most epochs of any network (early stopping ends sooner)")
    patience: int = _arg(6, "early stopping: epochs without a better validation loss")
    samples_per_epoch: int = _arg(100_000, "samples per epoch, every network alike")
    layers: int = _arg(10, "FNN hidden layers (paper: 10)")
    width: int = _arg(10, "FNN neurons per layer (paper: 10)")
    slope: float = _arg(0.01, "Leaky ReLU slope of the FNNs")
    l2: float = _arg(1e-5, "weight decay (L2 regularisation)")
    dropout: float = _arg(0.0, "FNN dropout probability")
    lr: float = _arg(3e-3, "Adam learning rate")
    batch: int = _arg(1024, "batch size")
    features: FeatureSpec = field(default_factory=lambda: SHIPPED_FEATURES)  # its flags: FEATURE_FLAGS
    symmetric: bool = _arg(
        True, "the paper's plain FNNs, not built mirror symmetric (vx even, vy odd)", flag="--asymmetric"
    )
    robust_scaling: bool = _arg(True, "Eq. (7) by the maxima (not the 99.9th percentile)", flag="--max-scaling")
    augment: int = _arg(0, "copies of each test with a drawn IMU bias and noise")
    test_share: float = _arg(0.1, "share of the test groups held out (per row)")
    validation_share: float = _arg(0.1, "share of the remaining test groups for early stopping")
    window: int = _arg(10, "input window [samples] of the sequence baselines")
    baselines: tuple[str, ...] = _arg(BASELINES, "sequence baselines to train too (rnn, gru, cnn)")
    progress: bool = _arg(True, "no progress bars", flag="--no-progress")
    exclude_vehicles: tuple[str, ...] = _arg(tuple, "leave out the recordings of these vehicles")

    def __post_init__(self):
        self.baselines, self.exclude_vehicles = tuple(self.baselines), tuple(self.exclude_vehicles)
        for name in self.baselines:
            if name not in BASELINES:
                raise UnknownNameError("baseline", name, list(BASELINES))

    def replace(self, **changes) -> TrainArgs:
        """A copy with ``changes``, which may name ``FeatureSpec`` fields too (``kinematic=False``)."""
        spec_fields = {f.name for f in fields(FeatureSpec)}
        spec = {k: changes.pop(k) for k in list(changes) if k in spec_fields}
        if spec:
            changes["features"] = replace(changes.get("features", self.features), **spec)
        return replace(self, **changes)

    def to_dict(self) -> dict:
        """The arguments as ``training.json`` stores them: flat, the feature flags in place of ``features``, tuples
        as lists (``from_dict`` reads it back; model folders of earlier versions hold the same keys)."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "features":
                out |= {k: getattr(value, k) for k in FEATURE_FLAGS}
            else:
                out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, stored: dict) -> TrainArgs:
        """The arguments of a ``training.json`` (``to_dict``)."""
        stored = dict(stored)
        # "obs": the EKF observer of model folders before it left the tables (the textbook filter beat it)
        stored["baselines"] = [b for b in stored.get("baselines", BASELINES) if b != "obs"]
        spec = replace(SHIPPED_FEATURES, **{k: stored.pop(k) for k in FEATURE_FLAGS if k in stored})
        return cls(**stored, features=spec)


def _flag(name: str, flag: str | None) -> str:
    """The option of a field: ``flag`` where one is given, else ``--<name>`` with dashes."""
    return flag or "--" + name.replace("_", "-")


def _add(parser: argparse.ArgumentParser, name: str, kind, default, flag: str | None, help: str) -> None:
    option = _flag(name, flag)
    if kind is bool:  # the option flips the default
        parser.add_argument(option, dest=name, action="store_false" if default else "store_true", help=help)
    elif typing.get_origin(kind) in (list, tuple):
        required = default is MISSING
        parser.add_argument(
            option, dest=name, nargs="+" if required else "*", required=required,
            default=None if required else list(default), help=help,
        )  # fmt: skip
    else:
        required = default is MISSING
        parser.add_argument(
            option, dest=name, type=kind, required=required, default=None if required else default, help=help
        )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``vvenv train`` options: one per ``TrainArgs`` field (and per feature flag, ``FEATURE_FLAGS``), their
    defaults those of the dataclass, and ``--paper`` (the paper's configuration, ``PAPER_FEATURES``)."""
    hints = typing.get_type_hints(TrainArgs)
    spec_hints = typing.get_type_hints(FeatureSpec)
    for f in fields(TrainArgs):
        default = f.default_factory() if f.default_factory is not MISSING else f.default
        if f.name == "features":
            for name, (flag, help) in FEATURE_FLAGS.items():
                _add(parser, name, spec_hints[name], getattr(default, name), flag, help)
            continue
        _add(parser, f.name, hints[f.name], default, f.metadata["flag"], f.metadata["help"])
    flags = " ".join(_option(k) for k in PAPER_FEATURES)
    parser.add_argument("--paper", action="store_true", help=f"the paper's configuration: {flags}")


def _option(name: str) -> str:
    """The option that sets ``name`` to its value in ``PAPER_FEATURES``."""
    if name in FEATURE_FLAGS:
        return _flag(name, FEATURE_FLAGS[name][0])
    return _flag(name, next(f for f in fields(TrainArgs) if f.name == name).metadata["flag"])


def from_namespace(ns: argparse.Namespace) -> TrainArgs:
    """The ``TrainArgs`` of parsed ``vvenv train`` options (``add_arguments``)."""
    values = {f.name: getattr(ns, f.name) for f in fields(TrainArgs) if f.name != "features"}
    values |= {k: getattr(ns, k) for k in FEATURE_FLAGS}
    if ns.paper:
        values |= PAPER_FEATURES
    return TrainArgs(data=values.pop("data"), out=values.pop("out")).replace(**values)
