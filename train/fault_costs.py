"""What sensor faults cost, measured: the online estimator (one test recorded with each fault and replayed through
``OnlineEstimator`` with its monitor off and on, ``fault_nrms_table``) and the controllers that drive on its
estimates (``fault_control_table``); here, above the estimation layer, because it drives the scenarios."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from train.online_eval import drive
from vvenv.estimation import OnlineEstimator, load_estimator
from vvenv.estimation.metrics import nrms, rmse
from vvenv.scenarios.campaigns import TestSpec
from vvenv.scenarios.episode import run_test
from vvenv.simulator.sensors import CHANNEL_INDEX, Bias, Fault, SensorConfig


@dataclass
class Recording:
    """One test driven with its scripted driver on the truth: what the estimator is fed (``inputs``: a_x, a_y,
    r, steering-wheel angle, four wheel speeds, as the observation gives them, from the reset on), the truth
    ``vx``, ``vy`` [m/s], the ``time`` [s] and the episode's ``vehicle``."""

    inputs: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    time: np.ndarray
    vehicle: object
    bias: dict | None = None  # the episode's drawn constant sensor bias of a_x, a_y [m/s^2] and r [rad/s]


def record(spec, sensors=None, faults=()) -> Recording:
    """Drive ``spec`` (``vvenv.scenarios.episode.run_test``) with ``sensors`` (a ``SensorConfig``; the default
    one if None) and ``faults`` added to it, and keep what the estimator needs. The driver steers on the truth,
    so the estimator's settings do not change the run: one recording serves every setting (``replay``)."""
    config = replace(sensors if sensors is not None else SensorConfig(), faults=tuple(faults))
    rows, vx, vy, time, vehicle, bias = [], [], [], [], [], {}

    def keep(obs, info):
        acc, rate = obs["acceleration"], obs["angular_rate"]
        rows.append((acc[0], acc[1], rate[2], obs["steering_wheel_angle"][0], *obs["wheel_speed"]))
        vx.append(info["vx"])
        vy.append(info["vy"])
        time.append(info["time"])

    def on_reset(env, obs, info):
        vehicle.append(env.unwrapped.vehicle)
        for effect in env.unwrapped.simulator.sensor_model.effects:
            if isinstance(effect, Bias):
                bias.update((name, float(effect.value[CHANNEL_INDEX[name]])) for name in ("ax", "ay", "yaw_rate"))
        keep(obs, info)

    run_test(
        spec, on_step=lambda obs, action, reward, term, trunc, info: keep(obs, info), on_reset=on_reset, sensors=config
    )
    # float32 observations as the wrapper passes them on (float(x) of each)
    data = np.array(rows, dtype=np.float64)
    return Recording(data, np.array(vx), np.array(vy), np.array(time), vehicle[0], bias or None)


def replay(recording: Recording, model="fnn", **estimator_kwargs):
    """(estimates (samples, 2) [m/s], the estimator) of ``OnlineEstimator(model, vehicle, **estimator_kwargs)``
    fed the recording sample by sample, as ``VelocityEstimates`` feeds it."""
    est = OnlineEstimator(load_estimator(model), recording.vehicle, **estimator_kwargs)
    out = np.array([est.step(x[0], x[1], x[2], x[3], x[4:8]) for x in recording.inputs])
    return out, est


FAULT_CASES = {  # the faults of ``fault_nrms_table``: each starts at 3 s
    "none": (),
    "wheel_dropout fl 3-6 s": ("wheel_dropout", 3.0, 3.0, "fl", 0.0),
    "wheel_stuck rl 3-6 s": ("wheel_stuck", 3.0, 3.0, "rl", 0.0),
    "spike_burst fr 10 rad/s 3-5 s": ("spike_burst", 3.0, 2.0, "fr", 10.0),
    "yaw_rate_stuck 3-6 s": ("yaw_rate_stuck", 3.0, 3.0, None, 0.0),
}


def fault_nrms_table(specs=None, cases=None, model="fnn", sensors=None) -> list[dict]:
    """vx and vy NRMS [%] of ``model`` on each test of ``specs`` under each fault of ``cases`` (name -> a
    ``Fault``'s (kind, start_s, duration_s, channel, magnitude), or ``()`` for none), with the monitor off and
    on; each row also has what the monitor reported (``detected``: channel -> kind, and the first detection
    time [s]). Default: the pickup truck's double lane change and step steer at 50 km/h on dry."""
    specs = specs if specs is not None else default_fault_tests()
    cases = cases if cases is not None else FAULT_CASES
    rows = []
    for spec in specs:
        for name, case in cases.items():
            faults = (Fault(*case[:4], magnitude=case[4]),) if case else ()
            rec = record(spec, sensors=sensors, faults=faults)
            for monitor in (False, True):
                est_out, est = replay(rec, model, monitor=monitor)
                status = est.status["monitor"] or {}
                rows.append(
                    {
                        "test": spec.test_id,
                        "fault": name,
                        "monitor": monitor,
                        "nrms_vx": nrms(rec.vx, est_out[:, 0]),
                        "nrms_vy": nrms(rec.vy, est_out[:, 1]),
                        "rmse_vy": rmse(rec.vy, est_out[:, 1]),
                        "detected": {e[1]: e[2] for e in status.get("events", []) if e[3] == "detected"},
                        "first_detection_s": status.get("first_detection_s", {}),
                    }
                )
    return rows


def default_fault_tests() -> list:
    """The tests of ``fault_nrms_table``: the pickup truck's ISO double lane change and step steer, 50 km/h, dry."""
    return [
        TestSpec(
            "faults/pickup_truck_dlc_50", "faults", "vvenv/DoubleLaneChange-v0", "pickup_truck", "dry", 0.0, 50.0, 0
        ),
        TestSpec("faults/pickup_truck_step_50", "faults", "vvenv/StepSteer-v0", "pickup_truck", "dry", 0.0, 50.0, 0),
    ]


def format_table(rows: list[dict]) -> str:
    """The rows of ``fault_nrms_table`` as a text table: NRMS [%] with the monitor off and on, vy RMSE [m/s]."""
    head = ("vx off", "vx on", "vy off", "vy on", "rmse off", "on")
    out = [f"{'test':30s} {'fault':32s} " + " ".join(f"{h:>8s}" for h in head) + "  detected (first at)"]
    pairs = {}
    for r in rows:
        pairs.setdefault((r["test"], r["fault"]), {})[r["monitor"]] = r
    for (test, fault), p in pairs.items():
        on = p[True]
        seen = ", ".join(
            f"{c}: {k} ({on['first_detection_s'].get(c, float('nan')):.2f} s)" for c, k in on["detected"].items()
        )
        values = (p[False]["nrms_vx"], on["nrms_vx"], p[False]["nrms_vy"], on["nrms_vy"])
        rmses = (p[False]["rmse_vy"], on["rmse_vy"])
        out.append(
            f"{test:30s} {fault:32s} "
            + " ".join(f"{v:8.2f}" for v in values)
            + " ".join(f"{v:9.4f}" for v in rmses)
            + f"  {seen or '-'}"
        )
    return "\n".join(out)


CONTROL_SOURCES = {  # what the drivers of ``fault_control_table`` read their velocity from
    "truth": {"use_estimates": False},
    "estimates": {"model": "fnn"},
    "ensemble + sigma + monitor": {"model": "ensemble", "monitor": True},
}


def fault_control_table(specs=None, cases=None, sources=None, sensors=None, progress: bool = True) -> list[dict]:
    """Each test of ``specs`` driven closed loop under each fault of ``cases`` (as ``fault_nrms_table``) with its
    scripted driver reading the velocity from each of ``sources`` (name -> ``train.online_eval.drive`` arguments;
    default ``CONTROL_SOURCES``: the truth, the single estimator without monitor, the ensemble with its sigma and
    the monitor). The sensors are faulty in every run (the traction control and ABS read the wheel speeds), so
    the truth row is what the fault costs a car that knows its velocity. Rows: completion, cone hits, path and
    speed error, the estimates' NRMS, what the monitor reported."""
    from tqdm import tqdm

    specs = specs if specs is not None else default_fault_tests()
    cases = cases if cases is not None else FAULT_CASES
    sources = sources if sources is not None else CONTROL_SOURCES
    rows = []
    runs = [(spec, name, case, source) for spec in specs for name, case in cases.items() for source in sources]
    for spec, name, case, source in tqdm(runs, unit="run", desc="fault costs", disable=not progress):
        faults = (Fault(*case[:4], magnitude=case[4]),) if case else ()
        config = replace(sensors if sensors is not None else SensorConfig(), faults=faults)
        run = drive(spec, sensors=config, **sources[source])
        rows.append(
            {"test": spec.test_id, "fault": name, "source": source} | {k: v for k, v in run.items() if k != "trace"}
        )
    return rows


def format_control_table(rows: list[dict]) -> str:
    """The rows of ``fault_control_table`` as a text table."""
    head = f"{'test':28s} {'fault':30s} {'source':27s} {'done':>5s} {'cones':>5s} {'|e| rms':>8s} {'|e| max':>8s} "
    out = [head + f"{'v err':>7s} {'NRMS vx':>8s} {'NRMS vy':>8s}  reported"]
    for r in rows:
        reported = ", ".join(f"{c}: {k}" for c, k in r["faults_reported"].items()) or "-"
        out.append(
            f"{r['test'][-28:]:28s} {r['fault']:30s} {r['source']:27s} {str(r['completed']):>5s} {r['cone_hits']:5d} "
            f"{r['path_error_rms']:8.3f} {r['path_error_max']:8.3f} {r['speed_error_rms']:7.3f} "
            f"{r['nrms_vx']:8.2f} {r['nrms_vy']:8.2f}  {reported}"
        )
    return "\n".join(out)
