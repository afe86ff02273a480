"""The recorded signals: one row per env step, its columns and their units (the one place they are defined).

A row holds what the policy saw (the observation), what it did (the action), the reward, and the ground
truth of the same step's snapshot, so that a recording is exactly the env's output, sample for sample.
"""

from __future__ import annotations

import numpy as np

from vvenv.envs.base import OBS_KEYS
from vvenv.simulator.sensors import SENSOR_CHANNELS
from vvenv.simulator.vehicles import WHEELS

# The simulator's sensor channels (one definition, in vvenv.simulator.sensors), then the env's GNSS observation.
SENSOR_COLUMNS: tuple[tuple[str, str], ...] = (
    *SENSOR_CHANNELS,
    ("gnss_x", "m"),
    ("gnss_y", "m"),
    ("gnss_heading", "rad"),
)
TRUTH_COLUMNS: tuple[tuple[str, str], ...] = (
    ("vx", "m/s"),
    ("vy", "m/s"),
    ("vz", "m/s"),
    ("roll_rate_true", "rad/s"),
    ("pitch_rate_true", "rad/s"),
    ("yaw_rate_true", "rad/s"),
    ("x", "m"),
    ("y", "m"),
    ("z", "m"),
    ("roll", "rad"),
    ("pitch", "rad"),
    ("yaw", "rad"),
    ("sideslip", "rad"),
    ("road_wheel_angle_fl", "rad"),
    ("road_wheel_angle_fr", "rad"),
    *((f"slip_ratio_{w}", "-") for w in WHEELS),
    *((f"slip_angle_{w}", "rad") for w in WHEELS),
    *((f"normal_load_{w}", "N") for w in WHEELS),
    *((f"fx_{w}", "N") for w in WHEELS),
    *((f"fy_{w}", "N") for w in WHEELS),
    *((f"wheel_speed_true_{w}", "rad/s") for w in WHEELS),
    *((f"rolling_radius_{w}", "m") for w in WHEELS),
    *((f"mu_{w}", "-") for w in WHEELS),  # peak friction of the surface under the wheel (0 airborne)
    *((f"grade_{w}", "%") for w in WHEELS),
)
EPISODE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("reward", "-"),
    ("progress", "-"),
    ("lateral_error", "m"),
    ("target_speed", "m/s"),
)


def columns(action_size: int) -> tuple[tuple[str, str], ...]:
    """All columns of a recording with an action of ``action_size`` values: time first."""
    actions = tuple((f"action_{i}", "-") for i in range(action_size))
    return (("time", "s"), *SENSOR_COLUMNS, *actions, *EPISODE_COLUMNS, *TRUTH_COLUMNS)


def row(time: float, obs: dict, action, reward: float, info: dict, mu_of: dict[str, float]) -> list[float]:
    """One step as a flat list of floats in ``columns`` order; ``mu_of`` maps surface names to mu."""
    t = info["truth"]
    # tolist(): the Python float of each float32 or float64 value, exactly (as float(v) gives)
    values = [time, *np.concatenate([obs[key] for key in OBS_KEYS], axis=None).tolist()]
    values += np.asarray(action, dtype=np.float64).ravel().tolist()
    values += (float(reward), info["progress"], info["lateral_error"], info["target_speed"])
    values += (t.vx, t.vy, t.vz, *t.angular_velocity, *t.position, t.roll, t.pitch, t.yaw, t.sideslip)
    values += (*t.road_wheel_angle, *t.slip_ratio, *t.slip_angle, *t.normal_load, *t.fx, *t.fy)
    values += (*t.wheel_speed, *t.rolling_radius, *[mu_of.get(s, 0.0) for s in t.surface], *t.grade)
    return values
