"""The compiled per-wheel physics of ``VehicleSim`` (``kernel.c``) and its memory layout.

One car's constants, state, inputs and outputs live in one ``vv_car`` struct of doubles whose fields are
declared once, in ``LAYOUT`` here: the C struct is generated from it and prepended to ``kernel.c``, and
``Car`` reads and writes the same bytes through ``struct`` at the offsets it gives. ``kernel()`` builds the
library at first use (``vvenv.compiler``, cached per machine) and returns it with its argument types set.

The C code is the only implementation of stages 1 to 6 of the sub-step (``vvenv.simulator.sim``), of the
ideal sensor sample (the kinematics at the CG in the body frame, ``vv_sample``) and of the tire functions
(``vvenv.simulator.tire`` calls them); it is built without FMA contraction or fast-math, so the same seed
gives the same bits.
"""

from __future__ import annotations

import ctypes
import functools
import struct
from pathlib import Path

from vvenv.compiler import compile_shared

SOURCE = Path(__file__).with_name("kernel.c")
FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-builtin")  # libm calls, IEEE order
CURVE_SIZE = 10  # doubles per tire.Curves row (kernel.c's CURVE_SIZE)

# (field, number of doubles); 1 is a scalar. Units SI; per wheel FL, FR, RL, RR.
LAYOUT: tuple[tuple[str, int], ...] = (
    # constants of the car and the integration (VehicleSim._derive_constants)
    ("mounts", 12),  # suspension mounts in the body frame, x y z per wheel [m]
    ("ray_length", 4),  # [m]
    ("free_length", 4),  # spring free length [m]
    ("spring", 4),  # [N/m]
    ("damper", 4),  # [N s/m]
    ("static_compression", 4),  # [m]
    ("bar_rate", 2),  # anti-roll bar rate per axle on the compression difference [N/m]
    ("jacking", 4),  # vertical force per unit longitudinal tire force [-]
    ("compliance_fy", 4),  # road-wheel angle per newton of the wheel's lateral force [rad/N]
    ("drag_factor", 1),  # [N s^2/m^2]
    ("governor_speed", 1),  # wheel speed above which drive is cut [rad/s]
    ("trail_per_newton", 1),  # pneumatic trail per newton of load [m/N]
    ("tire_radius", 1),  # nominal [m]
    ("mass", 1),  # [kg]
    ("gravity", 1),  # [m/s^2]
    ("wheel_inertia", 1),  # [kg m^2]
    ("rolling_resistance", 1),  # [-]
    ("max_steer_rate", 1),  # [rad/s]
    ("track_front", 1),  # [m]
    ("track_rear", 1),  # [m]
    ("wheelbase", 1),  # [m]
    ("roll_steer_front", 1),  # [rad/rad]
    ("roll_steer_rear", 1),  # [rad/rad]
    ("steering_compliance", 1),  # [rad/(N m)]
    ("caster_trail", 1),  # [m]
    ("v_low", 1),  # slip denominator floor [m/s]
    ("hold_speed", 1),  # [m/s]
    ("relax_lat", 1),  # [m]
    ("relax_long", 1),  # [m]
    ("dt", 1),  # physics sub-step [s]
    ("fz0", 1),  # tire nominal load [N]
    ("cz", 1),  # tire vertical stiffness [N/m]
    ("radius_b", 1),  # MF-Swift BREFF [-]
    ("radius_d", 1),  # DREFF [-]
    ("radius_f", 1),  # FREFF [-]
    ("radius_speed_coefficient", 1),  # Q_V1 [-]
    ("sample_dt", 1),  # sensor period [s]
    ("steering_ratio", 1),  # steering-wheel angle per road-wheel angle [-]
    # state of the episode (VehicleSim.reset)
    ("radius_offset", 4),  # rolling-radius offset drawn per episode [-]
    ("radius", 4),  # effective rolling radius [m]
    ("omega", 4),  # wheel speed [rad/s]
    ("locked", 4),  # 1.0 where a braked wheel is held at zero speed
    ("steer", 1),  # mean front road-wheel angle of the actuator [rad]
    ("road_wheel", 2),  # front road-wheel angles FL, FR [rad]
    ("hold", 8),  # tread displacement of the hold anchor, long and lat per wheel [m]
    ("lag", 8),  # relaxed slips (kappa, tan alpha) per wheel [-]
    ("fx_prev", 4),  # last sub-step's tire forces [N]
    ("fy_prev", 4),
    ("s_prev", 4),  # last suspension length [m], valid where s_valid is 1.0
    ("s_valid", 4),
    ("v_sample", 3),  # CG velocity at the last sample, world [m/s]
    ("w_sample", 3),  # angular velocity at the last sample, world [rad/s]
    # inputs of a sub-step: the chassis state (pybullet), the ray hits, the command
    ("pos", 3),  # CG position, world [m]
    ("vel", 3),  # CG velocity, world [m/s]
    ("ang", 3),  # angular velocity, world [rad/s]
    ("R", 9),  # body-to-world rotation by rows [-]
    ("hit_body", 4),  # pybullet body id under the wheel, -1 where the ray misses
    ("hit_fraction", 4),  # [-]
    ("hit_pos", 12),  # [m]
    ("hit_normal", 12),  # [-]
    ("steer_target", 1),  # [rad]
    ("drive", 4),  # [N m]
    ("brake", 4),  # [N m]
    # outputs
    ("ray_from", 12),  # [m]
    ("ray_to", 12),  # [m]
    ("force", 3),  # net world force at the CG [N]
    ("torque", 3),  # net world torque about the CG [N m]
    ("out_kappa", 4),  # per-wheel truth of the recorded sub-step: slip ratio [-]
    ("out_alpha", 4),  # slip angle [rad]
    ("out_fz", 4),  # [N]
    ("out_fx", 4),  # [N]
    ("out_fy", 4),  # [N]
    ("out_body", 4),  # body id, -1 airborne
    ("out_grade", 4),  # grade along the wheel heading [%]
    ("ideal", 19),  # the ideal sensor sample (vvenv.simulator.sensors.SENSOR_CHANNELS) at the CG, body frame
    ("body_v", 3),  # CG velocity, body frame [m/s]
    ("body_w", 3),  # angular velocity, body frame [rad/s]
    ("body_alpha", 3),  # mean angular acceleration of the sample period, body frame [rad/s^2]
)
OFFSET: dict[str, int] = {}  # byte offset of each field
SIZE: dict[str, int] = dict(LAYOUT)
_at = 0
for _name, _n in LAYOUT:
    OFFSET[_name] = _at
    _at += 8 * _n
CAR_BYTES = _at


def header() -> str:
    """The C declaration of ``vv_car`` from ``LAYOUT``."""
    fields = "".join(f"    double {name}{f'[{n}]' if n > 1 else ''};\n" for name, n in LAYOUT)
    return f"typedef struct {{\n{fields}}} vv_car;\n"


@functools.cache
def kernel() -> ctypes.CDLL:
    """The compiled kernel, built at first use (``CompilerError`` when no C compiler is found or it fails)."""
    library = ctypes.CDLL(str(compile_shared("vvenv_kernel", header() + SOURCE.read_text(), FLAGS)))
    ptr, dbl, integer = ctypes.c_void_p, ctypes.c_double, ctypes.c_int
    library.vv_rays.argtypes = [ptr]
    library.vv_rays.restype = None
    library.vv_physics.argtypes = [ptr, ptr, integer, integer]
    library.vv_physics.restype = None
    library.vv_sample.argtypes = [ptr, integer]
    library.vv_sample.restype = None
    array = ctypes.POINTER(dbl)
    library.vv_tire_forces.argtypes = [dbl, dbl, dbl, array, array]
    library.vv_tire_forces.restype = None
    library.vv_rolling_radius_change.argtypes = [dbl] * 6
    library.vv_rolling_radius_change.restype = dbl
    library.vv_rolling_radius_speed_factor.argtypes = [dbl, dbl]
    library.vv_rolling_radius_speed_factor.restype = dbl
    return library


class Car:
    """One ``vv_car``: a zeroed buffer, its address for the kernel's calls, and field access by name."""

    def __init__(self):
        self.buffer = ctypes.create_string_buffer(CAR_BYTES)
        self.address = ctypes.addressof(self.buffer)

    def set(self, name: str, values) -> None:
        """Write a field (a number or a sequence of SIZE[name] numbers)."""
        values = tuple(values) if hasattr(values, "__len__") else (values,)
        struct.pack_into(f"{SIZE[name]}d", self.buffer, OFFSET[name], *values)

    def get(self, name: str) -> tuple[float, ...]:
        """A field's values."""
        return struct.unpack_from(f"{SIZE[name]}d", self.buffer, OFFSET[name])

    def packer(self, first: str, last: str) -> tuple[struct.Struct, int]:
        """(Struct, offset) of the contiguous run of fields ``first`` to ``last`` (inclusive), for the hot path."""
        names = [name for name, _ in LAYOUT]
        run = names[names.index(first) : names.index(last) + 1]
        return struct.Struct(f"{sum(SIZE[n] for n in run)}d"), OFFSET[first]
