"""The online estimator equals the offline pipeline sample for sample (same features, same networks); the
scores (``vvenv.estimation.metrics``) in closed form."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from recorders import read_episode, record_test
from train.features import FeatureSpec, Scaler, episode_signals, vx_features, vy_features
from train.models import make_fnn, numpy_fnn
from vvenv.errors import InvalidParameterError
from vvenv.estimation import EstimatorArtifact, OnlineEstimator
from vvenv.scenarios.campaigns import TestSpec


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    spec = TestSpec("est/dlc", "dlc", "vvenv/DoubleLaneChange-v0", "c_class_sedan", "dry", 0.0, 50.0, seed=4)
    return read_episode(record_test(spec, out)["file"])


def _artifact(spec: FeatureSpec, episode) -> EstimatorArtifact:
    """Random (untrained) networks with the features' real scaling: the test is about the plumbing."""
    import torch

    torch.manual_seed(0)
    s = episode_signals(episode, spec)
    fx = vx_features(s, spec)
    fy = vy_features(s, s.vx, spec)
    vx = numpy_fnn(make_fnn(fx.shape[1], 3, 8, 0.01), 0.01)
    vy = numpy_fnn(make_fnn(fy.shape[1], 3, 8, 0.01), 0.01)
    spec_dict = {**spec.__dict__}
    return EstimatorArtifact(vx, vy, Scaler.fit(fx).maxima, Scaler.fit(fy).maxima, spec_dict, {})


@pytest.mark.parametrize(
    "spec",
    (FeatureSpec(), FeatureSpec(q=4, history=0), FeatureSpec(normalized=False, filter_inputs=False)),
    ids=("paper", "short_history", "raw_unnormalized"),
)
def test_online_estimates_equal_offline(episode, spec):
    """Step by step, causally, the online estimator gives the offline pipeline's estimates (1e-9 m/s:
    the same arithmetic in another order)."""
    artifact = _artifact(spec, episode)
    s = episode_signals(episode, spec)
    vx_off = artifact.vx(vx_features(s, spec) / artifact.vx_maxima)
    vy_off = artifact.vy(vy_features(s, vx_off, spec) / artifact.vy_maxima)
    online = OnlineEstimator(artifact, episode.vehicle)
    rows = episode.select(
        ["ax", "ay", "yaw_rate", "steering_wheel_angle", "omega_fl", "omega_fr", "omega_rl", "omega_rr"]
    )
    estimates = np.array([online.step(*row[:4], row[4:]) for row in rows])
    assert np.abs(estimates[:, 0] - vx_off).max() < 1e-9
    assert np.abs(estimates[:, 1] - vy_off).max() < 1e-9
    # reset() starts a new episode: the same inputs give the same estimates again.
    online.reset()
    again = np.array([online.step(*row[:4], row[4:]) for row in rows[:50]])
    assert np.array_equal(again, estimates[:50])


def test_bad_inputs(episode):
    artifact = _artifact(FeatureSpec(), episode)
    with pytest.raises(InvalidParameterError, match="mass"):
        OnlineEstimator(artifact, {k: v for k, v in episode.vehicle.items() if k != "mass"})
    online = OnlineEstimator(artifact, episode.vehicle)
    with pytest.raises(InvalidParameterError, match="non-finite"):
        online.step(float("nan"), 0.0, 0.0, 0.0, (1.0, 1.0, 1.0, 1.0))


# ---------------------------------------------------------------------------------------------- mirror symmetry
MIRROR_WHEELS = [1, 0, 3, 2]  # FL<->FR, RL<->RR


def _mirrored_rows(rows: np.ndarray) -> np.ndarray:
    """Estimator inputs (ax, ay, r, swa, omega x4) of the mirror image: ay, r, swa negated, wheels swapped."""
    out = rows.copy()
    out[:, 1:4] *= -1.0
    out[:, 4:8] = rows[:, 4:8][:, MIRROR_WHEELS]
    return out


def test_mirror_map_is_the_features_of_the_mirror_image(episode):
    """The features of the mirrored signals are sign * x[perm] of the original's (``mirror_map``), exactly
    (float rounding: 1e-12 relative), for Eq. (3) and Eq. (4) with the history; and M is an involution."""
    from dataclasses import replace

    from vvenv.estimation.features import mirror_map, vx_feature_names, vy_feature_names

    spec = FeatureSpec()
    s = episode_signals(episode, spec)
    m = replace(s, ay=-s.ay, r=-s.r, swa=-s.swa, omega=s.omega[:, MIRROR_WHEELS], vy=-s.vy)
    for names, original, mirrored in (
        (vx_feature_names(spec), vx_features(s, spec), vx_features(m, spec)),
        (vy_feature_names(spec), vy_features(s, s.vx, spec), vy_features(m, s.vx, spec)),
    ):
        perm, sign = mirror_map(names)
        assert np.array_equal(perm[perm], np.arange(len(perm)))
        np.testing.assert_allclose(mirrored, sign * original[:, perm], rtol=1e-12, atol=1e-12)


def test_shipped_estimator_is_mirror_symmetric(episode):
    """The default estimator, online on a recorded DLC and on its mirror image: vx_hat equal and vy_hat
    opposite to 1e-9 m/s (the networks are exactly even / odd; the rest is float rounding of the filter),
    while a left-right asymmetric estimator would differ by the size of vy_hat itself."""
    from vvenv.estimation import load_estimator

    artifact = load_estimator("fnn")
    assert artifact.vx.parity == 1.0 and artifact.vy.parity == -1.0
    rows = episode.select(
        ["ax", "ay", "yaw_rate", "steering_wheel_angle", "omega_fl", "omega_fr", "omega_rl", "omega_rr"]
    )
    runs = []
    for inputs in (rows, _mirrored_rows(rows)):
        online = OnlineEstimator(artifact, episode.vehicle)
        runs.append(np.array([online.step(*row[:4], row[4:]) for row in inputs]))
    a, b = runs
    assert np.abs(a[:, 1]).max() > 0.02  # lateral velocity to mirror (0.04 m/s at 50 km/h, near zero sideslip)
    np.testing.assert_allclose(b[:, 0], a[:, 0], atol=1e-9)
    np.testing.assert_allclose(b[:, 1], -a[:, 1], atol=1e-9)
    # The same weights without the symmetrisation (the plain FNN of the paper) fail this check.
    from dataclasses import replace

    plain = replace(artifact, vy=replace(artifact.vy, mirror=None))
    runs = []
    for inputs in (rows, _mirrored_rows(rows)):
        online = OnlineEstimator(plain, episode.vehicle)
        runs.append(np.array([online.step(*row[:4], row[4:]) for row in inputs]))
    assert np.abs(runs[1][:, 1] + runs[0][:, 1]).max() > 1e-3


# ---------------------------------------------------------------------------------------------- metrics
def _hand_made():
    """Three episodes with known scores (vx, vy, vx_hat, vy_hat) [m/s]:
    A: 4 samples at 10 m/s, vx errors (1, -1, 0, 0), vy = (0, 0.5, -1, 0) estimated as 0 (peak 1: dynamic);
    B: vx = (5, 6) (5 m/s is not above SIDESLIP_MIN_SPEED: its sideslip error, large, is not scored), vx errors
       (0, 2), vy = (0.1, -0.2) (peak 0.2: not dynamic) estimated as (3.1, 0);
    C: 3 samples at 20 m/s, vx exact, vy = 0 (peak 0: its NRMS undefined) estimated as 0.1."""
    a = (np.full(4, 10.0), np.array([0.0, 0.5, -1.0, 0.0]), np.array([11.0, 9.0, 10.0, 10.0]), np.zeros(4))
    b = (np.array([5.0, 6.0]), np.array([0.1, -0.2]), np.array([5.0, 8.0]), np.array([3.1, 0.0]))
    c = (np.full(3, 20.0), np.zeros(3), np.full(3, 20.0), np.full(3, 0.1))
    return a, b, c


def _beta_deg(vy, vx) -> float:
    return math.degrees(math.atan2(vy, vx))


def test_score_episode_closed_form():
    """score_episode: per signal NRMS = 100 RMSE / peak |y| [%] (nan below MIN_PEAK), RMSE, the sum of squared
    errors, the sample count and the peak; the squared sideslip errors [deg^2] where vx > 5 m/s only; dynamic
    when peak |vy| >= 0.3 m/s."""
    from vvenv.estimation.metrics import DYNAMIC_PEAK, MIN_PEAK, SIDESLIP_MIN_SPEED, score_episode

    assert (MIN_PEAK, SIDESLIP_MIN_SPEED, DYNAMIC_PEAK) == (0.05, 5.0, 0.3)
    a, b, c = (score_episode(*e) for e in _hand_made())
    assert a["vx"] == {
        "nrms": pytest.approx(100 * math.sqrt(0.5) / 10),
        "rmse": pytest.approx(math.sqrt(0.5)),
        "sse": pytest.approx(2.0),
        "n": 4,
        "peak": 10.0,
    }
    assert a["vy"] == {
        "nrms": pytest.approx(100 * math.sqrt(1.25 / 4)),
        "rmse": pytest.approx(math.sqrt(1.25 / 4)),
        "sse": pytest.approx(1.25),
        "n": 4,
        "peak": 1.0,
    }
    assert a["beta"]["n"] == 4 and a["dynamic"] is True
    assert a["beta"]["sse"] == pytest.approx(_beta_deg(0.5, 10.0) ** 2 + _beta_deg(-1.0, 10.0) ** 2, rel=1e-12)
    assert b["vx"]["nrms"] == pytest.approx(100 * math.sqrt(2.0) / 6) and b["vx"]["sse"] == pytest.approx(4.0)
    assert b["vy"]["rmse"] == pytest.approx(math.sqrt(9.04 / 2)) and b["vy"]["peak"] == pytest.approx(0.2)
    assert b["vy"]["nrms"] == pytest.approx(100 * math.sqrt(4.52) / 0.2)
    assert b["beta"] == {"sse": pytest.approx(_beta_deg(-0.2, 6.0) ** 2, rel=1e-12), "n": 1}  # not the 5 m/s one
    assert b["dynamic"] is False
    assert c["vx"]["nrms"] == 0.0 and math.isnan(c["vy"]["nrms"]) and c["vy"]["rmse"] == pytest.approx(0.1)
    assert c["beta"] == {"sse": pytest.approx(3 * _beta_deg(0.1, 20.0) ** 2, rel=1e-12), "n": 3}
    assert c["dynamic"] is False
    # the boundaries: a peak of exactly MIN_PEAK has an NRMS, exactly DYNAMIC_PEAK is dynamic
    edge = score_episode(np.full(2, 10.0), np.array([0.05, 0.3]), np.full(2, 10.0), np.array([0.05, 0.0]))
    assert edge["vy"]["nrms"] == pytest.approx(100 * math.sqrt(0.09 / 2) / 0.3) and edge["dynamic"] is True
    assert math.isfinite(score_episode([1.0, 1.0], [0.05, 0.0], [1.0, 1.0], [0.0, 0.0])["vy"]["nrms"])
    assert math.isnan(score_episode([1.0, 1.0], [0.049, 0.0], [1.0, 1.0], [0.0, 0.0])["vy"]["nrms"])


def test_limit_sideslip_score_closed_form():
    """At the limit (true |sideslip| > 3 deg, vx > 5 m/s): the sideslip error over those samples only and the
    share with the right sign. vx 10 m/s; vy 1.0 (5.7 deg), -0.7 (-4.0 deg), 0.1 (0.6 deg: not at the limit);
    estimates 0.8, 0.1, 0.0: two samples, one with the right sign. vy = 0 gets no sign right."""
    from vvenv.estimation.metrics import score_episode, summarise

    vx, vy = np.full(3, 10.0), np.array([1.0, -0.7, 0.1])
    one = score_episode(vx, vy, vx, np.array([0.8, 0.1, 0.0]))
    sse = (_beta_deg(0.8, 10.0) - _beta_deg(1.0, 10.0)) ** 2 + (_beta_deg(0.1, 10.0) - _beta_deg(-0.7, 10.0)) ** 2
    assert one["limit"] == {"sse": pytest.approx(sse, rel=1e-12), "n": 2, "sign_ok": 1}
    s = summarise([one, one])
    assert s["limit"] == {"samples": 4, "beta_rms_deg": pytest.approx(math.sqrt(sse / 2)), "sign_share": 0.5}
    assert summarise([score_episode(vx, vy, vx, np.zeros(3))])["limit"]["sign_share"] == 0.0


def test_summarise_closed_form():
    """summarise of the hand-made group: per-episode NRMS mean / std / count of the episodes where it is
    defined; pooled RMSE over all samples (sqrt of the summed squared errors over the summed samples) and pooled
    NRMS = 100 pooled RMSE / the group's peak |y|; the per-episode NRMS of the dynamic episodes only; the
    sideslip error RMS over the samples above 5 m/s. An empty group and a group without a defined NRMS give
    None, never a made-up number."""
    from vvenv.estimation.metrics import score_episode, summarise

    scores = [score_episode(*e) for e in _hand_made()]
    s = summarise(scores)
    assert set(s) == {"episodes", "vx", "vy", "beta_rms_deg", "beta_samples", "limit"} and s["episodes"] == 3
    nrms_vx = [100 * math.sqrt(0.5) / 10, 100 * math.sqrt(2.0) / 6, 0.0]
    assert s["vx"]["nrms"] == {"mean": pytest.approx(np.mean(nrms_vx)), "std": pytest.approx(np.std(nrms_vx)), "n": 3}
    assert s["vx"]["rmse"] == pytest.approx(math.sqrt((2.0 + 4.0 + 0.0) / 9))
    assert s["vx"]["pooled_nrms"] == pytest.approx(100 * math.sqrt(6.0 / 9) / 20.0)  # C's 20 m/s is the peak
    assert s["vx"]["nrms_dynamic"] == {"mean": pytest.approx(nrms_vx[0]), "std": 0.0, "n": 1}  # A only
    nrms_vy = [100 * math.sqrt(1.25 / 4), 100 * math.sqrt(4.52) / 0.2]  # C's is undefined: left out
    assert s["vy"]["nrms"] == {"mean": pytest.approx(np.mean(nrms_vy)), "std": pytest.approx(np.std(nrms_vy)), "n": 2}
    assert s["vy"]["rmse"] == pytest.approx(math.sqrt((1.25 + 9.04 + 0.03) / 9))  # ... but not from the pool
    assert s["vy"]["pooled_nrms"] == pytest.approx(100 * math.sqrt(10.32 / 9) / 1.0)
    assert s["vy"]["nrms_dynamic"]["n"] == 1
    beta_sse = _beta_deg(0.5, 10.0) ** 2 + _beta_deg(-1.0, 10.0) ** 2 + _beta_deg(-0.2, 6.0) ** 2
    beta_sse += 3 * _beta_deg(0.1, 20.0) ** 2
    assert s["beta_samples"] == 4 + 1 + 3 and s["beta_rms_deg"] == pytest.approx(math.sqrt(beta_sse / 8), rel=1e-12)
    # one episode: its own numbers
    one = summarise(scores[:1])
    assert one["vx"]["nrms"]["mean"] == pytest.approx(nrms_vx[0]) and one["vx"]["nrms"]["std"] == 0.0
    assert one["vx"]["pooled_nrms"] == pytest.approx(nrms_vx[0]) and one["vy"]["rmse"] == pytest.approx(
        scores[0]["vy"]["rmse"]
    )
    # nothing defined
    flat = summarise(scores[2:])
    assert flat["vy"]["nrms"] == {"mean": None, "std": None, "n": 0} and flat["vy"]["pooled_nrms"] is None
    assert flat["vy"]["rmse"] == pytest.approx(0.1) and flat["vx"]["nrms_dynamic"] == {
        "mean": None,
        "std": None,
        "n": 0,
    }
    empty = summarise([])
    assert empty["episodes"] == 0 and empty["beta_rms_deg"] is None and empty["beta_samples"] == 0
    for sig in ("vx", "vy"):
        assert empty[sig] == {
            "nrms": {"mean": None, "std": None, "n": 0},
            "pooled_nrms": None,
            "rmse": None,
            "nrms_dynamic": {"mean": None, "std": None, "n": 0},
        }
    json.dumps(s, allow_nan=False)  # plain JSON
