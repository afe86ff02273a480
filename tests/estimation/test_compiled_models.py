"""Every shipped model runs compiled: the C step (CompiledEstimator.run_all) against the numpy OnlineEstimator, the
reference, on the real race car's lap with a wheel drop-out, column by column: the velocities, an ensemble's
calibrated sigma (from the members' variance), a physics model's identified stiffness and its std."""

import json

import numpy as np
import pytest
from toolchain import CC

from train.real_logs import DEFAULT_REAL, _read_piece
from vvenv.estimation import OnlineEstimator, load_estimator
from vvenv.estimation.export import CompiledEstimator
from vvenv.estimation.features import INPUT_SIGNALS

CAR = json.loads((DEFAULT_REAL / "ferrari_250lm.json").read_text())


@pytest.mark.skipif(CC is None, reason="no C compiler")
@pytest.mark.parametrize("model", ["fnn", "ensemble", "physics"])
def test_the_c_step_reports_what_numpy_reports(model, tmp_path):
    """20 s of lap 0 (wheels at 0 for 2 s from 15 s): every column of ``run_all`` equals numpy's (``step``, then
    ``sigma`` and ``stiffness``) within 1e-12 relative: the same IEEE operations in another order (the members'
    stacked product, the RLS sums), measured up to 1.2e-14; ``step`` of the C step gives the same as its
    ``run_all``; the status names the same faults."""
    u = np.stack([_read_piece(DEFAULT_REAL / "ferrari_250lm__lap_00.csv.gz")[s] for s in INPUT_SIGNALS], axis=1)
    u = u[:2000]
    u[1500:1700, 4:8] = 0.0
    artifact = load_estimator(model)
    numpy_est = OnlineEstimator(artifact, CAR)
    reference = []
    for row in u:
        values = list(numpy_est.step(row[0], row[1], row[2], row[3], row[4:8])) + list(numpy_est.sigma or ())
        c = numpy_est.stiffness
        reference.append(values + ([c.front, c.rear, c.front_std, c.rear_std] if c else []))
    reference = np.array(reference)
    compiled = CompiledEstimator(artifact, CAR, cache_dir=tmp_path)
    out, _fault = compiled.run_all(u)
    assert out.shape == reference.shape == (2000, {"fnn": 2, "ensemble": 4, "physics": 8}[model])
    np.testing.assert_allclose(out, reference, rtol=1e-12, atol=1e-12)
    assert compiled.status["channels"] == numpy_est.status["channels"]
    assert compiled.status["channels"]["faults"]["wheel dropout"] > 0
    stepped = CompiledEstimator(artifact, CAR, cache_dir=tmp_path)
    last = [stepped.step(row[0], row[1], row[2], row[3], row[4:8]) for row in u][-1]
    assert last == tuple(out[-1, :2]) and stepped.sigma == compiled.sigma and stepped.stiffness == compiled.stiffness
    # the step's Estimate carries what the estimator reports for that sample, as numpy's does
    assert (last.vx, last.vy, last.sigma, last.stiffness) == (out[-1, 0], out[-1, 1], stepped.sigma, stepped.stiffness)
    numpy_last = numpy_est.step(*u[-1, :4], u[-1, 4:8])
    assert (numpy_last.sigma is None) == (last.sigma is None) and (numpy_last.stiffness is None) == (
        last.stiffness is None
    )
