"""Magic Formula tire with combined slip and load sensitivity (Pacejka, simple form).

Pure slip: F = D sin(C atan(B s - E (B s - atan(B s)))), with D = mu(Fz) Fz the peak force.
Combined slip uses the normalised-slip (similarity) method: both slips are scaled by their stiffness
factors into one slip magnitude z = hypot(Bx kappa, By tan(alpha)), the curve is evaluated once at z and the
force is split along the slip direction. Pure longitudinal or pure lateral slip reduce exactly to the pure
Magic Formula, and the resultant never exceeds D (a friction circle).
"""

from __future__ import annotations

import math


def peak_load_factor(fz: float, nominal_load: float, load_sensitivity: float) -> float:
    """Friction multiplier 1 + p dfz [-] at load ``fz`` [N] (dfz = (Fz - Fz0)/Fz0), floored at 0.2."""
    return max(0.2, 1.0 + load_sensitivity * (fz - nominal_load) / nominal_load)


def tire_forces(
    kappa: float,
    tan_alpha: float,
    fz: float,
    mu: float,
    bx: float,
    by: float,
    c: float,
    e: float,
    nominal_load: float,
    load_sensitivity: float,
) -> tuple[float, float, float]:
    """Tire forces in the wheel frame.

    Args:
        kappa: longitudinal slip ratio (omega R - Vx)/|Vx| [-].
        tan_alpha: tan of the slip angle, Vy/|Vx| [-] (positive when the contact patch moves left).
        fz: normal load [N].
        mu: peak friction of the surface at the nominal load [-].
        bx, by: stiffness factors for slip ratio and tan(slip angle) [-].
        c, e: shape and curvature factors [-].
        nominal_load: Fz0 [N]; load_sensitivity: d mu / d dfz [-].

    Returns:
        (Fx, Fy, dFx/dkappa secant) in [N, N, N]; Fy opposes the lateral slip. The secant stiffness Fx/kappa
        is what the linearly implicit wheel-spin update needs (it is bounded, unlike the tangent past the peak).
    """
    if fz <= 0.0:
        return 0.0, 0.0, 0.0
    d = mu * peak_load_factor(fz, nominal_load, load_sensitivity) * fz
    zx = bx * kappa
    zy = by * tan_alpha
    z = math.sqrt(zx * zx + zy * zy)
    if z < 1e-9:
        gain = d * c  # limit of D sin(C atan(z ...))/z as z -> 0
    else:
        gain = d * math.sin(c * math.atan(z - e * (z - math.atan(z)))) / z
    return gain * zx, -gain * zy, gain * bx


def cornering_stiffness(
    fz: float, mu: float, by: float, c: float, nominal_load: float, load_sensitivity: float
) -> float:
    """Linear cornering stiffness dFy/d(alpha) at alpha = 0 [N/rad]: B C D of the lateral curve."""
    return by * c * mu * peak_load_factor(fz, nominal_load, load_sensitivity) * fz
