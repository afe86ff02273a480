"""Sensor faults (``vvenv.simulator.sensors.Fault``), their detection and masking in the online estimator
(``OnlineEstimator(..., monitor=True)``) and the bias compensation (``bias_compensation=True``).

The estimator tests drive the pickup truck's ISO double lane change at 50 km/h on dry (an unseen vehicle of
the shipped model) with each fault from 3 s, the driver steering on the truth, and replay the recorded
observations through ``OnlineEstimator`` as ``VelocityEstimates`` feeds it (``vvenv.estimation.monitor``'s
``record`` / ``replay``; ``test_wrapper_reports_faults_and_matches_the_replay`` checks that the two agree).
Everything is seeded: the bounds hold for these runs, with the margins stated where they are set.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math

import gymnasium as gym
import numpy as np
import pytest

import vvenv  # noqa: F401  (registers the envs)
from train.fault_costs import FAULT_CASES, default_fault_tests, record, replay
from vvenv.envs.wrappers import VelocityEstimates, estimated_velocity
from vvenv.errors import InvalidParameterError, UnknownNameError, VvenvError
from vvenv.estimation import OnlineEstimator, load_estimator, nrms
from vvenv.estimation.monitor import MonitorThresholds
from vvenv.scenarios.campaigns import TestSpec, table2
from vvenv.simulator.sensors import CHANNEL_INDEX, CHANNEL_NAMES, FAULT_KINDS, Fault, SensorConfig, SensorModel
from vvenv.simulator.sim import Command
from vvenv.simulator.vehicles import get_vehicle

N_CHANNELS = len(CHANNEL_NAMES)
RATE = 100.0
DLC, STEP = default_fault_tests()  # pickup truck, 50 km/h, dry: double lane change, step steer


def _fault(case: tuple) -> tuple[Fault, ...]:
    return (Fault(*case[:4], magnitude=case[4]),) if case else ()


# ---------------------------------------------------------------------------------------------- sensors


def test_fault_free_chain_is_the_one_of_before():
    """Without faults the chain is the five effects it had before faults existed (in that order), and its bits
    are those of before: the sha256 of 300 samples of the default config on fixed inputs (seed 42) was taken
    when faults were added and must not change."""
    assert SensorConfig(faults=()) == SensorConfig() and SensorConfig().faults == ()
    model = SensorModel(SensorConfig())
    assert [type(e).__name__ for e in model.effects] == ["Bias", "BiasDrift", "WhiteNoise", "Spikes", "Quantize"]
    x = np.random.default_rng(0).normal(0.0, 5.0, (300, N_CHANNELS))
    model.reset(np.random.default_rng(42))
    out = np.stack([model.apply(row.copy()) for row in x])
    assert hashlib.sha256(out.tobytes()).hexdigest() == (
        "fa6286165cb251b80a1385e985264d86a8a9492b7f49ac9687d3c49b3f768b64"
    )
    assert (
        SensorConfig.ideal().is_ideal
        and not dataclasses.replace(
            SensorConfig.ideal(), faults=_fault(("wheel_dropout", 1.0, 1.0, "fl", 0.0))
        ).is_ideal
    )


FAULTS = (
    Fault("wheel_dropout", 0.5, 0.5, "fl"),
    Fault("wheel_stuck", 1.0, 0.5, "omega_rl"),
    Fault("spike_burst", 1.5, 1.0, "fr", magnitude=10.0, rate_hz=20.0),
    Fault("yaw_rate_stuck", 2.0, 0.5),
)


def _sim_run(make_sim, faults, seed=0, steps=300):
    """(sensors, ideal sensors) of a VehicleSim run with a fixed command (no driver: the car's motion cannot
    depend on the readings), default sensors plus ``faults``."""
    sim = make_sim("e_class_sedan", sensors=SensorConfig(faults=faults))
    samples = [sim.reset(speed=15.0, seed=seed)]
    samples += [sim.step(Command(steer=0.03, drive_torque=(0.0, 0.0, 150.0, 150.0))) for _ in range(steps)]
    return np.array([s.sensors for s in samples]), np.array([s.ideal_sensors for s in samples])


@pytest.fixture(scope="module")
def sim_runs():
    from vvenv.simulator.sim import VehicleSim

    sims = []

    def make(*args, **kwargs):
        sims.append(VehicleSim(*args, **kwargs))
        return sims[-1]

    runs = {"clean": _sim_run(make, ()), "faulty": _sim_run(make, FAULTS), "again": _sim_run(make, FAULTS)}
    runs["other_seed"] = _sim_run(make, FAULTS, seed=1)
    runs["clean_other_seed"] = _sim_run(make, (), seed=1)
    for sim in sims:
        sim.close()
    return runs


def _window(fault: Fault, n: int) -> np.ndarray:
    t = np.arange(n) / RATE
    return (t >= fault.start_s - 1e-9) & (t < fault.start_s + fault.duration_s - 1e-9)


def test_faults_touch_only_their_channel_and_window(sim_runs):
    """Same seed: every channel without a fault, and each faulted channel outside its window, are bit for bit
    those of the run without faults (the faults draw from a generator of their own); the truth too."""
    clean, ideal = sim_runs["clean"]
    faulty, ideal_f = sim_runs["faulty"]
    assert np.array_equal(ideal, ideal_f)
    touched = np.zeros_like(clean, dtype=bool)
    for f in FAULTS:
        touched[:, f.channel_index] |= _window(f, len(clean))
    assert np.array_equal(faulty[~touched], clean[~touched])
    assert not np.array_equal(faulty, clean)


def test_each_fault_reads_as_specified(sim_runs):
    clean, _ = sim_runs["clean"]
    faulty, _ = sim_runs["faulty"]
    n = len(clean)
    dropout, stuck, spikes, yaw = FAULTS
    w = _window(dropout, n)
    assert w.sum() == 50 and np.all(faulty[w, CHANNEL_INDEX["omega_fl"]] == 0.0)  # 0.5 s at 100 Hz, exactly 0
    for f, name in ((stuck, "omega_rl"), (yaw, "yaw_rate")):  # the reading of the sample before, held exactly
        w = _window(f, n)
        first = int(np.flatnonzero(w)[0])
        i = CHANNEL_INDEX[name]
        assert np.all(faulty[w, i] == clean[first - 1, i]) and np.any(clean[w, i] != clean[first - 1, i])
    w = _window(spikes, n)
    i = CHANNEL_INDEX["omega_fr"]
    jump = faulty[w, i] - clean[w, i]
    hit = jump != 0.0
    assert np.allclose(np.abs(jump[hit]), 10.0, rtol=0, atol=1e-9)  # +-magnitude, exactly up to rounding
    # 100 samples with p = 1 - exp(-20/100) = 0.181 each: 18.1 expected, std 3.9; 4 std either side.
    p = 1.0 - math.exp(-0.2)
    assert abs(hit.sum() - 100 * p) < 4 * math.sqrt(100 * p * (1 - p))
    assert 0 < np.sum(jump > 0) < hit.sum()  # both signs


def test_faults_are_seeded(sim_runs):
    """Same seed, same bits; another seed draws other spikes (and, as without faults, other noise)."""
    assert np.array_equal(sim_runs["faulty"][0], sim_runs["again"][0])
    i, w = CHANNEL_INDEX["omega_fr"], _window(FAULTS[2], len(sim_runs["faulty"][0]))
    spikes = [
        np.flatnonzero(run[w, i] - clean[w, i])
        for run, clean in (
            (sim_runs["faulty"][0], sim_runs["clean"][0]),
            (sim_runs["other_seed"][0], sim_runs["clean_other_seed"][0]),
        )
    ]
    assert not np.array_equal(*spikes)


@pytest.mark.parametrize(
    "kwargs,error,match",
    [
        (dict(kind="wheel_fire", start_s=0.0, duration_s=1.0), UnknownNameError, "spike_burst, wheel_dropout"),
        (dict(kind="wheel_dropout", start_s=0.0, duration_s=-1.0, channel="fl"), InvalidParameterError, "duration"),
        (dict(kind="wheel_dropout", start_s=0.0, duration_s=0.0, channel="fl"), InvalidParameterError, "duration"),
        (dict(kind="wheel_dropout", start_s=-1.0, duration_s=1.0, channel="fl"), InvalidParameterError, "start_s"),
        (dict(kind="wheel_stuck", start_s=math.nan, duration_s=1.0, channel="fl"), InvalidParameterError, "start_s"),
        (dict(kind="wheel_stuck", start_s=0.0, duration_s=1.0, channel="left"), InvalidParameterError, "channel"),
        (dict(kind="wheel_stuck", start_s=0.0, duration_s=1.0), InvalidParameterError, "channel"),
        (dict(kind="yaw_rate_stuck", start_s=0.0, duration_s=1.0, channel="fl"), InvalidParameterError, "yaw_rate"),
        (dict(kind="spike_burst", start_s=0.0, duration_s=1.0, channel="fl"), InvalidParameterError, "magnitude"),
        (
            dict(kind="spike_burst", start_s=0.0, duration_s=1.0, channel="fl", magnitude=-2.0),
            InvalidParameterError,
            "magnitude",
        ),
        (
            dict(kind="wheel_dropout", start_s=0.0, duration_s=1.0, channel="fl", magnitude=3.0),
            InvalidParameterError,
            "magnitude",
        ),
    ],
)
def test_bad_faults_are_typed_errors(kwargs, error, match):
    with pytest.raises(error, match=match) as err:
        Fault(**kwargs)
    assert isinstance(err.value, VvenvError) and isinstance(err.value, ValueError)
    if error is UnknownNameError:
        assert all(kind in str(err.value) for kind in FAULT_KINDS)


def test_faults_must_be_faults():
    with pytest.raises(InvalidParameterError, match="faults"):
        SensorConfig(faults=("wheel_dropout",))
    assert SensorConfig(faults=[FAULTS[0]]).faults == (FAULTS[0],)  # a list is kept as a tuple (hashable)
    assert Fault("wheel_stuck", 0.0, math.inf, "rr").duration_s == math.inf  # permanent


# ---------------------------------------------------------------------------------------------- estimator


@pytest.fixture(scope="module")
def dlc():
    """The pickup truck's double lane change with each fault of ``FAULT_CASES`` (none, then one per kind from
    3 s), replayed with the monitor off and on: name -> (recording, estimates off, estimates on, status on)."""
    out = {}
    for name, case in FAULT_CASES.items():
        rec = record(DLC, faults=_fault(case))
        off, _ = replay(rec)
        on, est = replay(rec, monitor=True)
        out[name] = (rec, off, on, est.status)
    return out


def test_defaults_leave_the_estimator_bit_identical(dlc):
    """monitor=False, bias_compensation=False (the defaults) is the estimator without the new arguments, bit for
    bit (the path ``vvenv.estimation.export`` generates C for); with ideal sensors (nothing to detect or mask)
    the monitor changes no bit either."""
    rec = dlc["none"][0]
    art = load_estimator("fnn")
    plain = OnlineEstimator(art, rec.vehicle)
    explicit = OnlineEstimator(art, rec.vehicle, monitor=False, bias_compensation=False)
    a = np.array([plain.step(x[0], x[1], x[2], x[3], x[4:8]) for x in rec.inputs])
    b = np.array([explicit.step(x[0], x[1], x[2], x[3], x[4:8]) for x in rec.inputs])
    assert np.array_equal(a, b) and np.array_equal(a, dlc["none"][1])
    assert plain.status == {
        "active": {},
        "monitor": None,
        "bias": None,
        "gate": {"masked": {}, "now": []},
        "channels": {"faults": {}, "now": ""},  # the guard's checks: nothing on a healthy run
    }
    ideal = record(STEP, sensors=SensorConfig.ideal())
    on, est = replay(ideal, monitor=True)
    assert np.array_equal(on, replay(ideal)[0])
    assert est.status["monitor"]["detections"] == {} and est.status["monitor"]["masked_samples"] == {}


# Detection delays after the fault's start at 3 s: persist_s (0.2 s) for a dropout, stuck_s (0.25 s) for a
# frozen wheel, three spikes for a burst (0.15 s expected at 20 spikes/s; 0.5 s allowed), and for the yaw rate
# stuck_s and then until the car's yaw rate leaves the frozen value by yaw_tol: the lane change's first steer
# comes at about 3.5 s, so 3.25-3.8 s.
DETECTION = {
    "wheel_dropout fl 3-6 s": ("omega_fl", "dropout", 3.0, 3.25),
    "wheel_stuck rl 3-6 s": ("omega_rl", "stuck", 3.0, 3.3),
    "spike_burst fr 10 rad/s 3-5 s": ("omega_fr", "spikes", 3.0, 3.5),
    "yaw_rate_stuck 3-6 s": ("yaw_rate", "stuck", 3.25, 3.8),
}


@pytest.mark.parametrize("name", list(DETECTION))
def test_detection_flags_the_right_channel_in_time_and_clears(dlc, name):
    channel, kind, earliest, latest = DETECTION[name]
    status = dlc[name][3]["monitor"]
    events = status["events"]
    assert [(e[1], e[2], e[3]) for e in events] == [(channel, kind, "detected"), (channel, kind, "cleared")]
    assert earliest <= events[0][0] <= latest, events
    # Cleared after recover_s (1 s) of healthy readings, counted from the last faulty one: the fault's end (a
    # burst's last spike: within 0.5 s of its end but with probability exp(-10) at 20 spikes/s).
    end = 3.0 + FAULT_CASES[name][2]
    assert end + (0.5 if kind == "spikes" else 0.98) <= events[1][0] <= end + 1.2, events
    assert status["first_detection_s"] == {channel: events[0][0]} and status["active"] == {}


def test_no_false_alarm_on_clean_runs(dlc):
    """Healthy default sensors (with their isolated tooth spikes, which are masked sample by sample but not
    reported) on several manoeuvres: nothing is reported. The icy tight lane change is the run where the front
    axle slides at full lock (both front wheels read ~25 % slow) that a per-wheel check took for two faulty
    rear wheels; the axle-partner rule keeps it clean."""
    specs = [
        next(s for s in table2() if s.test_id == "table2/r07_tight_dlc_icy/t02"),  # c_class_sedan 20 km/h ice
        TestSpec("clean/sine", "clean", "vvenv/SineSteer-v0", "e_class_suv", "dry", 0.0, 60.0, 1),
        TestSpec("clean/parking", "clean", "vvenv/ParkingSteer-v0", "c_class_sedan", "dry", 0.0, 5.0, 1),
        TestSpec("clean/step_wet", "clean", "vvenv/StepSteer-v0", "escalade", "wet", 0.0, 80.0, 1),
    ]
    statuses = [dlc["none"][3]["monitor"]] + [replay(record(s), monitor=True)[1].status["monitor"] for s in specs]
    for status in statuses:
        assert status["detections"] == {} and status["events"] == [], status
        assert sum(status["masked_samples"].values()) <= 5  # only the isolated spikes (0.02/s per wheel)


def test_monitor_keeps_vx_under_wheel_faults(dlc):
    """Measured vx NRMS [%] (fault-free 0.22 off, 0.16 on: masking the isolated spikes helps too): a dropped
    front-left wheel gives 8.1 off (vx_hat is the mean wheel speed plus the network's correction, and one of
    four reads 0) and 0.16 on; the spike burst 0.68 off, 0.16 on. Bounds: on within 1.5x of the fault-free run
    with the monitor off (measured 0.7x), off worse than 10x (dropout, measured 37x) and 2x (spikes, 3.1x). A
    wheel stuck at constant speed hardly matters (0.23 off): it is still detected and masked."""
    ref = nrms(dlc["none"][0].vx, dlc["none"][1][:, 0])
    for name, worse in (("wheel_dropout fl 3-6 s", 10.0), ("spike_burst fr 10 rad/s 3-5 s", 2.0)):
        rec, off, on, _ = dlc[name]
        assert nrms(rec.vx, on[:, 0]) <= 1.5 * ref
        assert nrms(rec.vx, off[:, 0]) >= worse * ref, name
    rec, _, on, _ = dlc["wheel_stuck rl 3-6 s"]
    assert nrms(rec.vx, on[:, 0]) <= 1.5 * ref


def test_monitor_replaces_a_stuck_yaw_rate(dlc):
    """vy NRMS [%] under a stuck yaw rate with the monitor (the wheel-speed yaw rate instead, from detection at
    3.63 s until 1 s after the gyro is live again): within 10 % of the fault-free run (measured 56.6 vs 54.9,
    RMSE 0.035 vs 0.034 m/s; the shipped model's vy on this unseen truck is poor either way, and off it reads
    46.5: a wrong yaw rate happens to lower this run's error, so no bound is set on it)."""
    rec, _, on, _ = dlc["yaw_rate_stuck 3-6 s"]
    ref = nrms(dlc["none"][0].vy, dlc["none"][2][:, 1])
    assert nrms(rec.vy, on[:, 1]) <= 1.1 * ref


def test_wrapper_reports_faults_and_matches_the_replay():
    """``VelocityEstimates(..., monitor=True)``: ``info["estimator_faults"]`` at every step (empty until the
    dropout at 2 s is reported 0.19 s later), and the estimates are the replay's (``record`` / ``replay`` stand
    for the wrapper); without the monitor there is no such key."""
    faults = (Fault("wheel_dropout", 2.0, 2.0, "fl"),)
    env = VelocityEstimates(
        gym.make(STEP.env_id, vehicle=STEP.vehicle, speed_kph=STEP.speed_kph, sensors=SensorConfig(faults=faults)),
        model="fnn",
        monitor=True,
    )
    try:
        obs, info = env.reset(seed=STEP.seed)
        driver = env.unwrapped.make_driver()
        driver.reset(obs, info)
        seen, estimates = [info["estimator_faults"]], [(obs["vx_hat"][0], obs["vy_hat"][0])]
        times = [info["time"]]
        while True:
            obs, _, terminated, truncated, info = env.step(driver(obs, info, 0.01))
            seen.append(info["estimator_faults"])
            estimates.append((obs["vx_hat"][0], obs["vy_hat"][0]))
            times.append(info["time"])
            if terminated or truncated:
                break
    finally:
        env.close()
    times = np.round(times, 6)
    assert all(s == {} for s, t in zip(seen, times, strict=True) if t < 2.19)
    assert all(s == {"omega_fl": "dropout"} for s, t in zip(seen, times, strict=True) if 2.19 <= t < 5.0)
    replayed, _ = replay(record(STEP, faults=faults), monitor=True)
    assert np.array_equal(np.array(estimates, np.float32), replayed.astype(np.float32))
    plain = VelocityEstimates(gym.make(STEP.env_id, vehicle=STEP.vehicle))
    try:
        assert "estimator_faults" not in plain.reset(seed=0)[1]
    finally:
        plain.close()
    assert estimated_velocity  # the velocity source the wrapper's users pass to drivers


def test_bad_thresholds_raise():
    with pytest.raises(InvalidParameterError, match="residual_rel"):
        MonitorThresholds(residual_rel=-0.1)


# ---------------------------------------------------------------------------------------------- bias


def test_bias_is_learnt_at_standstill():
    """3 s at standstill (wheels reading noise around 0) with offsets a_x 0.1, a_y 0.2 m/s^2, r 0.01 rad/s and
    the default sensors' noise: after the first second (the stop settling) the averages hold the offsets to
    within 4 std of the mean of their 200 samples; a_x only with ``flat_road`` (on a grade it reads g sin(grade))."""
    rng = np.random.default_rng(3)
    vehicle = get_vehicle(DLC.vehicle)
    n = 300
    inputs = np.column_stack(
        (
            0.1 + rng.normal(0, 0.05, n),
            0.2 + rng.normal(0, 0.05, n),
            0.01 + rng.normal(0, 0.002, n),
            np.zeros(n),
            rng.normal(0, 0.05, (n, 4)),
        )
    )
    for flat in (False, True):
        est = OnlineEstimator(load_estimator("fnn"), vehicle, bias_compensation=True, flat_road=flat)
        for x in inputs:
            est.step(x[0], x[1], x[2], x[3], x[4:8])
        bias = est.status["bias"]
        assert bias["samples"] == {"standstill": n - 100, "straight": 0}
        assert bias["ay"] == pytest.approx(0.2, abs=4 * 0.05 / math.sqrt(200))
        assert bias["yaw_rate"] == pytest.approx(0.01, abs=4 * 0.002 / math.sqrt(200))
        assert bias["ax"] == (pytest.approx(0.1, abs=4 * 0.05 / math.sqrt(200)) if flat else 0.0)


def test_bias_compensation_removes_the_steady_vy_offset_of_a_biased_imu():
    """The step steer of the pickup truck (50 km/h, 4 m/s^2, seed 2) with an IMU of 10x the default constant
    bias std (accel_bias 0.2 m/s^2, gyro_bias 0.01 rad/s: this seed draws a_y -0.126 m/s^2, r +0.0131 rad/s)
    against the same run with the default sensors (the same draws / 10; all other bits equal). The offset the
    larger bias adds to the mean vy error of the steady state (2.5-5 s) is -0.026 m/s without compensation and
    -0.0008 m/s with it (learnt in the 1 s of straight driving before the step): bound 5x smaller (measured
    33x; seeds 0 and 1 give 6x and 1500x). The learnt yaw-rate offset is the drawn one to within 0.002 rad/s."""
    spec = dataclasses.replace(STEP, seed=2)
    base, biased = record(spec), record(spec, sensors=SensorConfig(accel_bias=0.2, gyro_bias=0.01))
    assert biased.bias["ay"] == pytest.approx(10 * base.bias["ay"]) and abs(biased.bias["ay"]) > 0.1
    steady = (base.time >= 2.5) & (base.time < 5.0)

    def offset(rec, compensate):
        out, est = replay(rec, bias_compensation=compensate)
        return float(np.mean(out[steady, 1] - rec.vy[steady])), est.status["bias"]

    (off0, _), (off1, _) = offset(base, False), offset(biased, False)
    (on0, _), (on1, learnt) = offset(base, True), offset(biased, True)
    assert abs(off1 - off0) > 0.01  # the bias is visible: 1 cm/s of steady vy
    assert abs(on1 - on0) <= abs(off1 - off0) / 5
    assert learnt["yaw_rate"] == pytest.approx(biased.bias["yaw_rate"], abs=0.002)
    assert learnt["samples"]["straight"] > 0 and learnt["samples"]["standstill"] == 0


def test_gym_make_forwards_the_monitor_flags():
    """gym.make(id, estimator=..., estimator_monitor=True) is the wrapper with its monitor on (info carries what it
    saw, empty on a clean run); the flags without an estimator are refused with the fix in the message."""
    import gymnasium as gym

    from vvenv.errors import InvalidParameterError

    env = gym.make("vvenv/StepSteer-v0", estimator="fnn", estimator_monitor=True)
    try:
        _, info = env.reset(seed=0)
        _, _, _, _, info = env.step(env.action_space.sample() * 0)
        assert info["estimator_faults"] == {}
    finally:
        env.close()
    with pytest.raises(InvalidParameterError, match="need estimator"):
        gym.make("vvenv/StepSteer-v0", estimator_monitor=True)
