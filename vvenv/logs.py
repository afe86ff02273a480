"""Velocity estimates from recorded or real driving logs of any car: ``vvenv estimate``.

Input: a vvenv recording (``.mcap``, read with :func:`recorders.read_episode`) or a CSV file with a header row
and at least the columns of :data:`CSV_COLUMNS` (any order; extra columns are ignored):

- ``time`` [s]: sample time, strictly increasing;
- ``ax``, ``ay`` [m/s^2]: specific force (what an accelerometer reads), body frame;
- ``yaw_rate`` [rad/s]: yaw rate about body z;
- ``steering_wheel_angle`` [rad]: steering-wheel angle (not the road-wheel angle);
- ``omega_fl``, ``omega_fr``, ``omega_rl``, ``omega_rr`` [rad/s]: wheel angular speeds (front/rear, left/right).

The body frame is vvenv's: x forward, y left, z up, so yaw rate and steering-wheel angle are positive
turning left.

Rate: the estimator runs at its artifact's rate (``spec["rate_hz"]``, 100 Hz for the shipped one). A log whose
every time step is within 1e-6 s of the estimator's step is used as is. A slower log is linearly interpolated
onto the uniform grid ``t0 + k / rate_hz`` (``t0`` the log's first time, up to its last time). A faster log is
first put on a uniform grid at M times the estimator's rate (M the smallest integer with M rate_hz at least the
log's rate; linear interpolation) and then decimated by M with scipy's polyphase anti-alias FIR
(``scipy.signal.resample_poly``, Kaiser window): a vibration above the estimator's Nyquist frequency (a 300 Hz
wheel vibration in a 1000 Hz log) is filtered out instead of folding onto a false speed.
Logs with irregular steps (largest / smallest step > 1.5, or gaps > 0.1 s) or slower than
20 Hz are refused: the features use differences of wheel speeds and yaw rate over one 10 ms step and
samples up to 0.4 s back, which a coarser log cannot provide.

Output: a CSV with header ``time,vx_hat,vy_hat``: time [s] (6 decimals) on the estimator's grid, and the
estimated longitudinal and lateral velocity at the centre of gravity, body frame [m/s] (5 decimals).
"""

from __future__ import annotations

import csv
import gzip
import json
import math
import warnings
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vvenv.errors import InvalidParameterError, LogError
from vvenv.estimation import OnlineEstimator, load_estimator, resolve_model
from vvenv.estimation.backends import make_estimator
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.estimation.filter_estimator import FILTER_MODELS, REAR_AXLE_MODEL, filter_log
from vvenv.estimation.identify import (
    CONSISTENT_RATIO,
    CORNERING_AY,
    CORNERING_SPEED,
    GUARD_REASONS,
    MIN_UPDATES,
    START_REL_STD,
    Stiffness,
)
from vvenv.estimation.protocol import BACKENDS, STIFFNESS_COLUMNS
from vvenv.estimation.rear_axle import RearAxleTuning, explained_logs, pooled_rear_stiffness, with_rear_stiffness
from vvenv.estimation.vehicle import EstimatorVehicle
from vvenv.estimation.vehicle_file import FRONT_KEY, REAR_KEY, ROLL_KEY, VEHICLE_PARAMS
from vvenv.estimation.wheel_speed import mean_wheel_vx
from vvenv.files import atomic_open, same_file, write_atomic

# name -> (unit, meaning); the order of the signals given to the estimator.
CSV_COLUMNS: dict[str, tuple[str, str]] = {
    "time": ("s", "sample time, strictly increasing"),
    "ax": ("m/s^2", "longitudinal specific force (accelerometer), body frame"),
    "ay": ("m/s^2", "lateral specific force (accelerometer), body frame"),
    "yaw_rate": ("rad/s", "yaw rate"),
    "steering_wheel_angle": ("rad", "steering-wheel angle"),
    "omega_fl": ("rad/s", "wheel speed, front left"),
    "omega_fr": ("rad/s", "wheel speed, front right"),
    "omega_rl": ("rad/s", "wheel speed, rear left"),
    "omega_rr": ("rad/s", "wheel speed, rear right"),
}
# Other names of the time column: "t", as the real-car logs of ../shared/real and tests/fixtures/real write it
TIME_ALIASES = ("t",)
SIGNALS = INPUT_SIGNALS  # the columns after time, in the estimator's order (a test checks CSV_COLUMNS follows it)
OUTPUT_COLUMNS = ("time", "vx_hat", "vy_hat")
# then what the estimator declares (protocol.Outputs.columns): vx_std and / or vy_std [m/s] (an ensemble, a
# calibrated physics model, the filter's vy_std), the axle cornering stiffness in use and its std [N/rad] (physics)
# last, every model: the code of the channel fault the guard saw in the sample (0: none; 1-6 GUARD_REASONS in order:
# an input masked by the gate, a wheel dropped out, the yaw rate stuck, frozen inputs, the yaw rate's unit, the
# steering's sign), vvenv.estimation.identify.IdentificationGuard
FAULT_COLUMN = "fault"

MIN_RATE_HZ = 20.0  # slower logs are refused
MAX_STEP_RATIO = 1.5  # largest / smallest time step of a log that is resampled
MAX_GAP_S = 0.1  # largest time step of a log
SAME_RATE_TOL_S = 1e-6  # every step within this of the estimator's: used as is


def columns_help() -> str:
    """The input columns and their units, one per line (for ``--help``)."""
    lines = [f"  {name:22} {'[' + unit + ']':8} {meaning}" for name, (unit, meaning) in CSV_COLUMNS.items()]
    return "\n".join(lines)


def _expected() -> str:
    return ", ".join(CSV_COLUMNS)


def _check_values(path, time: np.ndarray, signals: dict[str, np.ndarray]) -> None:
    for name, values in (("time", time), *signals.items()):
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise LogError(f"{path}: column {name!r}, row {bad[0] + 1}: NaN or infinite value ({values[bad[0]]})")
    if time.size < 2:
        raise LogError(f"{path}: {time.size} samples; at least 2 are needed")
    steps = np.diff(time)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        i = bad[0]
        raise LogError(
            f"{path}: time is not strictly increasing: row {i + 2} has time {time[i + 1]!r} after {time[i]!r} "
            f"in row {i + 1}"
        )


def _read_mcap(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray], dict]:
    from recorders.mcap_io import read_episode  # lazy: a CSV log is estimated without the recorders (pybullet)

    episode = read_episode(path)  # CorruptRecordingError (a VvenvError) names the file and the problem
    missing = [c for c in CSV_COLUMNS if c not in episode.columns]
    if missing:
        raise LogError(f"{path}: missing columns {', '.join(missing)}; expected columns: {_expected()}")
    signals = {c: episode[c].astype(np.float64) for c in SIGNALS}
    return episode["time"].astype(np.float64), signals, episode.vehicle


def _parse_fast(path: Path, header_lines: int, columns: list[int]) -> np.ndarray | None:
    """The log's rows after its header as (rows, 9) in :data:`CSV_COLUMNS` order, parsed by numpy's C reader
    (a million rows in about a second); None when any row is not plain finite numbers: the row-by-row reader then
    finds the row and says what is wrong with it."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an empty body: "no data"; the row-by-row reader reports it
            rows = np.loadtxt(
                path,
                delimiter=",",
                skiprows=header_lines,
                usecols=columns,
                ndmin=2,
                encoding="utf-8-sig",
                comments=None,
                quotechar='"',
                dtype=np.float64,
            )
    except (ValueError, OverflowError):
        return None
    if rows.shape[0] < 2 or not np.isfinite(rows).all():
        return None
    return rows


def time_named(names: list[str]) -> list[str]:
    """A header's column names with the first of ``TIME_ALIASES`` renamed "time" where no column is named so."""
    if "time" in names:
        return names
    alias = next((a for a in TIME_ALIASES if a in names), None)
    return [("time" if n == alias else n) for n in names]


def _read_csv(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    try:
        opener = gzip.open if path.suffix.lower() == ".gz" else open  # (numpy's reader opens .gz itself)
        with opener(path, "rt", newline="", encoding="utf-8-sig") as f:  # a UTF-8 byte-order mark is not a column
            reader = csv.reader(f)
            header = next(reader, None)
            while header is not None and not any(h.strip() for h in header):
                header = next(reader, None)  # leading blank lines
            if header is None:
                raise LogError(f"{path}: empty file; a header row with the columns {_expected()} is needed")
            names = time_named([h.strip() for h in header])
            twice = sorted({c for c in names if c in CSV_COLUMNS and names.count(c) > 1})
            if twice:
                raise LogError(f"{path}: the header names {', '.join(twice)} more than once; which is meant is unknown")
            missing = [c for c in CSV_COLUMNS if c not in names]
            if missing:
                raise LogError(
                    f"{path}: missing columns {', '.join(missing)} (the header row is required); "
                    f"expected columns: {_expected()}; found: {', '.join(names)}"
                )
            index = {c: names.index(c) for c in CSV_COLUMNS}
            fast = _parse_fast(path, reader.line_num, list(index.values()))
            if fast is not None:
                return fast[:, 0], {c: fast[:, i + 1] for i, c in enumerate(SIGNALS)}  # views: one copy of the log
            width = max(index.values()) + 1
            values: dict[str, list[float]] = {c: [] for c in CSV_COLUMNS}
            row = 0
            for fields in reader:
                if not any(x.strip() for x in fields):
                    continue  # blank line
                row += 1
                if len(fields) < width:
                    raise LogError(
                        f"{path}: row {row} (line {reader.line_num}) has {len(fields)} fields; the header has "
                        f"{len(names)}"
                    )
                for c, i in index.items():
                    text = fields[i].strip()
                    try:
                        v = float(text)
                    except ValueError:
                        raise LogError(
                            f"{path}: column {c!r}, row {row} (line {reader.line_num}): non-numeric value {text!r}"
                        ) from None
                    if not math.isfinite(v):
                        raise LogError(
                            f"{path}: column {c!r}, row {row} (line {reader.line_num}): NaN or infinite value {text!r}"
                        )
                    values[c].append(v)
    except UnicodeDecodeError as err:
        raise LogError(f"{path}: not a text CSV file ({err})") from err
    except csv.Error as err:  # e.g. a field over the csv module's limit: not a log of numbers
        raise LogError(f"{path}: not a readable CSV log ({err})") from err
    except (OSError, EOFError) as err:  # (a damaged .gz: BadGzipFile is an OSError, a cut one EOFError)
        raise LogError(f"cannot read {path}: {getattr(err, 'strerror', None) or err}") from err
    arrays = {c: np.asarray(v, dtype=np.float64) for c, v in values.items()}
    return arrays.pop("time"), arrays


def read_log(path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Read a ``.mcap`` recording or a ``.csv`` log.

    Returns:
        ``(time, signals)``: time [s] and a dict of the other :data:`CSV_COLUMNS` (float64 arrays).

    Raises:
        LogError: unknown file type, missing columns (named, with the expected ones), a non-numeric, NaN or
            infinite value (column and row named), fewer than 2 samples, time not strictly increasing.
    """
    time, signals, _ = read_log_and_vehicle(path)
    return time, signals


def read_log_and_vehicle(path) -> tuple[np.ndarray, dict[str, np.ndarray], dict | None]:
    """:func:`read_log` and the vehicle parameters a ``.mcap`` recording stores (None for a CSV log)."""
    path = Path(path)
    suffix = "".join(path.suffixes[-2:]).lower() if path.suffix.lower() == ".gz" else path.suffix.lower()
    if suffix not in (".mcap", ".csv", ".csv.gz"):
        raise LogError(
            f"{path}: unknown log type {suffix or '(no suffix)'!r}; give a .mcap recording or a .csv (.csv.gz) file"
        )
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    time, signals, vehicle = _read_mcap(path) if suffix == ".mcap" else (*_read_csv(path), None)
    _check_values(path, time, signals)
    return time, signals, vehicle


def log_rate(time: np.ndarray) -> float:
    """The log's rate [Hz], from its median time step."""
    return 1.0 / float(np.median(np.diff(time)))


def resample(time: np.ndarray, signals: dict[str, np.ndarray], rate_hz: float, path="log"):
    """Put a log on the estimator's uniform grid.

    A log whose every step is within 1e-6 s of ``1 / rate_hz`` is returned as is. Otherwise every signal is put
    on ``t0 + k / rate_hz`` for k = 0, 1, ... while the time is within the log: linearly interpolated from a
    slower log; from a faster one through the anti-alias decimation of the module docstring.

    Returns:
        ``(time, signals, resampled)``.

    Raises:
        LogError: the log is slower than 20 Hz (too coarse for the features), has irregular steps (largest /
            smallest > 1.5) or gaps over 0.1 s.
    """
    dt = 1.0 / rate_hz
    steps = np.diff(time)
    if np.all(np.abs(steps - dt) <= SAME_RATE_TOL_S):
        return time, signals, False
    median = float(np.median(steps))
    if median > 1.0 / MIN_RATE_HZ * (1 + 1e-9):
        raise LogError(
            f"{path}: the log's rate is {1 / median:.3g} Hz (median step {median * 1e3:.4g} ms), too coarse for the "
            f"features: they use wheel-speed and yaw-rate differences over one {dt * 1e3:g} ms step and the "
            f"estimator runs at {rate_hz:g} Hz; at least {MIN_RATE_HZ:g} Hz is needed"
        )
    lo, hi = float(steps.min()), float(steps.max())
    if hi > MAX_GAP_S:
        i = int(np.argmax(steps))
        raise LogError(
            f"{path}: gap of {hi:.4g} s between rows {i + 1} and {i + 2} (t = {time[i]:.6f} s); logs with gaps "
            f"over {MAX_GAP_S:g} s cannot be resampled; split the log there"
        )
    if hi / lo > MAX_STEP_RATIO:
        raise LogError(
            f"{path}: irregular time steps ({lo * 1e3:.4g} to {hi * 1e3:.4g} ms, ratio {hi / lo:.3g} > "
            f"{MAX_STEP_RATIO:g}); give a log with a steady rate"
        )
    n = int(math.floor((time[-1] - time[0]) / dt + 1e-9)) + 1
    grid = time[0] + np.arange(n) * dt
    factor = math.ceil(1.0 / (median * rate_hz) - 1e-6)  # the log's rate over the estimator's, rounded up
    if factor < 2:  # not faster than the estimator: interpolation cannot alias
        return grid, {c: np.interp(grid, time, v) for c, v in signals.items()}, True
    fine = time[0] + np.arange((n - 1) * factor + 1) * (dt / factor)  # grid[k] is fine[k * factor]
    from scipy.signal import resample_poly  # here: scipy.signal costs 60 MB and 1.4 s to import, most logs need none

    out = {}
    for c, v in signals.items():
        # zero-phase FIR low pass at the estimator's Nyquist frequency, then every factor-th sample; "edge"
        # padding: the first and last samples are held, so that the log's ends do not ring
        y = resample_poly(np.interp(fine, time, v), 1, factor, padtype="edge")
        out[c] = y[:n]
    return grid, out, True


def estimate_log(
    in_path,
    vehicle,
    out_path,
    model="default",
    info: dict | None = None,
    backend: str = "auto",
    progress: bool = False,
) -> int:
    """Run the online estimator causally, sample by sample, over a log and write its estimates as CSV.

    Args:
        in_path: a ``.mcap`` recording or a ``.csv`` log (:data:`CSV_COLUMNS`).
        vehicle: catalog name, params.json path, dict or VehicleParams (``EstimatorVehicle.load``); None for a
            recording: the car it stores. Given for a recording of another car, the given one is used and a
            ``VehicleMismatchWarning`` names the parameters that differ.
        out_path: the CSV to write: header ``time,vx_hat,vy_hat``; time [s] with 6 decimals, vx_hat and
            vy_hat [m/s] (body frame, centre of gravity) with 5; with an ensemble also ``vx_std,vy_std``, the
            estimates' standard deviations [m/s] with 5; with a physics model also ``c_front,c_rear,
            c_front_std,c_rear_std``, the axle stiffness in use (given, or identified so far) [N/rad] with 1;
            last, every model, ``fault``: the guard's code of the sample's channel fault (0: none; 1-6 in the
            order of ``GUARD_REASONS``). Written to a temporary file and renamed when complete.
        model: ``"default"`` (the rear-axle filter, as ``"rear_axle"``), ``"fnn"`` (the paper's networks shipped
            in the package), ``"ensemble"`` (the shipped ensemble), ``"physics"`` (the
            shipped hybrid), ``"kf"`` (the single-track Kalman filter, ``vvenv.estimation.kalman``: columns
            time,vx_hat,vy_hat,vy_std), ``"rear_axle"`` (the rear-axle filter, ``vvenv.estimation.rear_axle``: the
            same columns) or the path of a trained ``estimator.npz`` / ``ensemble.npz``.
        info: if given, filled with ``rate_hz`` (the log's), ``estimator_rate_hz``, ``resampled``, ``sigma``
            (whether the CSV has the std columns), ``backend`` (which ran), ``masked`` (the inputs the
            plausibility gate masked, per channel), ``columns`` (the CSV's header), ``faults`` (samples per
            channel-fault reason) and ``warnings``.
        backend: ``"auto"``: the compiled C step (``CompiledEstimator.run_all``, the whole log in a few calls)
            where a C compiler is found, else numpy; ``"numpy"``: the
            ``OnlineEstimator`` (the reference); ``"compiled"``: the C step or a typed error.
        progress: a progress bar (samples) on long logs.

    Returns:
        the number of rows written (without the header).

    Raises:
        LogError: bad log or vehicle (see :func:`read_log`, ``EstimatorVehicle.load``, :func:`resample`);
            OutputError: the output cannot be written; other ``VvenvError`` for a missing or incompatible model.
    """
    refuse_input_as_output(out_path, [in_path])
    if backend not in BACKENDS:  # checked before the log is read
        raise LogError(f"unknown backend {backend!r}; valid backends: {', '.join(BACKENDS)}")
    model = resolve_model(model)
    rate_hz = FILTER_RATE_HZ if str(model) in FILTER_MODELS else float(load_estimator(model).spec["rate_hz"])
    time, signals, recorded = read_log_and_vehicle(in_path)
    car = _vehicle_of(in_path, vehicle, recorded, info)
    _warn_inconsistent(in_path, signals, car, info)
    source_rate = log_rate(time)
    time, signals, resampled = resample(time, signals, rate_hz, path=in_path)
    try:
        estimator = make_estimator(model, car, backend)
    except InvalidParameterError as err:  # the car's parameters do not fit the model (the filter's own checks)
        raise LogError(f"{in_path}: {err}") from err
    outputs = estimator.outputs
    header = OUTPUT_COLUMNS + outputs.columns + (FAULT_COLUMN,)
    decimals = ["{:.1f}" if c in STIFFNESS_COLUMNS else "{:.5f}" for c in outputs.columns]  # N/rad, m/s
    formats = ["{:.6f}", "{:.5f}", "{:.5f}", *decimals]
    row = ",".join([*formats, "{:d}"]) + "\n"
    counts = np.zeros(len(GUARD_REASONS) + 1, dtype=np.int64)
    with atomic_open(out_path) as f:  # block by block: the estimates of a long log are never held whole
        f.write(",".join(header) + "\n")
        for k, out, fault in estimate_blocks(estimator, signals, progress):
            counts += fault_counts(fault)
            block = zip(time[k : k + len(out)], *out.T, fault.tolist(), strict=True)
            f.write("".join(row.format(*values) for values in block))
    _warn_at_bound(in_path, estimator.status.get("rear_axle"), info)
    if info is not None:
        info.update(
            rate_hz=source_rate,
            estimator_rate_hz=rate_hz,
            resampled=resampled,
            sigma=outputs.vx_std or outputs.vy_std,
            backend=estimator.backend,
            masked=estimator.status["gate"]["masked"],
            columns=header,
            faults=reason_counts(counts),
        )
    return len(time)


def fault_counts(fault: np.ndarray) -> np.ndarray:
    """Samples per code of the guard's codes (0: none, else ``GUARD_REASONS[code - 1]``)."""
    return np.bincount(fault, minlength=len(GUARD_REASONS) + 1)


def reason_counts(counts: np.ndarray) -> dict[str, int]:
    """``fault_counts`` by reason, the reasons seen only."""
    return {reason: int(n) for reason, n in zip(GUARD_REASONS, counts[1:], strict=True) if n}


FILTER_RATE_HZ = 100.0  # [Hz]: the filter's step (the logs' usual rate; any rate works, the model is continuous)


def run_estimator(model, vehicle, signals: dict[str, np.ndarray], backend="auto", progress=False):
    """The estimator of ``model`` (what ``make_estimator`` takes) over a log's signals (on its grid), causally:
    ``(out, masked, backend, fault)``: out (samples, 2 + k) vx_hat, vy_hat [m/s] and the k columns the estimator
    declares (``outputs.columns``: the stds [m/s], the stiffness and its std [N/rad]); masked: the inputs the
    plausibility gate masked per channel; backend: "compiled" or "numpy" (see :func:`estimate_log`); fault: the
    guard's code per sample (0: none, else ``GUARD_REASONS[code - 1]``)."""
    estimator = make_estimator(model, vehicle, backend)
    blocks = list(estimate_blocks(estimator, signals, progress))
    width = 2 + len(estimator.outputs.columns)
    out = np.concatenate([b[1] for b in blocks]) if blocks else np.empty((0, width))
    fault = np.concatenate([b[2] for b in blocks]) if blocks else np.empty(0, dtype=np.int64)
    return out, estimator.status["gate"]["masked"], estimator.backend, fault


def estimate_blocks(estimator, signals: dict[str, np.ndarray], progress=False):
    """(first sample, out, fault) per CHUNK of the log: ``estimator.run_all`` of each block (a few C calls with a
    compiled step, sample by sample with numpy)."""
    n = len(signals[SIGNALS[0]])
    with tqdm(total=n, unit="sample", disable=not progress or n < PROGRESS_MIN) as bar:
        for k, block in _blocks(signals, n):
            out, fault = estimator.run_all(block)
            bar.update(len(block))
            yield k, out, fault


CHUNK = 65536  # samples per compiled call and per write: the progress bar moves, the text stays small
PROGRESS_MIN = 100_000  # samples (1000 s at 100 Hz): shorter logs take well under a second


def _blocks(signals: dict[str, np.ndarray], n: int):
    """(first sample, (samples, 8) inputs in SIGNALS order) per CHUNK: the log is never copied whole."""
    for k in range(0, n, CHUNK):
        yield k, np.stack([signals[c][k : k + CHUNK] for c in SIGNALS], axis=1)


class VehicleMismatchWarning(UserWarning):
    """``vvenv estimate`` was given another car than the one a recording stores."""


def _vehicle_of(in_path, vehicle, recorded: dict | None, info: dict | None) -> EstimatorVehicle:
    """The car to estimate with (the one loader of the log commands): ``vehicle`` if given (a catalog name, a
    params.json, a dict; warning when a recording stores another car), else the recording's own; a CSV log needs
    ``vehicle``."""
    if vehicle is None:
        if recorded is None:
            raise LogError(
                f"{in_path}: a CSV log does not name its car: give --vehicle (a catalog name or a params.json)"
            )
        return EstimatorVehicle.load(recorded)
    car = EstimatorVehicle.load(vehicle)
    if recorded is not None:
        own = EstimatorVehicle.load(recorded)
        differ = [k for k in VEHICLE_PARAMS if not math.isclose(getattr(own, k), getattr(car, k), rel_tol=1e-6)]
        if differ:
            text = ", ".join(
                f"{k} {getattr(car, k):.6g} (recorded {getattr(own, k):.6g} {VEHICLE_PARAMS[k]})" for k in differ
            )
            message = (
                f"{in_path} was recorded with {recorded.get('name', 'another car')!r}, not the vehicle given: {text}; "
                "the estimates use the vehicle given (leave --vehicle out to use the recording's own)"
            )
            warnings.warn(message, VehicleMismatchWarning, stacklevel=3)
            if info is not None:
                info.setdefault("warnings", []).append(message)
    return car


MIN_CORNERING_SAMPLES = 100


def check_channels(path, signals: dict, vehicle: EstimatorVehicle) -> None:
    """``LogError`` when a log's channels contradict each other in its cornering (vx > 5 m/s from the wheels,
    |a_y| > 2 m/s^2): the median of r vx / a_y outside 1/3-3 (1 in steady cornering, whatever the car: a yaw rate
    in deg/s reads 57, a flipped sign -1) or a steering-wheel angle whose sign is opposite to the yaw rate in
    most of it (both are positive turning left). A log with too little cornering is not judged here."""
    vx = mean_wheel_vx(np.stack([signals[c] for c in SIGNALS[4:8]], axis=1), vehicle.tire_radius)
    ay, r, swa = signals["ay"], signals["yaw_rate"], signals["steering_wheel_angle"]
    turning = (vx > CORNERING_SPEED) & (np.abs(ay) > CORNERING_AY)
    if turning.sum() < MIN_CORNERING_SAMPLES:
        return
    ratio = float(np.median(r[turning] * vx[turning] / ay[turning]))
    if not CONSISTENT_RATIO[0] <= ratio <= CONSISTENT_RATIO[1]:
        raise LogError(
            f"{path}: yaw_rate x vx / ay is {ratio:.3g} in its cornering, where physics gives about 1: is the yaw "
            "rate in rad/s, with the sign of ay (both positive turning left)? (deg/s reads about 57)"
        )
    agree = float(np.mean(np.sign(swa[turning]) == np.sign(r[turning])))
    if agree < 0.5:
        raise LogError(
            f"{path}: the steering-wheel angle has the opposite sign of the yaw rate in {100 * (1 - agree):.0f} % of "
            "its cornering: both must be positive turning left"
        )


class InconsistentLogWarning(UserWarning):
    """``vvenv estimate`` was given a log whose channels contradict each other (``check_channels``)."""


def _warn_inconsistent(path, signals: dict, vehicle: EstimatorVehicle, info: dict | None) -> None:
    """``check_channels`` as a warning (``vvenv estimate`` still estimates; ``identify`` refuses)."""
    try:
        check_channels(path, signals, vehicle)
    except LogError as err:
        message = f"{err}; the estimates of this log are not to be trusted"
        warnings.warn(message, InconsistentLogWarning, stacklevel=3)
        if info is not None:
            info.setdefault("warnings", []).append(message)


class StiffnessAtBoundWarning(UserWarning):
    """``vvenv estimate``'s rear-axle filter ended the log with its C_r at its bound: the log could not tell."""


def _warn_at_bound(path, rear_axle: dict | None, info: dict | None) -> None:
    """A ``StiffnessAtBoundWarning`` (and ``info["warnings"]``) naming the fix when the rear-axle filter's C_r is
    held at its bound at the log's end."""
    if not rear_axle or not rear_axle["at_bound"]:
        return
    message = (
        f"{path}: the rear axle's stiffness ran to the filter's bound ({rear_axle['c_rear']:.0f} N/rad): this log does "
        "not separate the rear axle's slip from the accelerometer's errors, so vy rests on the bound; give the car's "
        "rear_axle_stiffness (vvenv identify --model rear_axle on its other logs, or a skidpad value)"
    )
    _warn(message, StiffnessAtBoundWarning, info)


def _warn(message: str, category: type[Warning], info: dict | None, depth: int = 3) -> None:
    """Warn with ``depth`` the stacklevel that the function calling this one would give ``warnings.warn`` (the frame
    of the public function's caller), and keep the message in ``info["warnings"]`` (the CLI prints them once,
    after the run)."""
    warnings.warn(message, category, stacklevel=depth + 1)
    if info is not None:
        info.setdefault("warnings", []).append(message)


class LogsDisagreeWarning(UserWarning):
    """``vvenv identify`` was given logs whose stiffness disagree (two cars, a changed tire, a changed load)."""


JUMP_SIGMA = 4.0  # a log that moves C_r by more than this many of its std before it disagrees with the earlier logs


def _warn_disagreement(earlier, path, before, after, info: dict | None) -> None:
    """``LogsDisagreeWarning`` when the log ``path`` moved the identified C_r by more than ``JUMP_SIGMA`` of the
    std the ``earlier`` logs had left it with (measured: within 2 std from log to log on the real race car's 11
    laps and on one synthetic car's 3 logs, 6-18 std on a tire 1.4-2x stiffer); judged once the earlier logs
    gave at least ``MIN_UPDATES`` updates."""
    if not earlier or before.updates < MIN_UPDATES or before.rear_std <= 0:
        return
    moved = (after.rear - before.rear) / before.rear_std
    if abs(moved) > JUMP_SIGMA:
        message = (
            f"{path} moved the rear axle stiffness from {before.rear:.0f} +- {before.rear_std:.0f} to {after.rear:.0f} "
            f"N/rad ({moved:+.0f} std): it disagrees with the {len(earlier)} log(s) before it ({earlier[0]}"
            f"{'' if len(earlier) == 1 else ' ... ' + str(earlier[-1])}); are they one car with the same tires? "
            "identify each car's logs apart"
        )
        _warn(message, LogsDisagreeWarning, info, depth=4)  # via _physics_identified and identify_logs


def untrustworthy(found, vehicle: EstimatorVehicle) -> str | None:
    """Why an identified ``Stiffness`` must not be written, or None: an axle at the identification's bound
    (20x its start value: the logs pulled it as far as it goes, not to a value), or an std above half the value
    (``START_REL_STD``, the prior's own: the logs did not pin it down)."""
    start = dict(zip((FRONT_KEY, REAR_KEY), vehicle.prior_stiffness, strict=True))
    for key, value, std in ((FRONT_KEY, found.front, found.front_std), (REAR_KEY, found.rear, found.rear_std)):
        if value >= 0.99 * 20.0 * start[key]:
            return (
                f"{key} ran to the identification's bound ({value:.0f} N/rad, 20x its start): the logs cannot tell "
                "it; give logs with curves and lane changes above 5 m/s (or the axle stiffness from a skidpad test)"
            )
        if std > START_REL_STD * value:
            return (
                f"{key} = {value:.0f} +- {std:.0f} N/rad: the logs do not pin it down (std above {START_REL_STD:.0%} "
                "of the value); give more logs with curves and lane changes above 5 m/s"
            )
    return None


def refuse_input_as_output(out_path, in_paths) -> None:
    """``LogError`` when ``out_path`` is one of the input logs (any spelling, a symlink or a hard link)."""
    for path in in_paths:
        if same_file(out_path, path):
            raise LogError(f"{out_path}: the output would overwrite the input log {path}; give another --out")


def identify_logs(in_paths, vehicle, out_path, model="default", info: dict | None = None) -> dict:
    """Identify a car's axle cornering stiffness from its ordinary logs (``vvenv identify``; IMU, steering and the
    wheels, never vy): by default the rear-axle filter's identification of C_r, else the online identifier of a
    physics estimator (``vvenv.estimation.identify.StiffnessIdentifier``) run over the logs in the order given,
    warm from one to the next; writes the vehicle's parameters with ``front_axle_stiffness``,
    ``rear_axle_stiffness`` [N/rad] and their ``_std`` added.

    Args:
        in_paths: ``.mcap`` recordings or ``.csv`` logs (:data:`CSV_COLUMNS`) of the car.
        vehicle: params.json path, catalog name, dict or VehicleParams (``EstimatorVehicle.load``).
        out_path: the params.json to write (may be the input params.json: it is replaced once complete).
        model: ``"default"`` / ``"rear_axle"``: the rear-axle filter's identification of C_r
            (``rear_axle_identified``: each log from a cold start, their evidence pooled; C_f written at the prior's
            per-load ratio), or a physics estimator (``"physics"``, the shipped one, or the path of one trained
            with --physics).
        info: if given, filled with ``seconds`` (of driving), ``updates`` (identification updates), ``logs``,
            ``logs_used`` (those the identification pooled: a log the model does not explain is left out),
            ``front_identified`` (False for the rear-axle filter's: C_f at the prior's ratio) and ``warnings``
            (``LogsDisagreeWarning``'s messages).

    Returns:
        the parameters written.

    Raises:
        LogError: bad logs or vehicle, too little lateral excitation to identify anything, or the output cannot
            be written; other ``VvenvError`` for a missing or non-physics model.
    """
    refuse_input_as_output(out_path, in_paths)
    info = {} if info is None else info  # the identifications fill it (logs_used, warnings)
    car = EstimatorVehicle.load(vehicle)
    rear_only = resolve_model(model) == REAR_AXLE_MODEL
    if rear_only:
        found, seconds, note = rear_axle_identified(in_paths, car.without_stiffness(), info)
    else:
        found, seconds, note = _physics_identified(in_paths, car, model, info)
    updates = found.updates
    used = info.get("logs_used", len(in_paths))
    source = {}
    if not (hasattr(vehicle, "to_dict") or isinstance(vehicle, dict)) and str(vehicle).lower().endswith(".json"):
        source = json.loads(Path(str(vehicle)).read_text())  # keep every key of the user's file
    params = {k: getattr(car, k) for k in VEHICLE_PARAMS}
    if car.roll_gradient_deg_per_g is not None:
        params[ROLL_KEY] = car.roll_gradient_deg_per_g
    out = {**source, **params}
    out.update(
        {
            FRONT_KEY: found.front,
            REAR_KEY: found.rear,
            FRONT_KEY + "_std": found.front_std,
            REAR_KEY + "_std": found.rear_std,
            "stiffness_source": f"vvenv identify{note}: {used} of {len(in_paths)} log(s), {seconds:.0f} s, "
            f"{updates} updates",
        }
    )
    write_atomic(out_path, json.dumps(out, indent=1) + "\n")
    info.update(seconds=seconds, updates=updates, logs=len(in_paths), logs_used=used, front_identified=not rear_only)
    return out


MIN_LEARNT_S = 30.0  # [s] of driving above the rear-axle filter's v_min before its identification is written
MIN_CORNERING_S = 10.0  # [s] of cornering (vx > CORNERING_SPEED, |r vx| > CORNERING_AY) among them: C_r's evidence


def rear_axle_identified(in_paths, car: EstimatorVehicle, info: dict | None = None):
    """(``Stiffness``, seconds of driving, a note) of the rear-axle filter's identification over the logs: each from a
    cold start at the per-load prior, their evidence pooled (``rear_axle.pooled_rear_stiffness``); C_f at the prior's
    per-load ratio. A log whose own C_r lies beyond every tire (``rear_axle.explained_logs``) is left out of the
    pooling with a ``LogsDisagreeWarning`` naming it. ``LogError`` with what is missing where the logs cannot tell:
    under ``MIN_LEARNT_S`` of driving above v_min or ``MIN_CORNERING_S`` of cornering (straight driving carries no
    slip to identify, only noise), no log the model explains, or a C_r at the filter's bound (the logs push it
    beyond every tire)."""
    evidence, seconds, learnt, cornering = [], 0.0, 0.0, 0.0
    for path in in_paths:
        time, signals = read_log(path)
        check_channels(path, signals, car)
        time, signals, _ = resample(time, signals, FILTER_RATE_HZ, path=path)
        out = filter_log(car, signals, core=REAR_AXLE_MODEL)
        turning = (out["vx"] > CORNERING_SPEED) & (np.abs(signals["yaw_rate"] * out["vx"]) > CORNERING_AY)
        cornering += np.count_nonzero(turning) / FILTER_RATE_HZ
        evidence.append(out["estimator"].kf.evidence)
        learnt += out["estimator"].kf.state["learnt"] / FILTER_RATE_HZ
        seconds += len(time) / FILTER_RATE_HZ
    if learnt < MIN_LEARNT_S or cornering < MIN_CORNERING_S:
        raise LogError(
            f"{len(in_paths)} log(s), {seconds:.0f} s, nothing written: {learnt:.0f} s above "
            f"{RearAxleTuning().v_min:g} m/s and {cornering:.0f} s of cornering (|r vx| > {CORNERING_AY:g} m/s^2 above "
            f"{CORNERING_SPEED:g} m/s); at least {MIN_LEARNT_S:.0f} s and {MIN_CORNERING_S:.0f} s are needed: give "
            "logs of ordinary driving with curves"
        )
    prior_r = car.prior_stiffness[1]
    bound = RearAxleTuning().bound
    explained = explained_logs(car, evidence)
    for path, (xx, xy), ok in zip(in_paths, evidence, explained, strict=True):
        if not ok and xx > 0:
            own = (
                f"{xx / xy:.0f} N/rad" if xy > 0 else "negative (vy above l_r r in its turns)" if xy < 0 else "infinite"
            )
            message = (
                f"{path}: its own C_r is {own}, beyond every tire ({prior_r / bound:.0f}-{prior_r * bound:.0f} N/rad "
                "for this car's load): the rear-axle model does not explain this log (the gyro and the accelerometer "
                "out of step, a changed load or a trailer); left out of the identification"
            )
            _warn(message, LogsDisagreeWarning, info)
    if not any(explained):
        raise LogError(
            f"{len(in_paths)} log(s), {seconds:.0f} s, nothing written: the rear-axle model explains none of them "
            "(each log's own C_r lies beyond every tire, or it taught nothing); give logs of ordinary driving with "
            "steady curves at several speeds"
        )
    rear, rear_std = pooled_rear_stiffness(car, evidence)
    if info is not None:
        info["logs_used"] = int(sum(explained))  # pooled_rear_stiffness leaves the others out
    if not prior_r / bound * 1.001 < rear < prior_r * bound / 1.001:
        raise LogError(
            f"{len(in_paths)} log(s), {seconds:.0f} s, nothing written: C_r ran to the filter's bound ({rear:.0f} "
            f"N/rad, {bound:g}x the per-load prior {prior_r:.0f}): the logs do not separate the rear axle's slip from "
            "the accelerometer's errors; give logs with steady curves at several speeds"
        )
    given = with_rear_stiffness(car, rear, rear_std)
    front, front_std = given.front_axle_stiffness, given.front_axle_stiffness_std
    found = Stiffness(front, rear, front_std, rear_std, int(learnt * FILTER_RATE_HZ), "identified")
    return found, seconds, " --model rear_axle (C_f not identified: the prior's per-load ratio to C_r)"


def _physics_identified(in_paths, car: EstimatorVehicle, model, info):
    """(``Stiffness``, seconds, note) of a physics estimator's identification over the logs, warm from one to the
    next (the refusals of ``identify_logs``)."""
    artifact = load_estimator(model)
    if not artifact.feature_spec.physics:
        raise LogError(f"vvenv identify needs a physics estimator (trained with --physics), not {model!r}")
    car = car.without_stiffness()  # identify afresh, never from a given value
    estimator = OnlineEstimator(artifact, car)
    rate_hz = float(artifact.spec["rate_hz"])
    seconds = 0.0
    for i, path in enumerate(in_paths):
        time, signals = read_log(path)
        check_channels(path, signals, car)
        time, signals, _ = resample(time, signals, rate_hz, path=path)
        before = estimator.stiffness
        estimator.reset(keep_stiffness=i > 0)
        for u in np.stack([signals[c] for c in SIGNALS], axis=1):
            estimator.step(u[0], u[1], u[2], u[3], u[4:8])
        seconds += len(time) / rate_hz
        _warn_disagreement(in_paths[:i], path, before, estimator.stiffness, info)
    found = estimator.stiffness
    if found.updates < MIN_UPDATES:
        raise LogError(
            f"{len(in_paths)} log(s), {seconds:.0f} s: only {found.updates} identification updates (at least "
            f"{MIN_UPDATES} needed); the logs do not excite the lateral dynamics: give logs with curves, lane changes "
            "or steering above 5 m/s"
        )
    problem = untrustworthy(found, car)
    if problem:
        raise LogError(f"{len(in_paths)} log(s), {seconds:.0f} s, nothing written: {problem}")
    return found, seconds, ""
