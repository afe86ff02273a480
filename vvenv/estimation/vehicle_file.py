"""The vehicle parameters a user gives the estimator (a catalog name, a ``params.json``, a dict): read and checked
against the ranges of road vehicles, in one place for ``vvenv estimate``, ``identify``, ``export`` and the
real-log evaluation. It imports no physics engine (``vvenv export`` runs without pybullet)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from vvenv.errors import VehicleError
from vvenv.simulator.vehicles import CATALOG, get_vehicle

FRONT_KEY = "front_axle_stiffness"  # [N/rad], both front tires, compliance included
REAR_KEY = "rear_axle_stiffness"  # [N/rad], both rear tires, compliance included
ROLL_KEY = "roll_gradient_deg_per_g"  # [deg/g], optional in the vehicle parameters

# The vehicle parameters the features need (name -> unit): what a vehicle team gives for a new car.
VEHICLE_PARAMS: dict[str, str] = {
    "mass": "kg",
    "yaw_inertia": "kg m^2",
    "track_front": "m",
    "track_rear": "m",
    "tire_radius": "m",
    "steering_ratio": "-",
    "lf": "m",  # CG to front axle: the kinematic features (``FeatureSpec.kinematic``)
    "lr": "m",  # CG to rear axle
}
# Plausible ranges of the vehicle parameters (name -> (low, high, unit)): wide enough for every road vehicle from a
# microcar to a loaded truck, narrow enough that a value in another unit (a radius in cm, a mass in t, a track in
# mm) is refused instead of estimated from. Sources: a Renault Twizy weighs 474 kg, an EU 5-axle truck may weigh
# 40 t (Directive 96/53/EC), so 150-60,000 kg; yaw inertia ~ m k^2 with a radius of gyration of 0.5-4 m;
# tracks of 0.7-2.6 m (Twizy 1.09 m; the widest trucks 2.55 m: the EU's width limit); tire radii 0.2-0.6 m
# (13-inch car tires to 22.5-inch truck tires), margins either side; steering ratios 10-25 (cars) to ~35 (trucks);
# axle cornering stiffness per axle 2e4-1e6 N/rad (10-40 /rad times an axle load of 2-25 kN... 250 kN).
PARAMETER_RANGES: dict[str, tuple[float, float, str]] = {
    "mass": (150.0, 60000.0, "kg"),
    "yaw_inertia": (20.0, 1.0e6, "kg m^2"),
    "track_front": (0.5, 3.0, "m"),
    "track_rear": (0.5, 3.0, "m"),
    "tire_radius": (0.1, 1.0, "m"),
    "steering_ratio": (3.0, 50.0, "-"),
    "lf": (0.1, 10.0, "m"),
    "lr": (0.1, 10.0, "m"),
    FRONT_KEY: (1.0e3, 1.0e7, "N/rad"),
    REAR_KEY: (1.0e3, 1.0e7, "N/rad"),
    ROLL_KEY: (0.1, 30.0, "deg/g"),
}


def out_of_range(params: dict) -> str | None:
    """What is wrong with the first parameter of ``params`` outside :data:`PARAMETER_RANGES` (its value, unit and
    range), or None."""
    for key, (low, high, unit) in PARAMETER_RANGES.items():
        if key in params and not low <= float(params[key]) <= high:
            return (
                f"{key} = {float(params[key]):.6g} {unit} is outside the range of road vehicles, {low:g} to {high:g} "
                f"{unit}; is it given in another unit?"
            )
    return None


# optional: the axle stiffness [N/rad] and its std, the roll gradient [deg/g] (vvenv.estimation.identify)
STIFFNESS_KEYS = (FRONT_KEY, REAR_KEY, FRONT_KEY + "_std", REAR_KEY + "_std")
OPTIONAL_KEYS = (*STIFFNESS_KEYS, ROLL_KEY)


def vehicle_params(arg) -> dict[str, float]:
    """The estimator's vehicle parameters from a catalog name (``vvenv.simulator.vehicles.CATALOG``), a ``params.json``
    path, a dict or a ``VehicleParams``.

    A params.json holds one object with at least mass [kg], yaw_inertia [kg m^2], track_front, track_rear [m],
    tire_radius [m], steering_ratio [-] and the CG position lf, lr [m] (CG to front / rear axle; the
    kinematic inputs need them); optionally the axle cornering stiffness ``front_axle_stiffness``,
    ``rear_axle_stiffness`` [N/rad] (compliance included, e.g. from a skidpad or step-steer test or from
    ``vvenv identify``) and their ``_std``: a physics estimator then uses them instead of identifying them
    while it drives; and ``roll_gradient_deg_per_g`` (body roll per lateral acceleration [deg/g]; 5 when absent).
    Other keys are ignored.

    Returns:
        those eight parameters, as floats, and the stiffness keys present.

    Raises:
        VehicleError: unknown catalog name (with the valid ones), unreadable JSON, missing parameters (named) or
            values that are not positive finite numbers.
    """
    if hasattr(arg, "to_dict"):
        params, where = arg.to_dict(), "vehicle"
    elif isinstance(arg, dict):
        params, where = arg, "vehicle"
    else:
        text = str(arg)
        if text in CATALOG:
            params, where = get_vehicle(text).to_dict(), f"vehicle {text!r}"
        elif text.lower().endswith(".json") or Path(text).is_file():
            path = Path(text)
            where = str(path)
            try:
                params = json.loads(path.read_text())
            except FileNotFoundError:
                raise VehicleError(f"vehicle parameters file {path} does not exist") from None
            except (OSError, UnicodeDecodeError) as err:
                raise VehicleError(f"cannot read vehicle parameters file {path}: {err}") from err
            except ValueError as err:  # JSONDecodeError, or an integer of over 4300 digits
                raise VehicleError(f"{path}: not valid JSON ({err})") from err
            if not isinstance(params, dict):
                raise VehicleError(f"{path}: expected a JSON object with {', '.join(VEHICLE_PARAMS)}")
        else:
            raise VehicleError(
                f"unknown vehicle {text!r}: neither a catalog vehicle ({', '.join(sorted(CATALOG))}) nor a "
                f"params.json file"
            )
    missing = [k for k in VEHICLE_PARAMS if k not in params]
    if missing:
        needed = ", ".join(f"{k} [{u}]" for k, u in VEHICLE_PARAMS.items())
        raise VehicleError(f"{where}: missing vehicle parameters {', '.join(missing)}; needed: {needed}")
    out = {}
    for k in (*VEHICLE_PARAMS, *(k for k in OPTIONAL_KEYS if k in params)):
        v = params[k]
        unit = VEHICLE_PARAMS.get(k) or ("deg/g" if k == ROLL_KEY else "N/rad")
        number = _positive(v)
        if number is None:
            shown = f"{str(v)[:20]}... ({len(str(v))} digits)" if isinstance(v, int) and len(str(v)) > 30 else repr(v)
            raise VehicleError(f"{where}: vehicle parameter {k} must be a positive finite number [{unit}], got {shown}")
        out[k] = number
    problem = out_of_range(out)
    if problem:
        raise VehicleError(f"{where}: vehicle parameter {problem}")
    if FRONT_KEY in out and REAR_KEY not in out:
        raise VehicleError(
            f"{where}: {FRONT_KEY} without {REAR_KEY}: give the rear axle's too (the lateral velocity needs the rear "
            "one; alone it is used with the front from the per-load ratio), or neither (then it is identified)"
        )
    for key in (FRONT_KEY, REAR_KEY):
        if key + "_std" in out and (key not in out or out[key + "_std"] > out[key]):
            raise VehicleError(
                f"{where}: {key}_std = {out[key + '_std']:g} N/rad without {key} or larger than it: a std above the "
                "value says the stiffness is unknown; leave both out to have it identified"
            )
    return out


def _positive(v) -> float | None:
    """``v`` as a positive finite float, or None (a bool, a string, NaN, <= 0, an integer too large for a float)."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    try:
        number = float(v)
    except OverflowError:
        return None
    return number if math.isfinite(number) and number > 0 else None
