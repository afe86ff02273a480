"""The guard's checks of the channels against each other (vvenv.estimation.identify.IdentificationGuard): silent on
every lap of a real race car, each fault it names found on that car's lap, the same codes in numpy and the C step,
and in the fault column of vvenv estimate."""

import json

import numpy as np
import pytest
from toolchain import CC, needs_cc

from train.real_logs import DEFAULT_REAL, _read_piece
from vvenv.estimation import OnlineEstimator, load_estimator
from vvenv.estimation.export import CompiledEstimator
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.estimation.identify import GUARD_REASONS
from vvenv.logs import FAULT_COLUMN, estimate_log

CAR = json.loads((DEFAULT_REAL / "ferrari_250lm.json").read_text())
LAPS = sorted(DEFAULT_REAL.glob("ferrari_250lm__lap_*.csv.gz"))


def _inputs(path) -> np.ndarray:
    c = _read_piece(path)
    return np.stack([c[s] for s in INPUT_SIGNALS], axis=1)


def _codes(inputs, model="fnn") -> np.ndarray:
    return CompiledEstimator(load_estimator(model), CAR).run_all(inputs)[1]


@needs_cc
def test_the_guard_is_silent_on_every_real_lap():
    """The 11 laps of the real race car at its limit (a_y to 15 m/s^2, a_y vibrating by 2-4 m/s^2 on the
    straights, counter-steer): no channel fault but the gate's few masked samples (4 in 55,000; the gate's own
    tests judge those)."""
    for lap in LAPS:
        codes = _codes(_inputs(lap))
        assert set(np.unique(codes)) <= {0, GUARD_REASONS.index("gate") + 1}, lap.name
        assert np.count_nonzero(codes) <= 2, lap.name


def _deg_per_s(u):
    u[:, 2] = np.degrees(u[:, 2])


def _flipped_steering(u):
    u[:, 3] = -u[:, 3]


def _frozen(u):
    u[2000:2050] = u[2000]  # 0.5 s of one CAN frame, from 20 s


@needs_cc
@pytest.mark.parametrize(
    "fault, reason, by_s",
    [(_deg_per_s, "yaw rate unit", 15.0), (_flipped_steering, "steering sign", 5.0), (_frozen, "frozen inputs", 20.21)],
    ids=["yaw_rate_in_deg_per_s", "steering_sign_flipped", "inputs_frozen_0.5s"],
)
def test_each_channel_fault_is_found_on_the_real_lap(fault, reason, by_s):
    """On the real lap 0 with the yaw rate logged in deg/s (r vx / a_y reads 57), the steering's sign flipped, or
    every input held for 0.5 s: the guard names the fault by the stated time (1 s of net contradicting cornering
    after the first corners: deg/s from 12.7 s, the flip from 3.1 s; a frozen bus FROZEN_S = 0.2 s after it
    stops), and the frozen bus only while it is frozen (its 30 samples from 0.2 s on)."""
    u = _inputs(LAPS[0])
    fault(u)
    codes = _codes(u)
    found = np.flatnonzero(codes == GUARD_REASONS.index(reason) + 1)
    assert found.size and found[0] / 100 <= by_s
    if reason == "frozen inputs":
        assert found.tolist() == list(range(2020, 2050))


def test_numpy_and_the_c_step_give_the_same_codes():
    """The numpy guard (the reference) and the C step's on the physics model, lap 0 with the steering flipped and
    then every input frozen: the same code in every sample (the checks are comparisons and counts: exact)."""
    u = _inputs(LAPS[0])[:3000]
    _flipped_steering(u)
    _frozen(u)
    estimator = OnlineEstimator(load_estimator("physics"), CAR)
    reference = []
    for row in u:
        estimator.step(row[0], row[1], row[2], row[3], row[4:8])
        reference.append(GUARD_REASONS.index(estimator.fault) + 1 if estimator.fault else 0)
    assert {"steering sign", "frozen inputs"} <= set(estimator.status["channels"]["faults"])
    if CC is None:
        pytest.skip("no C compiler: the numpy side is checked")
    assert np.array_equal(_codes(u, "physics"), reference)


@needs_cc
def test_vvenv_estimate_writes_the_code_per_row(tmp_path):
    """vvenv estimate on the real lap with 0.5 s of frozen inputs: the CSV's last column is the code (4: frozen
    inputs) in exactly those rows, 0 elsewhere, and info counts them."""
    c = _read_piece(LAPS[0])
    c = {k: v.copy() for k, v in c.items()}
    for s in INPUT_SIGNALS:
        c[s][2000:2050] = c[s][2000]
    log = tmp_path / "frozen.csv"
    names = ["time", *INPUT_SIGNALS]
    np.savetxt(log, np.stack([c[n] for n in names], axis=1), delimiter=",", header=",".join(names), comments="")
    info: dict = {}
    estimate_log(log, DEFAULT_REAL / "ferrari_250lm.json", tmp_path / "out.csv", info=info)
    header = (tmp_path / "out.csv").read_text().split("\n", 1)[0].split(",")
    table = np.loadtxt(tmp_path / "out.csv", delimiter=",", skiprows=1)
    assert header[-1] == FAULT_COLUMN
    frozen = GUARD_REASONS.index("frozen inputs") + 1
    assert np.flatnonzero(table[:, -1] == frozen).tolist() == list(range(2020, 2050))
    assert info["faults"]["frozen inputs"] == 30
