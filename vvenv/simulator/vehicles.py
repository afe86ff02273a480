"""Vehicle parameters, the catalog of the paper's cars, and random physically consistent vehicles.

Units are SI and given in brackets on every field. The body frame is ISO 8855: x forward, y left, z up,
origin at the centre of gravity (CG).
"""

from __future__ import annotations

import enum
import math
from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np

from vvenv.errors import InvalidParameterError, unknown

G = 9.81  # gravitational acceleration [m/s^2]
AIR_DENSITY = 1.2  # [kg/m^3], sea level at 20 C
WHEELS = ("fl", "fr", "rl", "rr")  # the order of every per-wheel quantity: front left, front right, rear ...
WHEEL_SIDE = (1.0, -1.0, 1.0, -1.0)  # +1 left wheels, -1 right wheels (body y points left)


class Drivetrain(str, enum.Enum):
    """Which wheels the powertrain drives. PER_WHEEL: one motor per wheel, commanded independently."""

    FWD = "fwd"
    RWD = "rwd"
    AWD = "awd"
    PER_WHEEL = "per_wheel"


@dataclass(frozen=True)
class TireParams:
    """A vehicle's tires: stiffness, load dependence, transients, trail and rolling radius (``vvenv.simulator.tire``).

    Defaults: the TNO 205/60R15 passenger tire (Delft-Tyre property file, Pacejka, *Tire and Vehicle Dynamics*,
    3rd ed. 2012, appendix 3), evaluated at its nominal load; :data:`TIRE_CLASSES` holds the values per
    vehicle class.

    Attributes:
        long_stiffness: multiplier on the surface's longitudinal B [-] (1.2: K_x/F_z = 22.8 per unit slip on
            dry; TNO 21.7, Conti 225/50R18 32.2).
        cornering_stiffness: K_y/F_z at the nominal load on dry [1/rad] (TNO: 13.3 = 0.233 /deg).
        load_sensitivity: d(mu)/d(dfz) with dfz = (Fz - Fz0)/Fz0 [-]; negative for real tires (TNO -0.073,
            Conti -0.37 to -0.19).
        nominal_load: Fz0, the load at which mu equals the surface's mu [N].
        relaxation_length: lateral relaxation length [m] (first-order lag of the slip angle); 0 turns it off
            (TNO: 0.34 m at Fz0).
        relaxation_length_long: longitudinal relaxation length [m]; 0 (off) by default: the wheel-spin update
            and ABS act on the instantaneous slip.
        cornering_saturation: p_Ky2 of the load saturation of the cornering stiffness [-]; 0 turns it off
            (``vvenv.simulator.tire.lateral_stiffness_factor``; 2.07 fits the TNO K_y(F_z) curve with the
            load_sensitivity above).
        pneumatic_trail: pneumatic trail at small slip and the nominal load [m], proportional to the load
            (TNO: 28 mm).
        vertical_stiffness: C_z [N/m] (TNO: 209.7 kN/m).
        radius_b, radius_d, radius_f: MF-Swift effective rolling radius coefficients BREFF, DREFF, FREFF [-]
            (TNO: 8.39, 0.2587, 0.0736).
        radius_speed_coefficient: Q_V1, growth of the free radius with speed [-] (TNO: 7.7e-4: +0.22 % at
            100 km/h).
    """

    long_stiffness: float = 1.2
    cornering_stiffness: float = 13.3
    load_sensitivity: float = -0.12
    nominal_load: float = 4500.0
    relaxation_length: float = 0.34
    relaxation_length_long: float = 0.0
    cornering_saturation: float = 2.07
    pneumatic_trail: float = 0.028
    vertical_stiffness: float = 209.7e3
    radius_b: float = 8.39
    radius_d: float = 0.2587
    radius_f: float = 0.0736
    radius_speed_coefficient: float = 7.7e-4

    def __post_init__(self):
        for name, value in vars(self).items():
            _require(math.isfinite(value), f"tire {name} must be finite, got {value}")
        _require(self.long_stiffness > 0, "tire long_stiffness must be > 0")
        _require(2.0 <= self.cornering_stiffness <= 40.0, "tire cornering_stiffness must be in [2, 40] /rad")
        _require(-0.5 <= self.load_sensitivity <= 0.0, "tire load_sensitivity must be in [-0.5, 0]")
        _require(self.nominal_load > 0, "tire nominal_load must be > 0 N")
        _require(self.relaxation_length >= 0, "tire relaxation_length must be >= 0 m")
        _require(self.relaxation_length_long >= 0, "tire relaxation_length_long must be >= 0 m")
        _require(self.cornering_saturation >= 0, "tire cornering_saturation must be >= 0")
        _require(0 <= self.pneumatic_trail < 0.2, "tire pneumatic_trail must be in [0, 0.2) m")
        _require(self.vertical_stiffness > 1e4, "tire vertical_stiffness must be > 1e4 N/m")
        _require(0 <= self.radius_speed_coefficient < 0.01, "tire radius_speed_coefficient must be in [0, 0.01)")


_DEG = 180.0 / math.pi  # per-degree values in per-radian units
# Tire values per vehicle class (the rest as TireParams' TNO defaults):
# - passenger: the TNO 205/60R15 passenger tire itself (K_y/F_z 0.233 /deg; sigma_alpha 0.34 m).
# - suv: 0.19 /deg, the top of Gillespie's radial passenger-tire range (0.11-0.19 /deg; Gillespie,
#   *Fundamentals of Vehicle Dynamics*, SAE 1992, pp. 347-355): taller all-season tires; sigma 0.5 m, inside
#   the 0.3-0.8 m of DESIGN.md section 5 (MF-Swift sigma = K_y / carcass stiffness grows with tire size:
#   Conti 225/50R18 0.94 m).
# - pickup: 0.15 /deg, Gillespie's typical radial value (LT tires: taller sidewall, higher pressure; no LT
#   property file was found); sigma 0.6 m.
TIRE_CLASSES: dict[str, dict[str, float]] = {
    "passenger": {},
    "suv": {"cornering_stiffness": 0.19 * _DEG, "relaxation_length": 0.5},
    "pickup": {"cornering_stiffness": 0.15 * _DEG, "relaxation_length": 0.6},
}
# Steering-system compliance: 0.5-1.5 deg of road-wheel angle per kN m of aligning torque (both wheels'
# torques through the rack) for production cars (race.software, "Tyre torque compliance"); the middle.
STEERING_COMPLIANCE = math.radians(1.0) / 1000.0  # [rad/(N m)]
CASTER_TRAIL = 0.02  # mechanical trail [m], typical 15-30 mm for passenger cars (estimate)
# Lateral-force compliance steer, toward understeer: 0.3 deg/g at the front axle and 0.1 deg/g at the rear,
# the understeer budget of Bundorf & Leffert (SAE 760713, 1976; as tabulated in "Bundorf analysis"): the
# road-wheel angle per unit of a wheel's lateral force over its static load [rad].
LATERAL_COMPLIANCE_STEER = (math.radians(0.3), math.radians(0.1))  # (front, rear) [rad per (F_y / F_z)]


@dataclass(frozen=True)
class VehicleParams:
    """A full-size car as the simulator and the estimators see it. Construction refuses non-physical values."""

    name: str
    mass: float  # total mass [kg]
    yaw_inertia: float  # I_z about the CG [kg m^2]
    lf: float  # CG to front axle [m]
    lr: float  # CG to rear axle [m]
    track_front: float  # front track width [m]
    track_rear: float  # rear track width [m]
    cg_height: float  # CG height above ground at rest [m]
    tire_radius: float  # effective rolling radius R_eff [m]
    drivetrain: Drivetrain
    max_drive_torque: float  # per driven wheel [N m]
    max_brake_torque: float  # per wheel [N m]
    spring_front: float  # wheel rate per front corner [N/m]
    spring_rear: float  # wheel rate per rear corner [N/m]
    damper_front: float  # per front corner [N s/m]
    damper_rear: float  # per rear corner [N s/m]
    roll_stiffness: float  # total roll stiffness, springs and anti-roll bars [N m/rad]
    roll_stiffness_front_share: float  # front share of roll stiffness [-]
    roll_inertia: float  # I_x about the CG [kg m^2]
    pitch_inertia: float  # I_y about the CG [kg m^2]
    wheel_inertia: float = 1.5  # spin inertia per wheel, drivetrain share included [kg m^2]
    max_speed: float = 69.0  # top speed [m/s]; the powertrain cuts drive torque above max_speed / R_eff
    steering_ratio: float = 16.0  # steering-wheel angle / road-wheel angle [-]
    max_road_wheel_angle: float = math.radians(35.0)  # [rad]
    max_steer_rate: float = math.radians(60.0)  # road-wheel angle rate limit [rad/s]
    awd_front_share: float = 0.4  # AWD: front share of drive torque [-]
    brake_front_share: float = 0.65  # front share of brake torque [-]
    anti_dive: float = 0.3  # front pitch geometry, share of braking pitch moment not taken by springs [-]
    anti_squat: float = 0.3  # rear pitch geometry, likewise for drive and braking at the rear [-]
    roll_steer_front: float = 0.12  # front road-wheel angle per rad of axle roll, toward understeer [rad/rad]
    roll_steer_rear: float = 0.04  # rear road-wheel angle per rad of axle roll, toward understeer [rad/rad]
    drag_area: float = 0.7  # C_d * A [m^2]
    rolling_resistance: float = 0.012  # rolling resistance coefficient [-]
    body_width: float = 1.85  # [m]; ISO cone lanes are sized from it
    body_length: float = 4.9  # [m]
    body_height: float = 1.45  # [m]
    vehicle_class: str = "passenger"  # passenger, suv or pickup: picks the class-typical tires
    steering_compliance: float = STEERING_COMPLIANCE  # front road-wheel angle per axle aligning torque [rad/(N m)]
    caster_trail: float = CASTER_TRAIL  # mechanical trail of the front wheels [m]
    compliance_steer_front: float = LATERAL_COMPLIANCE_STEER[0]  # front toe-out per F_y/F_z,static [rad]
    compliance_steer_rear: float = LATERAL_COMPLIANCE_STEER[1]  # rear steer with the turn per F_y/F_z [rad]
    tire: TireParams = field(default_factory=TireParams)
    source: str = ""  # where the values come from

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in (float, "float") and (isinstance(value, bool) or not isinstance(value, float | int)):
                raise InvalidParameterError(f"vehicle {self.name!r}: {f.name} must be a number, got {value!r}")
            if isinstance(value, float | int) and not isinstance(value, bool) and not math.isfinite(value):
                raise InvalidParameterError(f"vehicle {self.name!r}: {f.name} must be finite, got {value}")
        positive = (
            "mass yaw_inertia roll_inertia pitch_inertia lf lr track_front track_rear cg_height tire_radius "
            "max_drive_torque max_brake_torque spring_front spring_rear damper_front damper_rear roll_stiffness "
            "wheel_inertia max_speed steering_ratio max_road_wheel_angle max_steer_rate body_width body_length body_height"
        ).split()
        for name in positive:
            if getattr(self, name) <= 0:
                raise InvalidParameterError(f"vehicle {self.name!r}: {name} must be > 0, got {getattr(self, name)}")
        for name in "roll_stiffness_front_share awd_front_share brake_front_share anti_dive anti_squat".split():
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise InvalidParameterError(f"vehicle {self.name!r}: {name} must be in [0, 1]")
        if not (-0.5 <= self.roll_steer_front <= 0.5 and -0.5 <= self.roll_steer_rear <= 0.5):
            raise InvalidParameterError(f"vehicle {self.name!r}: roll steer coefficients must be in [-0.5, 0.5]")
        if self.vehicle_class not in TIRE_CLASSES:
            raise unknown("vehicle class", self.vehicle_class, TIRE_CLASSES)
        if not (0.0 <= self.steering_compliance < 1e-4 and 0.0 <= self.caster_trail < 0.1):
            raise InvalidParameterError(
                f"vehicle {self.name!r}: steering_compliance must be in [0, 1e-4) rad/(N m) and caster_trail in "
                f"[0, 0.1) m"
            )
        if not (0.0 <= self.compliance_steer_front < 0.05 and 0.0 <= self.compliance_steer_rear < 0.05):
            raise InvalidParameterError(
                f"vehicle {self.name!r}: compliance steer coefficients must be in [0, 0.05) rad"
            )
        if self.drag_area < 0 or self.rolling_resistance < 0:
            raise InvalidParameterError(f"vehicle {self.name!r}: drag_area and rolling_resistance must be >= 0")
        if self.max_road_wheel_angle >= math.radians(60):
            raise InvalidParameterError(f"vehicle {self.name!r}: max_road_wheel_angle must be < 60 deg")
        if self.cg_height <= self.tire_radius * 0.5 or self.cg_height > 2 * max(self.track_front, self.track_rear):
            raise InvalidParameterError(f"vehicle {self.name!r}: cg_height {self.cg_height} m is not plausible")
        if not isinstance(self.drivetrain, Drivetrain):
            valid = {d.value: d for d in Drivetrain}
            if self.drivetrain not in valid:
                raise unknown("drivetrain", self.drivetrain, valid)
            object.__setattr__(self, "drivetrain", valid[self.drivetrain])
        if isinstance(self.tire, dict):
            object.__setattr__(self, "tire", TireParams(**self.tire))
        # Perpendicular-axis bound of a rigid body: each principal inertia <= sum of the other two.
        ix, iy, iz = self.roll_inertia, self.pitch_inertia, self.yaw_inertia
        if ix > iy + iz or iy > ix + iz or iz > ix + iy:
            raise InvalidParameterError(f"vehicle {self.name!r}: inertias violate the triangle inequality")

    @property
    def wheelbase(self) -> float:
        """L = lf + lr [m]."""
        return self.lf + self.lr

    @property
    def track_mean(self) -> float:
        """Mean track width T_w [m] (paper Eq. 3)."""
        return 0.5 * (self.track_front + self.track_rear)

    def static_axle_load(self) -> tuple[float, float]:
        """Static normal load per front and per rear wheel on flat ground [N]."""
        w = self.mass * G
        return 0.5 * w * self.lr / self.wheelbase, 0.5 * w * self.lf / self.wheelbase

    def drive_shares(self) -> tuple[float, float, float, float]:
        """Share of a total drive torque per wheel (FL, FR, RL, RR) [-]; open differentials split equally."""
        if self.drivetrain is Drivetrain.FWD:
            return 0.5, 0.5, 0.0, 0.0
        if self.drivetrain is Drivetrain.RWD:
            return 0.0, 0.0, 0.5, 0.5
        f = self.awd_front_share if self.drivetrain is Drivetrain.AWD else 0.5
        return 0.5 * f, 0.5 * f, 0.5 * (1 - f), 0.5 * (1 - f)

    def drive_torques(self, throttle: float = 1.0) -> tuple[float, float, float, float]:
        """Per-wheel drive torque [N m] at ``throttle`` (1: full): the drivetrain's split scaled so that the
        most loaded driven wheel gets the vehicle's maximum at full throttle."""
        shares = self.drive_shares()
        top = max(shares)
        return tuple(throttle * self.max_drive_torque * s / top for s in shares)

    def to_dict(self) -> dict:
        """Plain-JSON form (enums as strings), the inverse of :func:`vehicle_from_dict`."""
        d = asdict(self)
        d["drivetrain"] = self.drivetrain.value
        return d


def vehicle_from_dict(d: dict) -> VehicleParams:
    """Build a VehicleParams from :meth:`VehicleParams.to_dict` output; unknown keys are an error."""
    names = {f.name for f in fields(VehicleParams)}
    extra = set(d) - names
    if extra:
        raise InvalidParameterError(f"unknown vehicle parameters {sorted(extra)}; valid: {sorted(names)}")
    d = dict(d)
    if isinstance(d.get("tire"), dict):
        d["tire"] = TireParams(**d["tire"])
    return VehicleParams(**d)


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise InvalidParameterError(message)


def _car(
    name: str,
    mass: float,
    lf: float,
    lr: float,
    track_front: float,
    track_rear: float,
    cg_height: float,
    tire_radius: float,
    drivetrain: Drivetrain,
    source: str,
    max_drive_torque: float | None = None,
    yaw_inertia: float | None = None,
    ride_hz: tuple[float, float] = (1.25, 1.4),
    roll_gradient_deg_per_g: float = 4.5,
    vehicle_class: str = "passenger",
    tire: dict | None = None,
    **extra,
) -> VehicleParams:
    """Build a catalog car from published specifications, deriving what spec sheets do not give.

    Derived (stated so a reader can check): yaw inertia from a dynamic index k^2/(lf*lr) = 1 when not given;
    roll and pitch inertia from the yaw inertia by typical ratios 0.25 and 0.9; wheel rates from ride
    frequencies (front, rear) [Hz] on the sprung corner mass (90 % of the static corner load); dampers at
    30 % of critical; roll stiffness from a roll gradient [deg/g] about the ground (the simulator's roll axis);
    peak drive torque per driven wheel, when not given, at 80 % of what its static load transmits on dry
    asphalt (a first-gear figure that traction control would allow); tires of the class
    (:data:`TIRE_CLASSES`, ``tire`` overrides) with the nominal load a quarter of the car's weight.
    """
    L = lf + lr
    iz = yaw_inertia if yaw_inertia is not None else mass * lf * lr
    m_front_corner = 0.9 * 0.5 * mass * lr / L
    m_rear_corner = 0.9 * 0.5 * mass * lf / L
    k_f = m_front_corner * (2 * math.pi * ride_hz[0]) ** 2
    k_r = m_rear_corner * (2 * math.pi * ride_hz[1]) ** 2
    arm = cg_height  # roll moment arm: the simulator applies tire forces at the ground [m]
    gradient = math.radians(roll_gradient_deg_per_g) / G  # [rad per m/s^2]
    roll = mass * arm * (1.0 / gradient + G)
    if max_drive_torque is None:
        corner_load = 0.5 * mass * G * min(lr, lf) / L
        max_drive_torque = 0.8 * corner_load * tire_radius
    params = dict(
        name=name,
        mass=mass,
        yaw_inertia=iz,
        lf=lf,
        lr=lr,
        track_front=track_front,
        track_rear=track_rear,
        cg_height=cg_height,
        tire_radius=tire_radius,
        drivetrain=drivetrain,
        max_drive_torque=max_drive_torque,
        max_brake_torque=3500.0,
        spring_front=k_f,
        spring_rear=k_r,
        damper_front=0.3 * 2 * math.sqrt(k_f * m_front_corner),
        damper_rear=0.3 * 2 * math.sqrt(k_r * m_rear_corner),
        roll_stiffness=roll,
        roll_stiffness_front_share=0.6,
        roll_inertia=0.25 * iz,
        pitch_inertia=0.9 * iz,
        vehicle_class=vehicle_class,
        tire=TireParams(nominal_load=0.25 * mass * G, **{**TIRE_CLASSES[vehicle_class], **(tire or {})}),
        source=source,
    )
    params.update(extra)
    return VehicleParams(**params)


_TABLE3 = "paper Table 3 (mass, I_z, lf, lr, front track, R_eff)"
CATALOG: dict[str, VehicleParams] = {
    v.name: v
    for v in (
        # --- Table 3 of the paper, exactly; the rest from public specifications of the named car.
        _car(
            "e_class_sedan",
            1800,
            1.18,
            1.35,
            1.56,
            1.60,
            0.55,
            0.34,
            Drivetrain.RWD,
            yaw_inertia=2587,
            body_width=1.85,
            body_length=4.92,
            body_height=1.47,
            source=_TABLE3 + "; rear track, CG height, body from Mercedes E-Class W212 data",
        ),
        _car(
            "e_class_suv",
            2249,
            1.40,
            1.70,
            1.70,
            1.70,
            0.72,
            0.38,
            Drivetrain.AWD,
            vehicle_class="suv",
            yaw_inertia=5657,
            body_width=1.93,
            body_length=4.82,
            body_height=1.80,
            ride_hz=(1.15, 1.3),
            roll_gradient_deg_per_g=5.5,
            drag_area=1.0,
            source=_TABLE3 + "; CarSim E-Class SUV class data for the rest",
        ),
        _car(
            "equinox",
            2270,
            1.42,
            1.44,
            1.62,
            1.62,
            0.62,
            0.34,
            Drivetrain.AWD,
            vehicle_class="suv",
            yaw_inertia=4605,
            body_width=1.84,
            body_length=4.65,
            body_height=1.66,
            awd_front_share=0.5,
            roll_gradient_deg_per_g=5.0,
            drag_area=0.9,
            source=_TABLE3 + "; electric Chevrolet Equinox AWD (front and rear motors)",
        ),
        # --- Simulation fleet of Section 3.1.
        _car(
            "c_class_sedan",
            1550,
            1.36,
            1.48,
            1.59,
            1.55,
            0.53,
            0.315,
            Drivetrain.RWD,
            body_width=1.81,
            body_length=4.69,
            body_height=1.44,
            source="Mercedes C-Class W205 (C300): 1550 kg, wheelbase 2.84 m, 52/48, tracks 1.59/1.55, 225/50R17",
        ),
        _car(
            "escalade",
            2650,
            1.41,
            1.54,
            1.74,
            1.74,
            0.75,
            0.40,
            Drivetrain.AWD,
            vehicle_class="suv",
            body_width=2.06,
            body_length=5.18,
            body_height=1.89,
            ride_hz=(1.1, 1.25),
            roll_gradient_deg_per_g=6.0,
            drag_area=1.3,
            source="Chevrolet/Cadillac Escalade 2015: 2650 kg, wheelbase 2.95 m, 52/48, track 1.74, 285/45R22",
        ),
        # --- Experimental test cars.
        _car(
            "cadillac_cts",
            1720,
            1.45,
            1.46,
            1.60,
            1.60,
            0.54,
            0.33,
            Drivetrain.RWD,
            body_width=1.83,
            body_length=4.97,
            body_height=1.45,
            source="Cadillac CTS 2014: 1720 kg, wheelbase 2.91 m, 50/50, track 1.60, 245/40R18",
        ),
        _car(
            "cadillac_ats",
            1540,
            1.36,
            1.41,
            1.51,
            1.55,
            0.52,
            0.32,
            Drivetrain.RWD,
            body_width=1.81,
            body_length=4.64,
            body_height=1.42,
            source="Cadillac ATS 2013: 1540 kg, wheelbase 2.78 m, 51/49, tracks 1.51/1.55, 225/45R17",
        ),
        _car(
            "buick_enclave",
            2300,
            1.40,
            1.62,
            1.72,
            1.72,
            0.68,
            0.37,
            Drivetrain.PER_WHEEL,
            vehicle_class="suv",
            max_drive_torque=2100.0,
            body_width=2.0,
            body_length=5.19,
            body_height=1.78,
            max_brake_torque=2100.0 + 2000.0,
            roll_gradient_deg_per_g=5.5,
            drag_area=1.0,
            source="paper Sec. 4.2: electrified Buick Enclave, four motors of +-2100 N m; "
            "Buick Enclave 2018 (2050 kg + electrification), wheelbase 3.02 m, track 1.72, 255/55R20",
        ),
        # --- Unseen vehicles of Section 4.1.3 (never in training).
        _car(
            "midsize_sedan",
            1550,
            1.10,
            1.725,
            1.58,
            1.58,
            0.54,
            0.33,
            Drivetrain.FWD,
            body_width=1.84,
            body_length=4.88,
            body_height=1.45,
            source="mid-size FWD sedan (Toyota Camry 2018 class): 1550 kg, wheelbase 2.825 m, 61/39, 235/45R18",
        ),
        _car(
            "compact_suv",
            1600,
            1.12,
            1.54,
            1.60,
            1.61,
            0.64,
            0.35,
            Drivetrain.AWD,
            vehicle_class="suv",
            body_width=1.86,
            body_length=4.60,
            body_height=1.68,
            awd_front_share=0.6,
            roll_gradient_deg_per_g=5.5,
            drag_area=0.85,
            source="compact AWD SUV (Honda CR-V 2017 class): 1600 kg, wheelbase 2.66 m, 58/42, 235/60R18",
        ),
        _car(
            "pickup_truck",
            2250,
            1.58,
            2.10,
            1.71,
            1.71,
            0.75,
            0.41,
            Drivetrain.RWD,
            vehicle_class="pickup",
            body_width=2.03,
            body_length=5.89,
            body_height=1.96,
            ride_hz=(1.2, 1.5),
            roll_gradient_deg_per_g=6.5,
            drag_area=1.35,
            source="full-size RWD pickup (Ford F-150 2018 class): 2250 kg, wheelbase 3.68 m, 57/43, 275/65R18",
        ),
    )
}
SIMULATION_FLEET = ("e_class_suv", "c_class_sedan", "escalade")  # paper Section 3.1
UNSEEN_VEHICLES = ("midsize_sedan", "compact_suv", "pickup_truck")  # paper Section 4.1.3


def get_vehicle(name: str | VehicleParams) -> VehicleParams:
    """Return the catalog vehicle ``name``, or a VehicleParams unchanged."""
    if isinstance(name, VehicleParams):
        return name
    if not isinstance(name, str):
        raise InvalidParameterError(
            f"vehicle must be a catalog name ({', '.join(sorted(CATALOG))}) or a VehicleParams, got a "
            f"{type(name).__name__} (a dict of parameters: vehicle_from_dict(params))"
        )
    if name not in CATALOG:
        raise unknown("vehicle", name, CATALOG)
    return CATALOG[name]


@dataclass(frozen=True)
class Population:
    """The ranges ``sample_vehicle`` draws from (uniform unless stated; closed intervals).

    Attributes:
        mass [kg], wheelbase [m], front_share: the front axle's share of the weight l_r / L [-], track [m],
        cg_height [m], radius: R_eff [m], cornering_stiffness: the tires' K_y / F_z at nominal load on dry in
        units of ``stiffness_unit`` [1/rad] (drawn uniformly in its logarithm when ``log_stiffness``),
        relaxation_length [m].
    """

    mass: tuple[float, float]
    wheelbase: tuple[float, float]
    front_share: tuple[float, float]
    track: tuple[float, float]
    cg_height: tuple[float, float]
    radius: tuple[float, float]
    cornering_stiffness: tuple[float, float]
    relaxation_length: tuple[float, float] = (0.3, 0.8)
    log_stiffness: bool = False
    stiffness_unit: float = 1.0


# The fleet of the paper's passenger cars and light trucks (the ``extended`` campaign): Gillespie's radial range up
# to his low-profile tires, 0.11-0.30 /deg (Fundamentals of Vehicle Dynamics, SAE 1992, pp. 347-355).
PASSENGER = Population(
    mass=(1200, 2800),
    wheelbase=(2.5, 3.7),
    front_share=(0.48, 0.62),
    track=(1.5, 1.75),
    cg_height=(0.5, 0.8),
    radius=(0.30, 0.42),
    cornering_stiffness=(0.11, 0.30),
    stiffness_unit=_DEG,  # drawn per degree, as published
)
# The fleet that spans real cars and tires (the ``fleet`` training campaign and ``far``): 900-3000 kg, the CG at
# 35-65 % of the wheelbase from the front, tracks down to the 1.35 m of a 1960s race car (the Ferrari 250 LM of
# shared/real), and tire K_y / F_z from soft LT / all-season tires, 7 /rad (Gillespie's 0.11-0.19 /deg radial
# range is 6.3-10.9 /rad), to ultra-high-performance and race tires, 24 /rad (identified effective rear-axle
# stiffness of a UHP-tired hatchback ~21.7 /rad, CommonRoad's Pacejka multi-body model 21.9 /rad, issue 17). The
# compliance steer takes the front axle's effective value below the tire's and the rear one above it: the
# effective axle stiffness per load of the fleet's 20 cars spans 6.1-17.4 /rad (front) and 8.3-25.6 /rad (rear).
# Drawn in log: as many soft as stiff cars.
WIDE = Population(
    mass=(900, 3000),
    wheelbase=(2.3, 3.7),
    front_share=(0.35, 0.65),
    track=(1.35, 1.75),
    cg_height=(0.45, 0.8),
    radius=(0.28, 0.42),
    cornering_stiffness=(7.0, 24.0),
    log_stiffness=True,
)
# Beyond the training range at both ends (the ``outside`` group, extrapolation measured): softer than any tire
# WIDE draws (4.5-6 /rad: worn winter tires) and stiffer (29-34 /rad: slicks).
OUTSIDE_SOFT = replace(WIDE, cornering_stiffness=(4.5, 6.0))
OUTSIDE_STIFF = replace(WIDE, cornering_stiffness=(29.0, 34.0))
POPULATIONS = {"passenger": PASSENGER, "wide": WIDE, "outside_soft": OUTSIDE_SOFT, "outside_stiff": OUTSIDE_STIFF}


def sample_vehicle(rng: np.random.Generator, name: str = "random", population: Population = PASSENGER) -> VehicleParams:
    """Draw a random, physically consistent passenger car or light truck from ``population``'s ranges.

    Independent draws (``PASSENGER``'s ranges): mass 1200-2800 kg, wheelbase 2.5-3.7 m, front weight share
    0.48-0.62, track 1.5-1.75 m, CG height 0.5-0.8 m, R_eff 0.30-0.42 m, drivetrain; the class (passenger, suv,
    pickup) and, within the published ranges, the tires' cornering stiffness per load (0.11-0.30 /deg:
    Gillespie's radial range up to his low-profile tires), lateral relaxation length (0.3-0.8 m, DESIGN.md
    section 5) and the steering compliance (0.5-1.5 deg/kN m). The rest is derived as for the catalog cars (yaw
    inertia from a dynamic index 0.85-1.1), so every draw satisfies the same construction checks. ``WIDE``
    spans real cars and tires (its docstring), with the same sequence of draws.
    """
    p = population
    mass = rng.uniform(*p.mass)
    wheelbase = rng.uniform(*p.wheelbase)
    front_share = rng.uniform(*p.front_share)
    lf = wheelbase * (1 - front_share)
    lr = wheelbase - lf
    track = rng.uniform(*p.track)
    cg_height = rng.uniform(*p.cg_height)
    radius = rng.uniform(*p.radius)
    drivetrain = (Drivetrain.FWD, Drivetrain.RWD, Drivetrain.AWD)[rng.integers(3)]
    vehicle_class = ("passenger", "suv", "pickup")[rng.integers(3)]
    lo, hi = p.cornering_stiffness
    stiffness = math.exp(rng.uniform(math.log(lo), math.log(hi))) if p.log_stiffness else rng.uniform(lo, hi)
    stiffness *= p.stiffness_unit
    tire = {"cornering_stiffness": stiffness, "relaxation_length": rng.uniform(*p.relaxation_length)}
    return _car(
        name,
        mass,
        lf,
        lr,
        track,
        track,
        cg_height,
        radius,
        drivetrain,
        yaw_inertia=mass * lf * lr * rng.uniform(0.85, 1.1),
        roll_gradient_deg_per_g=rng.uniform(4.0, 7.0),
        body_width=track + rng.uniform(0.2, 0.35),
        body_length=wheelbase + rng.uniform(1.7, 2.3),
        vehicle_class=vehicle_class,
        tire=tire,
        steering_compliance=math.radians(rng.uniform(0.5, 1.5)) / 1000.0,
        source="sample_vehicle (random draw)" if p is PASSENGER else f"sample_vehicle ({_population_name(p)} draw)",
    )


def _population_name(population: Population) -> str:
    return next((k for k, v in POPULATIONS.items() if v == population), "custom")


def with_overrides(vehicle: VehicleParams, **changes) -> VehicleParams:
    """A copy of ``vehicle`` with some fields changed (checked again)."""
    return replace(vehicle, **changes)
