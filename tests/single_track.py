"""The linear single-track model as a test reference: a synthetic car (its own axle stiffness) driven by a steering
function, exact (fine sub-steps), with the sensors the estimators read (for the filters' and identification's
tests)."""

from __future__ import annotations

import math

import numpy as np

from train.features import SIDE, EpisodeSignals
from vvenv.simulator.vehicles import get_vehicle

RATE = 100.0


VEHICLE = get_vehicle("c_class_sedan").to_dict()


STIFFNESS = (80_000.0, 110_000.0)  # [N/rad]: the synthetic car's axles (not the catalog's: the fit must find them)


def brush_force(stiffness: float, alpha: float, mu: float, load: float) -> float:
    """The brush model's lateral force [N] of an axle (Pacejka, *Tire and Vehicle Dynamics*, 3rd ed., section
    3.2): F = 3 mu F_z t (1 - |t| + t^2 / 3), t = C tan(alpha) / (3 mu F_z), sliding (mu F_z) beyond |t| = 1."""
    t = stiffness * math.tan(alpha) / (3.0 * mu * load)
    if abs(t) >= 1.0:
        return math.copysign(mu * load, t)
    return 3.0 * mu * load * t * (1.0 - abs(t) + t * t / 3.0)


def bicycle_episode(speed: float, delta_fn, duration: float, stiffness=STIFFNESS, vehicle=VEHICLE, sub: int = 10,
                    mu: float | None = None):  # fmt: skip
    """Signals of the single-track model at constant ``speed`` [m/s] driven by the road-wheel angle
    ``delta_fn(t)`` [rad]: RK4 at ``sub`` steps per sample; a_x = 0, a_y = dvy/dt + r vx; each wheel's speed
    its velocity along its heading over R_eff (front: ((vx - s T/2 r) cos d + (vy + l_f r) sin d), rear:
    vx - s T/2 r). Linear axles, or with ``mu`` brush-model axles (``brush_force``) on their static loads."""
    c_f, c_r = stiffness
    m, iz, lf, lr = vehicle["mass"], vehicle["yaw_inertia"], vehicle["lf"], vehicle["lr"]
    load_f, load_r = m * 9.80665 * lr / (lf + lr), m * 9.80665 * lf / (lf + lr)

    def deriv(t, x):
        vy, r = x
        d = delta_fn(t)
        alpha_f, alpha_r = d - (vy + lf * r) / speed, (lr * r - vy) / speed
        if mu is None:
            f_front, f_rear = c_f * alpha_f, c_r * alpha_r
        else:
            f_front, f_rear = brush_force(c_f, alpha_f, mu, load_f), brush_force(c_r, alpha_r, mu, load_r)
        return np.array([(f_front + f_rear) / m - speed * r, (lf * f_front - lr * f_rear) / iz])

    n, h = int(round(duration * RATE)), 1.0 / (RATE * sub)
    x, states, rates = np.zeros(2), np.zeros((n, 2)), np.zeros((n, 2))
    for k in range(n):
        t = k / RATE
        states[k], rates[k] = x, deriv(t, x)
        for j in range(sub):
            tt = t + j * h
            k1 = deriv(tt, x)
            k2 = deriv(tt + h / 2, x + h / 2 * k1)
            k3 = deriv(tt + h / 2, x + h / 2 * k2)
            k4 = deriv(tt + h, x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    delta = np.array([delta_fn(k / RATE) for k in range(n)])
    vy, r = states.T
    half_track = np.array([vehicle["track_front"]] * 2 + [vehicle["track_rear"]] * 2) / 2
    wheel_v = speed - SIDE * half_track * r[:, None]
    wheel_v[:, :2] = wheel_v[:, :2] * np.cos(delta)[:, None] + ((vy + lf * r) * np.sin(delta))[:, None]
    return EpisodeSignals(
        ax=np.zeros(n),
        ay=rates[:, 0] + speed * r,
        r=r,
        swa=delta * vehicle["steering_ratio"],
        omega=wheel_v / vehicle["tire_radius"],
        vx=np.full(n, speed),
        vy=vy,
        vehicle=dict(vehicle),
    )


def sine_steer(amplitude_deg: float, hz: float, start: float = 1.0):
    return lambda t: math.radians(amplitude_deg) * math.sin(2 * math.pi * hz * (t - start)) * (t >= start)
