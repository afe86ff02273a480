"""Accuracy guards: a real training run on a small fixed campaign must beat the naive estimates on held-out
test groups by a stated factor, and the same check must refuse a model that outputs vy = 0 or a constant."""

from pathlib import Path

import numpy as np
import pytest

from recorders import build_dataset, read_episode
from train.data import episode_id
from train.evaluate import estimate_episode
from train.pipeline import TrainArgs, train
from vvenv.estimation import EstimatorArtifact
from vvenv.estimation.features import FeatureSpec
from vvenv.estimation.metrics import rmse
from vvenv.scenarios.campaigns import TestSpec

# The campaign: open-loop step and sine steers (4 m/s^2, both directions) on the paper's three simulation
# vehicles at three speeds each: 18 tests in 18 test groups, so a held-out group is a vehicle and speed pair
# the model has not seen in training.
VEHICLES = ("c_class_sedan", "e_class_suv", "escalade")
ROWS = (("step", "vvenv/StepSteer-v0", (50, 70, 90)), ("sine", "vvenv/SineSteer-v0", (40, 60, 80)))
# The FNN must leave at most this share of the naive RMSE on the held-out groups: vy against vy = 0, vx
# against the mean wheel speed times R_eff (nearly exact in these slip-free steers: the bar is high).
# Measured on this campaign (2-core VM, seeds 0 and 1): vy 0.150 and 0.154 of vy = 0, vx 0.80 and 0.83 of
# the wheel speeds. The bounds leave room for seed-to-seed scatter; the paper's plain configuration
# (no residual vx, no kinematic inputs) measured vx 2.7 times the wheel speeds' error here and fails.
VY_FACTOR = 0.4
VX_FACTOR = 1.0


def _specs() -> list[TestSpec]:
    specs = []
    for row, env_id, speeds in ROWS:
        for i, vehicle in enumerate(VEHICLES):
            for j, speed in enumerate(speeds):
                specs.append(
                    TestSpec(
                        test_id=f"acc/{row}/{vehicle}_{speed}",
                        row=row,
                        env_id=env_id,
                        vehicle=vehicle,
                        surface="dry",
                        grade=0.0,
                        speed_kph=float(speed),
                        seed=100 * i + j,
                        mirror=(i + j) % 2 == 1,
                    )
                )
    return specs


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    root = tmp_path_factory.mktemp("accuracy")
    build_dataset(_specs(), root / "data", workers=2, progress=False)
    args = TrainArgs(
        data=[str(root / "data")],
        out=str(root / "model"),
        epochs=60,
        patience=10,
        samples_per_epoch=50_000,
        batch=256,
        features=FeatureSpec(kinematic=True, residual=True),
        robust_scaling=True,
        test_share=0.3,
        baselines=(),
        progress=False,
    )
    summary = train(args)
    artifact = EstimatorArtifact.load(root / "model" / "estimator.npz")
    held_out = [read_episode(Path(p)) for p in summary["test_episodes"]]
    return artifact, held_out, summary


def beats_naive(truths, estimates, naive, factor: float) -> bool:
    """The accuracy rule: the pooled RMSE of ``estimates`` over the episodes is at most ``factor`` times that
    of the naive estimate."""
    t, e, n = (np.concatenate(a) for a in (truths, estimates, naive))
    return rmse(t, e) <= factor * rmse(t, n)


def test_fnn_beats_the_naive_estimates_on_held_out_groups(model):
    artifact, held_out, summary = model
    train_groups = {tuple(i.split("/")[1:]) for i in summary["train_ids"]}
    assert held_out and not {tuple(episode_id(e).split("/")[1:]) for e in held_out} & train_groups
    out = [estimate_episode(e, artifact, {}, 10) for e in held_out]
    truth_vx = [s.truth[0] for _, s in out]
    truth_vy = [s.truth[1] for _, s in out]
    fnn_vx, fnn_vy = [est["fnn"][0] for est, _ in out], [est["fnn"][1] for est, _ in out]
    naive_vx, naive_vy = [est["naive"][0] for est, _ in out], [est["naive"][1] for est, _ in out]
    assert beats_naive(truth_vy, fnn_vy, naive_vy, VY_FACTOR)
    assert beats_naive(truth_vx, fnn_vx, naive_vx, VX_FACTOR)
    # The same rule refuses a model that outputs vy = 0, or any constant (here the training mean, the best
    # constant in least squares, and the held-out mean, which no model could know).
    zeros = [np.zeros_like(v) for v in truth_vy]
    assert not beats_naive(truth_vy, zeros, naive_vy, VY_FACTOR)
    for constant in (float(np.mean(np.concatenate(truth_vy))), 0.05, -0.05):
        assert not beats_naive(truth_vy, [np.full_like(v, constant) for v in truth_vy], naive_vy, VY_FACTOR)
    # and a vx "estimate" that is a constant speed fails against the wheel speeds.
    mean_vx = float(np.mean(np.concatenate(truth_vx)))
    assert not beats_naive(truth_vx, [np.full_like(v, mean_vx) for v in truth_vx], naive_vx, VX_FACTOR)
