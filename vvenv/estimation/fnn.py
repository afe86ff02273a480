"""The estimator artifact: both FNNs of the paper (Eqs. (5) and (6)) as numpy weight matrices, with the
feature spec and the Eq. (7) scaling maxima, in one ``.npz`` file read and run with numpy alone."""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field

import numpy as np

from vvenv import __version__
from vvenv.errors import InvalidParameterError, VvenvError
from vvenv.estimation.features import (
    FeatureSpec,
    vx_feature_names,
    vy_feature_names,
)
from vvenv.estimation.head import Head
from vvenv.files import write_atomic

ARTIFACT_FORMAT = "vvenv-estimator"
ARTIFACT_VERSION = 1
ENSEMBLE_FORMAT = "vvenv-ensemble"  # ``vvenv.estimation.ensemble``: the files are told apart by this header field


class ArtifactError(VvenvError, ValueError):
    """An estimator file is corrupt, of another format or of an incompatible version."""


def write_npz(path, arrays: dict[str, np.ndarray]) -> None:
    """Write an estimator file: ``arrays`` (its JSON header as ``"header"``) as one ``.npz``."""
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    write_atomic(path, buffer.getvalue())


ZIP_MAGIC = b"PK\x03\x04"  # an .npz is a zip archive
# Unpacked size limits of an estimator file, checked from the zip directory before any array is read: the shipped
# ensemble (5 members, the largest file) unpacks to under 1 MB, so 64 MiB per array and 256 MiB in all leave two
# orders of magnitude for larger networks while a 1 MB file that unpacks to 1 GiB is refused unread.
MAX_MEMBER_BYTES = 64 * 2**20
MAX_ARTIFACT_BYTES = 256 * 2**20
KNOWN_MAGIC = {
    b"\x89PNG": "a PNG image",
    b"%PDF": "a PDF",
    b"\x93NUMPY": "a single .npy array",
    b"\x1f\x8b": "gzip data",
}


def read_npz(path) -> dict[str, np.ndarray]:
    """Every array of an estimator file (numpy only); a missing file is ``FileNotFoundError``, one that cannot
    be read or is not an ``.npz`` an ``ArtifactError`` (naming what the file is when it is a known type)."""
    try:
        with open(path, "rb") as f:
            magic = f.read(8)
    except (FileNotFoundError, IsADirectoryError, PermissionError) as err:
        if isinstance(err, FileNotFoundError):
            raise
        raise ArtifactError(f"{path}: not a readable estimator file ({err.strerror or err})") from err
    if not magic.startswith(ZIP_MAGIC):
        what = next((name for m, name in KNOWN_MAGIC.items() if magic.startswith(m)), f"starts with {magic[:4]!r}")
        raise ArtifactError(
            f"{path}: not an estimator file (an estimator .npz is a zip archive; this file is {what}); give the "
            "estimator.npz / ensemble.npz that vvenv train / vvenv ensemble wrote"
        )
    try:
        with zipfile.ZipFile(path) as archive:
            sizes = {info.filename: info.file_size for info in archive.infolist()}
    except (zipfile.BadZipFile, OSError) as err:
        raise ArtifactError(f"{path}: not a readable estimator file ({type(err).__name__}: {err})") from err
    if sizes and (max(sizes.values()) > MAX_MEMBER_BYTES or sum(sizes.values()) > MAX_ARTIFACT_BYTES):
        name = max(sizes, key=sizes.get)
        raise ArtifactError(
            f"{path}: its member {name} unpacks to {sizes[name]} bytes ({sum(sizes.values())} in all): more than an "
            f"estimator holds (at most {MAX_MEMBER_BYTES} per array, {MAX_ARTIFACT_BYTES} in all); not read"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise
    except Exception as err:  # a folder, no permission, zipfile / numpy errors of a damaged file
        raise ArtifactError(f"{path}: not a readable estimator file ({type(err).__name__}: {err})") from err


def read_header(arrays: dict, path) -> dict:
    """The JSON header of an estimator file's arrays (``read_npz``); ``ArtifactError`` if missing or garbled."""
    try:
        header = json.loads(bytes(arrays["header"]).decode())
    except Exception as err:  # a missing or garbled header
        raise ArtifactError(f"{path}: not a readable estimator file ({type(err).__name__}: {err})") from err
    if not isinstance(header, dict):
        raise ArtifactError(f"{path}: the header is not a JSON object")
    return header


@dataclass(frozen=True)
class NumpyFNN:
    """An FNN as weight matrices for numpy inference: y = W_n f(... f(W_1 x + b_1) ...) + b_n; with ``mirror``
    symmetrised to (y(x) + parity y(M x)) / 2, M the mirror image of the features (``features.mirror_map``),
    so that the estimate of a turn and of its mirror image are exactly equal (parity +1) or opposite (-1)."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    slope: float
    mirror: tuple | None = None  # (perm, sign, parity): y = (f(x) + parity f(sign * x[perm])) / 2

    @property
    def parity(self) -> float:
        """+1: even in the mirror image (vx), -1: odd (vy), 0: not symmetrised."""
        return 0.0 if self.mirror is None else float(self.mirror[2])

    def __post_init__(self):
        if not 0.0 <= self.slope < 1.0:
            raise ArtifactError(f"Leaky ReLU slope must be in [0, 1), got {self.slope}")
        self._check_layers()
        if self.mirror is not None:
            self._check_mirror()
        # Transposed once, contiguous: x @ W^T is then a plain row-major product.
        object.__setattr__(self, "_transposed", tuple(np.ascontiguousarray(w.T) for w in self.weights))

    def _check_layers(self) -> None:
        """Shapes that chain (n_in -> ... -> 1), float and finite weights; ``ArtifactError`` naming the layer."""
        if not self.weights or len(self.weights) != len(self.biases):
            raise ArtifactError(f"{len(self.weights)} weight matrices for {len(self.biases)} bias vectors")
        width = None
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if not (isinstance(w, np.ndarray) and isinstance(b, np.ndarray)) or w.ndim != 2 or b.shape != w.shape[:1]:
                shapes = getattr(w, "shape", type(w).__name__), getattr(b, "shape", type(b).__name__)
                raise ArtifactError(f"layer {i}: weights {shapes[0]} and biases {shapes[1]} do not fit together")
            if width is not None and w.shape[1] != width:
                raise ArtifactError(f"layer {i} takes {w.shape[1]} inputs but layer {i - 1} gives {width}")
            if not (np.issubdtype(w.dtype, np.floating) and np.issubdtype(b.dtype, np.floating)):
                raise ArtifactError(f"layer {i}: weights of type {w.dtype} / {b.dtype}, not floating point")
            if not (np.isfinite(w).all() and np.isfinite(b).all()):
                raise ArtifactError(f"layer {i} has non-finite (NaN or infinite) weights or biases")
            width = w.shape[0]
        if width != 1:
            raise ArtifactError(f"the last layer gives {width} outputs; a velocity network gives 1")

    def _check_mirror(self) -> None:
        perm, sign, parity = self.mirror
        n = self.weights[0].shape[1]
        perm, sign = np.asarray(perm), np.asarray(sign)
        if perm.shape != (n,) or sign.shape != (n,) or not np.issubdtype(perm.dtype, np.integer):
            raise ArtifactError(f"the mirror map has {perm.shape} / {sign.shape} entries for {n} features")
        if sorted(perm.tolist()) != list(range(n)) or not np.isin(sign, (-1.0, 1.0)).all() or parity not in (-1, 1):
            raise ArtifactError("the mirror map is not a signed permutation of the features with parity +-1")

    CHUNK = 8192  # samples per block of a batch: the 10-wide intermediates then stay in cache (5x faster)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Outputs for inputs ``x`` (samples, features) or (features,), in float64."""
        x = np.asarray(x, dtype=np.float64)
        if self.mirror is not None:
            perm, sign, parity = self.mirror
            return 0.5 * (self._batched(x) + parity * self._batched(sign * x[..., perm]))
        return self._batched(x)

    def _batched(self, x: np.ndarray) -> np.ndarray:
        if x.ndim == 2 and len(x) > self.CHUNK:
            return np.concatenate([self._forward(x[s : s + self.CHUNK]) for s in range(0, len(x), self.CHUNK)])
        return self._forward(x)

    def _forward(self, h: np.ndarray) -> np.ndarray:
        last = len(self.weights) - 1
        slope = self.slope
        for i, (w, b) in enumerate(zip(self._transposed, self.biases, strict=True)):
            h = h @ w
            h += b
            if i < last:
                np.maximum(h, slope * h, out=h)  # Leaky ReLU for 0 <= slope < 1 (Eq. 5)
        return h[..., 0]

    @property
    def parameters(self) -> int:
        return int(sum(w.size + b.size for w, b in zip(self.weights, self.biases, strict=True)))


@dataclass(frozen=True)
class EstimatorArtifact:
    """Both FNNs with everything needed to use them on a new vehicle: feature spec, Eq. (7) scaling maxima,
    training vehicles, package version."""

    vx: NumpyFNN
    vy: NumpyFNN
    vx_maxima: np.ndarray
    vy_maxima: np.ndarray
    spec: dict
    info: dict

    def __post_init__(self):
        """One validation, run by every loader and constructor: a spec the features can be computed for, Eq. (7)
        maxima that are finite and positive, one per feature named by the spec, networks of that width."""
        try:
            spec = FeatureSpec.from_dict(self.spec)
        except (KeyError, TypeError, ValueError, InvalidParameterError) as err:
            raise ArtifactError(f"the feature spec is incomplete or invalid ({type(err).__name__}: {err})") from err
        if not isinstance(self.info, dict):
            raise ArtifactError(f"info must be a JSON object, got {type(self.info).__name__}")
        for name, net, maxima, names in (
            ("vx", self.vx, self.vx_maxima, vx_feature_names(spec)),
            ("vy", self.vy, self.vy_maxima, vy_feature_names(spec)),
        ):
            stored = self.spec.get(f"{name}_features")
            if stored is not None and list(stored) != names:
                raise ArtifactError(f"the {name} features {stored} are not the features of its spec {names}")
            maxima = np.asarray(maxima)
            if maxima.shape != (len(names),):
                raise ArtifactError(
                    f"{maxima.shape} Eq. (7) maxima of the {name} network for its {len(names)} features"
                )
            if not (np.isfinite(maxima).all() and (maxima > 0).all()):
                bad = names[int(np.flatnonzero(~(np.isfinite(maxima) & (maxima > 0)))[0])]
                raise ArtifactError(
                    f"the Eq. (7) maxima of the {name} network must be finite and > 0 ({bad}: "
                    f"{maxima[names.index(bad)]!r}); dividing by them gives NaN estimates"
                )
            if net.weights[0].shape[1] != len(names):
                raise ArtifactError(f"the {name} network takes {net.weights[0].shape[1]} inputs, its spec {len(names)}")
        clip = self.spec.get("clip")
        if clip is not None and not (isinstance(clip, int | float) and clip > 0):
            raise ArtifactError(f"clip must be a positive number or null, got {clip!r}")
        object.__setattr__(self, "feature_spec", spec)
        heads = {n: Head.of(n, spec, clip, getattr(self, f"{n}_maxima"), getattr(self, n)) for n in ("vx", "vy")}
        object.__setattr__(self, "heads", heads)

    feature_spec: FeatureSpec = field(init=False, repr=False, compare=False)  # the typed ``spec``
    heads: dict = field(init=False, repr=False, compare=False)  # {"vx": Head, "vy": Head}

    @property
    def clip(self) -> float:
        """Where the scaled features are clipped (``spec["clip"]``; None or absent: never, the paper's Eq. 7)."""
        return self.heads["vx"].clip

    def scale_vx(self, features: np.ndarray) -> np.ndarray:
        """Eq. (7) scaling of the vx inputs (and the clipping the model was trained with)."""
        return self.heads["vx"].scale(features)

    def scale_vy(self, features: np.ndarray) -> np.ndarray:
        """Eq. (7) scaling of the vy inputs (and the clipping the model was trained with)."""
        return self.heads["vy"].scale(features)

    def estimate_vx(self, features: np.ndarray) -> np.ndarray:
        """vx_hat [m/s] from unscaled Eq. (3) features (``Head``: the vx network on the scaled features, plus the
        wheel velocity when it was trained as a residual, ``FeatureSpec.residual``)."""
        return self.heads["vx"](features)

    def estimate_vy(self, features: np.ndarray) -> np.ndarray:
        """vy_hat [m/s] from unscaled Eq. (4) features (``Head``: plus the physics lateral velocity when the network
        was trained as its residual, ``FeatureSpec.physics``)."""
        return self.heads["vy"](features)

    # One estimator is an ensemble of one: the online estimator runs both kinds through members_vx / members_vy,
    # and a calibration of None means no sigma (the mean of one member is that member, bit for bit).
    calibration = None

    def members_vx(self, features: np.ndarray) -> np.ndarray:
        """(1, ...) vx_hat [m/s]: this estimator as the one member of an ensemble."""
        return np.asarray(self.estimate_vx(features))[None]

    def members_vy(self, features: np.ndarray) -> np.ndarray:
        """(1, ...) vy_hat [m/s]: this estimator as the one member of an ensemble."""
        return np.asarray(self.estimate_vy(features))[None]

    def save(self, path) -> None:
        """Write the artifact (one ``.npz``: arrays plus a JSON header)."""
        write_npz(path, self.to_arrays())

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The arrays of the ``.npz`` file, its JSON header as ``"header"`` (bytes as uint8)."""
        header = {
            "format": ARTIFACT_FORMAT,
            "version": ARTIFACT_VERSION,
            "package_version": __version__,
            "spec": self.spec,
            "info": self.info,
            "slope": {"vx": self.vx.slope, "vy": self.vy.slope},
            "layers": {"vx": len(self.vx.weights), "vy": len(self.vy.weights)},
            "parity": {"vx": self.vx.parity, "vy": self.vy.parity},
        }
        arrays = {"header": np.frombuffer(json.dumps(header, sort_keys=True).encode(), dtype=np.uint8)}
        for name, net in (("vx", self.vx), ("vy", self.vy)):
            for i, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
                arrays[f"{name}_w{i}"] = w
                arrays[f"{name}_b{i}"] = b
            if net.mirror is not None:
                arrays[f"{name}_mirror_perm"], arrays[f"{name}_mirror_sign"] = net.mirror[0], net.mirror[1]
        arrays["vx_maxima"], arrays["vy_maxima"] = self.vx_maxima, self.vy_maxima
        return arrays

    @classmethod
    def load(cls, path) -> EstimatorArtifact:
        """Read an artifact (numpy only); ``ArtifactError`` if it is corrupt, foreign or incompatible."""
        return cls.from_arrays(read_npz(path), path)

    @classmethod
    def from_arrays(cls, arrays: dict, path="<arrays>") -> EstimatorArtifact:
        """An artifact from the arrays of its ``.npz`` file (``to_arrays``; ``path`` names it in errors)."""
        header = read_header(arrays, path)
        if header.get("format") == ENSEMBLE_FORMAT:
            raise ArtifactError(
                f"{path} is an estimator ensemble (vvenv ensemble): load it with vvenv.estimation.load_estimator; "
                "the C / ONNX export and the compiled step take one estimator (an estimator.npz)"
            )
        if header.get("format") != ARTIFACT_FORMAT:
            raise ArtifactError(f"{path}: format {header.get('format')!r} is not {ARTIFACT_FORMAT!r}")
        if header.get("version") != ARTIFACT_VERSION:
            found = header.get("version")
            raise ArtifactError(
                f"{path}: artifact version {found} is not supported (this vvenv reads {ARTIFACT_VERSION})"
            )
        nets = {}
        try:
            for name in ("vx", "vy"):
                n = header["layers"][name]
                parity = float(header.get("parity", {}).get(name, 0.0))  # files before symmetry: 0
                mirror = None
                if parity:
                    mirror = (arrays[f"{name}_mirror_perm"], arrays[f"{name}_mirror_sign"], parity)
                nets[name] = NumpyFNN(
                    tuple(arrays[f"{name}_w{i}"] for i in range(n)),
                    tuple(arrays[f"{name}_b{i}"] for i in range(n)),
                    float(header["slope"][name]),
                    mirror,
                )
            return cls(nets["vx"], nets["vy"], arrays["vx_maxima"], arrays["vy_maxima"], header["spec"], header["info"])
        except ArtifactError as err:
            raise ArtifactError(f"{path}: {err}") from err
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise ArtifactError(
                f"{path}: incomplete or malformed estimator file ({type(err).__name__}: {err})"
            ) from err
