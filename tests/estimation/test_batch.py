"""Batch inference (``vvenv.estimation.batch.BatchEstimator``): the compiled kernel against the float64 numpy heads
(``Head.__call__``, the reference) and a closed form, its determinism, and the numpy fallback."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from toolchain import needs_cc

from vvenv.errors import CompilerNotFoundError, InvalidParameterError
from vvenv.estimation import load_estimator
from vvenv.estimation.batch import BatchEstimator, _Kernel
from vvenv.estimation.fnn import EstimatorArtifact, NumpyFNN

MODELS = ("fnn", "physics", "ensemble")
# float32 layers against the float64 reference: each of the 11 layers rounds its inputs, weights and the <= 20
# products of every sum to float32 (relative 2^-24 = 6e-8 each); the measured error is ~8 eps32 of the output's
# scale (5e-6 m/s on outputs of ~10 m/s). Allowed: 256 eps32 of the scale (1.5e-4 m/s at 10 m/s), 3 orders of
# magnitude below the estimator's own error (~0.1 m/s RMSE), so that a real bug (a wrong column, weight, clip or
# prior: errors of order the output itself) cannot pass.
FLOAT32_TOLERANCE = 256 * float(np.finfo(np.float32).eps)


def _rows(head, n: int, seed: int) -> np.ndarray:
    """n unscaled feature rows of a head: within +-1.5 of its Eq. (7) maxima, one row in 20 out at +-6 (beyond
    the clip of 4 where the model has one); the wheel velocities (the vx prior) around 20 m/s."""
    rng = np.random.default_rng(seed)
    scaled = rng.uniform(-1.5, 1.5, size=(n, len(head.features)))
    scaled[::20] *= 4.0
    rows = scaled * head.maxima
    for c in head.prior_columns if head.prior == "wheel_velocity" else ():
        rows[:, c] = 20.0 + rows[:, c] / head.maxima[c]
    return rows


def _members(model: str) -> tuple:
    artifact = load_estimator(model)
    return artifact, getattr(artifact, "members", (artifact,))


@needs_cc
@pytest.mark.parametrize("model", MODELS)
def test_batch_float64_equals_the_numpy_heads(model):
    artifact, members = _members(model)
    batch = BatchEstimator(artifact, "float64")
    assert batch.backend == "compiled" and batch.dtype == "float64"
    for output in ("vx", "vy"):
        rows = _rows(members[0].heads[output], 3000, seed=1)
        reference = np.stack([m.heads[output](rows) for m in members])
        got = batch.members(output, rows)
        assert got.shape == reference.shape == (len(members), 3000)
        # The same operations in double; only the order of a BLAS product's sums differs: ~1e-15 relative.
        np.testing.assert_allclose(got, reference, rtol=0, atol=1e-12 * np.abs(reference).max())
        np.testing.assert_allclose(batch.estimate(output, rows), reference.mean(axis=0), rtol=0, atol=1e-11)


@needs_cc
@pytest.mark.parametrize("model", MODELS)
def test_batch_float32_is_within_its_rounding_of_the_float64_heads(model):
    artifact, members = _members(model)
    batch = BatchEstimator(artifact)  # float32, the default
    assert batch.dtype == "float32"
    for output in ("vx", "vy"):
        rows = _rows(members[0].heads[output], 3000, seed=2)
        reference = np.stack([m.heads[output](rows) for m in members])
        got = batch.members(output, rows)
        scale = np.abs(reference).max()
        error = np.abs(got - reference).max()
        assert error <= FLOAT32_TOLERANCE * scale, (output, error, scale)
        assert error > 0  # float32 indeed (not the float64 reference by mistake)


@needs_cc
def test_batch_closed_form_of_the_mirror_and_the_priors():
    """A last layer of zeros and bias c: vx = (c + c) / 2 + mean(R_w_*) (even, residual), vy = (c - c) / 2 +
    vy_phys (odd, physics prior), whatever the other layers: the parity and the priors in closed form."""
    physics = load_estimator("physics")
    c = 0.75

    def constant(net: NumpyFNN) -> NumpyFNN:
        weights = (*net.weights[:-1], np.zeros_like(net.weights[-1]))
        return dataclasses.replace(net, weights=weights, biases=(*net.biases[:-1], np.array([c])))

    default = load_estimator("fnn")
    art = dataclasses.replace(default, vx=constant(default.vx))
    assert art.heads["vx"].prior == "wheel_velocity" and art.vx.parity == 1
    hyb = dataclasses.replace(physics, vy=constant(physics.vy))
    assert hyb.heads["vy"].prior == "physics" and hyb.vy.parity == -1
    for dtype in ("float32", "float64"):
        head = art.heads["vx"]
        rows = _rows(head, 1000, seed=3)
        wheels = rows[:, list(head.prior_columns)]
        np.testing.assert_allclose(BatchEstimator(art, dtype).estimate("vx", rows), c + wheels.mean(axis=1), atol=1e-12)
        head = hyb.heads["vy"]
        rows = _rows(head, 1000, seed=4)
        np.testing.assert_array_equal(BatchEstimator(hyb, dtype).estimate("vy", rows), rows[:, head.prior_columns[0]])


@needs_cc
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_batch_is_deterministic_over_threads_blocks_and_vector_widths(dtype):
    """The same rows give the same bits: again, on 1-3 threads, alone or at any place in a block (256 rows), and
    from the SSE2 build as from the build for this CPU's widest vectors (what another machine would run)."""
    artifact = load_estimator("fnn")
    rows = _rows(artifact.heads["vy"], 40_000, seed=5)
    one = BatchEstimator(artifact, dtype, threads=1).estimate("vy", rows)
    assert np.array_equal(one, BatchEstimator(artifact, dtype, threads=1).estimate("vy", rows))
    for threads in (2, 3):
        assert np.array_equal(one, BatchEstimator(artifact, dtype, threads=threads).estimate("vy", rows))
    batch = BatchEstimator(artifact, dtype)
    for at in (0, 255, 256, 257, 39_999):
        assert batch.estimate("vy", rows[at]) == one[at]  # one row (..., n) -> a scalar array
    baseline = _Kernel(artifact.heads["vy"], dtype, None, None, flags=())
    out = np.empty(len(rows))
    baseline(rows, out)
    assert np.array_equal(out, one)


@needs_cc
def test_batch_shapes_and_non_finite_rows_as_the_heads():
    artifact = load_estimator("fnn")
    head = artifact.heads["vx"]
    rows = _rows(head, 24, seed=6).reshape(2, 3, 4, -1)
    rows[1, 2, 3, 5] = np.nan
    batch = BatchEstimator(artifact, "float64")
    got, reference = batch.estimate("vx", rows), head(rows)
    assert got.shape == reference.shape == (2, 3, 4)
    assert np.isnan(got[1, 2, 3]) and np.isnan(reference[1, 2, 3])
    np.testing.assert_allclose(got, reference, rtol=0, atol=1e-12)


def test_batch_typed_errors():
    with pytest.raises(InvalidParameterError, match="valid dtypes: float32, float64"):
        BatchEstimator("fnn", "float16")
    with pytest.raises(InvalidParameterError, match="valid backends"):
        BatchEstimator("fnn", backend="gpu")
    with pytest.raises(InvalidParameterError, match="positive integer"):
        BatchEstimator("fnn", threads=0)
    batch = BatchEstimator("fnn", backend="numpy")
    with pytest.raises(InvalidParameterError, match="valid outputs: vx, vy"):
        batch.estimate("yaw", np.zeros((2, 15)))
    with pytest.raises(InvalidParameterError, match="vx takes feature rows of 15 columns"):
        batch.estimate("vx", np.zeros((2, 20)))


def test_batch_without_a_compiler_is_the_numpy_heads(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    monkeypatch.delenv("CC", raising=False)
    artifact = load_estimator("fnn")
    batch = BatchEstimator(artifact, cache_dir=tmp_path / "cache")
    assert (batch.backend, batch.dtype) == ("numpy", "float64")
    rows = _rows(artifact.heads["vy"], 500, seed=7)
    assert np.array_equal(batch.estimate("vy", rows), artifact.estimate_vy(rows))
    with pytest.raises(CompilerNotFoundError, match="install one"):
        BatchEstimator(artifact, backend="compiled", cache_dir=tmp_path / "cache")


def test_batch_numpy_backend_of_an_ensemble_is_its_members():
    ensemble = load_estimator("ensemble")
    rows = _rows(ensemble.members[0].heads["vx"], 100, seed=8)
    got = BatchEstimator(ensemble, backend="numpy").members("vx", rows)
    assert np.array_equal(got, ensemble.members_vx(rows))
    assert isinstance(ensemble.members[0], EstimatorArtifact)
