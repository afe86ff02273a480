"""Gymnasium envs of vvenv, registered as ``vvenv/<Name>-v0`` on ``import vvenv``.

``gym.make("vvenv:vvenv/DoubleLaneChange-v0")`` also works in a fresh interpreter: gymnasium imports the
module before the ``:``. The ``gymnasium.envs`` entry point in pyproject.toml registers them for gymnasium
versions that load plugins (before 1.0).
"""

from __future__ import annotations

NAMESPACE = "vvenv"
IDS = (
    "DoubleLaneChange-v0",
    "TightDoubleLaneChange-v0",
    "StepSteer-v0",
    "SineSteer-v0",
    "Slalom-v0",
    "ParkingSteer-v0",
    "Roundabout-v0",
    "HighwayMerge-v0",
    "LoopRoad-v0",
)
MAX_EPISODE_STEPS = 60000  # 600 s at 100 Hz: a TimeLimit backstop; courses end by distance or duration
# Env metadata (here, not in base.py, so that gym.make reads it without importing pybullet); each env sets
# render_fps to its own step rate.
METADATA = {"render_modes": ["rgb_array"], "render_fps": 100}


def register_envs() -> None:
    """Register every env id (idempotent). Nothing heavy is imported here: the env entry points are strings,
    the vector entry point (``FarmVectorEnv``, what ``gym.make_vec(id, num_envs=N)`` builds) needs gymnasium and
    numpy only."""
    from gymnasium.envs.registration import register, registry

    from vvenv.envs.vector import farm

    for env_id in IDS:
        full = f"{NAMESPACE}/{env_id}"
        if full in registry:
            continue
        register(
            id=full,
            entry_point=f"vvenv.envs.maneuvers:create_{MANEUVER_OF[env_id]}",
            max_episode_steps=MAX_EPISODE_STEPS,
            vector_entry_point=farm(full),
        )


MANEUVERS = {
    "double_lane_change": "DoubleLaneChange-v0",
    "tight_double_lane_change": "TightDoubleLaneChange-v0",
    "step_steer": "StepSteer-v0",
    "sine_steer": "SineSteer-v0",
    "slalom": "Slalom-v0",
    "parking_steer": "ParkingSteer-v0",
    "roundabout": "Roundabout-v0",
    "highway_merge": "HighwayMerge-v0",
    "loop_road": "LoopRoad-v0",
}
MANEUVER_OF = {env_id: name for name, env_id in MANEUVERS.items()}


def make(maneuver: str, **kwargs):
    """``gymnasium.make`` by manoeuvre name (``double_lane_change``, ...) or env id (``DoubleLaneChange-v0``,
    ``vvenv/DoubleLaneChange-v0``); an unknown name raises ``UnknownNameError`` listing the valid ones."""
    import gymnasium as gym

    from vvenv.errors import UnknownNameError

    register_envs()
    name = maneuver.removeprefix(f"{NAMESPACE}/")
    env_id = MANEUVERS.get(name, name)
    if env_id not in IDS:
        raise UnknownNameError("maneuver", maneuver, [*MANEUVERS, *IDS])
    return gym.make(f"{NAMESPACE}/{env_id}", **kwargs)
