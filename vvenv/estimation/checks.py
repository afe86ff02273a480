"""The plausibility gate and the channel guard in C: ``c/vvenv_checks.h`` (their state, ``vvenv_checks``) and
``c/vvenv_checks.c`` (``gate``, ``guard``: the operations of ``gate.PlausibilityGate`` and
``identify.IdentificationGuard``), the one C of both, in front of the network export's step
(``c/vvenv_estimator.c``, ``c_export``) and of the rear-axle filter's compiled step (``c/filter_step.c``,
``filter_estimator.FilterEstimator``).

Their limits for one car at one rate, the C struct ``vvenv_limits``, are ``check_limits``: read off the Python
objects themselves (the same bits), baked in as constants by the export (``c_export.model_header``) and given at
run time to the compiled step (``limits_struct``), whose library is then built once for every car.
"""

from __future__ import annotations

import ctypes

from vvenv.estimation import identify
from vvenv.estimation.gate import PlausibilityLimits

# The fields of vvenv_limits (c/vvenv_checks.c), in its order: (name, entries (0: a scalar), C kind, comment).
LIMIT_FIELDS = (
    ("gate_range", 8, "real", "plausibility gate: largest |input| (PlausibilityLimits)"),
    ("gate_step", 8, "real", "... largest change per sample"),
    ("radius", 0, "real", "IdentificationGuard: R_eff [m]"),
    ("max_drop", 0, "real", "[m/s] per sample"),
    ("dropout_speed", 0, "real", "[m/s]"),
    ("dropout_share", 0, "real", ""),
    ("stuck_steer", 0, "real", "[rad]"),
    ("stuck_samples", 0, "count", ""),
    ("frozen_samples", 0, "count", ""),
    ("consistency_samples", 0, "count", ""),
    ("cornering_speed", 0, "real", "[m/s]"),
    ("cornering_ay", 0, "real", "[m/s^2]"),
    ("ratio_low", 0, "real", "r vx / a_y"),
    ("ratio_high", 0, "real", ""),
    ("sign_yaw_rate", 0, "real", "[rad/s]"),
)
CHECKS_INCLUDE = '#include "vvenv_checks.c"\n'  # the line of a C step that the export fills with vvenv_checks.c


def check_limits(tire_radius: float, rate_hz: float) -> dict:
    """The values of ``LIMIT_FIELDS`` for a car of ``tire_radius`` [m] at ``rate_hz`` [Hz]: the gate's
    ``PlausibilityLimits.per_channel`` (tuples of 8) and the ``IdentificationGuard``'s attributes and constants."""
    gate_range, gate_step = PlausibilityLimits().per_channel(tire_radius, rate_hz)
    guard = identify.IdentificationGuard(tire_radius, rate_hz)
    low, high = identify.CONSISTENT_RATIO
    return {
        "gate_range": tuple(gate_range.tolist()),
        "gate_step": tuple(gate_step.tolist()),
        "radius": guard.radius,
        "max_drop": guard.max_drop,
        "dropout_speed": identify.DROPOUT_SPEED,
        "dropout_share": identify.DROPOUT_SHARE,
        "stuck_steer": identify.STUCK_STEER,
        "stuck_samples": guard.stuck_samples,
        "frozen_samples": guard.frozen_samples,
        "consistency_samples": guard.consistency_samples,
        "cornering_speed": identify.CORNERING_SPEED,
        "cornering_ay": identify.CORNERING_AY,
        "ratio_low": low,
        "ratio_high": high,
        "sign_yaw_rate": identify.SIGN_YAW_RATE,
    }


def _ctype(entries: int, kind: str):
    base = ctypes.c_double if kind == "real" else ctypes.c_ulong
    return base * entries if entries else base


class Limits(ctypes.Structure):
    """``vvenv_limits`` with vvenv_real = double (the compiled step's)."""

    _fields_ = [(name, _ctype(entries, kind)) for name, entries, kind, _ in LIMIT_FIELDS]


def limits_struct(tire_radius: float, rate_hz: float) -> Limits:
    """``check_limits`` as the C struct ``vvenv_limits`` (double)."""
    return Limits(**check_limits(tire_radius, rate_hz))


def limits_initializer(name: str, tire_radius: float, rate_hz: float, literal) -> list[str]:
    """C lines of ``static const vvenv_limits name = {...};``, ``check_limits`` written by ``literal`` (a float's C
    literal in the export's vvenv_real)."""
    values = check_limits(tire_radius, rate_hz)
    lines = [f"static const vvenv_limits {name} = {{"]
    for field, entries, kind, comment in LIMIT_FIELDS:
        value = values[field]
        text = (
            f"{{{', '.join(literal(v) for v in value)}}}"
            if entries
            else literal(value)
            if kind == "real"
            else f"{value}UL"
        )
        lines.append(f"    .{field} = {text}," + (f" /* {comment} */" if comment else ""))
    return [*lines, "};"]
