"""The filters' table on a recorded campaign (train.campaign_filters)."""

from __future__ import annotations

import shutil

from train import campaign_filters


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
