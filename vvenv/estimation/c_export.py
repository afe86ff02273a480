"""The estimator as C99 for one car: the fixed step of ``c/vvenv_estimator.c`` and the constants of one model.

The C is in two parts:

- ``vvenv/estimation/c/vvenv_estimator.c``: the whole online step of ``OnlineEstimator`` (plausibility gate,
  causal Butterworth filter, the ring of past filtered a_x, a_y, r, the feature pool of Eqs. (3), (4) and ours,
  the Eq. (7) scaling, the networks with their mirror symmetrisation and prior, the physics prior with the online
  stiffness identification), the same for every model: a real C file, compiled and linted on its own in the tests;
- ``c/vvenv_checks.c`` and ``c/vvenv_checks.h``: the plausibility gate and the channel guard of that step (and of
  the rear-axle filter's compiled step: ``vvenv.estimation.checks``), their limits the model header's ``CHECKS``;
- ``vvenv_model.h``, generated here (``model_header``): one model for one car as constants (the vehicle scales,
  filter coefficients, gate limits, weights, Eq. (7) maxima, the feature columns of each network as slots of the
  pool) and the switches of the spec (``VVENV_FILTER``, ``VVENV_CLIP``, ``VVENV_AXLE``, ``VX_PRIOR``, ...);
  and ``vvenv_estimator.h`` (the API and the state), ``c/vvenv_estimator.h`` filled by ``string.Template``.

``c_source`` returns what ``vvenv export`` writes: the header (with the checks' state type in it), and the fixed
step with ``vvenv_checks.c`` and the model header in the place of their ``#include`` lines, so that the exported
``vvenv_estimator.c`` is one file.

Feature columns: each feature's slot in the pool is :func:`feature_slots` (by its name in
``features.vx_feature_names`` / ``vy_feature_names``); ``VX_COLUMNS`` / ``VY_COLUMNS`` list the slots of a
network's inputs in the order of its names, the priors' columns come from ``Head.prior_columns``.
"""

from __future__ import annotations

import hashlib
import json
import math
from string import Template

import numpy as np

import vvenv
from vvenv.errors import InvalidParameterError, VvenvError
from vvenv.estimation import identify
from vvenv.estimation.c_files import c_file
from vvenv.estimation.checks import CHECKS_INCLUDE, limits_initializer
from vvenv.estimation.ensemble import EnsembleArtifact
from vvenv.estimation.features import (
    AXLE_STIFFNESS,
    FEATURES,
    INPUT_SIGNALS,
    FeatureScales,
    FeatureSpec,
    butterworth2,
    feature_columns,
    rear_axle_stiffness,
)
from vvenv.estimation.fnn import ArtifactError, EstimatorArtifact, NumpyFNN
from vvenv.estimation.gate import PlausibilityLimits
from vvenv.estimation.loading import load_estimator, resolve_estimator
from vvenv.estimation.vehicle import EstimatorVehicle
from vvenv.estimation.vehicle_file import VEHICLE_PARAMS
from vvenv.simulator.vehicles import WHEEL_SIDE

REALS = ("float", "double")
INPUT_UNITS = ("m/s^2", "m/s^2", "rad/s", "rad", "rad/s", "rad/s", "rad/s", "rad/s")
MODEL_INCLUDE = '#include "vvenv_model.h"\n'  # the line of the fixed step that the export fills
# The C step's feature pool, from the feature table (features.FEATURES, in its order): (slot, how many entries);
# F_RW, F_MISMATCH, F_DW hold the four wheels (fl, fr, rl, rr), F_HISTORY (0 here: 2 x history) the pairs
# (I_z r, m a_y) at k - j q for j = 2..history + 1, the last slot.
POOL = tuple(dict.fromkeys((f.slot, 4 if "{w}" in f.name else 0 if "{jq}" in f.name else 1) for f in FEATURES))


class ExportError(VvenvError, RuntimeError):
    """The estimator cannot be exported or compiled."""


def pool_offsets(spec: FeatureSpec) -> dict[str, int]:
    """Slot -> its first index in the pool (and ``F_COUNT``: the pool's size for this spec)."""
    offsets, at = {}, 0
    for slot, size in POOL:
        offsets[slot] = at
        at += size if slot != "F_HISTORY" else 2 * spec.history
    offsets["F_COUNT"] = at
    return offsets


def feature_slots(spec: FeatureSpec) -> dict[str, int]:
    """Every feature of the spec by name (``features.vx_feature_names`` / ``vy_feature_names``) -> its index in the
    C step's pool, from the feature table: the one table from which the C reads each network's columns."""
    offsets = pool_offsets(spec)
    slots = {}
    for feature in FEATURES:
        columns = feature_columns(feature, spec)
        if feature.slot == "F_HISTORY":  # interleaved pairs: I_z r at 2 i, m a_y at 2 i + 1
            first = offsets["F_HISTORY"] + (0 if feature.name.startswith("Iz_r") else 1)
            slots |= {name: first + 2 * i for i, name in enumerate(columns)}
        else:
            slots |= {name: offsets[feature.slot] + i for i, name in enumerate(columns)}
    return slots


def _artifact_and_name(
    artifact, model_name: str | None
) -> tuple[EstimatorArtifact | EnsembleArtifact, str, str | None]:  # noqa: E501
    """(artifact, its provenance: the file's name, sha256 and the vvenv version that wrote it where known)."""
    if isinstance(artifact, EstimatorArtifact | EnsembleArtifact):
        return artifact, model_name or f"an {type(artifact).__name__} object", None
    path = resolve_estimator(artifact)
    loaded = load_estimator(path)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    with np.load(path, allow_pickle=False) as z:
        written_by = json.loads(bytes(z["header"]).decode()).get("package_version", "?")
    return loaded, model_name or path.name, f"sha256 {digest}, written by vvenv {written_by}"


def _literal(x: float, real: str) -> str:
    """A C literal that reads back as exactly ``x`` rounded to ``real``."""
    x = float(x)
    if not math.isfinite(x):
        raise ArtifactError(f"cannot export the non-finite constant {x}")
    if real == "double":
        return repr(x)  # the shortest string that reads back as the same double
    text = f"{float(np.float32(x)):.9g}"  # 9 significant digits read back as the same float
    if not any(c in text for c in ".e"):
        text += ".0"
    return text + "f"


def _array(name: str, values, real: str, per_line: int = 8) -> str:
    values = np.asarray(values, dtype=np.float64).ravel()
    items = [_literal(v, real) for v in values]
    lines = [", ".join(items[i : i + per_line]) for i in range(0, len(items), per_line)]
    body = ",\n    ".join(lines)
    return f"static const vvenv_real {name}[{len(values)}] = {{\n    {body}\n}};\n"


def _ints(name: str, c_type: str, values) -> str:
    return f"static const {c_type} {name}[{len(values)}] = {{{', '.join(str(int(v)) for v in values)}}};"


def _vehicle_lines(car: EstimatorVehicle, spec: FeatureSpec) -> list[str]:
    units = dict(VEHICLE_PARAMS)
    values = {k: getattr(car, k) for k in units}
    if spec.axle_stiffness:
        values[AXLE_STIFFNESS] = rear_axle_stiffness(car)
        units[AXLE_STIFFNESS] = "N/rad"
    return [f"   {k:20} {values[k]:.10g} [{u}]" for k, u in units.items()]


def _shape(net: NumpyFNN) -> str:
    dims = [net.weights[0].shape[1]] + [w.shape[0] for w in net.weights]
    mirror = f", mirror symmetric (parity {net.parity:+g})" if net.mirror is not None else ""
    return f"{' x '.join(map(str, dims))}, Leaky ReLU {net.slope:g}{mirror}"


def _physics_constants(spec: FeatureSpec, car: EstimatorVehicle, literal) -> list[str]:
    """The constants of ``vvenv.estimation.identify`` for this car, read off its own objects (the same bits)."""
    if not spec.physics:
        return []
    L = literal
    m, iz, lf, lr = car.mass, car.yaw_inertia, car.lf, car.lr
    ident = identify.StiffnessIdentifier(car, spec.rate_hz)
    rls = ident.rls
    held = "" if ident.given is None else " (given)"
    return [
        "/* the physics prior and the online identification (vvenv.estimation.identify) for this car */",
        f"static const vvenv_real PHYS_M = {L(m)}, PHYS_IZ = {L(iz)}; /* [kg], [kg m^2] */",
        f"static const vvenv_real PHYS_LF = {L(lf)}, PHYS_LR = {L(lr)}, PHYS_L = {L(lf + lr)}; /* [m] */",
        f"static const vvenv_real PHYS_RATIO = {L(car.steering_ratio)};",
        f"static const vvenv_real PHYS_DECAY = {L(identify.PhysicsVy(car, spec.rate_hz).decay)};",
        f"static const vvenv_real ID_DECAY = {L(ident.decay)};",
        f"static const vvenv_real ID_THETA0[3] = {{{', '.join(L(t) for t in rls.theta0)}}};"
        f" /* 1/C_r, 1/C_f{held}, g k */",
        f"static const vvenv_real ID_P0[3] = {{{', '.join(L(x) for x in rls.p0)}}};",
        f"static const vvenv_real ID_LAMBDA = {L(rls.forgetting)}, ID_GROW = {L(rls.grow)}; /* 1 / sqrt(lambda) */",
        f"static const vvenv_real ID_MIN_SPEED = {L(identify.IDENTIFY_MIN_SPEED)}; /* [m/s] */",
        f"static const vvenv_real ID_MIN_EXCITATION = {L(identify.MIN_EXCITATION)}; /* [m/s] */",
        f"#define ID_DECIMATION {identify.DECIMATION}",
        f"#define ID_SETTLE {ident.settle_samples}UL /* samples held after a fault */",
        f"static const vvenv_real ID_NOISE0 = {L(rls.noise0)}; /* the regression's prior noise variance */",
    ]


def _network_lines(tag: str, head, slots: dict[str, int], L, real: str) -> list[str]:
    """A network's constants: its columns in the pool, Eq. (7) maxima, layers, mirror map, prior column."""
    net = head.net
    sizes = [net.weights[0].shape[1]] + [w.shape[0] for w in net.weights]
    layers = range(len(net.weights))
    lines = [
        f"/* {tag.lower()} network ({_shape(net)}): its inputs' slots in the pool, Eq. (7) maxima, layers */",
        _ints(f"{tag}_COLUMNS", "unsigned char", [slots[n] for n in head.features]),
        _array(f"{tag}_MAX", head.maxima, real),
    ]
    for i, (w, bias) in enumerate(zip(net.weights, net.biases, strict=True)):
        lines += [_array(f"{tag}_W{i}", w, real), _array(f"{tag}_B{i}", bias, real)]
    lines += [
        f"#define {tag}_LAYERS {len(net.weights)}",
        _ints(f"{tag}_SIZES", "int", sizes),
        f"static const vvenv_real *const {tag}_WEIGHTS[{len(net.weights)}] = "
        f"{{{', '.join(f'{tag}_W{i}' for i in layers)}}};",
        f"static const vvenv_real *const {tag}_BIASES[{len(net.weights)}] = "
        f"{{{', '.join(f'{tag}_B{i}' for i in layers)}}};",
        f"static const vvenv_real {tag}_SLOPE = {L(net.slope)};",
    ]
    if net.mirror is None:
        lines += [
            f"#define {tag}_PERM 0 /* not mirror symmetric */",
            f"#define {tag}_SIGN 0",
            f"#define {tag}_PARITY 0",
        ]
    else:
        perm, sign, parity = net.mirror
        lines += [
            _ints(f"{tag}_PERM_TABLE", "unsigned char", perm),
            _array(f"{tag}_SIGN_TABLE", sign, real, per_line=16),
            f"#define {tag}_PERM {tag}_PERM_TABLE",
            f"#define {tag}_SIGN {tag}_SIGN_TABLE",
            f"#define {tag}_PARITY {int(parity)}",
        ]
    prior = head.prior_columns[0] if head.prior else -1
    lines += [f"#define {tag}_PRIOR {prior} /* the first column of its prior ({head.prior or 'none'}); -1: none */", ""]
    return lines


def model_header(artifact: EstimatorArtifact, vehicle, real: str) -> str:
    """``vvenv_model.h``: the constants of one model for one car that the fixed step reads (see the module)."""
    spec = artifact.feature_spec
    car = EstimatorVehicle.load(vehicle)
    s = FeatureScales.of(car, spec.normalized, spec.axle_stiffness)
    b, a = butterworth2(spec.cutoff_hz, spec.rate_hz)
    L = lambda x: _literal(x, real)  # noqa: E731
    heads = _members(artifact)[0].heads
    width = max(max(w.shape[0] for w in m.heads[n].net.weights) for m in _members(artifact) for n in ("vx", "vy"))
    clip = heads["vx"].clip
    offsets = pool_offsets(spec)
    lines = [
        f"/* vvenv_model.h: one model for one car, vvenv_real = {real} (vvenv.estimation.c_export). Generated. */",
        f"#define NX {len(heads['vx'].features)} /* Eq. (3) features */",
        f"#define NY {len(heads['vy'].features)} /* Eq. (4) features, the history and ours */",
        f"#define MAXW {width} /* widest layer */",
        f"#define VVENV_Q {spec.q} /* history offset [samples] */",
        f"#define VVENV_HISTORY {spec.history} /* past (I_z r, m a_y) pairs */",
        f"#define VVENV_FILTER {int(spec.filter_inputs)} /* the causal Butterworth on the inputs */",
        f"#define VVENV_AXLE {int(spec.axle_stiffness)} /* the rear axle's quasi-static vy */",
        f"#define VVENV_CLIP {int(not math.isinf(clip))} /* the scaled features clipped to +-CLIP */",
        *(f"#define {slot} {offsets[slot]}" for slot, _ in POOL),
        f"#define F_COUNT {offsets['F_COUNT']}",
        "",
    ]
    if not math.isinf(clip):
        lines.append(f"static const vvenv_real CLIP = {L(clip)};")
    if spec.filter_inputs:
        lines += [
            f"/* Butterworth low pass, 2nd order, {spec.cutoff_hz:g} Hz at {spec.rate_hz:g} Hz (bilinear transform,"
            " pre-warped) */",
            f"static const vvenv_real B0 = {L(b[0])}, B1 = {L(b[1])}, B2 = {L(b[2])};",
            f"static const vvenv_real A1 = {L(a[1])}, A2 = {L(a[2])};",
        ]
    lines += [
        f"static const vvenv_real DT = {L(1.0 / spec.rate_hz)}; /* sample period [s] */",
        "/* vehicle scales (FeatureScales"
        + ("" if spec.normalized else ", not normalized: the ablation's 1s")
        + ") */",
        f"static const vvenv_real MASS = {L(s.mass)};       /* [kg] */",
        f"static const vvenv_real INERTIA = {L(s.inertia)}; /* [kg m^2] */",
        f"static const vvenv_real RATIO = {L(s.ratio)};     /* steering ratio [-] */",
        f"static const vvenv_real RADIUS = {L(s.radius)};   /* R_eff [m] */",
        f"static const vvenv_real HALF_TRACK = {L(s.half_track)}; /* mean track / 2 [m] */",
        f"static const vvenv_real LR = {L(s.lr)};          /* CG to rear axle [m] */",
        f"static const vvenv_real WHEELBASE = {L(s.wheelbase)}; /* [m] */",
        _array("WHEEL_SIDE", WHEEL_SIDE, real) + "/* +1 left, -1 right (fl, fr, rl, rr) */",
    ]
    if spec.axle_stiffness:
        lines.append(f"static const vvenv_real LF = {L(s.wheelbase - s.lr)};          /* CG to front axle [m] */")
        lines.append(f"static const vvenv_real AXLE_DEN = {L(s.wheelbase * s.c_rear)}; /* L C_r [m N/rad] */")
    lines += _physics_constants(spec, car, L)
    lines += [
        "/* the plausibility gate and IdentificationGuard (the channels against each other) for this car: the",
        "   vvenv_limits of vvenv_checks.c (vvenv.estimation.checks.check_limits) */",
        *limits_initializer("CHECKS", car.tire_radius, spec.rate_hz, L),
    ]
    slots = feature_slots(spec)
    members = _members(artifact)
    for name in ("vx", "vy"):  # member 0's tag is VX / VY, the others' VX1, VX2, ...
        tags = [name.upper() + (str(i) if i else "") for i in range(len(members))]
        for tag, member in zip(tags, members, strict=True):
            lines += _network_lines(tag, member.heads[name], slots, L, real)
        inputs = "NX" if name == "vx" else "NY"
        lines.append(f"#define {name.upper()}_NET_LIST {', '.join(f'NET({t}, {inputs})' for t in tags)}")
    return "\n".join(lines)


def _calibration_lines(artifact) -> list[str]:
    """An ensemble's calibrated sigma, for the header's comment (vvenv_extra gives the members' variance)."""
    if artifact.calibration is None:
        return []
    parts = [f"{n}_std = sqrt({c.a:.9g}^2 + {c.c:.9g}^2 var_{n})" for n, c in sorted(artifact.calibration.items())]
    return [f"   Calibrated std [m/s] from vvenv_extra's members' variances: {'; '.join(parts)}."]


def _members(artifact) -> tuple[EstimatorArtifact, ...]:
    """An ensemble's members; one estimator is an ensemble of one."""
    return tuple(artifact.members) if isinstance(artifact, EnsembleArtifact) else (artifact,)


def c_source(artifact, vehicle, real: str = "float", model_name: str | None = None) -> tuple[str, str]:
    """A C99 header and source of the whole online step for one car.

    Args:
        artifact: an ``EstimatorArtifact``, ``"fnn"`` or the path of an estimator ``.npz``.
        vehicle: an ``EstimatorVehicle`` or what ``EstimatorVehicle.load`` takes (its ``rear_axle_stiffness``
            [N/rad] given for a model with ``axle_stiffness``), baked in as constants.
        real: ``"float"`` (the ECU export) or ``"double"`` (what ``CompiledEstimator`` runs).
        model_name: the model file named in the header's provenance (default: the file's name).

    Returns:
        ``(header, source)``: the text of ``vvenv_estimator.h`` and of ``vvenv_estimator.c`` (the fixed step of
        ``c/vvenv_estimator.c`` with :func:`model_header` in the place of its ``#include "vvenv_model.h"``). API:
        ``vvenv_reset``, ``vvenv_step``, ``vvenv_run``, ``vvenv_masked``, ``vvenv_state_size`` on a caller-owned
        ``vvenv_state``; ``vvenv_real`` is ``real``.
    """
    if real not in REALS:
        raise InvalidParameterError(f"real must be one of {', '.join(REALS)}, got {real!r}")
    artifact, name, provenance = _artifact_and_name(artifact, model_name)
    header = api_header(artifact, vehicle, real, name, provenance)
    step = c_file("vvenv_estimator.c")
    for line in (MODEL_INCLUDE, CHECKS_INCLUDE):
        if line not in step:
            raise ExportError(f"the fixed step lacks its line {line.strip()}")  # a damaged installation
    step = step.replace(CHECKS_INCLUDE, c_file("vvenv_checks.c") + "\n", 1)
    return header, step.replace(MODEL_INCLUDE, model_header(artifact, vehicle, real) + "\n", 1)


def api_header(artifact: EstimatorArtifact, vehicle, real: str, name: str, provenance: str | None) -> str:
    """``vvenv_estimator.h``: ``c/vvenv_estimator.h`` filled with this model's state size, rate and provenance."""
    spec = artifact.feature_spec
    car = EstimatorVehicle.load(vehicle)
    vehicle_lines = _vehicle_lines(car, spec)
    gate_range, gate_step = PlausibilityLimits().per_channel(car.tire_radius, spec.rate_hz)
    gate_lines = [
        f"   in[{i}] |x| <= {lim:.6g}, |x - last| <= {st:.6g}"
        for i, (lim, st) in enumerate(zip(gate_range, gate_step, strict=True))
    ]
    car_name = f" ({car.name})" if car.name else ""
    spec_text = json.dumps({k: v for k, v in artifact.spec.items() if not k.endswith("_features")}, sort_keys=True)
    members = _members(artifact)
    trained_on = ", ".join(members[0].info.get("training_vehicles", [])) or "(not recorded)"
    inputs = "\n".join(
        f"   in[{i}] {n:22} [{u}]" for i, (n, u) in enumerate(zip(INPUT_SIGNALS, INPUT_UNITS, strict=True))
    )
    comment = "\n".join(
        [
            "/* vvenv velocity estimator: the online step of vvenv.estimation.OnlineEstimator in C99.",
            f"   Generated by vvenv {vvenv.__version__} (vvenv.estimation.c_export.c_source), vvenv_real = {real}.",
            "",
            f"   Model: {name}" + (f" ({provenance})" if provenance else ""),
            f"   Spec: {spec_text}",
            f"   Trained on: {trained_on}",
            f"   vx network: {_shape(members[0].vx)}; vy network: {_shape(members[0].vy)}"
            + (f"; {len(members)} members (the estimates are their mean)" if len(members) > 1 else ""),
            *_calibration_lines(artifact),
            "",
            f"   One model for ONE car{car_name}: its parameters are constants here;",
            "   another car needs another export (vvenv export --vehicle ...):",
            *vehicle_lines,
            "",
            f"   Call vvenv_step once per sample, at exactly {spec.rate_hz:g} Hz, in time order; vvenv_reset (or a",
            "   zeroed state) starts an episode. Inputs (body frame: x forward, y left, z up; positive turning left):",
            inputs,
            "   ax, ay: specific force (the accelerometer's); omega: wheel spin speeds.",
            "   Outputs: out[0] vx_hat, out[1] vy_hat [m/s], the velocity of the centre of gravity, body frame.",
            "",
            "   Plausibility gate (vvenv.estimation.gate): an input out of its physical range, or moving faster than",
            "   physics allows from its last plausible value, is held at that value (never integrated, never the",
            "   filter's anchor); vvenv_step then returns 2 and vvenv_masked counts it.",
            "   Limits (range, change per sample):",
            *gate_lines,
            "   vvenv_step returns 1 (state unchanged, out untouched) when an input is NaN or infinite.",
            "   No malloc, no libm, no global state; compile without -ffast-math (the NaN check needs IEEE).",
            "   Static RAM: sizeof(vvenv_state) per estimated vehicle. */",
        ]
    )
    return Template(c_file("vvenv_estimator.h")).substitute(
        comment=comment,
        checks=c_file("vvenv_checks.h"),
        real=real,
        rate_hz=repr(spec.rate_hz),
        depth=spec.depth,
        physics=int(spec.physics),
        members=len(members),
        trusted=identify.trusted_snapshots(spec.rate_hz),
    )
