"""The vehicle simulator: one pybullet chassis, four raycast wheels, Magic Formula tires, 100 Hz sensors.

Model (per physics sub-step of ``physics_dt`` seconds, ``VehicleSim._substep``, on the chassis state
(position, orientation, linear and angular velocity) read once per sub-step by ``_read_state``). Stages 1 to 6
are the functions of the compiled kernel ``kernel.c`` (``vvenv.simulator.kernel``, its one implementation),
named here; Python casts the rays and applies the result:

1. ``vv_rays``: one ray per wheel along the body's -z axis from the suspension mount; the hit gives the
   suspension length, the ground normal and the body (hence the surface and its friction).
2. ``suspension_loads``: normal load per wheel: spring + damper + bump stop + anti-roll bar (roll stiffness
   split front/rear) + the pitch-geometry (anti-dive / anti-squat) share of the wheel's longitudinal force.
3. ``road_wheel_angles``: rate-limited steering, Ackermann split, roll steer of both axles.
4. ``tire_forces``: slips in the wheel frame projected on the ground plane: kappa = (omega R - Vx)/max(|Vx|,
   v_low), tan(alpha) = Vy/max(|Vx|, v_low), optionally lagged over the tire's relaxation length; Magic
   Formula forces with combined slip (``vvenv.simulator.tire``). A braked wheel at standstill holds the car
   with a tread spring ("hold anchor", ``hold_anchor``) bounded by the tire's friction, so a braked car on a
   grade does not creep (the slip model alone is viscous at rest). The ground reactions (normal load along
   the ground normal, tire forces in the ground plane) are summed into one force and one moment about the CG.
5. ``aero_drag``: aerodynamic drag at the CG, added to that force.
6. ``wheel_spin``: I_w d(omega)/dt = T_drive - R Fx - T_brake, integrated linearly implicitly in Fx, with the
   brake (and rolling resistance) as Coulomb friction that can hold the wheel at exactly zero speed. The
   implicit update includes the ground's motion over the step (the chassis acceleration of this step's
   forces), or the stiff wheel would lag an accelerating car. Wheels off the ground spin free.
7. The force and moment are applied as one external force and one torque; pybullet integrates the rigid
   body (gravity included) in 3D (``stepSimulation``).

Sensors are sampled every ``substeps`` sub-steps (``vv_sample``, the ideal values at the CG, then the
``SensorModel``): specific force R^T (dv/dt - g) from the change of the world velocity over the sample period,
body angular rates, wheel speeds, steering-wheel angle and torques.
Frames: world z up; body x forward, y left, z up (ISO 8855); wheels ordered FL, FR, RL, RR.
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from vvenv.errors import InvalidCommandError, InvalidParameterError, ResetNeededError, SimulationDivergedError
from vvenv.simulator.kernel import CURVE_SIZE, SIZE, Car, kernel
from vvenv.simulator.sensors import CHANNEL_NAMES, SensorConfig, SensorModel
from vvenv.simulator.surfaces import Surface
from vvenv.simulator.tire import curves, pneumatic_trail
from vvenv.simulator.track import GROUND_GROUP, VEHICLE_GROUP, Track, flat_track
from vvenv.simulator.vehicles import AIR_DENSITY, G, VehicleParams, get_vehicle

STATIC_SUSPENSION_LENGTH = 0.15  # mount to wheel centre at rest [m]
_RUNS = (  # contiguous runs of vv_car fields the hot path packs or unpacks in one struct call
    ("state", "pos", "R"),  # written per sub-step: the chassis state
    ("hits", "hit_body", "hit_normal"),  # written per sub-step: the four ray hits
    ("command", "steer_target", "brake"),  # written per sample
    ("rays", "ray_from", "ray_to"),  # read per sub-step
    ("applied", "force", "torque"),  # read per sub-step
    ("wheels", "radius", "road_wheel"),  # read per sample: radius, omega, locked, steer, road_wheel
    ("outputs", "out_kappa", "body_alpha"),  # read per sample: the per-wheel truth, the ideal sample
)


@dataclass(frozen=True)
class SimConfig:
    """Integration settings.

    Attributes:
        physics_dt: physics sub-step [s], at most 2 ms (parking manoeuvres are noisy above that).
        sensor_rate_hz: sensor sample rate [Hz]; 1/(rate*dt) must be an integer.
        v_low: floor of the slip denominators [m/s]; keeps slips finite at standstill.
        hold_speed: contact speed below which a braked, locked wheel anchors [m/s].
        tire_radius_spread: std of each wheel's offset of the effective rolling radius from the catalog's
            R_eff, drawn per episode [-]: inflation pressure (-25 % pressure, the TPMS warning threshold of
            FMVSS 138, gives about -0.6 %, TNO 205/60R15), wear and tolerance; 0.5 % (an estimate from these),
            so that wheels differ by about a percent; 0 for identical wheels.
    """

    physics_dt: float = 0.002
    sensor_rate_hz: float = 100.0
    v_low: float = 1.0
    hold_speed: float = 0.15
    tire_radius_spread: float = 0.005

    def __post_init__(self):
        if not (0 < self.physics_dt <= 0.002 + 1e-12):
            raise InvalidParameterError(f"physics_dt must be in (0, 0.002] s, got {self.physics_dt}")
        if not (0 < self.sensor_rate_hz <= 1.0 / self.physics_dt):
            raise InvalidParameterError(f"sensor_rate_hz must be in (0, {1 / self.physics_dt:g}] Hz")
        ratio = 1.0 / (self.sensor_rate_hz * self.physics_dt)
        if abs(ratio - round(ratio)) > 1e-6:
            raise InvalidParameterError(
                f"sensor rate {self.sensor_rate_hz} Hz does not divide the physics rate {1 / self.physics_dt:g} Hz; "
                f"choose a rate such as {', '.join(f'{1 / (k * self.physics_dt):g}' for k in (1, 2, 5, 10))} Hz"
            )
        if not (0 < self.v_low < math.inf and 0 < self.hold_speed < math.inf):
            raise InvalidParameterError(f"v_low and hold_speed must be finite and > 0 m/s, got {self}")
        if not (0.0 <= self.tire_radius_spread <= 0.05):
            raise InvalidParameterError(f"tire_radius_spread must be in [0, 0.05], got {self.tire_radius_spread}")

    @classmethod
    def for_sensor_rate(cls, sensor_rate_hz: float, **kwargs) -> SimConfig:
        """The default config at ``sensor_rate_hz``: the largest physics_dt <= 2 ms that the rate divides
        (2 ms for 100 Hz, 1 ms for 200 Hz)."""
        for dt in (0.002, 0.001, 0.0005, 0.00025):
            ratio = 1.0 / (sensor_rate_hz * dt)
            if ratio >= 1 and abs(ratio - round(ratio)) < 1e-6:
                return cls(physics_dt=dt, sensor_rate_hz=sensor_rate_hz, **kwargs)
        return cls(sensor_rate_hz=sensor_rate_hz, **kwargs)  # raises with the valid rates

    @property
    def substeps(self) -> int:
        """Physics sub-steps per sensor sample."""
        return round(1.0 / (self.sensor_rate_hz * self.physics_dt))

    @property
    def sample_dt(self) -> float:
        """Sensor period [s]."""
        return self.substeps * self.physics_dt


@dataclass(frozen=True)
class Command:
    """Actuator command held over one sensor period.

    Attributes:
        steer: target mean road-wheel angle of the front axle [rad], positive left; rate-limited and clipped.
        drive_torque: drive torque per wheel FL, FR, RL, RR [N m], signed; clipped to the vehicle's maximum.
        brake_torque: brake torque per wheel [N m], >= 0; clipped to the vehicle's maximum.
    """

    steer: float = 0.0
    drive_torque: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    brake_torque: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Truth:
    """Ground truth at a sample. Velocities at the CG in the body frame.

    Attributes:
        vx, vy, vz: body-frame velocity [m/s]; yaw_rate [rad/s]; angular_velocity: body-frame (p, q, r) [rad/s].
        position: world x, y, z of the CG [m]; roll, pitch, yaw: Euler angles (world z-y-x) [rad].
        sideslip: atan2(vy, vx) [rad] (0 below 0.1 m/s).
        road_wheel_angle: front road-wheel angles FL, FR [rad].
        slip_ratio, slip_angle [-, rad], normal_load, fx, fy [N]: per wheel FL, FR, RL, RR.
        wheel_speed: omega per wheel [rad/s]; rolling_radius: effective rolling radius per wheel [m] (load,
            speed, offset: the ground speed of a free-rolling wheel is rolling_radius * omega).
        surface: surface name under each wheel ("" when airborne);
        grade: grade under each wheel along the vehicle heading [%] (positive uphill).
    """

    vx: float
    vy: float
    vz: float
    yaw_rate: float
    angular_velocity: tuple[float, float, float]
    position: tuple[float, float, float]
    roll: float
    pitch: float
    yaw: float
    sideslip: float
    road_wheel_angle: tuple[float, float]
    slip_ratio: tuple[float, ...]
    slip_angle: tuple[float, ...]
    normal_load: tuple[float, ...]
    fx: tuple[float, ...]
    fy: tuple[float, ...]
    wheel_speed: tuple[float, ...]
    rolling_radius: tuple[float, ...]
    surface: tuple[str, ...]
    grade: tuple[float, ...]


@dataclass(frozen=True)
class Sample:
    """One sensor sample: time [s], the sensor vector (``vvenv.simulator.sensors.SENSOR_CHANNELS``) and the truth."""

    time: float
    sensors: np.ndarray
    truth: Truth
    ideal_sensors: np.ndarray = field(repr=False, default=None)

    def sensor(self, name: str) -> float:
        """One sensor channel by name."""
        return float(self.sensors[CHANNEL_NAMES.index(name)])


def _quaternion_from_matrix(m: list[list[float]]) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of a rotation matrix given as rows."""
    tr = m[0][0] + m[1][1] + m[2][2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return ((m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s, 0.25 * s)
    i = max(range(3), key=lambda k: m[k][k])
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * math.sqrt(1.0 + m[i][i] - m[j][j] - m[k][k])
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (m[j][i] + m[i][j]) / s
    q[k] = (m[k][i] + m[i][k]) / s
    q[3] = (m[k][j] - m[j][k]) / s
    return tuple(q)


class VehicleSim:
    """One car on one track in its own pybullet DIRECT client.

    Args:
        vehicle: a catalog name or a VehicleParams.
        track: the road (default: a large flat dry rectangle).
        config: integration settings.
        sensors: sensor settings; ``SensorConfig.ideal()`` for noise-free signals. Its rate must equal
            ``config.sensor_rate_hz``; without a config, ``SimConfig.for_sensor_rate`` picks the physics step.
    """

    def __init__(
        self,
        vehicle: str | VehicleParams = "e_class_sedan",
        track: Track | None = None,
        config: SimConfig | None = None,
        sensors: SensorConfig | None = None,
    ):
        self.vehicle = get_vehicle(vehicle)
        self.track = track if track is not None else flat_track()
        sensors = sensors if sensors is not None else SensorConfig()
        config = config if config is not None else SimConfig.for_sensor_rate(sensors.rate_hz)
        if abs(config.sensor_rate_hz - sensors.rate_hz) > 1e-9:
            raise InvalidParameterError(
                f"sensor rate {sensors.rate_hz} Hz differs from the simulator's {config.sensor_rate_hz} Hz"
            )
        self.config = config
        self.sensor_config = sensors
        self.sensor_model = SensorModel(sensors)
        self.client = p.connect(p.DIRECT)
        self._connected = True
        p.setGravity(0.0, 0.0, -G, physicsClientId=self.client)
        p.setTimeStep(config.physics_dt, physicsClientId=self.client)
        self.surface_of_body: dict[int, Surface] = self.track.build(self.client)
        self._make_chassis()
        self._derive_constants()
        self._make_kernel_car()
        self.time = 0.0
        self._state_ready = False

    # ------------------------------------------------------------------ construction
    def _make_chassis(self) -> None:
        v = self.vehicle
        # The collision box sits above the suspension mounts, so the wheel rays never start inside it;
        # rays are also masked to the ground group.
        bottom = -(v.cg_height - v.tire_radius) + STATIC_SUSPENSION_LENGTH + 0.02
        top = max(bottom + 0.3, v.body_height - v.cg_height)
        half = [0.5 * v.body_length, 0.5 * v.body_width, 0.5 * (top - bottom)]
        offset = [0.0, 0.0, 0.5 * (top + bottom)]
        shape = p.createCollisionShape(
            p.GEOM_BOX, halfExtents=half, collisionFramePosition=offset, physicsClientId=self.client
        )
        visual = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=half,
            visualFramePosition=offset,
            rgbaColor=[0.8, 0.1, 0.1, 1],
            physicsClientId=self.client,
        )
        self.body = p.createMultiBody(v.mass, shape, visual, basePosition=[0, 0, 5], physicsClientId=self.client)
        # mass= must be passed with localInertiaDiagonal, or pybullet sets the mass to 0 (DESIGN.md 2).
        p.changeDynamics(
            self.body,
            -1,
            mass=v.mass,
            localInertiaDiagonal=[v.roll_inertia, v.pitch_inertia, v.yaw_inertia],
            linearDamping=0.0,
            angularDamping=0.0,
            lateralFriction=0.8,
            physicsClientId=self.client,
        )
        p.setCollisionFilterGroupMask(self.body, -1, VEHICLE_GROUP, GROUND_GROUP, physicsClientId=self.client)

    def _derive_constants(self) -> None:
        v = self.vehicle
        fz_front, fz_rear = v.static_axle_load()
        z_mount = -(v.cg_height - v.tire_radius) + STATIC_SUSPENSION_LENGTH
        self.mounts = (
            (v.lf, 0.5 * v.track_front, z_mount),
            (v.lf, -0.5 * v.track_front, z_mount),
            (-v.lr, 0.5 * v.track_rear, z_mount),
            (-v.lr, -0.5 * v.track_rear, z_mount),
        )
        self.spring = (v.spring_front, v.spring_front, v.spring_rear, v.spring_rear)
        self.damper = (v.damper_front, v.damper_front, v.damper_rear, v.damper_rear)
        static = (fz_front, fz_front, fz_rear, fz_rear)
        # Free length: the spring carries the static corner load at the static length.
        self.free_length = tuple(STATIC_SUSPENSION_LENGTH + static[i] / self.spring[i] for i in range(4))
        self.static_compression = tuple(static[i] / self.spring[i] for i in range(4))
        self.ray_length = tuple(self.free_length[i] + v.tire_radius + 0.05 for i in range(4))
        # Anti-roll bars: the part of each axle's roll stiffness the springs do not provide [N m/rad],
        # as an equivalent linear rate on the left-right compression difference [N/m].
        k_front = v.roll_stiffness * v.roll_stiffness_front_share
        k_rear = v.roll_stiffness - k_front
        bar_f = max(0.0, k_front - 0.5 * v.spring_front * v.track_front**2)
        bar_r = max(0.0, k_rear - 0.5 * v.spring_rear * v.track_rear**2)
        self.bar_rate = (bar_f / v.track_front**2, bar_r / v.track_rear**2)
        # Pitch geometry: vertical force per unit longitudinal tire force (side-view swing-arm slope).
        jack_f = v.anti_dive * v.cg_height / v.wheelbase
        jack_r = v.anti_squat * v.cg_height / v.wheelbase
        self.jacking = (-jack_f, -jack_f, jack_r, jack_r)
        self.drag_factor = 0.5 * AIR_DENSITY * v.drag_area  # drag force per unit speed^2 [N s^2/m^2]
        self.governor_speed = v.max_speed / v.tire_radius  # wheel speed above which drive is cut [rad/s]
        # The pneumatic trail is proportional to the load (``tire.pneumatic_trail``): its value per newton [m/N].
        self.trail_per_newton = pneumatic_trail(1.0, v.tire)
        # Compliance steer (``vvenv.simulator.analysis.compliance_per_axle``): front road-wheel angle per newton
        # of lateral force of each front wheel's own lateral-force compliance, and the rear's.
        self.compliance_fy = (
            v.compliance_steer_front / fz_front,
            v.compliance_steer_front / fz_front,
            v.compliance_steer_rear / fz_rear,
            v.compliance_steer_rear / fz_rear,
        )
        self.drive_limit = tuple(v.max_drive_torque if share > 0 else 0.0 for share in v.drive_shares())
        self._drive_floor = tuple(-limit for limit in self.drive_limit)
        self._brake_limit = (v.max_brake_torque,) * 4

    def _make_kernel_car(self) -> None:
        """The kernel's ``vv_car`` with this car's constants, the tire curves per pybullet body id (NaN rows for
        bodies that are no surface), and the packers of the hot path."""
        self._kernel = kernel()
        car = self._car = Car()
        self._address = car.address
        v, cfg, tire = self.vehicle, self.config, self.vehicle.tire
        constants = {
            "mounts": [c for mount in self.mounts for c in mount],
            "ray_length": self.ray_length,
            "free_length": self.free_length,
            "spring": self.spring,
            "damper": self.damper,
            "static_compression": self.static_compression,
            "bar_rate": self.bar_rate,
            "jacking": self.jacking,
            "compliance_fy": self.compliance_fy,
            "drag_factor": self.drag_factor,
            "governor_speed": self.governor_speed,
            "trail_per_newton": self.trail_per_newton,
            "tire_radius": v.tire_radius,
            "mass": v.mass,
            "gravity": G,
            "wheel_inertia": v.wheel_inertia,
            "rolling_resistance": v.rolling_resistance,
            "max_steer_rate": v.max_steer_rate,
            "track_front": v.track_front,
            "track_rear": v.track_rear,
            "wheelbase": v.wheelbase,
            "roll_steer_front": v.roll_steer_front,
            "roll_steer_rear": v.roll_steer_rear,
            "steering_compliance": v.steering_compliance,
            "caster_trail": v.caster_trail,
            "v_low": cfg.v_low,
            "hold_speed": cfg.hold_speed,
            "relax_lat": tire.relaxation_length,
            "relax_long": tire.relaxation_length_long,
            "dt": cfg.physics_dt,
            "fz0": tire.nominal_load,
            "cz": tire.vertical_stiffness,
            "radius_b": tire.radius_b,
            "radius_d": tire.radius_d,
            "radius_f": tire.radius_f,
            "radius_speed_coefficient": tire.radius_speed_coefficient,
            "sample_dt": cfg.sample_dt,
            "steering_ratio": v.steering_ratio,
        }
        for name, value in constants.items():
            car.set(name, value)
        rows = [[math.nan] * CURVE_SIZE for _ in range(max(self.surface_of_body) + 1)]
        for body, surface in self.surface_of_body.items():
            rows[body] = list(curves(surface, tire))
        self._curves = (ctypes.c_double * (CURVE_SIZE * len(rows)))(*(x for row in rows for x in row))
        self._curves_address = ctypes.addressof(self._curves)
        self.surface_names = {body: surface.name for body, surface in self.surface_of_body.items()}
        # The hot path's struct packers, each bound to its run of fields: (bound method, byte offset).
        self._buffer = car.buffer
        packer = {name: car.packer(first, last) for name, first, last in _RUNS}
        self._write_state, self._at_state = packer["state"][0].pack_into, packer["state"][1]
        self._write_hits, self._at_hits = packer["hits"][0].pack_into, packer["hits"][1]
        self._write_command, self._at_command = packer["command"][0].pack_into, packer["command"][1]
        self._read_rays, self._at_rays = packer["rays"][0].unpack_from, packer["rays"][1]
        self._read_applied, self._at_applied = packer["applied"][0].unpack_from, packer["applied"][1]
        self._read_wheels, self._at_wheels = packer["wheels"][0].unpack_from, packer["wheels"][1]
        self._read_outputs, self._at_outputs = packer["outputs"][0].unpack_from, packer["outputs"][1]

    # ------------------------------------------------------------------ episode control
    def reset(
        self,
        x: float = 0.0,
        y: float = 0.0,
        yaw: float = 0.0,
        speed: float = 0.0,
        seed: int | np.random.Generator | None = None,
    ) -> Sample:
        """Place the car at rest on its springs at world (x, y) heading ``yaw`` [rad], moving at ``speed``
        [m/s] along its heading with free-rolling wheels; returns the first sample (zero accelerations
        of the chassis relative to free rolling)."""
        for name, value in (("x", x), ("y", y), ("yaw", yaw), ("speed", speed)):
            if not math.isfinite(value):
                raise InvalidParameterError(f"reset {name} must be finite, got {value}")
        if abs(speed) > 90.0:
            raise InvalidParameterError(f"reset speed {speed} m/s is beyond what the model covers (|v| <= 90)")
        if not self._connected:
            raise ResetNeededError("this VehicleSim is closed; make a new one")
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.sensor_model.reset(rng)
        # This episode's wheels: effective rolling radius offsets (pressure, wear, tolerance).
        spread = self.config.tire_radius_spread
        self.radius_offset = tuple(float(o) for o in rng.normal(0.0, spread, 4)) if spread > 0 else (0.0,) * 4
        v = self.vehicle
        ground, normal = self._ground_plane(x, y, yaw)
        heading = (math.cos(yaw), math.sin(yaw), 0.0)
        dot = sum(heading[i] * normal[i] for i in range(3))
        ex = [heading[i] - dot * normal[i] for i in range(3)]
        norm = math.sqrt(sum(c * c for c in ex))
        ex = [c / norm for c in ex]
        ez = list(normal)
        ey = [ez[1] * ex[2] - ez[2] * ex[1], ez[2] * ex[0] - ez[0] * ex[2], ez[0] * ex[1] - ez[1] * ex[0]]
        rows = [[ex[0], ey[0], ez[0]], [ex[1], ey[1], ez[1]], [ex[2], ey[2], ez[2]]]
        pos = [ground[i] + normal[i] * v.cg_height for i in range(3)]
        orn = _quaternion_from_matrix(rows)
        vel = [speed * c for c in ex]
        p.resetBasePositionAndOrientation(self.body, pos, orn, physicsClientId=self.client)
        p.resetBaseVelocity(self.body, vel, [0.0, 0.0, 0.0], physicsClientId=self.client)
        self.time = 0.0
        car = self._car
        radius = [v.tire_radius * (1.0 + o) for o in self.radius_offset]  # effective, updated per sample
        car.set("radius_offset", self.radius_offset)
        car.set("radius", radius)
        car.set("omega", [speed / r for r in radius])
        for name in ("locked", "steer", "road_wheel", "hold", "lag", "fx_prev", "fy_prev", "s_prev", "s_valid"):
            car.set(name, [0.0] * SIZE[name])  # s_valid 0: the dampers start from the current lengths
        self._set_command((0.0, (0.0,) * 4, (0.0,) * 4))
        self._read_state()
        self._substep(initialise=True)
        self._read_state()
        self._state_ready = True
        return self._sample(first=True)

    def _ground_plane(self, x: float, y: float, yaw: float) -> tuple[list[float], list[float]]:
        """The road plane under the car at (x, y) heading ``yaw``: the point below the CG and the unit normal,
        from vertical rays at the four wheels (robust on patch edges, where one ray may hit a box's side)."""
        c, s = math.cos(yaw), math.sin(yaw)
        corners = [(mx * c - my * s + x, mx * s + my * c + y) for mx, my, _ in self.mounts]
        hits = p.rayTestBatch(
            [(cx, cy, 1e3) for cx, cy in corners],
            [(cx, cy, -1e3) for cx, cy in corners],
            collisionFilterMask=GROUND_GROUP,
            physicsClientId=self.client,
        )
        if any(hit[0] < 0 for hit in hits):
            raise InvalidParameterError(
                f"no road under all four wheels of a car at ({x}, {y}) on track {self.track.name!r}"
            )
        pts = [hit[3] for hit in hits]
        # Normal from the diagonals FL-RR and FR-RL; the plane through their mean point.
        d1 = [pts[0][i] - pts[3][i] for i in range(3)]
        d2 = [pts[1][i] - pts[2][i] for i in range(3)]
        n = [d1[1] * d2[2] - d1[2] * d2[1], d1[2] * d2[0] - d1[0] * d2[2], d1[0] * d2[1] - d1[1] * d2[0]]
        norm = math.sqrt(sum(k * k for k in n))
        n = [k / norm for k in n] if n[2] > 0 else [-k / norm for k in n]
        mean = [sum(pt[i] for pt in pts) / 4 for i in range(3)]
        # The point of the plane below (x, y): the wheel layout's centroid is not the CG in x.
        z = mean[2] - (n[0] * (x - mean[0]) + n[1] * (y - mean[1])) / n[2]
        return [x, y, z], n

    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        if self._connected:
            p.disconnect(physicsClientId=self.client)
            self._connected = False

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: pybullet may be gone already
            pass

    # ------------------------------------------------------------------ stepping
    def check_command(self, command: Command) -> tuple[float, tuple, tuple]:
        """Validate a command and clip it to the vehicle's limits; returns (steer, drive, brake)."""
        try:
            steer = float(command.steer)
            drive = tuple(map(float, command.drive_torque))
            brake = tuple(map(float, command.brake_torque))
        except (TypeError, ValueError, AttributeError) as err:
            raise InvalidCommandError(f"command must be a vvenv.simulator.sim.Command of numbers: {err}") from err
        if len(drive) != 4 or len(brake) != 4:
            raise InvalidCommandError("drive_torque and brake_torque need 4 values each (FL, FR, RL, RR)")
        if not all(map(math.isfinite, (steer, *drive, *brake))):
            raise InvalidCommandError(f"command has NaN or infinite values: {command}")
        if min(brake) < 0:
            raise InvalidCommandError(f"brake torques must be >= 0 N m, got {brake}")
        for i, limit in enumerate(self.drive_limit):
            if limit == 0.0 and drive[i] != 0.0:
                raise InvalidCommandError(
                    f"wheel {('FL', 'FR', 'RL', 'RR')[i]} is not driven on this {self.vehicle.drivetrain.value} car"
                )
        # Clipped to the limits: max(-limit, min(limit, value)) per wheel (map: this runs at every step).
        drive = tuple(map(max, self._drive_floor, map(min, self.drive_limit, drive)))
        brake = tuple(map(min, self._brake_limit, brake))
        angle = self.vehicle.max_road_wheel_angle
        return max(-angle, min(angle, steer)), drive, brake

    def step(self, command: Command) -> Sample:
        """Hold ``command`` for one sensor period and return the sample at its end."""
        if not self._connected:
            raise ResetNeededError("this VehicleSim is closed; make a new one")
        if not self._state_ready:
            raise ResetNeededError("call reset() before step()")
        self._set_command(self.check_command(command))
        last = self.config.substeps - 1
        for k in range(self.config.substeps):
            self._substep(record=k == last)
            self._read_state()
        self.time += self.config.sample_dt
        if not all(map(math.isfinite, (*self._pos, *self._v, *self._w))):
            raise SimulationDivergedError(f"non-finite chassis state at t = {self.time:.3f} s")
        return self._sample()

    def _set_command(self, command: tuple[float, tuple, tuple]) -> None:
        """Hold the checked (steer, drive, brake) over the coming sub-steps."""
        self._command = command
        steer, drive, brake = command
        self._write_command(self._buffer, self._at_command, steer, *drive, *brake)

    def _read_state(self) -> None:
        """The chassis state from pybullet, kept here and written into the kernel's car."""
        c, b = self.client, self.body
        self._pos, self._orn = p.getBasePositionAndOrientation(b, physicsClientId=c)
        self._v, self._w = p.getBaseVelocity(b, physicsClientId=c)
        self._R = p.getMatrixFromQuaternion(self._orn)
        self._write_state(self._buffer, self._at_state, *self._pos, *self._v, *self._w, *self._R)

    def _substep(self, initialise: bool = False, record: bool = True) -> None:
        """One physics sub-step on the chassis state of the last ``_read_state``, in the stages of the module
        docstring.

        ``initialise`` (``reset``): start the dampers from the current lengths; apply no force, do not step pybullet.
        ``record``: keep the per-wheel truth (slips, loads, forces, surface, grade) for the next sample.
        """
        c, b, k, buffer = self.client, self.body, self._kernel, self._buffer
        # 1. Rays: one per wheel from its suspension mount along the body's -z axis.
        k.vv_rays(self._address)
        r = self._read_rays(buffer, self._at_rays)
        h0, h1, h2, h3 = p.rayTestBatch(
            (r[0:3], r[3:6], r[6:9], r[9:12]),
            (r[12:15], r[15:18], r[18:21], r[21:24]),
            collisionFilterMask=GROUND_GROUP,
            physicsClientId=c,
        )
        # (body id, fraction, position, normal) of the four hits, grouped by field as in ``vv_car``.
        self._write_hits(
            buffer, self._at_hits, h0[0], h1[0], h2[0], h3[0], h0[2], h1[2], h2[2], h3[2],
            *h0[3], *h1[3], *h2[3], *h3[3], *h0[4], *h1[4], *h2[4], *h3[4],
        )  # fmt: skip
        # 2.-6. Suspension loads, road-wheel angles, tire forces, aerodynamic drag, wheel spin (kernel.c).
        k.vv_physics(self._address, self._curves_address, initialise, record)
        if initialise:
            return
        # 7. One external force and torque on the chassis; pybullet integrates it (gravity included).
        f = self._read_applied(buffer, self._at_applied)
        p.applyExternalForce(b, -1, f[0:3], self._pos, p.WORLD_FRAME, physicsClientId=c)
        p.applyExternalTorque(b, -1, f[3:6], p.WORLD_FRAME, physicsClientId=c)
        p.stepSimulation(physicsClientId=c)

    # ------------------------------------------------------------------ output
    def _sample(self, first: bool = False) -> Sample:
        """The sample at the current state: ``vv_sample`` gives the ideal sensors (the exact values at the CG in
        the body frame, from the mean accelerations of the period since the last sample; zero at the reset's,
        ``first``), ``sensors`` is what the mounted IMU and the other sensors read (``SensorModel``)."""
        self._kernel.vv_sample(self._address, first)
        wheels = self._read_wheels(self._buffer, self._at_wheels)  # radius, omega, locked, steer, road_wheel
        radius, omega, road_wheel = wheels[0:4], wheels[4:8], wheels[13:15]
        # kappa, alpha, fz, fx, fy, body, grade: 4 each; the ideal sample; body v, w, dw/dt
        out = self._read_outputs(self._buffer, self._at_outputs)
        ideal = np.array(out[28:47])
        body_v, body_w, body_alpha = out[47:50], out[50:53], out[53:56]
        model = self.sensor_model
        measured = model.apply(model.mount(ideal.copy(), body_alpha))
        roll, pitch, yaw = p.getEulerFromQuaternion(self._orn)
        names = self.surface_names
        truth = Truth(
            vx=body_v[0],
            vy=body_v[1],
            vz=body_v[2],
            yaw_rate=body_w[2],
            angular_velocity=body_w,
            position=tuple(self._pos),
            roll=roll,
            pitch=pitch,
            yaw=yaw,
            sideslip=math.atan2(body_v[1], body_v[0]) if abs(body_v[0]) > 0.1 else 0.0,
            road_wheel_angle=road_wheel,
            slip_ratio=out[0:4],
            slip_angle=out[4:8],
            normal_load=out[8:12],
            fx=out[12:16],
            fy=out[16:20],
            wheel_speed=omega,
            rolling_radius=radius,
            surface=tuple(names.get(body, "") for body in out[20:24]),
            grade=out[24:28],
        )
        return Sample(time=self.time, sensors=measured, truth=truth, ideal_sensors=ideal)
