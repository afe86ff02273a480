"""Fixtures the tests of train/ share (session-scoped: recorded and trained once for the files that use them)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from train_common import EXTENDED, RECORDED, UNSEEN, _record, _rewrite

from recorders import read_episode
from train.pipeline import TrainArgs, evaluate, train


@pytest.fixture(scope="session")
def recorded(tmp_path_factory):
    """Twelve short recordings: a Table 2 campaign (step, sine, DLC; two cars, dry / wet, a grade, twin DLCs)
    and a small fleet campaign."""
    return _record(RECORDED, tmp_path_factory.mktemp("recorded"), 0)


@pytest.fixture(scope="session")
def unseen(tmp_path_factory):
    """Two tests of vehicles not in the training fleet."""
    return _record(UNSEEN, tmp_path_factory.mktemp("unseen"), 20)


@pytest.fixture(scope="session")
def extended(tmp_path_factory):
    """Two tests of the extended campaign."""
    return _record(EXTENDED, tmp_path_factory.mktemp("extended"), 30)


@pytest.fixture(scope="session")
def bad_folder(recorded, tmp_path_factory):
    """Two readable recordings that must not be trained on: a NaN in vy, and a vehicle record without mass."""
    out = tmp_path_factory.mktemp("bad")
    good = read_episode(recorded / "table2" / "ss1.mcap")
    data = good.data.copy()
    data[100, good.columns.index("vy")] = np.nan
    _rewrite(good, out / "nan_vy.mcap", data=data)
    _rewrite(good, out / "no_mass.mcap", vehicle={k: v for k, v in good.vehicle.items() if k != "mass"})
    return out


@pytest.fixture(scope="session")
def trained(recorded, unseen, extended, bad_folder, tmp_path_factory):
    """A quick training run (the bad recordings in the data too: few epochs of few samples, early stopping
    after 2 stale epochs) and its evaluation on the held-out, unseen and extended tests, with plots."""
    out = tmp_path_factory.mktemp("model")
    args = TrainArgs(
        data=[str(recorded), str(bad_folder)],
        out=str(out),
        epochs=5,
        patience=2,
        samples_per_epoch=2000,
        lr=1e-2,  # a lively rate: validation losses that go up again, so that early stopping happens
        baselines=("rnn", "gru", "cnn"),
        layers=3,
        width=8,
        test_share=0.3,
        progress=False,
    )
    summary = train(args)
    report = evaluate(
        out, [str(recorded)], unseen_data=[str(unseen)], extended_data=[str(extended)], plots=True, progress=False
    )
    return SimpleNamespace(out=out, args=args, summary=summary, report=report)
