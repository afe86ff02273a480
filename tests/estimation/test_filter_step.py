"""The rear-axle filter's whole online step in one C call (``filter_estimator.CompiledStep``, c/filter_step.c: the
non-finite check, the plausibility gate and the channel guard of c/vvenv_checks.c, vx from c/wheel_vx.c, the
filter of c/rear_axle.c) against the Python path of ``FilterEstimator`` (numpy backend), on a drive with every
kind of fault the checks know injected: the same estimates, stiffness, fault reasons and status."""

import math

import numpy as np
import pytest
from toolchain import CC

from vvenv.errors import InvalidParameterError
from vvenv.estimation.filter_estimator import FilterEstimator
from vvenv.estimation.identify import GUARD_REASONS

pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler")
CAR = "e_class_suv"


def _drive(n: int = 4000, seed: int = 3) -> np.ndarray:
    """(n, 8) inputs of a weaving drive at 10-20 m/s (r vx = a_y, wheels at the speed) with injected faults: a
    first sample whose front-left wheel and steering are out of range (fresh channels: the wheels' mean, 0), a
    wheel spike and a steering glitch (masked), a wheel dropout, a stuck yaw rate, frozen inputs (the bus stopped),
    a yaw rate in deg/s (its unit) and a flipped steering sign."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 100.0
    speed = 15.0 + 5.0 * np.sin(t / 3.0)
    swa = 0.8 * np.sin(2 * np.pi * t / 4.0)
    r = speed * swa / 16.0 / 2.9
    omega = np.tile(speed / 0.35, (4, 1)) + rng.normal(0.0, 0.05, (4, n))
    u = np.column_stack([rng.normal(0.0, 0.3, n), speed * r + rng.normal(0.0, 0.1, n), r, swa, *omega])
    u[0, 4], u[0, 3] = 1e9, 100.0
    u[500, 4] = 1e6  # a spike: masked (range)
    u[700, 3] += 3.0  # a steering glitch: masked (rate)
    u[900:960, 5] = 0.0  # wheel dropout
    u[1200:1300, 2] = u[1200, 2]  # yaw rate stuck while the steering moves
    u[1500:1540] = u[1500]  # frozen inputs
    u[2200:2500, 2] *= 180.0 / math.pi  # yaw rate in deg/s
    u[2900:3200, 3] *= -1.0  # steering sign flipped
    return u


def _steps(estimator: FilterEstimator, u: np.ndarray) -> tuple[np.ndarray, list, list]:
    """Per sample: (vx, vy, vy_std, C_f, C_r, C_f std, C_r std), the fault reason and the status."""
    rows, faults, status = [], [], []
    for row in u:
        e = estimator.step(*row[:4], row[4:])
        k = e.stiffness
        assert e.sigma[1] == estimator.sigma[1] and e.fault == estimator.fault and k == estimator.stiffness
        rows.append((e.vx, e.vy, e.sigma[1], k.front, k.rear, k.front_std, k.rear_std))
        faults.append(e.fault)
        status.append(estimator.status)
    return np.array(rows), faults, status


def test_the_compiled_step_is_the_python_path_on_every_fault():
    """The compiled step against the numpy backend's Python step on the faulty drive: vx, vy, vy_std and the
    stiffness within 1e-12 relative (reached: equal bits, libm's sin and cos being numpy's), the same fault reason
    on every sample and the same status after it (the gate's masked counts and the channels masked in that sample,
    the guard's faults per reason, the filter's C_r in use)."""
    u = _drive()
    compiled = FilterEstimator(CAR, core="rear_axle", backend="compiled")
    reference = FilterEstimator(CAR, core="rear_axle", backend="numpy")
    assert compiled._compiled is not None and reference._compiled is None
    got, got_faults, got_status = _steps(compiled, u)
    want, want_faults, want_status = _steps(reference, u)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=0)
    assert got_faults == want_faults
    assert got_status == want_status
    assert [list(s["channels"]["faults"]) for s in got_status] == [list(s["channels"]["faults"]) for s in want_status]
    assert set(want_faults) == {"", *GUARD_REASONS}  # every reason of the guard was seen
    assert want_status[0]["gate"]["now"] == ["steering_wheel_angle", "omega_fl"]
    assert want_status[700]["gate"]["now"] == ["steering_wheel_angle"]
    # the deg/s yaw rate beyond the sensor's range and the steps of the sign flip masked too
    assert want_status[-1]["gate"]["masked"] == {"yaw_rate": 247, "steering_wheel_angle": 6, "omega_fl": 2}


def test_run_all_is_the_steps_and_the_python_path():
    """``run_all`` of the compiled backend (one C call) gives the bits of its ``step`` per sample, also continued
    from steps and steps continued from it, and the numpy backend's ``run_all`` within 1e-12 relative (codes and
    status equal)."""
    u = _drive()
    stepper = FilterEstimator(CAR, core="rear_axle", backend="compiled")
    steps, faults, _ = _steps(stepper, u)
    block = FilterEstimator(CAR, core="rear_axle", backend="compiled")
    out, codes = block.run_all(u)
    assert np.array_equal(out, steps)
    assert [GUARD_REASONS[c - 1] if c else "" for c in codes] == faults
    assert block.status == stepper.status and block.fault == stepper.fault and block.stiffness == stepper.stiffness
    reference = FilterEstimator(CAR, core="rear_axle", backend="numpy")
    want, want_codes = reference.run_all(u)
    np.testing.assert_allclose(out, want, rtol=1e-12, atol=0)
    assert np.array_equal(codes, want_codes) and block.status == reference.status
    mixed = FilterEstimator(CAR, core="rear_axle", backend="compiled")
    first, _ = mixed.run_all(u[:1000])
    middle, _, _ = _steps(mixed, u[1000:2500])
    last, _ = mixed.run_all(u[2500:])
    assert np.array_equal(np.vstack([first, middle, last]), steps)
    assert mixed.status == stepper.status
    mixed.reset()  # a new log: the same numbers again
    assert np.array_equal(mixed.run_all(u)[0], out)


def test_non_finite_input_is_refused_as_before_and_changes_nothing():
    """A NaN or inf input raises ``InvalidParameterError`` with the Python path's message, on a log's first sample
    and later, and leaves the estimator as it was: the rest of the drive gives the numbers of a drive without it."""
    u = _drive()[:1500]
    for backend in ("compiled", "numpy"):
        estimator = FilterEstimator(CAR, core="rear_axle", backend=backend)
        bad = u[0].copy()
        bad[2] = math.nan
        with pytest.raises(InvalidParameterError, match=r"^non-finite sensor values: \[") as first:
            estimator.step(*bad[:4], bad[4:])
        assert not estimator.started
        got = [tuple(estimator.step(*row[:4], row[4:])) for row in u[:800]]
        bad = u[800].copy()
        bad[6] = -math.inf
        with pytest.raises(InvalidParameterError) as later:
            estimator.step(*bad[:4], bad[4:])
        got += [tuple(estimator.step(*row[:4], row[4:])) for row in u[800:]]
        status = estimator.status
        with pytest.raises(InvalidParameterError, match="non-finite sensor values in sample 1: "):
            estimator.run_all(np.vstack([u[:1], bad]))
        assert estimator.status == status
        clean = FilterEstimator(CAR, core="rear_axle", backend=backend)
        assert got == [tuple(clean.step(*row[:4], row[4:])) for row in u] and status == clean.status
        if backend == "compiled":
            messages = str(first.value), str(later.value)
        else:
            assert (str(first.value), str(later.value)) == messages


def test_numpy_scalars_and_float32_wheels_as_the_envs_give_them_are_the_floats():
    """The envs pass the wheel speeds as a float32 array and the other inputs as numpy scalars: the compiled step
    takes them as the float64 values they are (the same estimates as the same values as Python floats), and a
    numeric string (what numpy turns into a float) through its fallback."""
    u = _drive()[1:1000]
    as_floats, as_numpy = FilterEstimator(CAR, core="rear_axle"), FilterEstimator(CAR, core="rear_axle")
    for row in u:
        wheels32 = row[4:8].astype(np.float32)
        a = as_floats.step(*(float(v) for v in row[:4]), tuple(float(w) for w in wheels32))
        b = as_numpy.step(np.float64(row[0]), np.float64(row[1]), np.float64(row[2]), np.float64(row[3]), wheels32)
        assert (a.vx, a.vy, a.sigma[1], a.fault) == (b.vx, b.vy, b.sigma[1], b.fault)
    text = FilterEstimator(CAR, core="rear_axle")
    ref = FilterEstimator(CAR, core="rear_axle")
    row = u[0]
    got = text.step(*(repr(float(v)) for v in row[:4]), [repr(float(w)) for w in row[4:8]])
    want = ref.step(*(float(v) for v in row[:4]), [float(w) for w in row[4:8]])
    assert (got.vx, got.vy) == (want.vx, want.vy)


def test_the_limits_struct_has_the_c_layout_field_by_field(tmp_path):
    """``checks.Limits`` (ctypes) against ``vvenv_limits`` as the C compiler lays it out (offsetof of every field,
    and the size): a field swapped in one of them (two limits of equal value, e.g. 5 m/s twice) would pass every
    estimate test but not this one."""
    import ctypes
    import subprocess

    from vvenv.estimation.c_files import c_file
    from vvenv.estimation.checks import LIMIT_FIELDS, Limits

    for name in ("vvenv_checks.h", "vvenv_checks.c"):
        (tmp_path / name).write_text(c_file(name))
    lines = ["#include <stdio.h>", "#include <stddef.h>", "typedef double vvenv_real;", '#include "vvenv_checks.h"',
             '#include "vvenv_checks.c"', "int main(void) {",
             '    printf("%lu\\n", (unsigned long)sizeof(vvenv_limits));']  # fmt: skip
    lines += [f'    printf("%lu\\n", (unsigned long)offsetof(vvenv_limits, {name}));' for name, *_ in LIMIT_FIELDS]
    (tmp_path / "probe.c").write_text("\n".join([*lines, "    return 0;", "}"]) + "\n")
    exe = tmp_path / "probe"
    subprocess.run([CC, "-std=c99", "-o", str(exe), str(tmp_path / "probe.c")], check=True, timeout=120)
    size, *offsets = (
        int(v) for v in subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()
    )
    assert size == ctypes.sizeof(Limits)
    assert offsets == [getattr(Limits, name).offset for name, *_ in LIMIT_FIELDS]


def test_a_fused_step_that_cannot_be_built_leaves_the_python_checks_in_front_of_the_compiled_filter(monkeypatch):
    """backend "auto": a ``CompiledStep`` that fails to build (a damaged installation) falls back to the Python gate
    and guard in front of the compiled filter: the same estimates, faults and status as the numpy path."""
    from vvenv.errors import CompilerError
    from vvenv.estimation import filter_estimator

    def broken(self, kf, rate_hz):
        raise CompilerError("no fused step here")

    monkeypatch.setattr(filter_estimator.CompiledStep, "__init__", broken)
    fallback = FilterEstimator(CAR, core="rear_axle")
    assert fallback._compiled is None and fallback.backend == "compiled"
    reference = FilterEstimator(CAR, core="rear_axle", backend="numpy")
    for row in _drive()[:1600]:
        a = fallback.step(*row[:4], tuple(row[4:8]))
        b = reference.step(*row[:4], tuple(row[4:8]))
        assert (a.vx, a.fault) == (b.vx, b.fault)
        assert a.vy == pytest.approx(b.vy, rel=1e-12, abs=1e-15)
    assert fallback.status["gate"] == reference.status["gate"]
    assert fallback.status["channels"] == reference.status["channels"]
    with pytest.raises(CompilerError):
        FilterEstimator(CAR, core="rear_axle", backend="compiled")
