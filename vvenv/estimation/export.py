"""The estimator out of Python: a dependency-free C99 online step (an ECU export, and the fused fast path of
``CompiledEstimator``) and an ONNX graph of the two networks.

- ``c_source(artifact, vehicle, real="float")`` generates a header and a source file of the *whole* online
  step of ``OnlineEstimator``: the causal Butterworth filter, the ring of past filtered a_x, a_y, r, the
  Eq. (3) and (4) features exactly as ``vvenv.estimation.features`` writes them (with whichever of
  ``kinematic``, ``residual``, ``clip``, the mirror symmetrisation and ``axle_stiffness`` the artifact uses),
  the Eq. (7) scaling and both networks, weights as ``static const`` arrays. One model for one car: the
  vehicle parameters are baked in as constants. No malloc, no libm, no globals that change: the whole state
  is one ``vvenv_state`` the caller owns (static RAM = ``sizeof(vvenv_state)``), so several cars or
  channels run side by side.
- ``onnx_model(artifact)`` is the two networks as one ONNX graph (features in, velocities out) for runtimes
  and toolchains that take ONNX; the filter and the feature equations stay with the caller there.
- ``CompiledEstimator(artifact, vehicle)`` compiles the double-precision C source with the system C compiler
  and runs it through ``ctypes``: ``step`` like ``OnlineEstimator`` (equal to it to ~1e-15 m/s), and
  ``run`` for a whole log in one call.

Why generated C through ``ctypes`` rather than numba, cython or a C extension: it adds no runtime dependency
(``ctypes`` is in the standard library; only a C compiler, and only for ``CompiledEstimator``), it needs no
build step at install time, and the code that runs fast in Python is the very code a vehicle team compiles
for its ECU (the same generator, ``real`` = ``double`` instead of ``float``), so the fast path is also the
test of the export. numba would be a large dependency (llvmlite) tied to numpy versions, and would test a
different implementation than the one deployed.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import math
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

import vvenv
from vvenv.errors import InvalidParameterError, VvenvError
from vvenv.estimation import EnsembleArtifact, identify, load_estimator, resolve_estimator
from vvenv.estimation.features import (
    AXLE_STIFFNESS,
    INPUT_SIGNALS,
    PHYSICS_FEATURE,
    VEHICLE_PARAMS,
    FeatureScales,
    FeatureSpec,
    butterworth2,
    check_vehicle,
    rear_axle_stiffness,
    vx_feature_names,
    vy_feature_names,
)
from vvenv.estimation.fnn import ArtifactError, EstimatorArtifact, NumpyFNN
from vvenv.estimation.gate import PlausibilityLimits
from vvenv.simulator.vehicles import WHEEL_SIDE, WHEELS

__all__ = [
    "CompilationError",
    "CompiledEstimator",
    "CompilerNotFoundError",
    "ExportError",
    "c_source",
    "onnx_model",
]

REALS = ("float", "double")
INPUT_UNITS = ("m/s^2", "m/s^2", "rad/s", "rad", "rad/s", "rad/s", "rad/s", "rad/s")
COMPILE_FLAGS = ("-std=c99", "-O2", "-shared", "-fPIC", "-ffp-contract=off")  # no FMA: the bits of numpy
COMPILERS = ("cc", "gcc", "clang")


class ExportError(VvenvError, RuntimeError):
    """The estimator cannot be exported or compiled."""


class CompilerNotFoundError(ExportError):
    """``CompiledEstimator`` found no C compiler."""


class CompilationError(ExportError):
    """The C compiler failed on the generated source."""


# ---------------------------------------------------------------------------------------------- helpers
def _artifact_and_name(artifact, model_name: str | None) -> tuple[EstimatorArtifact, str, str | None]:
    """(artifact, its provenance: the file's name, sha256 and the vvenv version that wrote it where known)."""
    if isinstance(artifact, EstimatorArtifact):
        return artifact, model_name or "an EstimatorArtifact object", None
    if isinstance(artifact, EnsembleArtifact):
        raise ArtifactError(
            "the C / ONNX export and the compiled step take one estimator, not an ensemble: export one member "
            "(EnsembleArtifact.members[i]) or the single shipped estimator ('default')"
        )
    path = resolve_estimator(artifact)
    loaded = EstimatorArtifact.load(path)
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


def _vehicle_lines(vehicle, spec: FeatureSpec) -> tuple[list[str], dict]:
    params = check_vehicle(vehicle)
    units = dict(VEHICLE_PARAMS)
    if spec.axle_stiffness:
        params = {**params, AXLE_STIFFNESS: rear_axle_stiffness(params)}
        units[AXLE_STIFFNESS] = "N/rad"
    lines = [f"   {k:20} {float(params[k]):.10g} [{u}]" for k, u in units.items()]
    return lines, params


# ---------------------------------------------------------------------------------------------- C
def c_source(artifact, vehicle, real: str = "float", model_name: str | None = None) -> tuple[str, str]:
    """A C99 header and source of the whole online step for one car.

    Args:
        artifact: an ``EstimatorArtifact``, ``"default"`` or the path of an estimator ``.npz``.
        vehicle: the car's parameters (``VehicleParams`` or a dict with ``features.VEHICLE_PARAMS``, and
            ``rear_axle_stiffness`` [N/rad] for a model with ``axle_stiffness``), baked in as constants.
        real: ``"float"`` (the ECU export) or ``"double"`` (what ``CompiledEstimator`` runs).
        model_name: the model file named in the header's provenance (default: the file's name).

    Returns:
        ``(header, source)``: the text of ``vvenv_estimator.h`` and of ``vvenv_estimator.c`` (which includes
        the header by that name). API: ``vvenv_reset``, ``vvenv_step``, ``vvenv_run``, ``vvenv_state_size``
        on a caller-owned ``vvenv_state``; ``vvenv_real`` is ``real``.
    """
    if real not in REALS:
        raise InvalidParameterError(f"real must be one of {', '.join(REALS)}, got {real!r}")
    artifact, name, provenance = _artifact_and_name(artifact, model_name)
    spec = FeatureSpec.from_dict(artifact.spec)
    vehicle_lines, params = _vehicle_lines(vehicle, spec)
    s = FeatureScales.of(params, spec.normalized, spec.axle_stiffness)
    b, a = butterworth2(spec.cutoff_hz, spec.rate_hz)
    L = lambda x: _literal(x, real)  # noqa: E731
    gate_range, gate_step = PlausibilityLimits().per_channel(params["tire_radius"], spec.rate_hz)
    gate_lines = [
        f"   in[{i}] |x| <= {lim:.6g}, |x - last| <= {st:.6g}"
        for i, (lim, st) in enumerate(zip(gate_range, gate_step, strict=True))
    ]
    vehicle_name = getattr(vehicle, "name", None) or (vehicle.get("name") if isinstance(vehicle, dict) else None)
    car = f" ({vehicle_name})" if vehicle_name else ""
    spec_text = json.dumps({k: v for k, v in artifact.spec.items() if not k.endswith("_features")}, sort_keys=True)
    trained_on = ", ".join(artifact.info.get("training_vehicles", [])) or "(not recorded)"
    inputs = "\n".join(
        f"   in[{i}] {n:22} [{u}]" for i, (n, u) in enumerate(zip(INPUT_SIGNALS, INPUT_UNITS, strict=True))
    )
    header_comment = "\n".join(
        [
            "/* vvenv velocity estimator: the online step of vvenv.estimation.OnlineEstimator in C99.",
            f"   Generated by vvenv {vvenv.__version__} (vvenv.estimation.export.c_source), vvenv_real = {real}.",
            "",
            f"   Model: {name}" + (f" ({provenance})" if provenance else ""),
            f"   Spec: {spec_text}",
            f"   Trained on: {trained_on}",
            f"   vx network: {_shape(artifact.vx)}; vy network: {_shape(artifact.vy)}",
            "",
            f"   One model for ONE car{car}: its parameters are constants here;",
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
    depth = spec.depth
    physics_state = _physics_state(spec)
    header = f"""{header_comment}
#ifndef VVENV_ESTIMATOR_H
#define VVENV_ESTIMATOR_H

#ifdef __cplusplus
extern "C" {{
#endif

typedef {real} vvenv_real;

#define VVENV_N_INPUTS 8
#define VVENV_N_OUTPUTS 2
#define VVENV_RATE_HZ {spec.rate_hz!r}
#define VVENV_DEPTH {depth} /* samples of the past the features reach back, plus the current one */

typedef struct {{
    vvenv_real x0[8];                /* the first sample: the filter runs on the deviation from it */
    vvenv_real z[2][8];              /* Butterworth state per input (direct form II transposed) */
    vvenv_real past[VVENV_DEPTH][3]; /* ring of filtered a_x, a_y, r */
    vvenv_real prev_w[4];            /* filtered wheel speeds of the previous sample */
    vvenv_real prev_r;               /* filtered yaw rate of the previous sample */
    unsigned int head;               /* where the current sample goes in past */
    unsigned int count;              /* samples seen, saturating at VVENV_DEPTH (0: a new episode) */
    vvenv_real gate_last[8];         /* plausibility gate: the last plausible value per input */
    vvenv_real gate_since[8];        /* ... samples masked since it */
    unsigned char gate_known[8];     /* ... whether there is one yet */
    unsigned long masked[8];         /* inputs masked per channel since vvenv_reset */
{physics_state}}} vvenv_state;

/* Forget the past: the next sample starts an episode. */
void vvenv_reset(vvenv_state *s);
/* One sample: in[8] as listed above, out[2] = (vx_hat, vy_hat) [m/s]. Returns 0; 2 when an input was implausible
   and masked (out is set; vvenv_masked counts per channel); 1 for a non-finite input (state unchanged, out
   untouched). */
int vvenv_step(vvenv_state *s, const vvenv_real in[8], vvenv_real out[2]);
/* n samples (in: n x 8 row-major, out: n x 2); returns how many were done (< n: sample that many is not finite);
   masked samples are done (and counted). */
long vvenv_run(vvenv_state *s, long n, const vvenv_real *in, vvenv_real *out);
/* Inputs of channel 0-7 the plausibility gate masked since vvenv_reset (0 for another channel). */
unsigned long vvenv_masked(const vvenv_state *s, int channel);
/* sizeof(vvenv_state), for callers that allocate it without this header (FFI). */
unsigned long vvenv_state_size(void);

#ifdef __cplusplus
}}
#endif

#endif /* VVENV_ESTIMATOR_H */
"""
    nx, ny = len(artifact.vx_maxima), len(artifact.vy_maxima)
    width = max(max(w.shape[0] for w in net.weights) for net in (artifact.vx, artifact.vy))
    parts = [
        f"/* vvenv velocity estimator, vvenv_real = {real}: see vvenv_estimator.h. Generated; do not edit. */",
        '#include "vvenv_estimator.h"',
        "",
        f"#define NX {nx} /* Eq. (3) features */",
        f"#define NY {ny} /* Eq. (4) features */",
        f"#define MAXW {width} /* widest layer */",
        "",
        *(
            [
                f"/* Butterworth low pass, 2nd order, {spec.cutoff_hz:g} Hz at {spec.rate_hz:g} Hz (bilinear transform,"
                " pre-warped) */",
                f"static const vvenv_real B0 = {L(b[0])}, B1 = {L(b[1])}, B2 = {L(b[2])};",
                f"static const vvenv_real A1 = {L(a[1])}, A2 = {L(a[2])};",
            ]
            if spec.filter_inputs
            else []
        ),
        f"static const vvenv_real DT = {L(1.0 / spec.rate_hz)}; /* sample period [s] */",
        "",
        "/* vehicle scales (FeatureScales"
        + ("" if spec.normalized else ", not normalized: the ablation's 1s")
        + ") */",
        f"static const vvenv_real MASS = {L(s.mass)};       /* [kg] */",
        f"static const vvenv_real INERTIA = {L(s.inertia)}; /* [kg m^2] */",
        f"static const vvenv_real RATIO = {L(s.ratio)};     /* steering ratio [-] */",
        f"static const vvenv_real RADIUS = {L(s.radius)};   /* R_eff [m] */",
        f"static const vvenv_real HALF_TRACK = {L(s.half_track)}; /* mean track / 2 [m] */",
    ]
    uses_lr = spec.kinematic or spec.axle_stiffness
    if uses_lr:
        parts.append(f"static const vvenv_real LR = {L(s.lr)};          /* CG to rear axle [m] */")
    if spec.kinematic:
        parts.append(f"static const vvenv_real WHEELBASE = {L(s.wheelbase)}; /* [m] */")
    if spec.axle_stiffness:
        lf = s.wheelbase - s.lr
        parts.append(f"static const vvenv_real LF = {L(lf)};          /* CG to front axle [m] */")
        parts.append(f"static const vvenv_real AXLE_DEN = {L(s.wheelbase * s.c_rear)}; /* L C_r [m N/rad] */")
    parts += _physics_constants(spec, params, L)
    parts.append("")
    parts.append("/* plausibility gate (vvenv.estimation.gate.PlausibilityLimits): largest |input|, change/sample */")
    parts.append(_array("GATE_RANGE", gate_range, real))
    parts.append(_array("GATE_STEP", gate_step, real))
    for tag, net, maxima in (("VX", artifact.vx, artifact.vx_maxima), ("VY", artifact.vy, artifact.vy_maxima)):
        parts.append(f"/* {tag.lower()} network: Eq. (7) maxima, layers (row-major out x in), mirror map */")
        parts.append(_array(f"{tag}_MAX", maxima, real))
        for i, (w, bias) in enumerate(zip(net.weights, net.biases, strict=True)):
            parts.append(_array(f"{tag}_W{i}", w, real))
            parts.append(_array(f"{tag}_B{i}", bias, real))
        parts.append(f"static const vvenv_real {tag}_SLOPE = {L(net.slope)};")
        if net.mirror is not None:
            perm, sign, _ = net.mirror
            parts.append(f"static const unsigned char {tag}_PERM[{len(perm)}] = {{{', '.join(map(str, perm))}}};")
            parts.append(_array(f"{tag}_SIGN", sign, real, per_line=16))
        parts.append("")
    clip = artifact.clip
    clip_code = (
        ""
        if math.isinf(clip)
        else f"        if (v > {L(clip)}) v = {L(clip)}; else if (v < {L(-clip)}) v = {L(-clip)};\n"
    )
    parts.append(
        f"""/* One layer: out = W in + b (W row-major n_out x n_in), Leaky ReLU when act. */
static void dense(const vvenv_real *w, const vvenv_real *b, const vvenv_real *in, vvenv_real *out, int n_out,
                  int n_in, vvenv_real slope, int act)
{{
    int o, j;
    for (o = 0; o < n_out; o++) {{
        const vvenv_real *row = w + o * n_in;
        vvenv_real acc = 0;
        for (j = 0; j < n_in; j++) acc += row[j] * in[j];
        acc += b[o];
        if (act && acc < 0) acc = slope * acc;
        out[o] = acc;
    }}
}}

/* Eq. (7) scaling (and the clip the model was trained with) of n features into xs. */
static void scale(const vvenv_real *x, const vvenv_real *maxima, int n, vvenv_real *xs)
{{
    int i;
    for (i = 0; i < n; i++) {{
        vvenv_real v = x[i] / maxima[i];
{clip_code}        xs[i] = v;
    }}
}}
"""
    )
    for tag, net in (("VX", artifact.vx), ("VY", artifact.vy)):
        n = "NX" if tag == "VX" else "NY"
        parts.append(_forward(tag, net))
        call = f"forward_{tag.lower()}("
        if net.mirror is None:
            body = f"    return {call}xs);"
        else:
            parity = net.parity
            op, kind = ("+", "even") if parity > 0 else ("-", "odd")
            body = (
                f"    for (i = 0; i < {n}; i++) xm[i] = {tag}_SIGN[i] * xs[{tag}_PERM[i]];\n"
                f"    /* mirror symmetric: (f(x) {op} f(mirror image of x)) / 2 ({kind}) */\n"
                f"    return {L(0.5)} * ({call}xs) {op} {call}xm));"
            )
        decl = f"    vvenv_real xm[{n}];\n    int i;\n" if net.mirror is not None else ""  # C89 compilers too
        parts.append(
            f"""/* The {tag.lower()} network on unscaled features. */
static vvenv_real net_{tag.lower()}(const vvenv_real x[{n}])
{{
    vvenv_real xs[{n}];
{decl}    scale(x, {tag}_MAX, {n}, xs);
{body}
}}
"""
        )
    filt = (
        """    if (s->count == 0) for (i = 0; i < 8; i++) s->x0[i] = g[i];
    for (i = 0; i < 8; i++) { /* causal Butterworth on the deviation from the first sample */
        vvenv_real v = g[i] - s->x0[i];
        vvenv_real o = B0 * v + s->z[0][i];
        s->z[0][i] = B1 * v - A1 * o + s->z[1][i];
        s->z[1][i] = B2 * v - A2 * o;
        f[i] = o + s->x0[i];
    }"""
        if spec.filter_inputs
        else "    for (i = 0; i < 8; i++) f[i] = g[i]; /* the model takes the raw signals */"
    )
    vx_head, vy_head = artifact.heads["vx"], artifact.heads["vy"]
    vx_writes = _feature_writes("x", vx_head.features, _c_expressions(spec))
    vy_writes = _feature_writes("y", vy_head.features, _c_expressions(spec))
    residual = ""
    if vx_head.prior == "wheel_velocity":  # plus mean(R_eff w_i), summed in order as numpy's mean of 4
        a, b, c, d = (f"x[{i}]" for i in vx_head.prior_columns)
        residual = f"    vx += ((({a} + {b}) + {c}) + {d}) / 4; /* residual: plus mean(R_eff w_i) */\n"
    vy_out = "net_vy(y);"
    if vy_head.prior == "physics":
        vy_out = f"net_vy(y) + y[{vy_head.prior_columns[0]}]; /* physics: the network learnt vy - vy_phys */"
    inputs_comment = "".join(
        f", {name}"
        for name, on in (("kinematic", spec.kinematic), ("axle", spec.axle_stiffness), ("physics", spec.physics))
        if on
    )
    parts.append(
        f"""/* Filtered (a_x, a_y, r) of sample k - d (the first sample's while there were not d yet). */
static const vvenv_real *delayed(const vvenv_state *s, unsigned int d)
{{
    return s->past[s->count < d ? 0 : (s->head + VVENV_DEPTH - d) % VVENV_DEPTH];
}}

{_physics_code(spec)}static int is_finite(vvenv_real v)
{{
    vvenv_real d = v - v; /* NaN for NaN and +-inf */
    return d == d;
}}

static vvenv_real absval(vvenv_real v)
{{
    return v < 0 ? -v : v;
}}

/* The plausibility gate: an input out of GATE_RANGE, or further than GATE_STEP per sample masked from its last
   plausible value, is held at that value (before there is one: the plausible wheels' mean for a wheel, else 0).
   Returns how many inputs were masked. */
static int gate(vvenv_state *s, const vvenv_real in[8], vvenv_real g[8])
{{
    int i, ok[8], n = 0, wheels = 0;
    vvenv_real sum = 0, mean = 0;
    for (i = 0; i < 8; i++)
        ok[i] = absval(in[i]) <= GATE_RANGE[i]
                && (!s->gate_known[i] || absval(in[i] - s->gate_last[i]) <= GATE_STEP[i] * (s->gate_since[i] + 1));
    for (i = 4; i < 8; i++)
        if (ok[i]) {{
            sum += in[i];
            wheels++;
        }}
    if (wheels) mean = sum / wheels;
    for (i = 0; i < 8; i++) {{
        if (ok[i]) {{
            g[i] = s->gate_last[i] = in[i];
            s->gate_known[i] = 1;
            s->gate_since[i] = 0;
        }} else {{
            g[i] = s->gate_known[i] ? s->gate_last[i] : (i >= 4 ? mean : 0);
            s->gate_since[i] += 1;
            s->masked[i]++;
            n++;
        }}
    }}
    return n;
}}

void vvenv_reset(vvenv_state *s)
{{
    unsigned char *p = (unsigned char *)s;
    unsigned long i;
    for (i = 0; i < sizeof *s; i++) p[i] = 0;
}}

unsigned long vvenv_state_size(void)
{{
    return (unsigned long)sizeof(vvenv_state);
}}

int vvenv_step(vvenv_state *s, const vvenv_real in[8], vvenv_real out[2])
{{
    vvenv_real g[8], f[8], x[NX], y[NY], dw[4], dr, vx;
    const vvenv_real *p, *w = f + 4;
    vvenv_real ax, ay, r, swa, delta;
    int i, masked;
    for (i = 0; i < 8; i++)
        if (!is_finite(in[i])) return 1;
    masked = gate(s, in, g);
{filt}
    ax = f[0]; ay = f[1]; r = f[2]; swa = f[3];
    s->past[s->head][0] = ax; s->past[s->head][1] = ay; s->past[s->head][2] = r;
    if (s->count == 0) {{
        for (i = 0; i < 4; i++) s->prev_w[i] = w[i];
        s->prev_r = r;
    }}
    for (i = 0; i < 4; i++) {{
        dw[i] = w[i] - s->prev_w[i];
        s->prev_w[i] = w[i];
    }}
    dr = r - s->prev_r;
    s->prev_r = r;

    /* Eq. (3), in the columns of vvenv.estimation.features.vx_feature_names */
    p = delayed(s, {spec.q});
{vx_writes}    vx = net_vx(x);
{residual}
    /* Eq. (4), history{inputs_comment}, in the columns of vy_feature_names */
    delta = swa / RATIO;
{vy_writes}
    out[0] = vx;
    out[1] = {vy_out}
    s->head = (s->head + 1) % VVENV_DEPTH;
    if (s->count < VVENV_DEPTH) s->count++;
    return masked ? 2 : 0;
}}

long vvenv_run(vvenv_state *s, long n, const vvenv_real *in, vvenv_real *out)
{{
    long k;
    for (k = 0; k < n; k++)
        if (vvenv_step(s, in + 8 * k, out + 2 * k) == 1) return k;
    return n;
}}

unsigned long vvenv_masked(const vvenv_state *s, int channel)
{{
    return channel >= 0 && channel < 8 ? s->masked[channel] : 0;
}}
"""
    )
    return header, "\n".join(parts)


def _c_expressions(spec: FeatureSpec) -> dict[str, str]:
    """The C expression of every feature a spec can have, by its name in ``features.vx_feature_names`` /
    ``vy_feature_names``: the operations of ``features.vx_features`` / ``vy_features`` in the same order (the same
    bits in double). In scope: the filtered ax, ay, r, w[4], their one-sample differences dw[4], dr, ``p`` the
    filtered (a_x, a_y, r) of k - q, delta, and (for vy) the vx estimate ``vx``."""
    q = spec.q
    expr = {"ax": "ax", f"ax_k-{q}": "p[0]", "r": "r"}
    for i, (w, side) in enumerate(zip(WHEELS, WHEEL_SIDE, strict=True)):
        expr[f"R_w_{w}"] = f"RADIUS * w[{i}]"
        # a_x - R_eff dw_i/dt - s_i (T_w/2) dr/dt, s_i = +1 left, -1 right (a - (-b) is a + b)
        expr[f"accel_mismatch_{w}"] = f"ax - RADIUS * (dw[{i}] / DT) {'-' if side > 0 else '+'} HALF_TRACK * (dr / DT)"
        expr[f"dw_{w}"] = f"dw[{i}]"
    expr |= {"m_ax": "MASS * ax", "m_ay": "MASS * ay", "Iz_r": "INERTIA * r", f"Iz_r_k-{q}": "INERTIA * p[2]"}
    expr |= {"delta": "delta", "ay_corner": "ay - r * vx"}
    for j in range(2, spec.history + 2):
        expr[f"Iz_r_k-{j * q}"] = f"INERTIA * delayed(s, {j * q})[2]"
        expr[f"m_ay_k-{j * q}"] = f"MASS * delayed(s, {j * q})[1]"
    expr |= {"lr_r": "LR * r", "vy_kin": "vx * delta * LR / WHEELBASE"}
    expr["vy_axle"] = "LR * r - vx * MASS * ay * LF / AXLE_DEN"  # the rear axle's quasi-static vy
    expr[PHYSICS_FEATURE] = "physics_vy(s, ay, r, swa, vx)"  # the physics prior (vvenv.estimation.identify)
    return expr


def _feature_writes(array: str, names, expressions: dict[str, str]) -> str:
    """One C line per feature column: ``array[i] = <its expression>; /* its name */``, i from ``names``."""
    return "".join(f"    {array}[{i}] = {expressions[n]}; /* {n} */\n" for i, n in enumerate(names))


def _physics_state(spec: FeatureSpec) -> str:
    """The state a physics model adds: the online identification and PhysicsVy."""
    if not spec.physics:
        return ""
    return (
        "\n".join(
            [
                "    vvenv_real id_prev[5];           /* r, l_r r, vx delta - l_f r, vx F_yr, vx F_yf before */",
                "    vvenv_real id_int, id_roll;      /* LI[a_y - r vx], LI[a_y] */",
                "    vvenv_real id_hp[4];             /* the high-passed id_prev[1..4] */",
                "    vvenv_real theta[3], p[3][3];    /* RLS of 1 / C_r, 1 / C_f [rad/N], g k [-]; its P */",
                "    unsigned long id_k;              /* samples the identification saw */",
                "    vvenv_real phys_vy, phys_r;      /* the physics vy [m/s] and the previous r [rad/s] */",
            ]
        )
        + "\n"
    )


def _physics_constants(spec: FeatureSpec, params: dict, literal) -> list[str]:
    """The constants of ``vvenv.estimation.identify`` for this car, read off its own objects (the same bits)."""
    if not spec.physics:
        return []
    L = literal
    m, iz, lf, lr = (float(params[k]) for k in ("mass", "yaw_inertia", "lf", "lr"))
    ident = identify.StiffnessIdentifier(params, spec.rate_hz)
    rls = ident.rls
    held = "" if ident.given is None else " (given)"
    return [
        "/* the physics prior and the online identification (vvenv.estimation.identify) for this car */",
        f"static const vvenv_real PHYS_M = {L(m)}, PHYS_IZ = {L(iz)}; /* [kg], [kg m^2] */",
        f"static const vvenv_real PHYS_LF = {L(lf)}, PHYS_LR = {L(lr)}, PHYS_L = {L(lf + lr)}; /* [m] */",
        f"static const vvenv_real PHYS_RATIO = {L(float(params['steering_ratio']))};",
        f"static const vvenv_real PHYS_DECAY = {L(identify.PhysicsVy(params, spec.rate_hz).decay)};",
        f"static const vvenv_real ID_DECAY = {L(ident.decay)};",
        f"static const vvenv_real ID_THETA0[3] = {{{', '.join(L(t) for t in rls.theta0)}}};"
        f" /* 1/C_r, 1/C_f{held}, g k */",
        f"static const vvenv_real ID_P0[3] = {{{', '.join(L(x) for x in rls.p0)}}};",
        f"static const vvenv_real ID_LAMBDA = {L(rls.forgetting)}, ID_GROW = {L(rls.grow)}; /* 1 / sqrt(lambda) */",
        f"static const vvenv_real ID_MIN_SPEED = {L(identify.IDENTIFY_MIN_SPEED)}; /* [m/s] */",
        f"static const vvenv_real ID_MIN_EXCITATION = {L(identify.MIN_EXCITATION)}; /* [m/s] */",
        f"#define ID_DECIMATION {identify.DECIMATION}",
    ]


def _physics_code(spec: FeatureSpec) -> str:
    """C of ``StiffnessIdentifier.step`` and ``PhysicsVy.step``, operation for operation (the same bits in double)."""
    if not spec.physics:
        return ""
    return """/* One RLS update (identify._JointRLS.update): y = h . theta. */
static void rls_update(vvenv_state *s, vvenv_real y, const vvenv_real h[3])
{
    vvenv_real d[3], ph[3], den, res;
    int i, j;
    for (i = 0; i < 3; i++) d[i] = s->p[i][i] / ID_LAMBDA <= ID_P0[i] ? ID_GROW : 1;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) s->p[i][j] = s->p[i][j] * d[i] * d[j];
    for (i = 0; i < 3; i++) {
        ph[i] = 0;
        for (j = 0; j < 3; j++) ph[i] += s->p[i][j] * h[j];
    }
    den = 0;
    for (i = 0; i < 3; i++) den += h[i] * ph[i];
    den += 1;
    res = y;
    {
        vvenv_real fit = 0;
        for (i = 0; i < 3; i++) fit += h[i] * s->theta[i];
        res = y - fit;
    }
    for (i = 0; i < 3; i++) s->theta[i] += ph[i] / den * res;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) s->p[i][j] -= ph[i] * ph[j] / den;
}

/* StiffnessIdentifier.step: Eqs. (5) and (6) of vvenv.estimation.identify with the roll term. */
static void identify_step(vvenv_state *s, vvenv_real ay, vvenv_real r, vvenv_real swa, vvenv_real vx)
{
    vvenv_real now[5], h[3], rp, rdot, ff, fr, delta, phi;
    int i, j;
    if (s->count == 0) {
        for (i = 0; i < 3; i++) {
            s->theta[i] = ID_THETA0[i];
            for (j = 0; j < 3; j++) s->p[i][j] = i == j ? ID_P0[i] : 0;
        }
        s->id_int = 0; s->id_roll = 0;
        for (i = 0; i < 4; i++) s->id_hp[i] = 0;
        s->id_k = 0;
    }
    rp = s->count ? s->id_prev[0] : r;
    rdot = (r - rp) / DT;
    ff = (PHYS_LR * PHYS_M * ay + PHYS_IZ * rdot) / PHYS_L;
    fr = (PHYS_LF * PHYS_M * ay - PHYS_IZ * rdot) / PHYS_L;
    delta = swa / PHYS_RATIO;
    now[0] = r; now[1] = PHYS_LR * r; now[2] = vx * delta - PHYS_LF * r; now[3] = vx * fr; now[4] = vx * ff;
    if (s->count == 0) for (i = 0; i < 5; i++) s->id_prev[i] = now[i];
    s->id_int = ID_DECAY * s->id_int + DT * (ay - r * vx);
    s->id_roll = ID_DECAY * s->id_roll + DT * ay;
    for (i = 0; i < 4; i++) s->id_hp[i] = ID_DECAY * s->id_hp[i] + (now[i + 1] - s->id_prev[i + 1]);
    for (i = 0; i < 5; i++) s->id_prev[i] = now[i];
    s->id_k++;
    if (s->id_k % ID_DECIMATION || vx < ID_MIN_SPEED) return;
    phi = -s->id_hp[2]; /* rear */
    if ((phi < 0 ? -phi : phi) * ID_THETA0[0] >= ID_MIN_EXCITATION) {
        h[0] = phi; h[1] = 0; h[2] = s->id_roll;
        rls_update(s, s->id_int - s->id_hp[0], h);
    }
    phi = -s->id_hp[3]; /* front */
    if ((phi < 0 ? -phi : phi) * ID_THETA0[1] >= ID_MIN_EXCITATION) {
        h[0] = 0; h[1] = phi; h[2] = s->id_roll;
        rls_update(s, s->id_int - s->id_hp[1], h);
    }
}

/* PhysicsVy.step: Eq. (7) of vvenv.estimation.identify, with C_r and the roll term identified so far. */
static vvenv_real physics_vy(vvenv_state *s, vvenv_real ay, vvenv_real r, vvenv_real swa, vvenv_real vx)
{
    vvenv_real c_rear, roll, rp, fr, qs;
    identify_step(s, ay, r, swa, vx);
    c_rear = 1 / (s->theta[0] > 0.05 * ID_THETA0[0] ? s->theta[0] : 0.05 * ID_THETA0[0]);
    roll = s->theta[2];
    rp = s->count ? s->phys_r : r;
    fr = (PHYS_LF * PHYS_M * ay - PHYS_IZ * (r - rp) / DT) / PHYS_L;
    qs = PHYS_LR * r - vx * fr / c_rear;
    s->phys_r = r;
    if (s->count == 0) s->phys_vy = qs;
    else s->phys_vy = PHYS_DECAY * (s->phys_vy + DT * (ay * (1 - roll) - r * vx)) + (1 - PHYS_DECAY) * qs;
    return s->phys_vy;
}

"""


def _forward(tag: str, net: NumpyFNN) -> str:
    """The network's layers as straight-line calls of ``dense`` with literal sizes (which the compiler unrolls)."""
    dims = [net.weights[0].shape[1]] + [w.shape[0] for w in net.weights]
    last = len(net.weights) - 1
    lines = []
    for i in range(len(net.weights)):
        src = "x" if i == 0 else f"h[{(i - 1) & 1}]"
        act = int(i < last)
        lines.append(
            f"    dense({tag}_W{i}, {tag}_B{i}, {src}, h[{i & 1}], {dims[i + 1]}, {dims[i]}, {tag}_SLOPE, {act});"
        )
    return (
        f"/* The {tag.lower()} network ({_shape(net)}) on scaled features. */\n"
        f"static vvenv_real forward_{tag.lower()}(const vvenv_real *x)\n{{\n    vvenv_real h[2][MAXW];\n"
        + "\n".join(lines)
        + f"\n    return h[{last & 1}][0];\n}}\n"
    )


def _shape(net: NumpyFNN) -> str:
    dims = [net.weights[0].shape[1]] + [w.shape[0] for w in net.weights]
    mirror = f", mirror symmetric (parity {net.parity:+g})" if net.mirror is not None else ""
    return f"{' x '.join(map(str, dims))}, Leaky ReLU {net.slope:g}{mirror}"


# ---------------------------------------------------------------------------------------------- ONNX
ONNX_OPSET = 17  # onnxruntime >= 1.13, TensorRT 8.6, OpenVINO 2022.3 and later read it
ONNX_IR_VERSION = 8


def onnx_model(artifact, dtype: str = "float32", model_name: str | None = None):
    """Both networks as one ONNX graph: UNSCALED features in, velocities out.

    The graph covers exactly ``artifact.estimate_vx`` and ``artifact.estimate_vy``: the Eq. (7) scaling by the
    stored maxima, the clip to +-``spec["clip"]`` (when the model has one), the network, its mirror
    symmetrisation (f(x) + parity f(sign * x[perm])) / 2 (when it has one) and, for vx with ``spec["residual"]``,
    the wheel velocity mean(R_eff w_i) of the unscaled inputs added to the output. It does NOT cover the causal
    input filter, the history ring or the feature equations (``features.vx_features``, ``vy_features``): the
    caller computes the features, and the vy features need the vx estimate of the same sample (a_y - r vx_hat,
    vx_hat delta l_r / L), so a runtime computes vx first and then the vy features (or uses the C export, which
    does all of it).

    Inputs: ``vx_features`` (N, 15) and ``vy_features`` (N, len(spec["vy_features"])), in the order of
    ``spec["vx_features"]`` / ``spec["vy_features"]`` (stored in the graph's metadata). Outputs: ``vx_hat``,
    ``vy_hat`` (N,) [m/s]. The two halves are independent: feed zeros to the one not needed.

    Args:
        artifact: an ``EstimatorArtifact``, ``"default"`` or the path of an estimator ``.npz``.
        dtype: ``"float32"`` (what deployment runtimes take) or ``"float64"`` (the numpy networks' arithmetic).

    Returns:
        an ``onnx.ModelProto`` (``.SerializeToString()`` for the bytes); needs the ``onnx`` package.
    """
    try:
        import onnx
        from onnx import TensorProto, helper, numpy_helper
    except ImportError as err:
        raise ExportError("the ONNX export needs the onnx package: pip install onnx") from err
    if dtype not in ("float32", "float64"):
        raise InvalidParameterError(f"dtype must be float32 or float64, got {dtype!r}")
    artifact, name, provenance = _artifact_and_name(artifact, model_name)
    spec = FeatureSpec.from_dict(artifact.spec)
    np_type = np.float32 if dtype == "float32" else np.float64
    elem = TensorProto.FLOAT if dtype == "float32" else TensorProto.DOUBLE
    nodes, inits = [], []

    def const(tag: str, value, np_dtype=None) -> str:
        inits.append(numpy_helper.from_array(np.asarray(value, dtype=np_dtype or np_type), tag))
        return tag

    def node(op: str, inputs: list[str], output: str, **attrs) -> str:
        nodes.append(helper.make_node(op, inputs, [output], name=output, **attrs))
        return output

    def network(tag: str, net_tag: str, net: NumpyFNN, x: str) -> str:
        """The layers of ``net`` (initializers ``{net_tag}_W{i}``, ``_B{i}``) on ``x`` (N, n_in) -> (N, 1); ``tag``
        names this pass's nodes."""
        h = x
        for i in range(len(net.weights)):
            h = node("MatMul", [h, f"{net_tag}_W{i}"], f"{tag}_mm{i}")
            h = node("Add", [h, f"{net_tag}_B{i}"], f"{tag}_add{i}")
            if i < len(net.weights) - 1 and dtype == "float32":
                h = node("LeakyRelu", [h], f"{tag}_act{i}", alpha=float(net.slope))
            elif i < len(net.weights) - 1:  # LeakyRelu's alpha is a float32 attribute: max(h, slope h) in double
                scaled = node("Mul", [h, f"{net_tag}_slope"], f"{tag}_slope{i}")
                h = node("Max", [h, scaled], f"{tag}_act{i}")
        return h

    for net_tag, head in artifact.heads.items():
        net = head.net
        for i, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
            const(f"{net_tag}_W{i}", w.T)  # x @ W^T
            const(f"{net_tag}_B{i}", b)
        if dtype == "float64":
            const(f"{net_tag}_slope", net.slope)
        x = f"{net_tag}_features"
        xs = node("Div", [x, const(f"{net_tag}_maxima", head.maxima)], f"{net_tag}_scaled")
        if not math.isinf(head.clip):
            lo, hi = const(f"{net_tag}_clip_lo", -head.clip), const(f"{net_tag}_clip_hi", head.clip)
            xs = node("Clip", [xs, lo, hi], f"{net_tag}_clipped")
        y = network(f"{net_tag}_f", net_tag, net, xs)
        if net.mirror is not None:
            perm, sign, parity = net.mirror
            xm = node("Gather", [xs, const(f"{net_tag}_perm", perm, np.int64)], f"{net_tag}_permuted", axis=1)
            xm = node("Mul", [xm, const(f"{net_tag}_sign", sign)], f"{net_tag}_mirrored")
            ym = network(f"{net_tag}_fm", net_tag, net, xm)
            y = node("Add" if parity > 0 else "Sub", [y, ym], f"{net_tag}_sym")
            y = node("Mul", [y, const(f"{net_tag}_half", 0.5)], f"{net_tag}_half_sym")
        y = node("Reshape", [y, const(f"{net_tag}_flat", [-1], np.int64)], f"{net_tag}_net")
        if head.prior:  # the prior's columns (Head.prior_columns): their mean, R_w_* or the one vy_phys
            first, last = head.prior_columns[0], head.prior_columns[-1] + 1
            bounds = [const(f"{net_tag}_prior_{k}", [v], np.int64) for k, v in (("start", first), ("end", last))]
            columns = node("Slice", [x, *bounds, const(f"{net_tag}_prior_axis", [1], np.int64)], f"{net_tag}_prior_in")
            prior = node("ReduceMean", [columns], f"{net_tag}_prior", axes=[1], keepdims=0)
            y = node("Add", [y, prior], f"{net_tag}_residual")
        node("Identity", [y], f"{net_tag}_hat")
    names = {"vx": vx_feature_names(spec), "vy": vy_feature_names(spec)}
    graph = helper.make_graph(
        nodes,
        "vvenv_estimator",
        [helper.make_tensor_value_info(f"{t}_features", elem, ["N", len(names[t])]) for t in ("vx", "vy")],
        [helper.make_tensor_value_info(f"{t}_hat", elem, ["N"]) for t in ("vx", "vy")],
        inits,
    )
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", ONNX_OPSET)],
        producer_name="vvenv",
        producer_version=vvenv.__version__,
        doc_string=(
            "vvenv velocity estimator networks (vvenv.estimation.export.onnx_model): unscaled Eq. (3) / (4) features "
            "in (vx_features, vy_features), vx_hat, vy_hat [m/s] out; scaling, clip, mirror symmetrisation and the "
            "residual wheel velocity are inside; the causal input filter and the feature equations are not."
        ),
    )
    model.ir_version = ONNX_IR_VERSION
    meta = {
        "model": name,
        "model_provenance": provenance or "",
        "spec": json.dumps(artifact.spec, sort_keys=True),
        "training_vehicles": json.dumps(artifact.info.get("training_vehicles", [])),
        "vx_features": json.dumps(names["vx"]),
        "vy_features": json.dumps(names["vy"]),
        "units": "inputs: features as vvenv.estimation.features computes them (SI units); outputs: m/s",
    }
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    return model


# ---------------------------------------------------------------------------------------------- compiled
def _cache_dir(cache_dir=None) -> Path:
    """``cache_dir``, else $VVENV_CACHE_DIR, else $XDG_CACHE_HOME/vvenv/compiled (~/.cache/vvenv/compiled); a
    per-user temporary folder when that cannot be written."""
    if cache_dir is None:
        env = os.environ.get("VVENV_CACHE_DIR")
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        cache_dir = Path(env) if env else base / "vvenv" / "compiled"
    path = Path(cache_dir)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=path, delete=True)
        probe.close()
        return path
    except OSError:
        fallback = Path(tempfile.gettempdir()) / f"vvenv-compiled-{os.getuid() if hasattr(os, 'getuid') else 'user'}"
        fallback.mkdir(parents=True, exist_ok=True)
        return fallback


def find_compiler(compiler: str | None = None) -> str:
    """The C compiler's path: ``compiler``, else $CC, else the first of cc, gcc, clang on the PATH;
    ``CompilerNotFoundError`` naming the fix when there is none."""
    wanted = [compiler] if compiler else [os.environ["CC"]] if os.environ.get("CC") else list(COMPILERS)
    for name in wanted:
        found = shutil.which(name)
        if found:
            return found
    raise CompilerNotFoundError(
        f"no C compiler found (looked for {', '.join(wanted)} on the PATH); CompiledEstimator compiles the generated "
        "C step at first use: install one (Debian/Ubuntu: apt-get install gcc; Fedora: dnf install gcc; macOS: "
        "xcode-select --install; Windows: MinGW-w64 gcc), or set CC / pass compiler= to its path, or use "
        "vvenv.estimation.OnlineEstimator (numpy, no compiler)"
    )


def compile_shared(header: str, source: str, cache_dir=None, compiler: str | None = None) -> Path:
    """The shared library of the generated C (header + source), compiled once per source, compiler and flags
    into the cache (``cc -O2 -shared -fPIC``) and reused after."""
    folder = _cache_dir(cache_dir)
    key_text = "\0".join((header, source, " ".join(COMPILE_FLAGS), compiler or os.environ.get("CC", "")))
    key = hashlib.sha256(key_text.encode()).hexdigest()[:20]
    library = folder / f"vvenv_{key}.so"
    if library.exists():
        return library
    cc = find_compiler(compiler)
    work = None
    try:
        work = Path(tempfile.mkdtemp(prefix="build_", dir=folder))
        (work / "vvenv_estimator.h").write_text(header)
        (work / "vvenv_estimator.c").write_text(source)
    except OSError as err:
        if work is not None:
            shutil.rmtree(work, ignore_errors=True)
        raise CompilationError(f"cannot write the C source to build in {folder}: {err.strerror or err}") from err
    try:
        built = work / library.name
        cmd = [cc, *COMPILE_FLAGS, "-o", str(built), str(work / "vvenv_estimator.c")]
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        except (OSError, subprocess.SubprocessError) as err:
            raise CompilationError(f"{' '.join(cmd)} could not run: {err}") from err
        if done.returncode != 0:
            raise CompilationError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr.strip()[-4000:]}")
        os.replace(built, library)  # atomic: a concurrent process sees the whole library or none
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return library


class CompiledEstimator:
    """``OnlineEstimator`` as compiled C: the double-precision ``c_source`` of the artifact and the car, built
    with the system C compiler at first use (cached by the hash of the source) and called through ``ctypes``.

    ``step`` takes and returns what ``OnlineEstimator.step`` does (and equals it to rounding, ~1e-15 m/s);
    ``run`` does a whole log in one C call. The C code is the very code of the ECU export with ``double``.

    Args:
        artifact: an ``EstimatorArtifact``, ``"default"`` or the path of an estimator ``.npz``.
        vehicle: the car's parameters (``VehicleParams`` or a dict), as for ``OnlineEstimator``.
        cache_dir: where compiled libraries are kept (default ``~/.cache/vvenv/compiled``, $VVENV_CACHE_DIR).
        compiler: the C compiler (default $CC, else cc, gcc or clang on the PATH).

    Raises:
        CompilerNotFoundError: no C compiler (the message names the fix); CompilationError: it failed.
    """

    backend = "compiled"
    sigma = None  # (the interface of OnlineEstimator: this step has neither sigma nor a stiffness to report)
    stiffness = None
    _built: dict = {}  # (artifact, car, cache, compiler) -> (artifact, header, source, library): built once a process

    def __init__(self, artifact, vehicle, cache_dir=None, compiler: str | None = None):
        if isinstance(artifact, str | Path):
            artifact = load_estimator(artifact)
        params = vehicle.to_dict() if hasattr(vehicle, "to_dict") else dict(vehicle)
        key = (id(artifact), json.dumps(params, sort_keys=True, default=str), str(cache_dir), compiler)
        if key not in self._built or not self._built[key][3].exists():  # (a cache folder can be emptied)
            header, source = c_source(artifact, vehicle, real="double")  # refuses an ensemble
            library = compile_shared(header, source, cache_dir, compiler)
            self._built[key] = (artifact, header, source, library)  # the artifact kept alive: its id stays its own
        _, self.header, self.source, self.library_path = self._built[key]
        self.artifact = artifact
        self.spec = artifact.feature_spec
        lib = ctypes.CDLL(str(self.library_path))
        state_p, real_p = ctypes.c_void_p, ctypes.POINTER(ctypes.c_double)
        lib.vvenv_state_size.restype = ctypes.c_ulong
        lib.vvenv_state_size.argtypes = []
        lib.vvenv_reset.restype = None
        lib.vvenv_reset.argtypes = [state_p]
        lib.vvenv_step.restype = ctypes.c_int
        lib.vvenv_step.argtypes = [state_p, real_p, real_p]
        lib.vvenv_run.restype = ctypes.c_long
        lib.vvenv_run.argtypes = [state_p, ctypes.c_long, real_p, real_p]
        lib.vvenv_masked.restype = ctypes.c_ulong
        lib.vvenv_masked.argtypes = [state_p, ctypes.c_int]
        self._lib = lib
        self.state_size = int(lib.vvenv_state_size())
        self._state = (ctypes.c_double * -(-self.state_size // 8))()  # 8-byte aligned, zeroed
        self._state_p = ctypes.cast(self._state, ctypes.c_void_p)
        self._in = (ctypes.c_double * 8)()
        self._out = (ctypes.c_double * 2)()
        self._step = lib.vvenv_step
        self.reset()

    def reset(self) -> None:
        """Forget the past (a new episode)."""
        self._lib.vvenv_reset(self._state_p)

    def step(self, ax: float, ay: float, r: float, steering_wheel_angle: float, omega) -> tuple[float, float]:
        """Estimates [m/s] for this sample; call once per sample, in order (as ``OnlineEstimator.step``)."""
        buf = self._in
        w0, w1, w2, w3 = omega
        buf[:] = (ax, ay, r, steering_wheel_angle, w0, w1, w2, w3)
        out = self._out
        if self._step(self._state_p, buf, out) == 1:
            raise InvalidParameterError(f"non-finite sensor values: {list(buf)}")
        return out[0], out[1]

    @property
    def status(self) -> dict:
        """What the plausibility gate masked since ``reset``, per channel (as ``OnlineEstimator.status``)."""
        counts = {n: int(self._lib.vvenv_masked(self._state_p, i)) for i, n in enumerate(INPUT_SIGNALS)}
        return {"gate": {"masked": {n: c for n, c in counts.items() if c}}}

    def run(self, inputs) -> np.ndarray:
        """(n, 2) vx_hat, vy_hat [m/s] for (n, 8) inputs in the order of ``features.INPUT_SIGNALS``, in one C
        call, continuing from the current state (as n calls of ``step``; ``reset`` first for a new log)."""
        x = np.ascontiguousarray(inputs, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 8:
            raise InvalidParameterError(f"inputs must be (samples, 8) in the order {INPUT_SIGNALS}, got {x.shape}")
        out = np.empty((len(x), 2))
        real_p = ctypes.POINTER(ctypes.c_double)
        done = self._lib.vvenv_run(self._state_p, len(x), x.ctypes.data_as(real_p), out.ctypes.data_as(real_p))
        if done < len(x):
            raise InvalidParameterError(f"non-finite sensor values in sample {done}: {x[done]}")
        return out
