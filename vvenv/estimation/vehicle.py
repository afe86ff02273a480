"""What an estimator knows of the car: ``EstimatorVehicle``, one frozen, typed record, read and checked once.

A stiffness is never taken from the simulator's truth: it is a field the user sets (a params.json's
``front_axle_stiffness`` / ``rear_axle_stiffness``, from a skidpad test, a published model or ``vvenv identify``);
left out, the estimator uses its own prior (``EstimatorVehicle.prior_stiffness``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from vvenv.errors import InvalidParameterError, VehicleError
from vvenv.estimation.vehicle_file import FRONT_KEY, REAR_KEY, ROLL_KEY, VEHICLE_PARAMS, vehicle_params
from vvenv.simulator.vehicles import CATALOG

G = 9.81  # [m/s^2]
# Cornering stiffness per unit of static axle load where the identification starts [1/rad]: 15 /rad, the
# middle of the 7-25 /rad of real tires (Gillespie's radial passenger tires 6-11 /rad, the TNO 205/60R15
# passenger tire 13.3 /rad (Pacejka 2012, appendix 3), identified axle stiffnesses of performance cars ~21 /rad).
START_PER_LOAD = 15.0
STIFFNESS_FIELDS = (FRONT_KEY, REAR_KEY)


@dataclass(frozen=True)
class EstimatorVehicle:
    """The car's parameters an estimator may use.

    Attributes:
        mass: [kg]; yaw_inertia: about the vertical axis through the CG [kg m^2];
        lf, lr: CG to front / rear axle [m]; track_front, track_rear: [m]; tire_radius: effective rolling [m];
        steering_ratio: steering-wheel angle per road-wheel angle [-];
        front_axle_stiffness, rear_axle_stiffness: cornering stiffness of each axle (both tires, compliance
            included) [N/rad] when the user gives them, else None; ``*_std``: their std [N/rad] (0: exact).
        roll_gradient_deg_per_g: body roll per lateral acceleration [deg/g] when the user gives it, else None.
        name: the car's name where known (a catalog name, a recording's car), for provenance only.
    """

    mass: float
    yaw_inertia: float
    lf: float
    lr: float
    track_front: float
    track_rear: float
    tire_radius: float
    steering_ratio: float
    front_axle_stiffness: float | None = None
    rear_axle_stiffness: float | None = None
    front_axle_stiffness_std: float = 0.0
    rear_axle_stiffness_std: float = 0.0
    roll_gradient_deg_per_g: float | None = None
    name: str | None = None

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "name" or (value is None and f.name in (FRONT_KEY, REAR_KEY, ROLL_KEY)):
                continue
            ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
            if not ok or value < 0 or (value == 0 and not f.name.endswith("_std")):
                raise InvalidParameterError(f"EstimatorVehicle.{f.name} must be a positive finite number: {value!r}")
        if (self.front_axle_stiffness is None) != (self.rear_axle_stiffness is None):
            raise InvalidParameterError(
                "give both front_axle_stiffness and rear_axle_stiffness [N/rad], or neither (then the estimator "
                "uses its prior); one alone cannot set the car's balance"
            )
        for key in (FRONT_KEY, REAR_KEY):
            value, std = getattr(self, key), getattr(self, key + "_std")
            if value is not None and std > value:
                raise InvalidParameterError(f"{key}_std = {std:g} N/rad is larger than {key} = {value:g} N/rad")

    @property
    def wheelbase(self) -> float:
        """lf + lr [m]."""
        return self.lf + self.lr

    @property
    def prior_stiffness(self) -> tuple[float, float]:
        """(C_f, C_r) [N/rad] of the estimators' prior: ``START_PER_LOAD`` times each axle's static load."""
        weight = self.mass * G
        return START_PER_LOAD * weight * self.lr / self.wheelbase, START_PER_LOAD * weight * self.lf / self.wheelbase

    def without_stiffness(self) -> EstimatorVehicle:
        """The same car with no axle stiffness given (what an identification starts from)."""
        none = dict.fromkeys(STIFFNESS_FIELDS)
        return replace(self, **none, front_axle_stiffness_std=0.0, rear_axle_stiffness_std=0.0)

    @property
    def stiffness_given(self) -> bool:
        """Whether the user gave the axle stiffnesses."""
        return self.rear_axle_stiffness is not None

    @classmethod
    def load(cls, arg) -> EstimatorVehicle:
        """From a catalog name, a params.json path, a dict or a ``VehicleParams`` (``vehicle_file.vehicle_params``
        reads and range-checks them). A catalog car's simulator stiffness is not read: give it to use it. A rear
        axle stiffness alone takes the front at the prior's ratio (``identify.given_stiffness``).

        Raises:
            VehicleError: unknown name, unreadable file, missing or non-physical parameters, a front stiffness
                alone or a std larger than its value.
        """
        if isinstance(arg, EstimatorVehicle):
            return arg
        params = vehicle_params(arg)
        name = getattr(arg, "name", None) or (arg.get("name") if isinstance(arg, dict) else None)
        if name is None and isinstance(arg, str) and arg in CATALOG:
            name = arg
        values = {f.name: params[f.name] for f in fields(cls) if f.name in params}
        try:
            if REAR_KEY in values and FRONT_KEY not in values:  # the front at the prior's ratio
                start_f, start_r = cls(**{k: values[k] for k in VEHICLE_PARAMS}).prior_stiffness
                values[FRONT_KEY] = values[REAR_KEY] * start_f / start_r
            return cls(**values, name=name and str(name))
        except InvalidParameterError as err:
            raise VehicleError(str(err)) from err

    def to_dict(self) -> dict[str, float]:
        """The parameters as a dict, as ``load`` reads them back: the stiffness keys only where given, their std
        only where not 0."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "name"}
        return {k: v for k, v in out.items() if v is not None and not (k.endswith("_std") and v == 0)}
