"""The car's axle stiffness identified while it drives (``vvenv.estimation.identify``), the physics lateral
velocity it gives, and ``vvenv identify``: against the linear single-track model (where the identification
must find the model's own stiffness), the simulator's effective axle stiffness, and the batch least-squares
solution that recursive least squares must equal."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from single_track import STIFFNESS, VEHICLE, bicycle_episode, sine_steer

from vvenv.cli import main
from vvenv.estimation.identify import (
    PhysicsVy,
    StiffnessIdentifier,
    _JointRLS,
    given_stiffness,
    identify_signals,
    physics_signals,
)
from vvenv.estimation.vehicle import EstimatorVehicle
from vvenv.estimation.vehicle_file import FRONT_KEY, REAR_KEY
from vvenv.logs import LogError, identify_logs


def test_rls_without_forgetting_is_the_batch_least_squares_solution():
    """The joint RLS with forgetting 1 from a diagonal prior P0 is the ridge solution
    theta = (H'H + P0^-1)^-1 (H'y + P0^-1 theta0) exactly (Ljung 2nd ed. 11.2), whatever the order of the rows;
    a parameter with prior std 0 is held at its prior. Bound 1e-9 relative: round-off over 2000 updates."""
    rng = np.random.default_rng(3)
    h = rng.normal(size=(2000, 3)) * [1.0, 2.0, 0.5]
    truth = np.array([2.5e-5, 1.5e-5, 0.08])
    y = h @ truth + 1e-5 * rng.normal(size=2000)
    theta0, std0 = (1e-5, 1e-5, 0.05), (1e-5, 1e-5, 0.05)
    rls = _JointRLS(theta0, std0, noise_std=1e-5, forgetting=1.0)
    for row, value in zip(h, y, strict=True):
        rls.update(value, tuple(row))
    p0_inv = np.diag([1.0 / p for p in rls.p0])
    ridge = np.linalg.solve(h.T @ h + p0_inv, h.T @ y + p0_inv @ np.array(theta0))
    np.testing.assert_allclose(rls.theta, ridge, rtol=1e-9)
    np.testing.assert_allclose(rls.theta, truth, rtol=0.01)
    held = _JointRLS(theta0, (1e-5, 0.0, 0.05), noise_std=1e-5, forgetting=0.999)
    for row, value in zip(h, y, strict=True):
        held.update(value, tuple(row))
    assert held.theta[1] == theta0[1] and held.var(1) == 0.0


@pytest.fixture(scope="module")
def bicycle_drive():
    """60 s of the linear single-track model (no tire lag, no roll): sine steers of 1.5 deg at 0.3, 0.5 and 0.8
    Hz at 15, 20 and 25 m/s, 20 s each."""
    return [bicycle_episode(v, sine_steer(1.5, hz), 20.0) for v, hz in ((15.0, 0.3), (20.0, 0.5), (25.0, 0.8))]


def test_identification_finds_the_single_track_models_own_stiffness(bicycle_drive):
    """On the model's own signals (Eqs. (5) and (6) hold but for the backward difference of dr/dt and the Euler
    leaky integrator), 60 s of sine steering identify C_r within 3 % and C_f within 5 % of the model's
    (80 / 110 kN/rad; the start, 15 /rad of the static axle load, is 119 / 109 kN/rad: the front must move 49 %),
    from a cold start and warm over the three logs, the roll term with them; the reported std is below 10 %."""
    ident, first = None, None
    for s in bicycle_drive:
        _c_r, _roll, _rel, ident = identify_signals(s.ay, s.r, s.swa, s.vx, s.vehicle, ident)
        first = ident.value.front if first is None else first
    value = ident.value
    assert value.rear == pytest.approx(STIFFNESS[1], rel=0.03)
    assert value.front == pytest.approx(STIFFNESS[0], rel=0.05)
    assert value.rear_std < 0.1 * value.rear and value.front_std < 0.1 * value.front and value.updates > 300
    # the model has no roll: the roll term goes from its 5 deg/g prior (g k = 0.087) to 0
    assert abs(value.roll) < 0.02


def test_identification_freezes_without_excitation():
    """Straight driving at 20 m/s (no steering) carries no information on C: no update, theta and its
    variance held at the start (the freeze), however long it drives."""
    s = bicycle_episode(20.0, lambda t: 0.0, 30.0)
    _c_r, _roll, _rel, ident = identify_signals(s.ay, s.r, s.swa, s.vx, s.vehicle)
    start = StiffnessIdentifier(s.vehicle).value
    assert ident.value.updates == 0 and ident.value.rear == start.rear and ident.value.rear_std == start.rear_std


def test_physics_vy_recovers_the_single_track_models_vy_with_its_stiffness(bicycle_drive):
    """PhysicsVy (Eq. (7)) with the model's C_r is its vy within 2 % RMS of the peak (the quasi-static rear
    slip is exact in the model; what remains is dr/dt's backward difference); with C_r 30 % off it errs 10x more,
    so the test fails for a physics that ignores the stiffness; vy = 0 errs 50x more."""
    s = bicycle_drive[1]
    peak = np.max(np.abs(s.vy))
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    n = len(s.vy)
    no_roll = np.zeros(n)  # the model does not roll
    right = rms(np.array(physics_signals(s.ay, s.r, s.vx, np.full(n, STIFFNESS[1]), no_roll, s.vehicle)) - s.vy)
    wrong = rms(np.array(physics_signals(s.ay, s.r, s.vx, np.full(n, 1.3 * STIFFNESS[1]), no_roll, s.vehicle)) - s.vy)
    assert right < 0.02 * peak and wrong > 10 * right and rms(s.vy) > 50 * right


def test_physics_vy_in_steady_cornering_is_the_closed_form():
    """Constant a_y, r, vx (steady state, no roll): vy converges to l_r r - vx m a_y l_f / (L C_r) (Gillespie
    eq. 6-21 with a_y = r vx), exactly, since the kinematics a_y - r vx = 0 add nothing."""
    v = VEHICLE
    vx, r = 20.0, 0.2
    ay = r * vx
    phys = PhysicsVy(v)
    for _ in range(2000):
        vy = phys.step(ay, r, vx, 1e5, 0.0)
    closed = v["lr"] * r - vx * v["mass"] * ay * v["lf"] / ((v["lf"] + v["lr"]) * 1e5)
    assert vy == pytest.approx(closed, rel=1e-9)


def test_given_stiffness_reads_the_vehicle_parameters():
    """A params.json with rear_axle_stiffness is "given"; without the front one, the front follows the start
    ratio; without either, nothing is given (the estimator identifies). Given without a std, the identifier
    holds it through 60 s of exciting driving; with a std it adapts from there toward the model's own."""
    assert given_stiffness(VEHICLE) is None
    g = given_stiffness({**VEHICLE, REAR_KEY: 1.1e5, FRONT_KEY: 0.8e5})
    assert (g.front, g.rear, g.source) == (0.8e5, 1.1e5, "given")
    lf, lr = VEHICLE["lf"], VEHICLE["lr"]
    assert given_stiffness({**VEHICLE, REAR_KEY: 1e5}).front == pytest.approx(1e5 * lr / lf)
    drive = [bicycle_episode(v, sine_steer(1.5, hz), 20.0) for v, hz in ((15.0, 0.3), (20.0, 0.5), (25.0, 0.8))]
    for params, expected in (({REAR_KEY: 1.5e5}, 1.5e5), ({REAR_KEY: 1.5e5, REAR_KEY + "_std": 3e4}, STIFFNESS[1])):
        ident = StiffnessIdentifier({**VEHICLE, **params})
        for s in drive:
            _c_r, _roll, _rel, ident = identify_signals(s.ay, s.r, s.swa, s.vx, s.vehicle, ident)
        assert ident.value.source == "given" and ident.value.rear == pytest.approx(expected, rel=0.05)


def _write_csv(path, s):
    cols = ["time", "ax", "ay", "yaw_rate", "steering_wheel_angle", "omega_fl", "omega_fr", "omega_rl", "omega_rr"]
    t = np.arange(len(s.ax)) / 100.0
    rows = np.column_stack([t, s.ax, s.ay, s.r, s.swa, s.omega])
    path.write_text(",".join(cols) + "\n" + "\n".join(",".join(f"{x:.9g}" for x in row) for row in rows) + "\n")


def test_vvenv_identify_writes_the_stiffness_the_estimator_then_uses(tmp_path, bicycle_drive):
    """``vvenv identify`` over the model's logs writes C_f, C_r (within 3 % / 5 % of the model's, as the online
    identifier: the shipped physics estimator's vx is the model's speed within 1 %) and their std into the
    params.json, keeping the user's keys; ``vvenv estimate --model physics`` then reports them as in use."""
    logs = []
    for i, s in enumerate(bicycle_drive):
        logs.append(tmp_path / f"log{i}.csv")
        _write_csv(logs[-1], s)
    params = tmp_path / "car.json"
    params.write_text(json.dumps({**VEHICLE, "note": "kept"}))
    assert (
        main(
            ["identify", "--model", "physics", "--in", *map(str, logs), "--vehicle", str(params), "--out", str(params)]
        )
        == 0
    )
    out = json.loads(params.read_text())
    assert out["note"] == "kept" and out[REAR_KEY] == pytest.approx(STIFFNESS[1], rel=0.03)
    assert out[FRONT_KEY] == pytest.approx(STIFFNESS[0], rel=0.05) and out[REAR_KEY + "_std"] > 0
    csv = tmp_path / "est.csv"
    assert (
        main(["estimate", "--in", str(logs[0]), "--vehicle", str(params), "--out", str(csv), "--model", "physics"]) == 0
    )
    header, first = csv.read_text().splitlines()[:2]
    assert header == "time,vx_hat,vy_hat,vx_std,vy_std,c_front,c_rear,c_front_std,c_rear_std,fault"
    assert float(first.split(",")[6]) == pytest.approx(out[REAR_KEY], abs=0.1)


def test_vvenv_identify_refuses_logs_without_excitation(tmp_path):
    """A straight log identifies nothing: a typed LogError saying what driving is needed, no file written."""
    log = tmp_path / "straight.csv"
    _write_csv(log, bicycle_episode(20.0, lambda t: 0.0, 20.0))
    with pytest.raises(LogError, match="do not excite"):
        identify_logs([log], VEHICLE, tmp_path / "out.json", model="physics")
    assert not (tmp_path / "out.json").exists()
    assert math.isfinite(StiffnessIdentifier(VEHICLE).value.rear)


def _noisy(s, seed=0, ay_std=0.05, r_std=0.002):
    """``s`` with the sensor noise of a production IMU (a_y 0.05 m/s^2, r 0.002 rad/s, white)."""
    from dataclasses import replace

    rng = np.random.default_rng(seed)
    return replace(s, ay=s.ay + ay_std * rng.normal(size=len(s.ay)), r=s.r + r_std * rng.normal(size=len(s.r)))


def test_vvenv_identify_refuses_noisy_straight_logs_and_never_writes_a_bound(tmp_path):
    """Two straight 20 s logs with realistic noise: refused with what driving is missing, no file (before, the
    identification's bound of 20x the start value was written with exit 0)."""
    logs = []
    for i in range(2):
        logs.append(tmp_path / f"straight{i}.csv")
        _write_csv(logs[-1], _noisy(bicycle_episode(20.0, lambda t: 0.0, 20.0), seed=i))
    with pytest.raises(LogError, match="curves"):
        identify_logs(logs, VEHICLE, tmp_path / "out.json", model="physics")
    assert not (tmp_path / "out.json").exists()


def test_vvenv_identify_refuses_a_yaw_rate_in_deg_per_s_and_a_flipped_steering(tmp_path, bicycle_drive):
    """r vx / a_y is 1 in steady cornering on any car; a yaw rate logged in deg/s reads 57 and is refused; a
    steering-wheel angle of the wrong sign too. The same logs as they are identify (the reference)."""
    from dataclasses import replace

    for name, change, message in (
        ("degrees", lambda s: replace(s, r=np.degrees(s.r)), "deg/s"),
        ("flipped", lambda s: replace(s, swa=-s.swa), "opposite sign"),
    ):
        log = tmp_path / f"{name}.csv"
        _write_csv(log, change(bicycle_episode(20.0, sine_steer(4.0, 0.3), 20.0)))
        with pytest.raises(LogError, match=message):
            identify_logs([log], VEHICLE, tmp_path / f"{name}.json", model="physics")
        assert not (tmp_path / f"{name}.json").exists()
        from vvenv.logs import InconsistentLogWarning, estimate_log

        with pytest.warns(InconsistentLogWarning, match=message):  # estimate warns and still estimates
            estimate_log(log, VEHICLE, tmp_path / f"{name}_kf.csv", model="kf")
    ok = tmp_path / "ok.csv"
    _write_csv(ok, bicycle_episode(20.0, sine_steer(4.0, 0.3), 20.0))
    from vvenv.logs import check_channels, read_log

    check_channels(ok, read_log(ok)[1], EstimatorVehicle.load(VEHICLE))  # passes


def test_no_command_overwrites_an_input_log(tmp_path, bicycle_drive):
    """``identify`` and ``estimate`` refuse an output that is an input log: the same path spelt another way, a
    symlink to it, a hard link to it; the log is unchanged."""
    import os

    log = tmp_path / "run.csv"
    _write_csv(log, bicycle_drive[0])
    before = log.read_bytes()
    (tmp_path / "link.csv").symlink_to(log)
    os.link(log, tmp_path / "hard.csv")
    (tmp_path / "sub").mkdir()
    for out in (log, tmp_path / "sub" / ".." / "run.csv", tmp_path / "link.csv", tmp_path / "hard.csv"):
        with pytest.raises(LogError, match="overwrite"):
            identify_logs([log], VEHICLE, out, model="physics")
        with pytest.raises(LogError, match="overwrite"):
            from vvenv.logs import estimate_log

            estimate_log(log, VEHICLE, out, model="kf")
    assert log.read_bytes() == before


def test_given_stiffness_std_and_a_lone_front_stiffness_are_refused():
    """A std larger than its stiffness (1e30: before, vy_hat of 76 m/s) and a front stiffness without the rear
    one (before, ignored without a word) are typed errors of the one vehicle loader."""
    from vvenv.estimation.vehicle_file import vehicle_params

    with pytest.raises(LogError, match="larger"):
        vehicle_params({**VEHICLE, REAR_KEY: 1e5, REAR_KEY + "_std": 1e30})
    with pytest.raises(LogError, match="without"):
        vehicle_params({**VEHICLE, FRONT_KEY: 1e5})
    assert vehicle_params({**VEHICLE, REAR_KEY: 1e5, REAR_KEY + "_std": 2e4})[REAR_KEY] == 1e5


def test_vvenv_identify_warns_naming_the_log_where_two_tires_meet(tmp_path, bicycle_drive):
    """Three logs of the model's car, then three of the same car on tires 1.4x / 2x stiffer (another car, a
    changed tire): a LogsDisagreeWarning naming the first log of the second set; the first three alone warn of
    nothing (their C_r moves by < 1 std from log to log)."""
    import warnings

    from vvenv.logs import LogsDisagreeWarning

    one, other = [], []
    for i, (v, hz) in enumerate(((15.0, 0.3), (20.0, 0.5), (25.0, 0.8))):
        one.append(tmp_path / f"a{i}.csv")
        _write_csv(one[-1], bicycle_drive[i])
        other.append(tmp_path / f"b{i}.csv")
        _write_csv(other[-1], bicycle_episode(v, sine_steer(1.5, hz), 20.0, stiffness=(150_000.0, 220_000.0)))
    with warnings.catch_warnings():
        warnings.simplefilter("error", LogsDisagreeWarning)
        identify_logs(one, VEHICLE, tmp_path / "one.json", model="physics")
    with pytest.warns(LogsDisagreeWarning, match=r"b0\.csv moved the rear axle stiffness") as caught:
        identify_logs(one + other, VEHICLE, tmp_path / "two.json", model="physics")
    assert "a0.csv" in str(caught[0].message)
