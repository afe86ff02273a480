"""The filters' table on a recorded campaign (train.campaign_filters)."""

from __future__ import annotations

import shutil
from types import SimpleNamespace

import pytest

from train import campaign_filters
from train.config import TrainArgs
from train.data import split
from train.features import DatasetError


def test_the_campaign_table_scores_every_row_and_the_filter_beats_the_trivial_estimates(lane_change_recording,
                                                                                        tmp_path):  # fmt: skip
    """The recorded double lane change of the pickup filed as an ``unseen`` campaign: every row of the module is
    scored per group and drive layout; the default filter (REAR_AXLE) is below vy = 0 and l_r r (a zero or a
    kinematic predictor fails this), with no earlier test of the car REAR_AXLE_EARLIER is the cold start itself, the
    textbook filter is given the car's stiffness, and the filters' vx is
    below the wheels' mean; two folders of one campaign pool their episodes; the Markdown has a line per group in
    both tables."""
    folder = tmp_path / "unseen"
    folder.mkdir()
    shutil.copy(lane_change_recording, folder / lane_change_recording.name)
    result = campaign_filters.run([folder], show_progress=False)
    rows = result["groups"]["unseen"]
    assert set(campaign_filters.VY_ROWS) <= set(rows)
    vy = {r: rows[r]["vy"]["rmse"] for r in campaign_filters.VY_ROWS}
    assert vy["REAR_AXLE"] < vy["VY0"] and vy["REAR_AXLE"] < vy["LR_R"]
    assert rows["vx_FILTER"]["vx"]["rmse"] < rows["vx_MEAN"]["vx"]["rmse"]
    assert vy["REAR_AXLE_EARLIER"] == vy["REAR_AXLE"]  # one test: nothing earlier, so a cold start
    twice = campaign_filters.run([folder, folder], show_progress=False)["groups"]["unseen"]  # pooled, not replaced
    assert twice["VY0"]["episodes"] == 2 * rows["VY0"]["episodes"]
    text = "\n".join(campaign_filters.markdown(result))
    drive = [g for g in result["groups"] if g.startswith("unseen/")]
    assert len(drive) == 1 and text.count(f"| {drive[0]} |") == 2  # the vy and the vx table


def test_a_table2_recording_is_scored_on_the_tests_the_training_holds_out(lane_change_recording, tmp_path):
    """The held-out selection is the training's own split (``train.data.split``'s test part with ``TrainArgs``'
    defaults, what ``train.pipeline`` fits with), so the heldout rows stand on the same tests as docs/transfer.md's,
    in its groups; a Table 2 folder with no held-out test (one test group) is refused with what to do, not scored
    as empty."""
    test = dict(vehicle="pickup_truck", surface="dry", grade=0.0)  # 3 rows of 6 groups (speeds) of 2 twins
    episodes = [
        SimpleNamespace(
            metadata={**test, "test_id": f"table2/{row}/{g}/{k}", "row": row, "speed_kph": 50 + g},
            path=tmp_path / f"{row}_{g}_{k}.mcap",
        )
        for row in ("r1", "r2", "r3")
        for g in range(6)
        for k in range(2)
    ]
    defaults = TrainArgs(data=[], out="")
    expected = split(episodes, defaults.test_share, defaults.validation_share, defaults.seed).test
    held = campaign_filters.held_out(episodes)
    assert held and [e.path for e in held] == [e.path for e in expected]
    assert len(held) < len(episodes)
    lane_change = SimpleNamespace(metadata={**held[0].metadata, "maneuver": "double_lane_change"},
                                  vehicle={"drivetrain": "rwd"})  # fmt: skip
    groups = campaign_filters._groups(lane_change, campaign_filters.GROUP_KIND["table2"])
    assert groups == ["heldout", "heldout/dry", "heldout/dlc", "heldout/RWD"]  # docs/transfer.md's, and the layout
    folder = tmp_path / "table2"
    folder.mkdir()
    shutil.copy(lane_change_recording, folder / lane_change_recording.name)
    with pytest.raises(DatasetError, match="without held-out tests"):
        campaign_filters.run([folder], show_progress=False)
