"""Magic Formula tire with combined slip and load sensitivity (Pacejka, simple form).

Pure slip: F = D sin(C atan(B s - E (B s - atan(B s)))), with D = mu(Fz) Fz the peak force. The longitudinal
curve (slip ratio) and the lateral curve (tan of the slip angle) have their own B, C, E: tires are laterally
softer per radian than longitudinally per unit slip, and their lateral curve is rounder (C about 1.3 against
1.6-1.9). The lateral B follows from the tire's cornering stiffness per unit load: B_y = (K_y/F_z) r / (C_y mu),
with r the surface's share of the dry small-slip stiffness (``vvenv.simulator.surfaces``).

Combined slip uses the normalised-slip (similarity) method: both slips are scaled by their stiffness
factors into one slip magnitude z = hypot(Bx kappa, By tan(alpha)); each direction's curve is evaluated at z
and its force is the share zx/z (zy/z) of it. Pure longitudinal or pure lateral slip reduce exactly to the
pure Magic Formula, and the resultant never exceeds D (a friction circle).
"""

from __future__ import annotations

import ctypes
from typing import NamedTuple

from vvenv.simulator.kernel import CURVE_SIZE, kernel


class Curves(NamedTuple):
    """The Magic Formula coefficients of one tire on one surface (``curves``), with the tire's load dependence.

    mu: peak friction at the nominal load [-]; bx, cx, ex: longitudinal B [1/-], C, E; by, cy, ey: lateral B
    [1/-] at the nominal load, C, E; fz0: nominal load [N]; load_sensitivity [-]; saturation: p_Ky2 [-].
    """

    mu: float
    bx: float
    cx: float
    ex: float
    by: float
    cy: float
    ey: float
    fz0: float
    load_sensitivity: float
    saturation: float


def curves(surface, tire) -> Curves:
    """The coefficients of ``tire`` (``TireParams``) on ``surface`` (``Surface``): the longitudinal curve is
    the surface's with B scaled by the tire's ``long_stiffness``; the lateral B gives the tire's cornering
    stiffness per unit load times the surface's ``cornering_ratio`` at the nominal load."""
    by = tire.cornering_stiffness * surface.cornering_ratio / (surface.C_lat * surface.mu)
    return Curves(
        surface.mu,
        surface.B * tire.long_stiffness,
        surface.C,
        surface.E,
        by,
        surface.C_lat,
        surface.E_lat,
        tire.nominal_load,
        tire.load_sensitivity,
        tire.cornering_saturation,
    )


def peak_load_factor(fz: float, nominal_load: float, load_sensitivity: float) -> float:
    """Friction multiplier 1 + p dfz [-] at load ``fz`` [N] (dfz = (Fz - Fz0)/Fz0), floored at 0.2."""
    return max(0.2, 1.0 + load_sensitivity * (fz - nominal_load) / nominal_load)


def lateral_stiffness_factor(fz: float, nominal_load: float, saturation: float) -> float:
    """Load dependence of the cornering stiffness per unit load [-], 1 at the nominal load.

    Pacejka's K_y = p_Ky1 Fz0 sin(2 atan(Fz / (p_Ky2 Fz0))) saturates with load; per unit load it scales as
    (1 + x0^2) / (1 + x^2) with x = Fz / (p_Ky2 Fz0), x0 = 1 / p_Ky2. ``saturation`` is p_Ky2; 0 turns it off.
    Heavier-loaded tyres then have less cornering stiffness per newton, which makes a car with more load on
    the front axle understeer.
    """
    if saturation <= 0.0:
        return 1.0
    x = fz / (saturation * nominal_load)
    x0 = 1.0 / saturation
    return (1.0 + x0 * x0) / (1.0 + x * x)


def tire_forces(kappa: float, tan_alpha: float, fz: float, k: Curves) -> tuple[float, float, float, float]:
    """Tire forces in the wheel frame (``vv_tire_forces`` of the simulator's kernel, the code it runs).

    Args:
        kappa: longitudinal slip ratio (omega R - Vx)/|Vx| [-].
        tan_alpha: tan of the slip angle, Vy/|Vx| [-] (positive when the contact patch moves left).
        fz: normal load [N].
        k: the tire's ``Curves`` on the surface under it.

    Returns:
        (Fx, Fy, dFx/dkappa secant, D) in N; Fy opposes the lateral slip; D is the peak force; all 0 when
        fz <= 0. The secant stiffness Fx/kappa is what the linearly implicit wheel-spin update needs (bounded,
        unlike the tangent past the peak). With D = mu (1 + p dfz) Fz (floored at 0.2 mu Fz) and B_y scaled by
        :func:`lateral_stiffness_factor`: z = hypot(B_x kappa, B_y tan alpha), F_x = D sin(C_x atan(z - E_x (z -
        atan z))) B_x kappa / z, F_y likewise with the lateral C, E (the module docstring).
    """
    out = (ctypes.c_double * 4)()
    kernel().vv_tire_forces(kappa, tan_alpha, fz, (ctypes.c_double * CURVE_SIZE)(*k), out)
    return tuple(out)


def cornering_stiffness(fz: float, k: Curves) -> float:
    """Linear cornering stiffness dFy/d(alpha) at alpha = 0 [N/rad] of one tire at load ``fz`` [N]: B C D of
    the lateral curve with B scaled by :func:`lateral_stiffness_factor`, as the simulator does."""
    by_load = k.by * lateral_stiffness_factor(fz, k.fz0, k.saturation)
    return by_load * k.cy * k.mu * peak_load_factor(fz, k.fz0, k.load_sensitivity) * fz


def pneumatic_trail(fz: float, tire) -> float:
    """Pneumatic trail at small slip [m]: proportional to the load (t = t0 Fz / Fz0, Pacejka's Q_DZ1 term)."""
    return tire.pneumatic_trail * fz / tire.nominal_load


def rolling_radius_change(fz: float, tire) -> float:
    """Effective rolling radius change with load [m], 0 at the nominal load: the MF-Swift law
    R_e = R_Omega - (Fz0 / C_z) (D atan(B rho) + F rho), rho = Fz / Fz0 (Pacejka, *Tire and Vehicle Dynamics*,
    3rd ed. 2012, MF-Swift; B, D, F the property file's BREFF, DREFF, FREFF), taken relative to its value at
    the nominal load."""
    return kernel().vv_rolling_radius_change(
        fz, tire.nominal_load, tire.vertical_stiffness, tire.radius_b, tire.radius_d, tire.radius_f
    )


def rolling_radius_speed_factor(omega_r: float, tire) -> float:
    """Growth of the free radius with speed (centrifugal): 1 + q_V1 (Omega R / V0)^2 [-] with V0 = 16.7 m/s
    (Pacejka 2012, MF-Swift free radius; q_V1 the property file's Q_V1); ``omega_r`` [m/s]."""
    return kernel().vv_rolling_radius_speed_factor(omega_r, tire.radius_speed_coefficient)
