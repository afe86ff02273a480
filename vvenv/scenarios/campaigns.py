"""Test campaigns: the paper's Table 2 (203 tests) and the further campaigns, as declarative catalogs.

A campaign is a list of :class:`TestSpec`; ``vvenv.scenarios.episode.run_test`` drives one with its env's
scripted driver.

Table 2 decisions (the table is terse; these are ours, stated so they can be changed):
- Tests of a row are spread round-robin over the three simulation vehicles of Section 3.1
  (e_class_suv, c_class_sedan, escalade), in that order.
- Where a row lists fewer speeds than tests, the speeds are cycled; a repeat of a speed differs by its
  seed (sensor noise) and by its initial speed (5 % below the test speed on the second pass, 5 % above
  on the third, then 10 %, at most 15 %), which the driver corrects during the run-up. Where it lists
  more speeds than tests (loop on 17 % grade: 5 speeds, 4 tests) the first ones are used.
- The loop row's "05" is read literally as 5 km/h (a walking-pace lap, where wheel-speed based vx is hardest).
- Rows without speeds: parking steer at standstill (2 tests) and at 5 km/h (2); the roundabout at 30 km/h.
- "Grade" rows alternate uphill (+17 %) and downhill (-17 %), starting uphill.
- Step steers are sized for 4 m/s^2 in steady state; sine steering is 0.5 Hz, 3 cycles, 4 m/s^2.
- Turning direction: where Table 2 fixes none, the tests of a row alternate it (``mirror`` on every second
  test): step steers and sine steering start to the left and to the right, loop laps run counter-clockwise
  and clockwise, the roundabout and the merge are driven as drawn and mirrored. The ISO lane changes and the
  slalom keep their standard layout (ISO 3888: the offset lane on the left).
- Feasibility: a test is marked ``feasible=False`` when physics says the car cannot stay on the course:
  the lateral acceleration its course asks for (peak v^2 |kappa| of the path at the test speed; for
  open-loop tests the target) exceeds 0.9 mu g of its surface (the axle's peak force falls with lateral load
  transfer through the tires' load sensitivity, so a car reaches a little less than mu g), or the body,
  following the path with the steady-state sideslip and lagging it by a first-order lag, swings into the
  cones (``feasibility``). Such tests still run, and end when the car leaves the cones or the road. Where the
  predicted clearance is within ``MARGINAL_CLEARANCE`` of zero the mark is ``marginal``: the closed form
  leaves out the driver's own tracking error (1-11 cm on these courses), so it cannot call those.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field, replace

import numpy as np

from vvenv.errors import InvalidParameterError, UnknownNameError
from vvenv.scenarios.courses import cone_distance
from vvenv.simulator.analysis import effective_axle_stiffness, steady_sideslip
from vvenv.simulator.surfaces import get_surface
from vvenv.simulator.vehicles import (
    OUTSIDE_SOFT,
    OUTSIDE_STIFF,
    PASSENGER,
    SIMULATION_FLEET,
    UNSEEN_VEHICLES,
    WIDE,
    G,
    Population,
    VehicleParams,
    sample_vehicle,
)

FEASIBLE_SHARE_OF_MU = 0.9  # share of mu g a course may ask for and still count as drivable
MARGINAL_CLEARANCE = 0.05  # [m]: predicted cone clearances within this of 0 are marginal (driver's scatter)
MIRRORED_ROWS = {  # rows whose direction Table 2 leaves open: every second test is mirrored
    "low_speed_step_steer",
    "high_speed_step_steer",
    "low_speed_sine_wave",
    "high_speed_sine_wave",
    "parking_steer",
    "roundabout",
    "highway_merge",
    "loop_road_flat",
    "loop_road_grade",
}


@dataclass(frozen=True)
class TestSpec:
    """One test of a campaign.

    Attributes:
        test_id: unique, file-name safe id, e.g. ``table2/r03_high_speed_dlc_dry/t05``.
        row: the campaign row it belongs to.
        env_id: the registered env id (``vvenv/...``).
        vehicle: catalog name, or a VehicleParams (randomised fleets).
        surface: surface name; grade: road grade [%].
        speed_kph: test speed [km/h]; initial_speed_kph: start speed [km/h] (None: the test speed).
        seed: the episode's seed.
        env_kwargs: extra env keyword arguments, as sorted (name, value) pairs.
        mirror: drive the mirror image (the same test turning the other way).
        feasible: False when physics says the course cannot be driven at this speed on this surface.
        clearance: the predicted smallest cone clearance [m] (inf without cones); ``marginal`` near 0.
    """

    __test__ = False  # not a pytest test class

    test_id: str
    row: str
    env_id: str
    vehicle: str | VehicleParams
    surface: str
    grade: float
    speed_kph: float
    seed: int
    initial_speed_kph: float | None = None
    env_kwargs: tuple = ()
    mirror: bool = False
    feasible: bool = True
    clearance: float = math.inf

    @property
    def marginal(self) -> bool:
        """The predicted cone clearance is too close to 0 for the closed form to call the outcome."""
        return abs(self.clearance) < MARGINAL_CLEARANCE

    @property
    def vehicle_name(self) -> str:
        return self.vehicle if isinstance(self.vehicle, str) else self.vehicle.name

    def make_env(self, **overrides):
        """The env of this test (``gymnasium.make``), with ``overrides`` of its keyword arguments."""
        import gymnasium as gym

        import vvenv  # noqa: F401  (registers the ids)

        kwargs = dict(
            vehicle=self.vehicle,
            surface=self.surface,
            grade=self.grade,
            speed_kph=self.speed_kph,
            initial_speed_kph=self.initial_speed_kph,
            mirror=self.mirror,
            **dict(self.env_kwargs),
        )
        kwargs.update(overrides)
        return gym.make(self.env_id, **kwargs)


@dataclass(frozen=True)
class Row:
    """A row of Table 2: manoeuvre, count, speeds [km/h], surface, grade [%] and env options."""

    name: str
    env_id: str
    count: int
    speeds: tuple[float, ...]
    surface: str = "dry"
    grade: float = 0.0
    env_kwargs: tuple = field(default=())


TABLE2_ROWS = (
    Row("low_speed_dlc_dry", "vvenv/DoubleLaneChange-v0", 15, (10, 20, 30, 40, 45)),
    Row("low_speed_dlc_icy", "vvenv/DoubleLaneChange-v0", 17, (10, 20, 30, 40, 45, 48, 52, 57), "ice"),
    Row("high_speed_dlc_dry", "vvenv/DoubleLaneChange-v0", 15, (50, 55, 59, 60, 70)),
    Row("high_speed_dlc_wet", "vvenv/DoubleLaneChange-v0", 11, (120, 130), "wet"),
    Row("tight_dlc_dry", "vvenv/TightDoubleLaneChange-v0", 18, (20, 25, 30, 35, 37, 40, 42, 45, 47)),
    Row("tight_dlc_wet", "vvenv/TightDoubleLaneChange-v0", 10, (85,), "wet"),
    Row("tight_dlc_icy", "vvenv/TightDoubleLaneChange-v0", 13, (15, 20, 25, 30, 33), "ice"),
    Row("low_speed_step_steer", "vvenv/StepSteer-v0", 25, (10, 20, 30, 40, 45)),
    Row("high_speed_step_steer", "vvenv/StepSteer-v0", 16, (60, 80, 90, 100, 100, 110, 120)),
    Row("low_speed_sine_wave", "vvenv/SineSteer-v0", 14, (20, 30, 40, 50)),
    Row("high_speed_sine_wave", "vvenv/SineSteer-v0", 16, (60, 70, 80, 90, 100, 110, 120)),
    Row("parking_steer", "vvenv/ParkingSteer-v0", 4, (0, 5)),
    Row("roundabout", "vvenv/Roundabout-v0", 1, (30,)),
    Row("highway_merge", "vvenv/HighwayMerge-v0", 5, (90, 100, 110, 115, 120)),
    Row("loop_road_flat", "vvenv/LoopRoad-v0", 6, (10, 5, 30, 40, 50)),
    Row("low_speed_dlc_grade", "vvenv/DoubleLaneChange-v0", 6, (10, 20, 30, 40, 50, 60), grade=17.0),
    Row("high_speed_dlc_grade", "vvenv/DoubleLaneChange-v0", 7, (70, 80, 90, 100, 110, 120, 130), grade=17.0),
    Row("loop_road_grade", "vvenv/LoopRoad-v0", 4, (15, 25, 35, 45, 55), grade=17.0),
)
GRADE_ROWS_ALTERNATE = {"low_speed_dlc_grade", "high_speed_dlc_grade"}  # loops carry both slopes per lap


def feasibility(spec: TestSpec) -> tuple[float, float]:
    """What the test's course asks of the car at its speed: (peak lateral acceleration [m/s^2], smallest
    cone clearance [m] left after the lateral response lag).

    The acceleration is max v^2 |kappa| over the reference path at the env's speed profile, or the
    open-loop target. The clearance is that of the body following the path with the steady-state sideslip
    of the single-track model (``analysis.steady_sideslip``: a car that must slide sideways to turn swings
    its body into the cones), less the lateral error a tau^2 of a first-order lag with the car's lateral
    response time tau = m v / (C_f' + C_r') + sigma / v (axle stiffnesses with compliance, and the tires'
    relaxation length) tracking that acceleration; inf when the course has no cones."""
    env = spec.make_env()
    try:
        inner = env.unwrapped
        if not inner.tracks_path:
            return float(getattr(inner, "lateral_acceleration", 0.0)), math.inf
        course = inner.make_course(inner.vehicle, inner.config)
        path, speeds = course.path, inner.reference_speeds
        accel = float(np.max(speeds**2 * np.abs(path.curvature)))
        if not len(course.cones):
            return accel, math.inf
        v = inner.vehicle
        beta = steady_sideslip(v, speeds, path.curvature, spec.surface)
        clearance = cone_distance(
            course.cones, path.x, path.y, path.heading - beta, v.body_length / 2, v.body_width / 2
        )
        top = float(speeds.max())
        tau = v.mass * top / sum(effective_axle_stiffness(v, spec.surface)) + v.tire.relaxation_length / max(top, 0.1)
        return accel, float(clearance.min()) - accel * tau * tau
    finally:
        env.close()


def _with_feasibility(spec: TestSpec) -> TestSpec:
    accel, clearance = feasibility(spec)
    feasible = accel <= FEASIBLE_SHARE_OF_MU * get_surface(spec.surface).mu * G and clearance > 0.0
    return replace(spec, feasible=feasible, clearance=clearance)


def _expand(
    campaign: str, rows: tuple[Row, ...], vehicles, seed: int, alternate_grades=GRADE_ROWS_ALTERNATE
) -> list[TestSpec]:
    return [_with_feasibility(s) for s in _specs(campaign, rows, vehicles, seed, alternate_grades)]


def _specs(campaign: str, rows: tuple[Row, ...], vehicles, seed: int, alternate_grades) -> list[TestSpec]:
    """The rows' tests, feasibility not yet judged."""
    specs = []
    for r, row in enumerate(rows, start=1):
        for k in range(row.count):
            speed = float(row.speeds[k % len(row.speeds)])
            repeat = k // len(row.speeds)
            # Repeats start 5 % slower, 5 % faster, 10 % slower, ... (at most 15 % off) than the test speed.
            offset = min(0.15, 0.05 * ((repeat + 1) // 2)) * (-1.0 if repeat % 2 else 1.0)
            initial = None if repeat == 0 or speed == 0 else round(speed * (1.0 + offset), 2)
            grade = row.grade
            if row.name in alternate_grades and k % 2 == 1:
                grade = -grade
            mirror = row.name in MIRRORED_ROWS and k % 2 == 1
            vehicle = vehicles[k % len(vehicles)]
            specs.append(
                TestSpec(
                    test_id=f"{campaign}/r{r:02d}_{row.name}/t{k + 1:02d}",
                    row=row.name,
                    env_id=row.env_id,
                    vehicle=vehicle,
                    surface=row.surface,
                    grade=grade,
                    speed_kph=speed,
                    seed=seed + 1000 * r + k,
                    initial_speed_kph=initial,
                    mirror=mirror,
                    env_kwargs=row.env_kwargs,
                )
            )
    return specs


def table2(seed: int = 0) -> list[TestSpec]:
    """The 203 tests of the paper's Table 2 on the simulation fleet (see the module docstring)."""
    return _expand("table2", TABLE2_ROWS, SIMULATION_FLEET, seed)


def unseen_vehicles(seed: int = 0, repeats: int = 3) -> list[TestSpec]:
    """Section 4.1.3: the three unseen vehicles, DLC at about 60 km/h on dry (58, 60, 62 km/h each)."""
    rows = (Row("unseen_dlc_60kph", "vvenv/DoubleLaneChange-v0", 3 * repeats, (58, 60, 62)),)
    specs = []
    for vehicle in UNSEEN_VEHICLES:
        for spec in _expand("unseen", rows, (vehicle,), seed):
            specs.append(replace(spec, test_id=spec.test_id.replace("/t", f"/{vehicle}_t")))
    return specs


def enclave(seed: int = 0) -> list[TestSpec]:
    """The Buick Enclave test vehicle (paper Section 4.2): four tests in the training set (1.97 % of 203:
    a DLC, a step steer, a sine steer and a loop lap) and its two experimental manoeuvres (a long loop
    at varying speed is approximated by loop laps at 30 and 50 km/h; the rectangle of four step steers by
    step steers at 40 and 60 km/h)."""
    rows = (
        Row("enclave_dlc", "vvenv/DoubleLaneChange-v0", 1, (60,)),
        Row("enclave_step_steer", "vvenv/StepSteer-v0", 3, (40, 60, 80)),
        Row("enclave_sine", "vvenv/SineSteer-v0", 1, (60,)),
        Row("enclave_loop", "vvenv/LoopRoad-v0", 2, (30, 50)),
    )
    return _expand("enclave", rows, ("buick_enclave",), seed)


SNOW_ROWS = (  # snow is not in Table 2; these cover it in the fleets (2 m/s^2 open-loop targets: 0.68 mu g)
    Row("low_speed_dlc_snow", "vvenv/DoubleLaneChange-v0", 3, (20, 30, 40), "snow"),
    Row("step_steer_snow", "vvenv/StepSteer-v0", 3, (30, 50, 70), "snow", env_kwargs=(("lateral_acceleration", 2.0),)),
    Row("sine_wave_snow", "vvenv/SineSteer-v0", 3, (30, 50, 70), "snow", env_kwargs=(("lateral_acceleration", 2.0),)),
    Row("loop_road_snow", "vvenv/LoopRoad-v0", 3, (10, 20, 30), "snow"),
)
FLEET_ROWS = TABLE2_ROWS + SNOW_ROWS
_STEP, _SINE = "vvenv/StepSteer-v0", "vvenv/SineSteer-v0"
# What real test driving has beyond Table 2 (issue 17). Tight low-speed turns, the kinematic regime: radius
# v^2 / a_y = 7-19 m on dry (15-25 km/h at 2.5 m/s^2) and 12-20 m on snow (15-20 km/h at 1.5 m/s^2).
TIGHT_TURN_ROWS = (
    Row("tight_turn_dry", _STEP, 3, (15, 20, 25), env_kwargs=(("lateral_acceleration", 2.5),)),
    Row("tight_turn_snow", _STEP, 2, (15, 20), "snow", env_kwargs=(("lateral_acceleration", 1.5),)),
)
# At and past the limit: open-loop steer sized for 1.3 mu g of the surface in the linear model (dry 12.7, wet
# 10.5, snow 3.8, ice 1.3 m/s^2), held (step) or reversed at 0.7 Hz (the FMVSS 126 sine-with-dwell frequency,
# which provokes the rear to break away): the tires saturate and the car slides.
LIMIT_ROWS = tuple(
    Row(f"limit_{kind}_{surface}", env_id, 1, speeds, surface, env_kwargs=(("lateral_acceleration", a), *extra))
    for surface, a, speeds in (
        ("dry", 12.7, (60, 80, 100)),
        ("wet", 10.5, (50, 70, 90)),
        ("snow", 3.8, (30, 45, 60)),
        ("ice", 1.3, (20, 30, 40)),
    )
    for kind, env_id, extra in (("step", _STEP, ()), ("sine", _SINE, (("frequency", 0.7),)))
)
FAR_ROWS = FLEET_ROWS + TIGHT_TURN_ROWS + LIMIT_ROWS
TRAINING_FLEET_SEED = 0  # random vehicles that may be trained on (``fleet``)
EXTENDED_FLEET_SEED = 7001  # random vehicles kept apart from training (``extended``), never drawn by ``fleet``
FAR_FLEET_SEED = 9001  # the ``far`` campaign's cars: the wide population, never drawn by ``fleet``
OUTSIDE_FLEET_SEED = 9501  # the ``outside`` group: stiffness beyond the training range at both ends


def random_vehicles(
    n_vehicles: int, seed: int, population: Population = PASSENGER, prefix: str = "fleet"
) -> list[VehicleParams]:
    """``n_vehicles`` draws of ``sample_vehicle`` from ``population`` and ``seed``, named ``<prefix><seed>_<i>``
    (unique per seed)."""
    rng = np.random.default_rng(seed)
    return [sample_vehicle(rng, name=f"{prefix}{seed}_{i:03d}", population=population) for i in range(n_vehicles)]


def _each_row_once(campaign: str, vehicles, seed: int, rows: tuple[Row, ...]) -> list[TestSpec]:
    """Every row once per vehicle, the row's speeds cycled over the vehicles (vehicle j drives speed j mod n),
    the turning direction alternated over the vehicles where the row leaves it open."""
    specs = []
    for j, vehicle in enumerate(vehicles):
        name = vehicle if isinstance(vehicle, str) else vehicle.name
        picked = tuple(
            Row(r.name, r.env_id, 1, (r.speeds[j % len(r.speeds)],), r.surface, r.grade, r.env_kwargs) for r in rows
        )
        for spec in _specs(campaign, picked, (vehicle,), seed + 100_000 * j, GRADE_ROWS_ALTERNATE):
            flip = spec.row in MIRRORED_ROWS and j % 2 == 1
            grade = -spec.grade if spec.row in GRADE_ROWS_ALTERNATE and j % 2 == 1 else spec.grade
            specs.append(replace(spec, test_id=spec.test_id.replace("/t01", f"/{name}"), mirror=flip, grade=grade))
    return [_with_feasibility(s) for s in specs]


def randomized_fleet(
    n_vehicles: int = 20, seed: int = TRAINING_FLEET_SEED, rows: tuple[Row, ...] = FAR_ROWS, population=WIDE
) -> list[TestSpec]:
    """Domain randomisation for training: ``n_vehicles`` random vehicles of the ``WIDE`` population (real cars
    and tires, ``vvenv.simulator.vehicles.WIDE``) driving every row of Table 2, the snow rows, the tight turns
    and the limit rows once (speeds cycled over the vehicles)."""
    return _each_row_once(f"fleet{seed}", random_vehicles(n_vehicles, seed, population), seed, rows)


def fleet_cars(
    n_cars: int, seed: int = TRAINING_FLEET_SEED, rows: tuple[Row, ...] = FAR_ROWS, population=WIDE
) -> Iterator[TestSpec]:
    """A fleet of ``n_cars`` random cars of ``population`` (``vvenv record --campaign fleet --cars N``), one test
    each: car j drives row j mod len(rows) at the row's speed (j // len(rows)) mod its count, the turning
    direction and the grade's sign alternated over the laps of the rows. Returns a generator: specs are made (and
    their feasibility judged, ~0.07 s each) as they are consumed, so thousands of cars never sit in memory at
    once; a bad ``n_cars`` is refused at the call. Car j is the j-th draw of ``sample_vehicle`` from ``seed``,
    named ``car<seed>_<j:05d>``."""
    if not (isinstance(n_cars, int) and n_cars >= 1):
        raise InvalidParameterError(f"the number of cars must be an integer >= 1, got {n_cars!r}")
    return _cars(n_cars, seed, rows, population)


def _cars(n_cars: int, seed: int, rows: tuple[Row, ...], population) -> Iterator[TestSpec]:
    """The specs of ``fleet_cars``, one car at a time."""
    rng = np.random.default_rng(seed)
    for j in range(n_cars):
        vehicle = sample_vehicle(rng, name=f"car{seed}_{j:05d}", population=population)
        row, lap = rows[j % len(rows)], j // len(rows)
        picked = Row(
            row.name, row.env_id, 1, (row.speeds[lap % len(row.speeds)],), row.surface, row.grade, row.env_kwargs
        )
        (spec,) = _specs(f"cars{seed}", (picked,), (vehicle,), seed + 100_000 * j, GRADE_ROWS_ALTERNATE)
        flip = spec.row in MIRRORED_ROWS and lap % 2 == 1
        grade = -spec.grade if spec.row in GRADE_ROWS_ALTERNATE and lap % 2 == 1 else spec.grade
        test_id = f"cars{seed}/{spec.row}/{vehicle.name}"
        yield _with_feasibility(replace(spec, test_id=test_id, mirror=flip, grade=grade))


def far_unseen(n_vehicles: int = 10, seed: int = FAR_FLEET_SEED) -> list[TestSpec]:
    """The ``far`` unseen campaign: ``n_vehicles`` cars of the wide population from a seed of its own (never
    trained on), each driving every row of ``FAR_ROWS`` once (every surface, both grades, tight turns, the limit)."""
    return _each_row_once("far", random_vehicles(n_vehicles, seed, WIDE, prefix="far"), seed, FAR_ROWS)


def outside_range(
    n_per_end: int = 2, seed: int = OUTSIDE_FLEET_SEED, rows: tuple[Row, ...] = FAR_ROWS
) -> list[TestSpec]:
    """The ``outside`` group: ``n_per_end`` cars with tires softer than any training car and as many stiffer
    (``OUTSIDE_SOFT``, ``OUTSIDE_STIFF``), every row of ``FAR_ROWS`` once: extrapolation measured."""
    vehicles = [
        *random_vehicles(n_per_end, seed, OUTSIDE_SOFT, prefix="soft"),
        *random_vehicles(n_per_end, seed + 1, OUTSIDE_STIFF, prefix="stiff"),
    ]
    return _each_row_once("outside", vehicles, seed, rows)


def extended_unseen(n_random: int = 10, seed: int = EXTENDED_FLEET_SEED) -> list[TestSpec]:
    """The extended unseen-vehicle campaign: the three unseen cars of Section 4.1.3 and ``n_random`` random
    vehicles drawn from a seed kept apart from training, each driving every row of Table 2 and the snow rows
    once (every surface: dry, wet, snow, ice; both grades)."""
    vehicles = (*UNSEEN_VEHICLES, *random_vehicles(n_random, seed))
    return _each_row_once("extended", vehicles, seed, FLEET_ROWS)


CAMPAIGNS = {
    "table2": table2,
    "unseen": unseen_vehicles,
    "extended": extended_unseen,
    "enclave": enclave,
    "fleet": randomized_fleet,
    "far": far_unseen,
    "outside": outside_range,
}


def get_campaign(name: str, **kwargs) -> list[TestSpec]:
    """The campaign ``name`` (table2, unseen, extended, enclave, fleet, far, outside)."""
    if name not in CAMPAIGNS:
        raise UnknownNameError("campaign", name, list(CAMPAIGNS))
    return CAMPAIGNS[name](**kwargs)


def near_limit_speed(spec: TestSpec, surface: str, share: float = 1.0) -> float:
    """The highest speed [km/h] at which ``spec``'s course is still drivable on ``surface``, times ``share``.

    Drivable: ``feasibility`` at that speed asks for at most ``FEASIBLE_SHARE_OF_MU`` mu g and leaves more
    than ``MARGINAL_CLEARANCE`` to the cones, so the outcome is not marginal. The search is a bisection on a
    1 km/h grid between 5 km/h and the spec's own speed (both grow with speed, so the drivable speeds are an
    interval from 5 km/h up); the spec's own speed where that is drivable, and 5 km/h where nothing is.
    ``share`` defaults to 1: the check already keeps 10 % of mu g and 5 cm of the cones in reserve, and a
    lower speed would leave the loop further from the limit, where a wrong vy_hat costs the controller less.
    """
    mu_g = get_surface(surface).mu * G
    base = replace(spec, surface=surface, initial_speed_kph=None)

    def drivable(v: float) -> bool:
        accel, clearance = feasibility(replace(base, speed_kph=float(v)))
        return accel <= FEASIBLE_SHARE_OF_MU * mu_g and clearance > MARGINAL_CLEARANCE

    top = float(spec.speed_kph)
    if top <= 5.0:
        return top
    if drivable(top):
        return max(5.0, top * share)
    lo, hi = 5, math.ceil(top) - 1  # the grid below the spec's speed
    if drivable(hi):
        return max(5.0, hi * share)
    if not drivable(lo):
        return 5.0
    while hi - lo > 1:  # invariant: lo drivable, hi not
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if drivable(mid) else (lo, mid)
    return max(5.0, lo * share)


def on_surface(specs: list[TestSpec], surface: str, share: float = 1.0) -> list[TestSpec]:
    """``specs`` moved to ``surface``, each at its ``near_limit_speed`` there (never faster than its own
    speed), starting at that speed (``initial_speed_kph=None``), ``test_id`` suffixed ``_<surface>``, and its
    feasibility judged anew."""
    moved = []
    for spec in specs:
        speed = near_limit_speed(spec, surface, share)
        moved.append(
            _with_feasibility(
                replace(
                    spec,
                    surface=surface,
                    speed_kph=speed,
                    initial_speed_kph=None,
                    test_id=f"{spec.test_id}_{surface}",
                )
            )
        )
    return moved
