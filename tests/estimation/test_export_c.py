"""The estimator out of Python (vvenv.estimation.export): the ONNX graph, the float C99 ECU export and the double
CompiledEstimator, each against the numpy implementation it stands for (tolerances stated where checked)."""

from __future__ import annotations

import json
import math
import shutil
import subprocess

import numpy as np
import pytest
from export_common import DRIVER, STRICT, VARIANTS, _features, _online, _variant
from toolchain import CC, needs_cc

from vvenv.errors import InvalidParameterError, VvenvError
from vvenv.estimation import FNN_ESTIMATOR, OnlineEstimator, load_estimator
from vvenv.estimation.export import CompiledEstimator, CompilerNotFoundError, c_source, onnx_model
from vvenv.estimation.vehicle_file import REAR_KEY
from vvenv.simulator.vehicles import get_vehicle


# ---------------------------------------------------------------------------------------------- ONNX
def _onnx_run(model, fx, fy, dtype):
    ort = pytest.importorskip("onnxruntime")

    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return session.run(None, {"vx_features": fx.astype(dtype), "vy_features": fy.astype(dtype)})


def test_onnx_graph_equals_the_numpy_networks(artifact, episode):
    """onnxruntime on the graph == artifact.estimate_vx / estimate_vy (scaling, clip, mirror, residual inside) on
    random features (spread over +-2 maxima, so the clip at 4 is reached) and on a recorded episode's features.

    float64 graph: within 1e-6 m/s (reached: 1.4e-14, the rounding of another summation order). float32 graph
    (the one ``vvenv export`` writes): float32 has a 24-bit mantissa (eps 1.2e-7) and each of the 11 layers
    rounds, so 1e-6 m/s is out of reach at 15-70 m/s; checked to 1e-5 m/s absolute + 1e-6 relative (reached:
    7.7e-6 m/s on the random features, |vx| up to 68 m/s; 2.9e-6 m/s on the episode's)."""
    inputs, vehicle = episode
    rng = np.random.default_rng(0)
    fx_rand = rng.uniform(-2, 2, size=(4000, len(artifact.vx_maxima))) * artifact.vx_maxima
    fy_rand = rng.uniform(-2, 2, size=(4000, len(artifact.vy_maxima))) * artifact.vy_maxima
    fx_rec, fy_rec = _features(artifact, vehicle, inputs)
    for fx, fy in ((fx_rand, fy_rand), (fx_rec, fy_rec)):
        ref_vx, ref_vy = artifact.estimate_vx(fx), artifact.estimate_vy(fy)
        vx, vy = _onnx_run(onnx_model(artifact, dtype="float64"), fx, fy, np.float64)
        np.testing.assert_allclose(vx, ref_vx, rtol=0, atol=1e-6)
        np.testing.assert_allclose(vy, ref_vy, rtol=0, atol=1e-6)
        vx, vy = _onnx_run(onnx_model(artifact, dtype="float32"), fx, fy, np.float32)
        np.testing.assert_allclose(vx, ref_vx, rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(vy, ref_vy, rtol=1e-6, atol=1e-5)


def test_onnx_graph_carries_its_provenance(artifact):
    pytest.importorskip("onnx")
    model = onnx_model(FNN_ESTIMATOR)
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["model"] == FNN_ESTIMATOR.name and "sha256" in meta["model_provenance"]
    assert json.loads(meta["vy_features"]) == artifact.spec["vy_features"]
    assert json.loads(meta["spec"]) == artifact.spec
    assert [i.name for i in model.graph.input] == ["vx_features", "vy_features"]
    assert [o.name for o in model.graph.output] == ["vx_hat", "vy_hat"]


# ---------------------------------------------------------------------------------------------- C, float
def _build_driver(folder, header, source) -> str:
    (folder / "vvenv_estimator.h").write_text(header)
    (folder / "vvenv_estimator.c").write_text(source)
    (folder / "main.c").write_text(DRIVER)
    exe = folder / "driver"
    cmd = [CC, *STRICT, "-o", str(exe), str(folder / "main.c"), str(folder / "vvenv_estimator.c")]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return str(exe)


@needs_cc
def _run_float_export(artifact, vehicle, inputs, tmp_path) -> tuple[np.ndarray, int]:
    """The float32 export of ``artifact`` for ``vehicle``, built with the test driver (strict flags), run on
    ``inputs``: its estimates (n x 2) and sizeof(vvenv_state)."""
    header, source = c_source(artifact, vehicle, real="float")
    exe = _build_driver(tmp_path, header, source)
    np.ascontiguousarray(inputs, dtype="<f8").tofile(tmp_path / "in.bin")
    done = subprocess.run(
        [exe, str(tmp_path / "in.bin"), str(tmp_path / "out.bin")], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    return np.fromfile(tmp_path / "out.bin", dtype="<f4").reshape(-1, 2), int(done.stdout)


def test_float_c_export_follows_the_online_estimator(artifact, episode, tmp_path):
    """The float32 C export, compiled with -std=c99 -Wall -Wextra -Werror -pedantic and a test driver, on a recorded
    episode (the logged doubles rounded to float on the way in): within 1e-4 m/s of OnlineEstimator (float64)
    on every sample (reached: 4.9e-6 m/s vx, 7.7e-7 m/s vy; mostly the float rounding of the wheel speeds near
    40 rad/s in the dw/dt features)."""
    inputs, vehicle = episode
    got, state_bytes = _run_float_export(artifact, vehicle, inputs, tmp_path)
    ref = _online(artifact, vehicle, inputs)
    assert got.shape == ref.shape
    err = np.abs(got - ref).max(axis=0)
    assert err.max() < 1e-4, err
    assert state_bytes < 1024  # static RAM per car: the filter, the 41-sample ring, the last sample


@needs_cc
def test_float_c_export_masks_a_can_invalid_marker_in_its_first_sample(artifact, episode, tmp_path):
    """omega_fl = 4294967295 (UINT32_MAX, a CAN "invalid" marker) in the first sample after vvenv_reset: before the
    plausibility gate the float32 step anchored its filter there and never recovered (vx_hat 34.76 for 19.98 m/s;
    in float32 every later value cancelled against the anchor). Masked, the float export is within 1e-3 m/s of
    the clean numpy run from 0.5 s on (the input filter's settling; reached within 0.04 s)."""
    inputs, vehicle = episode
    bad = inputs.copy()
    bad[0, 4] = 4294967295.0
    got, _ = _run_float_export(artifact, vehicle, bad, tmp_path)
    ref = _online(artifact, vehicle, inputs)
    assert np.abs(got[50:] - ref[50:]).max() < 1e-3


@needs_cc
def test_c_export_is_self_contained(artifact, tmp_path):
    """No libm, no malloc: the object needs no symbol but what GCC may call for a byte loop (memset/memcpy, which
    every C environment, freestanding ones included, provides for the compiler). The header states the car's
    parameters with units and the model's provenance."""
    vehicle = get_vehicle("pickup_truck")
    header, source = c_source(FNN_ESTIMATOR, vehicle, real="float")
    (tmp_path / "vvenv_estimator.h").write_text(header)
    (tmp_path / "vvenv_estimator.c").write_text(source)
    obj = tmp_path / "e.o"
    cmd = [CC, *STRICT, "-c", "-o", str(obj), str(tmp_path / "vvenv_estimator.c")]
    assert subprocess.run(cmd, capture_output=True, timeout=120).returncode == 0
    if shutil.which("nm"):
        undefined = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True, timeout=30).stdout.split()
        assert set(undefined) - {"U", "memset", "memcpy"} == set(), undefined
    assert "#include" not in header and source.count("#include") == 1  # only its own header
    assert f"{vehicle.mass:.10g} [kg]" in header and "tire_radius" in header and "[rad/s]" in header
    assert FNN_ESTIMATOR.name in header and "sha256" in header and "typedef float vvenv_real;" in header
    for name in artifact.info["training_vehicles"]:
        assert name in header


# ---------------------------------------------------------------------------------------------- compiled
@needs_cc
def test_compiled_estimator_equals_the_online_estimator(artifact, episode, tmp_path):
    """CompiledEstimator (the double C step via ctypes) == OnlineEstimator within 1e-9 m/s on a recorded episode,
    step by step and in one run() (reached: 3.6e-15 m/s, the rounding of BLAS's summation order in numpy)."""
    inputs, vehicle = episode
    ref = _online(artifact, vehicle, inputs)
    est = CompiledEstimator(artifact, vehicle, cache_dir=tmp_path)
    stepped = np.array([est.step(*row[:4], row[4:]) for row in inputs])
    np.testing.assert_allclose(stepped, ref, rtol=0, atol=1e-9)
    est.reset()
    np.testing.assert_allclose(est.run(inputs), ref, rtol=0, atol=1e-9)
    est.reset()  # run continues from the state: two halves are the whole
    half = len(inputs) // 2
    both = np.concatenate((est.run(inputs[:half]), est.run(inputs[half:])))
    np.testing.assert_allclose(both, ref, rtol=0, atol=1e-9)
    again = CompiledEstimator(FNN_ESTIMATOR, vehicle, cache_dir=tmp_path)  # from the cache
    assert again.library_path == est.library_path


@needs_cc
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_compiled_estimator_covers_other_specs(variant, tmp_path):
    """The generator's branches (no mirror, axle stiffness, raw inputs, no normalisation, clip, no history, the
    physics prior with the stiffness identified online or given) on random networks and random inputs:
    CompiledEstimator == OnlineEstimator within 1e-9 m/s."""
    changes, mirror = dict(VARIANTS[variant][0]), VARIANTS[variant][1]
    given = changes.pop("given", None)
    art = _variant(changes, mirror, seed=len(variant))
    vehicle = get_vehicle("midsize_sedan").to_dict() | ({REAR_KEY: given} if given else {})
    rng = np.random.default_rng(1)
    n = 400
    inputs = np.column_stack(
        [rng.normal(size=n), 3 * rng.normal(size=n), 0.3 * rng.normal(size=n), rng.normal(size=n)]
        + [30 + np.cumsum(0.2 * rng.normal(size=n)) for _ in range(4)]
    )
    ref = _online(art, vehicle, inputs)
    est = CompiledEstimator(art, vehicle, cache_dir=tmp_path)
    np.testing.assert_allclose(est.run(inputs), ref, rtol=0, atol=1e-9)


@needs_cc
def test_float_c_export_of_the_physics_model_identifies_as_python_does(episode, tmp_path):
    """The shipped physics hybrid in float32 C99 (strict flags), with the online stiffness identification and the
    physics prior inside, on the recorded lane change: within 1e-3 m/s of OnlineEstimator (float64) on every
    sample (the identification's sums in float32 carry ~1e-7 relative rounding into C_r)."""
    inputs, vehicle = episode
    physics = load_estimator("physics")
    got, _ = _run_float_export(physics, vehicle, inputs, tmp_path)
    err = np.abs(got - _online(physics, vehicle, inputs)).max(axis=0)
    assert err.max() < 1e-3, err


@needs_cc
def test_compiled_estimator_refuses_non_finite_inputs_like_the_online_one(artifact, tmp_path):
    vehicle = get_vehicle("pickup_truck")
    online, compiled = OnlineEstimator(artifact, vehicle), CompiledEstimator(artifact, vehicle, cache_dir=tmp_path)
    rows = [(0.1, 0.2, 0.01, 0.05, (40.0, 40.1, 40.0, 40.1))] * 3
    for row in rows:
        assert compiled.step(*row) == pytest.approx(online.step(*row), abs=1e-9)
    for est in (online, compiled):
        with pytest.raises(InvalidParameterError, match="non-finite"):
            est.step(0.1, math.nan, 0.01, 0.05, (40.0, 40.1, 40.0, 40.1))
    assert compiled.step(*rows[0]) == pytest.approx(online.step(*rows[0]), abs=1e-9)  # the state was kept
    bad = np.tile(np.array([0.1, 0.2, 0.01, 0.05, 40, 40, 40, 40.0]), (5, 1))
    bad[3, 6] = math.inf
    with pytest.raises(InvalidParameterError, match="sample 3"):
        compiled.run(bad)


def test_missing_compiler_is_a_typed_error_naming_the_fix(artifact, tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    monkeypatch.delenv("CC", raising=False)
    with pytest.raises(CompilerNotFoundError, match="install one") as err:
        CompiledEstimator(artifact, get_vehicle("pickup_truck"), cache_dir=tmp_path / "cache")
    assert isinstance(err.value, VvenvError) and "OnlineEstimator" in str(err.value)
    with pytest.raises(CompilerNotFoundError, match="no-such-cc"):
        CompiledEstimator(artifact, get_vehicle("pickup_truck"), cache_dir=tmp_path / "cache", compiler="no-such-cc")
