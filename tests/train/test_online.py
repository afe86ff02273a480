"""The online evaluation loop: the same test on the truth and on the estimates, and its bookkeeping."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from train.online_eval import drive, evaluate_online
from vvenv import cli
from vvenv.estimation import nrms
from vvenv.scenarios.campaigns import (
    FEASIBLE_SHARE_OF_MU,
    MARGINAL_CLEARANCE,
    feasibility,
    near_limit_speed,
    on_surface,
    unseen_vehicles,
)
from vvenv.simulator.surfaces import SURFACES, get_surface
from vvenv.simulator.vehicles import G


def test_both_velocity_sources_complete_an_unseen_vehicle_dlc(tmp_path):
    spec = unseen_vehicles()[0]
    result = evaluate_online([spec], out=tmp_path)
    row = result["tests"][0]
    for source in ("truth", "estimates"):
        assert row[source]["completed"] and row[source]["cone_hits"] == 0
    # The estimates cost some path accuracy but stay within the ISO lane's slack (about 0.2 m).
    assert row["estimates"]["path_error_max"] < 0.2
    saved = json.loads((tmp_path / "online.json").read_text())
    assert saved["summary"]["estimates"]["completed"] == 1
    assert (tmp_path / "online_trace.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_online_nrms_is_computed_from_the_run():
    """The reported NRMS is the NRMS of the run's own estimate and truth traces (DESIGN.md section 7)."""
    run = drive(unseen_vehicles()[0], use_estimates=True)
    a = run["trace"]
    assert run["nrms_vx"] == pytest.approx(nrms(a[:, 1], a[:, 3]))
    assert run["nrms_vy"] == pytest.approx(nrms(a[:, 2], a[:, 4]))
    assert np.isfinite(a).all()


def _drivable(spec, surface: str, speed: float) -> bool:
    """The physics check ``near_limit_speed`` searches with, written out: at most 0.9 mu g, and a cone
    clearance beyond the marginal band."""
    accel, clearance = feasibility(replace(spec, surface=surface, speed_kph=speed, initial_speed_kph=None))
    return accel <= FEASIBLE_SHARE_OF_MU * get_surface(surface).mu * G and clearance > MARGINAL_CLEARANCE


@pytest.mark.parametrize("vehicle", range(3))
def test_near_limit_speed_is_the_last_drivable_km_h(vehicle):
    spec = unseen_vehicles()[9 * vehicle]  # each unseen car's 58 km/h DLC
    for surface in ("ice", "snow", "wet", "dry"):
        v = near_limit_speed(spec, surface)
        assert 5.0 <= v <= spec.speed_kph
        assert _drivable(spec, surface, v)
        if v < spec.speed_kph:
            assert not _drivable(spec, surface, v + 1.0), (surface, v)


def test_near_limit_speed_falls_with_friction_as_the_closed_form_says():
    """The course asks for a lateral acceleration that grows with v^2 (a = v^2 kappa_max) and may take at
    most 0.9 mu g: v <= sqrt(0.9 mu g / kappa_max). On ice (mu 0.1) that bound is what stops the sedan
    (about 31 km/h; Table 2 marks the ice DLC infeasible from 40 km/h); on snow and dry the cones do first,
    at higher speeds."""
    spec = unseen_vehicles()[0]
    kappa_max = feasibility(spec)[0] / (spec.speed_kph / 3.6) ** 2
    bound = {s: 3.6 * math.sqrt(FEASIBLE_SHARE_OF_MU * get_surface(s).mu * G / kappa_max) for s in SURFACES}
    speeds = {s: near_limit_speed(spec, s) for s in ("ice", "snow", "dry")}
    assert math.floor(bound["ice"]) == speeds["ice"] == 30.0
    assert speeds["snow"] <= bound["snow"] and speeds["dry"] <= min(bound["dry"], spec.speed_kph)
    assert speeds["ice"] < speeds["snow"] < speeds["dry"]
    assert near_limit_speed(replace(spec, speed_kph=20.0), "ice") == 20.0  # never faster than the spec


def test_on_surface_moves_each_spec_to_its_near_limit_speed():
    specs = unseen_vehicles()[::9]
    moved = on_surface(specs, "ice")
    assert [s.speed_kph for s in moved] == [near_limit_speed(s, "ice") for s in specs]
    for before, after in zip(specs, moved, strict=True):
        assert after.surface == "ice" and after.initial_speed_kph is None
        assert after.test_id == f"{before.test_id}_ice" and after.vehicle == before.vehicle
        assert after.speed_kph <= before.speed_kph
        assert after.feasible and not after.marginal  # judged anew: drivable, and not too close to call


def test_evaluate_online_on_ice_completes_on_the_truth_at_the_picked_speed(tmp_path, capsys):
    """``evaluate-online --surface ice``: the 58 km/h DLC (all in the cones on ice) is driven at 30 km/h,
    where the scripted driver completes it on the truth, and the summary counts completions per source."""
    assert cli.main(["evaluate-online", "--surface", "ice", "--limit", "1", "--out", str(tmp_path)]) == 0
    assert "58 -> 30" in capsys.readouterr().out
    result = json.loads((tmp_path / "online.json").read_text())
    row = result["tests"][0]
    assert row["surface"] == "ice" and row["speed_kph"] == 30.0
    assert row["truth"]["completed"] and row["truth"]["cone_hits"] == 0
    assert result["summary"]["truth"]["completed"] == 1 and result["summary"]["truth"]["tests"] == 1
    assert result["completed_both"] == int(row["truth"]["completed"] and row["estimates"]["completed"])
    assert math.isfinite(row["estimates"]["path_error_max"])


@pytest.mark.parametrize("model, share", [("fnn", 0.5), ("default", 0.6)])
def test_online_dlc_on_an_unseen_car_beats_vy_zero(model, share):
    """The shipped estimators, online, in the controllers' loop on a car they were not trained on (the compact SUV
    of the paper's unseen-vehicle protocol, DLC at 58 km/h): vy_hat's RMSE is below ``share`` of the RMSE of
    vy = 0 (the rms of the true vy), so a zero or constant vy estimate fails this test. Measured (2-core VM):
    the paper's networks 0.027 against 0.080 m/s (0.34); the default, the rear-axle filter, 0.040 against 0.078
    (0.51: in a 10 s test its C_r is still near the per-load prior; 0.6 is above that and far below the 1.0 of a
    zero or constant predictor). (On the mid-size sedan at 58 km/h, next to its zero-sideslip
    speed, the true vy peaks at 0.06 m/s and the networks are worse than vy = 0: the report shows it.)"""
    spec = next(s for s in unseen_vehicles() if s.vehicle_name == "compact_suv")
    run = drive(spec, model, use_estimates=True)
    vy, vy_hat = run["trace"][:, 2], run["trace"][:, 4]
    error = float(np.sqrt(np.mean((vy_hat - vy) ** 2)))
    zero = float(np.sqrt(np.mean(vy**2)))
    assert run["completed"] and zero > 0.05  # the test has lateral motion to estimate
    assert error < share * zero, (error, zero)
    assert not float(np.sqrt(np.mean((np.full_like(vy, np.mean(vy)) - vy) ** 2))) < share * zero  # a constant fails
