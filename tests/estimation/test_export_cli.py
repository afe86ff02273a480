"""vvenv export, the envs' compiled backend and its fallback, and one C step for every spec shape."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
from export_common import STRICT, VARIANTS, _variant
from toolchain import CC, needs_cc

from vvenv import cli
from vvenv.errors import InvalidParameterError
from vvenv.estimation import FNN_ESTIMATOR, c_export, load_estimator
from vvenv.estimation.export import CompilerNotFoundError, c_source, onnx_model
from vvenv.estimation.features import (
    WHEEL_VELOCITY_COLUMNS,
    FeatureScales,
    vx_feature_names,
    vx_features,
    vy_feature_names,
    vy_features,
)
from vvenv.estimation.vehicle_file import REAR_KEY, VEHICLE_PARAMS
from vvenv.simulator.vehicles import get_vehicle


# ---------------------------------------------------------------------------------------------- CLI
@needs_cc
def test_cli_export_c_writes_a_header_and_source_that_compile(tmp_path, capsys):
    car = get_vehicle("pickup_truck").to_dict()
    params = {k: car[k] for k in VEHICLE_PARAMS}  # what a vehicle team gives for its car
    (tmp_path / "params.json").write_text(json.dumps(params))
    out = tmp_path / "c"
    code = cli.main(
        ["export", "--model", "fnn", "--vehicle", str(tmp_path / "params.json"), "--format", "c", "--out", str(out)]
    )
    assert code == 0
    header, source = (out / "vvenv_estimator.h").read_text(), (out / "vvenv_estimator.c").read_text()
    assert (header, source) == c_source(FNN_ESTIMATOR, params, real="float")
    printed = capsys.readouterr().out
    assert "vvenv_estimator.h" in printed and "bytes" in printed
    cmd = [CC, *STRICT, "-c", "-o", str(tmp_path / "e.o"), str(out / "vvenv_estimator.c")]
    assert subprocess.run(cmd, capture_output=True, timeout=120).returncode == 0


def test_cli_export_onnx_writes_a_model_onnxruntime_loads(tmp_path, capsys):
    ort = pytest.importorskip("onnxruntime")

    args = ["export", "--model", "fnn", "--vehicle", "pickup_truck", "--format", "onnx", "--out", str(tmp_path)]
    code = cli.main(args)
    assert code == 0
    path = tmp_path / "vvenv_estimator.onnx"
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.type for i in session.get_inputs()] == ["tensor(float)"] * 2
    assert "vvenv_estimator.onnx" in capsys.readouterr().out


def test_cli_export_refuses_an_unknown_format_and_vehicle(tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli.main(["export", "--vehicle", "pickup_truck", "--format", "tflite", "--out", str(tmp_path)])
    assert "onnx" in capsys.readouterr().err
    assert cli.main(["export", "--vehicle", "no_such_car", "--format", "c", "--out", str(tmp_path)]) == 2
    assert "no_such_car" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------- the envs' backend
def _drive(env, steps=600):
    obs, _ = env.reset(seed=1)
    rows = []
    for k in range(steps):
        obs, *_ = env.step(np.array([0.2 * math.sin(k / 40), 0.3], np.float32))
        rows.append((obs["vx_hat"][0], obs["vy_hat"][0]))
    return np.array(rows)


@needs_cc
def test_envs_run_the_compiled_step_by_default_and_it_observes_what_numpy_does():
    """``gym.make(id, estimator="fnn")`` runs the fused step; its float32 observations equal the numpy
    reference's within one float32 step at 20 m/s (2e-6 m/s: the two agree within ~1e-15 in double)."""
    import gymnasium as gym

    fast = gym.make("vvenv/DoubleLaneChange-v0", vehicle="compact_suv", estimator="fnn")
    slow = gym.make("vvenv/DoubleLaneChange-v0", vehicle="compact_suv", estimator="fnn", estimator_backend="numpy")
    try:
        a, b = _drive(fast), _drive(slow)
        assert fast.get_wrapper_attr("backend_used") == "compiled"
        assert slow.get_wrapper_attr("backend_used") == "numpy"
        assert np.max(np.abs(a - b)) <= 2e-6
        assert np.array_equal(_drive(fast), a)  # same seed, same bits, on a reused compiled step
    finally:
        fast.close()
        slow.close()


def test_backend_choice_errors_and_the_fallback_without_a_compiler(tmp_path, monkeypatch):
    import gymnasium as gym

    with pytest.raises(InvalidParameterError, match="valid backends: auto, numpy, compiled"):
        gym.make("vvenv/StepSteer-v0", estimator="fnn", estimator_backend="jit")
    with pytest.raises(InvalidParameterError, match="backend='numpy'"):
        gym.make("vvenv/StepSteer-v0", estimator="ensemble", estimator_backend="compiled", estimator_monitor=True)
    with pytest.raises(InvalidParameterError, match="need estimator"):
        gym.make("vvenv/StepSteer-v0", estimator_backend="numpy")
    # No compiler and nothing cached: "auto" runs the numpy reference, "compiled" says why it cannot.
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("VVENV_CACHE_DIR", str(tmp_path / "cache"))
    env = gym.make("vvenv/StepSteer-v0", estimator="fnn")
    env.reset(seed=0)
    assert env.get_wrapper_attr("backend_used") == "numpy"
    env.close()
    env = gym.make("vvenv/StepSteer-v0", estimator="fnn", estimator_backend="compiled")
    with pytest.raises(CompilerNotFoundError):
        env.reset(seed=0)
    env.close()


# ---------------------------------------------------------------------------------------------- one shape
def _spec_variants():
    """The shipped models' specs and every branch of VARIANTS (as artifacts)."""
    arts = {"fnn": load_estimator("fnn"), "physics": load_estimator("physics")}
    for name, (changes, mirror) in VARIANTS.items():
        changes = {k: v for k, v in changes.items() if k != "given"}
        arts[name] = _variant(changes, mirror, seed=len(name))
    return arts


@needs_cc
@pytest.mark.parametrize("real", ["float", "double"])
def test_the_fixed_c_step_compiles_on_its_own(real, tmp_path):
    """vvenv/estimation/c/vvenv_estimator.c is a real C file: verbatim, beside the checks it shares with the
    rear-axle filter's compiled step (c/vvenv_checks.c, verbatim) and a generated vvenv_estimator.h and
    vvenv_model.h, it compiles under -std=c99 -Wall -Wextra -Werror -pedantic for every spec branch."""
    fixed = (Path(c_export.__file__).parent / "c" / "vvenv_estimator.c").read_text()
    checks = (Path(c_export.__file__).parent / "c" / "vvenv_checks.c").read_text()
    vehicle = get_vehicle("midsize_sedan").to_dict() | {REAR_KEY: 1.05e5}
    for name, art in _spec_variants().items():
        folder = tmp_path / f"{name}_{real}"
        folder.mkdir()
        (folder / "vvenv_estimator.c").write_text(fixed)
        (folder / "vvenv_checks.c").write_text(checks)
        (folder / "vvenv_estimator.h").write_text(c_source(art, vehicle, real=real)[0])
        (folder / "vvenv_model.h").write_text(c_export.model_header(art, vehicle, real))
        cmd = [CC, *STRICT, "-c", "-o", str(folder / "e.o"), str(folder / "vvenv_estimator.c")]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, (name, done.stderr)


def test_every_backend_reads_the_same_column_for_the_same_name():
    """The feature names (features.vx_feature_names / vy_feature_names) are the one table of columns:
    - numpy: each named column of vx_features / vy_features is its formula on random inputs (written here anew);
    - C: each network's VX_COLUMNS / VY_COLUMNS are the pool slots of its names (c_export.feature_slots: every
      name has one, no two share one), the prior column its Head's;
    - ONNX: the prior's Slice reads the Head's prior columns;
    and the compiled step equals numpy within 1e-9 m/s on every spec branch (test_compiled_estimator_covers_...),
    which a column read from another feature would break."""
    rng = np.random.default_rng(3)
    n = 7
    ax, ay, r, r_q, swa, vx = (rng.normal(size=n) for _ in range(6))
    ax_q, w, dw, dr = rng.normal(size=n), rng.normal(size=(n, 4)), rng.normal(size=(n, 4)), rng.normal(size=n)
    for art in _spec_variants().values():
        spec = art.feature_spec
        vehicle = get_vehicle("midsize_sedan").to_dict() | {REAR_KEY: 1.05e5}
        s = FeatureScales.of(vehicle, spec.normalized, spec.axle_stiffness)
        r_past, ay_past = rng.normal(size=(n, spec.history)), rng.normal(size=(n, spec.history))
        fx = vx_features(ax, ax_q, r, w, dw, dr, s, 0.01)
        phys = rng.normal(size=n) if spec.physics else None
        fy = vy_features(ax, ay, r, r_q, swa, w, vx, r_past, ay_past, s, spec.kinematic, spec.axle_stiffness, phys)
        expected = {"ax": ax, f"ax_k-{spec.q}": ax_q, "r": r, "m_ax": s.mass * ax, "m_ay": s.mass * ay}
        expected |= {"Iz_r": s.inertia * r, f"Iz_r_k-{spec.q}": s.inertia * r_q, "delta": swa / s.ratio}
        expected |= {"ay_corner": ay - r * vx, "lr_r": s.lr * r, "vy_kin": vx * swa / s.ratio * s.lr / s.wheelbase}
        for i, wheel in enumerate(("fl", "fr", "rl", "rr")):
            expected[f"R_w_{wheel}"] = s.radius * w[:, i]
            expected[f"dw_{wheel}"] = dw[:, i]
            side = 1.0 if wheel.endswith("l") else -1.0
            expected[f"accel_mismatch_{wheel}"] = ax - s.radius * dw[:, i] / 0.01 - side * s.half_track * dr / 0.01
        for j in range(spec.history):
            expected[f"Iz_r_k-{(j + 2) * spec.q}"] = s.inertia * r_past[:, j]
            expected[f"m_ay_k-{(j + 2) * spec.q}"] = s.mass * ay_past[:, j]
        if spec.physics:
            expected["vy_phys"] = phys
        for features, names in ((fx, vx_feature_names(spec)), (fy, vy_feature_names(spec))):
            for k, feature in enumerate(names):
                if feature in expected:
                    np.testing.assert_allclose(features[:, k], expected[feature], rtol=1e-12, err_msg=feature)
        slots = c_export.feature_slots(spec)
        header = c_export.model_header(art, vehicle, "double")
        for tag, head in (("VX", art.heads["vx"]), ("VY", art.heads["vy"])):
            assert set(head.features) <= set(slots)
            columns = [slots[f] for f in head.features]
            assert len(set(columns)) == len(columns)
            assert f"{tag}_COLUMNS[{len(columns)}] = {{{', '.join(map(str, columns))}}};" in header
            prior = head.prior_columns[0] if head.prior else -1
            assert f"#define {tag}_PRIOR {prior} " in header
        if art.heads["vx"].prior:
            assert art.heads["vx"].prior_columns == tuple(
                range(WHEEL_VELOCITY_COLUMNS.start, WHEEL_VELOCITY_COLUMNS.stop)
            )
        if spec.physics:
            assert art.heads["vy"].prior_columns == (len(vy_feature_names(spec)) - 1,)
        if importlib.util.find_spec("onnx") is not None:
            import onnx.numpy_helper  # optional (the dev extra): the ONNX part of the check

            graph = onnx_model(art, dtype="float64").graph
            init = {t.name: onnx.numpy_helper.to_array(t).ravel().tolist() for t in graph.initializer}
            for tag, head in art.heads.items():
                if head.prior:
                    bounds = (init[f"{tag}_prior_start"][0], init[f"{tag}_prior_end"][0])
                    assert bounds == (head.prior_columns[0], head.prior_columns[-1] + 1)
