"""Uncertainty of the velocity estimates: an ensemble of estimators and its calibrated standard deviation.

Why an ensemble: the error that matters on an unseen car is epistemic (what vy a car shows depends on its tire
stiffness, which no input carries, so a model trained on other cars can only be as sure as those cars agree).
Members trained on different subsets of the training cars (bagging by vehicle, ``train.ensemble``) disagree
where the cars they saw disagree; the spread of their estimates measures that (Lakshminarayanan et al., "Simple
and scalable predictive uncertainty estimation using deep ensembles", NeurIPS 2017). The members' spread alone
misses the error every member shares (sensor noise, what no car in the training set shows), so the standard
deviation reported is calibrated on cars that no member saw:

    sigma^2 = a^2 + (c * spread)^2

with ``a`` [m/s] and ``c`` [-] per output fitted by Gaussian likelihood (``train.ensemble.calibrate``). The
estimate is the members' mean (the vy members are fed the mean vx estimate, as the vy network is fed vx_hat in
Section 2.3). numpy only, as the rest of ``vvenv.estimation``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from vvenv import __version__
from vvenv.estimation.fnn import ENSEMBLE_FORMAT, ArtifactError, EstimatorArtifact, read_header, read_npz, write_npz

ENSEMBLE_VERSION = 1
MEMBER_PREFIX = "member{}."  # the arrays of member i are its estimator file's arrays under this prefix


@dataclass(frozen=True)
class Calibration:
    """sigma = sqrt(a^2 + (c * spread)^2) for one output: ``a`` [m/s] the error floor every member shares,
    ``c`` [-] how much of the members' spread is error."""

    a: float
    c: float

    def __post_init__(self):
        if not (np.isfinite(self.a) and np.isfinite(self.c) and self.a >= 0 and self.c >= 0):
            raise ArtifactError(f"calibration a = {self.a}, c = {self.c}: both must be finite and >= 0")

    def sigma(self, spread):
        """Standard deviation [m/s] of the estimate for the members' ``spread`` [m/s] (array or float)."""
        return np.sqrt(self.a * self.a + (self.c * np.asarray(spread)) ** 2)


@dataclass(frozen=True)
class EnsembleArtifact:
    """Estimators of one feature spec and their calibration: the mean of the members is the estimate,
    ``Calibration.sigma`` of their spread its standard deviation.

    Attributes:
        members: the member estimators (same ``spec``, each its own scaling maxima and weights).
        calibration: ``{"vx": Calibration, "vy": Calibration}``.
        info: how it was made (members' training cars, the calibration cars, seeds).
    """

    members: tuple[EstimatorArtifact, ...]
    calibration: dict
    info: dict

    def __post_init__(self):
        if len(self.members) < 2:
            raise ArtifactError(f"an ensemble needs at least 2 members, got {len(self.members)}")
        for i, m in enumerate(self.members[1:], 1):
            if m.spec != self.members[0].spec:
                raise ArtifactError(f"ensemble member {i} has another feature spec than member 0")
        if set(self.calibration) != {"vx", "vy"}:
            raise ArtifactError(f"calibration must give vx and vy, got {sorted(self.calibration)}")
        object.__setattr__(self, "_stacked", {n: _Stacked(self.members, n) for n in ("vx", "vy")})

    @property
    def spec(self) -> dict:
        """The members' feature spec (the same for all)."""
        return self.members[0].spec

    @property
    def feature_spec(self):
        """The members' typed ``FeatureSpec``."""
        return self.members[0].feature_spec

    def members_vx(self, features: np.ndarray) -> np.ndarray:
        """Every member's vx [m/s] from unscaled Eq. (3) features: shape (members, *features.shape[:-1])."""
        if np.ndim(features) == 1:  # one sample (the online step): all members in one stacked product
            return self._stacked["vx"](features)
        return np.stack([m.estimate_vx(features) for m in self.members])

    def members_vy(self, features: np.ndarray) -> np.ndarray:
        """Every member's vy [m/s] from unscaled Eq. (4) features (built on the mean vx estimate)."""
        if np.ndim(features) == 1:
            return self._stacked["vy"](features)
        return np.stack([m.estimate_vy(features) for m in self.members])

    def sigma(self, name: str, members: np.ndarray) -> np.ndarray:
        """Calibrated standard deviation [m/s] of output ``name`` ("vx" or "vy") from its members' estimates."""
        return self.calibration[name].sigma(members.std(axis=0))

    def save(self, path) -> None:
        """Write the ensemble (one ``.npz``: each member's arrays under its prefix, plus a JSON header)."""
        header = {
            "format": ENSEMBLE_FORMAT,
            "version": ENSEMBLE_VERSION,
            "package_version": __version__,
            "members": len(self.members),
            "calibration": {k: {"a": v.a, "c": v.c} for k, v in sorted(self.calibration.items())},
            "info": self.info,
        }
        arrays = {"header": np.frombuffer(json.dumps(header, sort_keys=True).encode(), dtype=np.uint8)}
        for i, m in enumerate(self.members):  # flat, not nested .npz files: a cut file then fails to open
            arrays |= {f"{MEMBER_PREFIX.format(i)}{k}": v for k, v in m.to_arrays().items()}
        write_npz(path, arrays)

    @classmethod
    def load(cls, path) -> EnsembleArtifact:
        """Read an ensemble (numpy only); ``ArtifactError`` if it is corrupt, foreign or incompatible."""
        return cls.from_arrays(read_npz(path), path)

    @classmethod
    def from_arrays(cls, arrays: dict, path="<arrays>") -> EnsembleArtifact:
        """An ensemble from the arrays of its ``.npz`` file (``path`` names it in errors)."""
        header = read_header(arrays, path)
        if header.get("format") != ENSEMBLE_FORMAT:
            raise ArtifactError(f"{path}: format {header.get('format')!r} is not {ENSEMBLE_FORMAT!r}")
        if header.get("version") != ENSEMBLE_VERSION:
            raise ArtifactError(
                f"{path}: ensemble version {header.get('version')} is not supported (this vvenv reads "
                f"{ENSEMBLE_VERSION})"
            )
        try:
            members = []
            for i in range(int(header["members"])):
                prefix = MEMBER_PREFIX.format(i)
                own = {k.removeprefix(prefix): v for k, v in arrays.items() if k.startswith(prefix)}
                members.append(EstimatorArtifact.from_arrays(own, f"{path} (member {i})"))
            members = tuple(members)
            calibration = {k: Calibration(float(v["a"]), float(v["c"])) for k, v in header["calibration"].items()}
            return cls(members, calibration, header["info"])
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            if isinstance(err, ArtifactError):
                raise
            raise ArtifactError(f"{path}: incomplete or malformed ensemble file ({type(err).__name__}: {err})") from err


class _Stacked:
    """One output's networks of all members as stacked weights (members, inputs, outputs), so that one sample
    runs through every member (and its mirror image) in one matrix product per layer: the same arithmetic as
    each member's ``NumpyFNN`` (equal to ~1e-15 m/s), 5x fewer numpy calls. Members of different shapes are
    run one by one."""

    def __init__(self, members, name: str):
        self.name = name
        self.members = members
        nets = [getattr(m, name) for m in members]
        shapes = {tuple(w.shape for w in n.weights) for n in nets}
        mirrors = {None if n.mirror is None else (n.mirror[0].tobytes(), n.mirror[1].tobytes(), n.parity) for n in nets}
        self.stackable = len(shapes) == 1 and len(mirrors) == 1 and len({n.slope for n in nets}) == 1
        if not self.stackable:
            return
        self.weights = [np.stack([w.T for w in layer]) for layer in zip(*(n.weights for n in nets), strict=True)]
        self.biases = [np.stack(layer)[:, None, :] for layer in zip(*(n.biases for n in nets), strict=True)]
        self.slope, self.mirror = nets[0].slope, nets[0].mirror
        self.maxima = np.stack([m.heads[name].maxima for m in members])
        self.head = members[0].heads[name]  # the clip and the prior: one spec for all members (checked)

    def __call__(self, features: np.ndarray) -> np.ndarray:
        if not self.stackable:
            estimate = getattr(EstimatorArtifact, f"estimate_{self.name}")
            return np.array([estimate(m, features) for m in self.members])
        x = np.clip(features / self.maxima, -self.head.clip, self.head.clip)  # Eq. (7) per member: (members, inputs)
        h = x[:, None, :] if self.mirror is None else np.stack([x, self.mirror[1] * x[:, self.mirror[0]]], axis=1)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w
            h += b
            if i < last:
                np.maximum(h, self.slope * h, out=h)  # Leaky ReLU (Eq. 5)
        out = h[:, :, 0]
        y = out[:, 0] if self.mirror is None else 0.5 * (out[:, 0] + self.mirror[2] * out[:, 1])
        return y + self.head.prior_of(features) if self.head.prior else y
