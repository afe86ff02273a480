"""Training end to end (one stopping rule for every network) and the evaluation report (scored against the
unfiltered truth, recomputed from the predictions)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from train_common import (
    EXTENDED,
    PNG_SIGNATURE,
    RECORDED,
    RUN,
    SUMMARY_KEYS,
    SURFACE_GROUP,
    UNSEEN,
    _group_key,
)

from recorders import read_episode
from train.config import ROBUST_CLIP, ROBUST_PERCENTILE
from train.evaluate import ESTIMATORS, estimate_episode, load_model
from train.features import (
    WHEELS,
    FeatureSpec,
    episode_signals,
    true_stiffness,
    vx_feature_names,
    vx_features,
    vy_feature_names,
    vy_features,
)
from train.models import VALIDATION_SAMPLES, predict_sequence
from train.pipeline import TrainArgs
from vvenv.estimation import EstimatorArtifact
from vvenv.estimation.features import INPUT_SIGNALS
from vvenv.estimation.filter_estimator import filter_log
from vvenv.estimation.kalman import TEXTBOOK, with_stiffness
from vvenv.estimation.metrics import MIN_PEAK, nrms, rmse, score_episode
from vvenv.estimation.vehicle import EstimatorVehicle
from vvenv.simulator.vehicles import UNSEEN_VEHICLES


# ---------------------------------------------------------------------------------------------- 7. end to end
def _json(path: Path) -> dict:
    return json.loads(path.read_text())


def _spec(art: EstimatorArtifact) -> FeatureSpec:
    return FeatureSpec.from_dict(art.spec)


def test_train_writes_the_model_folder(trained, recorded, bad_folder):
    """train() writes estimator.npz (small, the Eq. (7) maxima of the training features), baselines.pt,
    split.json (train / validation / test by test group) and training.json (the bad recordings excluded and
    reported)."""
    out, args = trained.out, trained.args
    for name in ("estimator.npz", "baselines.pt", "split.json", "training.json"):
        assert (out / name).is_file(), name
    assert (out / "estimator.npz").stat().st_size < 1_000_000
    split, training = _json(out / "split.json"), _json(out / "training.json")
    assert training == json.loads(json.dumps(trained.summary))
    assert split == {
        "train": training["train_episodes"],
        "validation": training["validation_episodes"],
        "test": training["test_episodes"],
    }
    every = split["train"] + split["validation"] + split["test"]
    assert len(set(every)) == len(every) == len(RECORDED) and all(split.values())
    assert {Path(p).relative_to(recorded).with_suffix("").as_posix() for p in every} == {t[0] for t in RECORDED}
    assert {Path(x["file"]).name for x in training["excluded"]} == {"nan_vy.mcap", "no_mass.mcap"}
    assert not any(str(bad_folder) in p for p in every)
    # no validation or held-out test shares a test group (of its campaign) with a training test, nor each other
    episodes = {p: read_episode(p) for p in every}
    sides = {side: {_group_key(episodes[p]) for p in paths} for side, paths in split.items()}
    assert not sides["train"] & sides["validation"] and not sides["train"] & sides["test"]
    assert not sides["validation"] & sides["test"]
    assert training["train_ids"] == [episodes[p].metadata["test_id"] for p in split["train"]]
    assert training["test_ids"] == [episodes[p].metadata["test_id"] for p in split["test"]]
    assert "losses" not in training
    assert set(training["parameters"]) == set(training["budgets"]) == {"fnn", "rnn", "gru", "cnn"}
    train_eps = [episodes[p] for p in split["train"]]
    assert training["samples"] == sum(len(e.data) for e in train_eps)
    assert "observer" not in training  # the EKF observer left the tables: the textbook filter beat it

    art = EstimatorArtifact.load(out / "estimator.npz")
    spec = _spec(art)
    assert spec == args.features == FeatureSpec(kinematic=True, residual=True)  # the shipped configuration
    assert art.spec["clip"] == (ROBUST_CLIP if args.robust_scaling else None)
    n_vy = 10 + 2 * spec.history + 2 * spec.kinematic
    assert len(art.vx.weights) == len(art.vy.weights) == 4 and art.vx.weights[0].shape == (8, 15)
    assert art.vy.weights[0].shape == (8, n_vy) and art.spec["vx_features"] == vx_feature_names(spec)
    assert art.spec["vy_features"] == vy_feature_names(spec) and len(vy_feature_names(spec)) == n_vy
    assert art.vx.parity == 1.0 and art.vy.parity == -1.0  # symmetric: vx even, vy odd
    assert art.info["training_vehicles"] == training["training_vehicles"]
    assert training["training_vehicles"] == sorted({e.metadata["vehicle"] for e in train_eps})
    # Eq. (7): the stored maxima are those of the training split's features (not of the validation tests;
    # vy: on the vx FNN's estimate), the larger of each mirrored pair for both (symmetric networks); with
    # robust scaling the ROBUST_PERCENTILE of |x| stands for the maximum.
    signals = [episode_signals(e, spec) for e in train_eps]
    fx = [vx_features(s, spec) for s in signals]
    np.testing.assert_array_equal(art.vx_maxima, _training_maxima(fx, art.vx.mirror[0], args))
    fy = [vy_features(s, _fnn_vx(art, f), spec) for s, f in zip(signals, fx, strict=True)]
    np.testing.assert_array_equal(art.vy_maxima, _training_maxima(fy, art.vy.mirror[0], args))
    if args.robust_scaling:  # only a few samples beyond the percentile (those are clipped at ROBUST_CLIP of it)
        beyond = np.mean(np.abs(np.concatenate(fx)) > art.vx_maxima, axis=0)
        assert 0 < beyond.max() <= 2 * (1 - ROBUST_PERCENTILE / 100)


def _training_maxima(features: list[np.ndarray], perm: np.ndarray, args: TrainArgs) -> np.ndarray:
    """Eq. (7)'s scale of each feature over ``features``: max |x| (robust: the ROBUST_PERCENTILE of |x|), the
    larger of each mirrored pair for both."""
    a = np.abs(np.concatenate(features))
    m = np.percentile(a, ROBUST_PERCENTILE, axis=0) if args.robust_scaling else a.max(axis=0)
    return np.maximum(m, m[perm])


def _fnn_vx(art: EstimatorArtifact, fx: np.ndarray) -> np.ndarray:
    """The vx FNN's estimate by its definition: the network on the Eq. (7)-scaled features (clipped at
    spec["clip"] when given), plus the wheel velocity mean(R_eff w_i) for a residual network."""
    clip = np.inf if art.spec.get("clip") is None else art.spec["clip"]
    out = art.vx(np.clip(fx / art.vx_maxima, -clip, clip))
    if art.spec.get("residual"):
        columns = [art.spec["vx_features"].index(f"R_w_{w}") for w in WHEELS]
        out = out + fx[:, columns].mean(axis=1)
    return out


def _fnn_vy(art: EstimatorArtifact, fy: np.ndarray) -> np.ndarray:
    clip = np.inf if art.spec.get("clip") is None else art.spec["clip"]
    return art.vy(np.clip(fy / art.vy_maxima, -clip, clip))


def _validation_mse(log: dict, predict, y: np.ndarray, seed: int) -> float:
    """The MSE of ``predict`` on the validation samples fit_network scores (a random subset of VALIDATION_SAMPLES)."""
    idx = np.random.default_rng(seed).permutation(len(y))[:VALIDATION_SAMPLES]
    return float(np.mean((predict[idx] - y[idx]) ** 2))


def test_every_network_has_the_same_budget_and_stopping_rule(trained):
    """Every network (FNN, RNN, GRU, CNN; vx and vy) ran at most args.epochs epochs of min(samples_per_epoch,
    training samples) samples and stopped by the one rule: early stopping after ``patience`` epochs without a
    better validation loss, the best epoch kept. The kept model's validation MSE, recomputed from the saved
    networks on the validation tests, is the least of its val_loss (not the last epoch's)."""
    out, args = trained.out, trained.args
    training = _json(out / "training.json")
    per_epoch = min(args.samples_per_epoch, training["samples"])
    assert per_epoch == args.samples_per_epoch < training["samples"]  # an epoch is a sample, not the data
    stopped_early = 0
    for est, by in training["budgets"].items():
        assert set(by) == {"vx", "vy"}
        for sig, log in by.items():
            epochs, val = log["epochs"], log["val_loss"]
            assert 1 <= epochs <= args.epochs and len(log["train_loss"]) == len(val) == epochs, (est, sig)
            assert 1 <= log["best_epoch"] <= epochs and log["samples_seen"] == epochs * per_epoch
            assert log["wall_s"] > 0 and np.all(np.isfinite(log["train_loss"] + val)) and min(val) >= 0
            assert log["best_val_mse"] == min(val) and log["best_epoch"] == int(np.argmin(val)) + 1
            stale = epochs - log["best_epoch"]  # epochs after the best one
            assert stale <= args.patience and (epochs == args.epochs or stale == args.patience), (est, sig)
            stopped_early += epochs < args.epochs
    assert stopped_early  # the rule is exercised, not only the cap
    # recompute each kept network's validation loss from the model folder
    art = EstimatorArtifact.load(out / "estimator.npz")
    baselines = load_model(out)[2]
    spec = _spec(art)
    val = [episode_signals(read_episode(p), spec) for p in training["validation_episodes"]]
    fx = [vx_features(s, spec) for s in val]
    fy = [vy_features(s, _fnn_vx(art, f), spec) for s, f in zip(val, fx, strict=True)]
    y = {"vx": np.concatenate([s.vx for s in val]), "vy": np.concatenate([s.vy for s in val])}  # the labels
    fnn = {"vx": np.concatenate([_fnn_vx(art, f) for f in fx]), "vy": _fnn_vy(art, np.concatenate(fy))}
    predictions = {"fnn": fnn}
    # the baselines learn what the FNN's network does (the residual too) on the same scaled features
    prior = [_fnn_vx(art, f) - art.vx(art.scale_vx(f)) for f in fx]
    for kind, (mx, my) in baselines.items():
        vx_hat = [predict_sequence(mx, art.scale_vx(f), args.window) + p for f, p in zip(fx, prior, strict=True)]
        vy_hat = [predict_sequence(my, art.scale_vy(f), args.window) for f in fy]
        predictions[kind] = {"vx": np.concatenate(vx_hat), "vy": np.concatenate(vy_hat)}
    assert set(predictions) == set(training["budgets"])
    not_last = 0
    for est, by in predictions.items():
        for sig, prediction in by.items():
            log = training["budgets"][est][sig]
            mse = _validation_mse(log, prediction, y[sig], args.seed + (sig == "vy"))
            assert mse == pytest.approx(log["best_val_mse"], rel=1e-4), (est, sig)
            if log["val_loss"][-1] > log["best_val_mse"] * 1.001:  # the last epoch was worse: it was not kept
                assert mse != pytest.approx(log["val_loss"][-1], rel=1e-4), (est, sig)
                not_last += 1
    assert not_last  # some network's kept epoch is not its last one


def _expected_groups(episode, kind: str) -> list[str]:
    """The report groups of an evaluated test, from its metadata (the rules of the report)."""
    m = episode.metadata
    surface = SURFACE_GROUP[m["surface"]]
    if kind == "unseen":
        return ["unseen"]
    if kind == "extended":
        return [
            "extended",
            f"extended/{surface}",
            "extended/" + ("unseen" if m["vehicle"] in UNSEEN_VEHICLES else "random") + " cars",
        ]
    if not m["test_id"].startswith("table2/"):
        return ["heldout (fleet)"]
    groups = ["heldout", f"heldout/{surface}"]
    groups += ["heldout/dlc"] if "lane_change" in m["maneuver"] else []
    groups += [f"heldout/{m['maneuver']}"] if m["maneuver"] in ("step_steer", "sine_steer") else []
    return groups + (["heldout/grade"] if m["grade"] != 0 else [])


def _evaluated(trained, unseen, extended) -> list[tuple]:
    """(episode, kind) of every test the report scores: the held-out tests, the unseen and extended ones."""
    split = _json(trained.out / "split.json")
    out = [(read_episode(p), "heldout") for p in split["test"]]
    for kind, folder, tests in (("unseen", unseen, UNSEEN), ("extended", extended, EXTENDED)):
        out += [(read_episode(folder / f"{t[0]}.mcap"), kind) for t in tests]
    return out


def test_evaluate_report_contract(trained, unseen, extended):
    """evaluate() writes report.json: scores[est][group] (metrics.summarise) for every estimator and group (the
    textbook filter given the true stiffness below vy = 0 and l_r r on the held-out and unseen tests), the
    groups counted from the tests' metadata, every estimator scoring every test (not_scored empty); the group
    statistics are those of the per-episode rows (NRMS mean / std, pooled RMSE and NRMS over the samples, the
    dynamic episodes), all against the unfiltered truth (NAIVE's vy RMSE is the rms of the recorded vy);
    report.md; one PNG per manoeuvre and campaign."""
    out, report = trained.out, trained.report
    assert json.loads((out / "report.json").read_text()) == json.loads(json.dumps(report))
    training = _json(out / "training.json")
    evaluated = _evaluated(trained, unseen, extended)
    expected = {e.metadata["test_id"]: _expected_groups(e, kind) for e, kind in evaluated}
    counts: dict[str, int] = {}
    for groups in expected.values():
        for g in groups:
            counts[g] = counts.get(g, 0) + 1
    assert counts["heldout"] >= 3 and counts["heldout (fleet)"] == 1 and counts["unseen"] == 2
    assert counts["extended"] == 2 and counts["extended/unseen cars"] == counts["extended/random cars"] == 1
    assert sorted(report["groups"]) == sorted(counts) and report["groups"][0] == "heldout"
    first = [g.split("/")[0] == "heldout" for g in report["groups"]]  # the Table 2 groups come first
    assert first == sorted(first, reverse=True)
    assert ESTIMATORS == (
        "fnn", "fnn_id", "fnn_given", "phys", "phys_given", "naive", "naive_undriven", "lr_r", "kf", "kf_given",
        "textbook_given", "rnn", "gru", "cnn",
    )  # fmt: skip
    assert set(report["scores"]) == RUN
    vy = {
        e: {g: report["scores"][e][g]["vy"]["rmse"] for g in ("heldout", "unseen")}
        for e in ("textbook_given", "naive", "lr_r")
    }
    for g in ("heldout", "unseen"):  # the reference filter given the true stiffness: below a zero and a kinematic vy
        assert vy["textbook_given"][g] < min(vy["naive"][g], vy["lr_r"][g]), g
    assert "observer" not in report
    for est in RUN:
        for g, n in counts.items():
            summary = report["scores"][est][g]
            assert summary["episodes"] == n and set(summary) == SUMMARY_KEYS, (est, g)
    assert report["not_scored"] == {}

    # group statistics are those of the per-episode rows, and of the episodes' own (unfiltered) truth
    rows = {r["test_id"]: r for r in report["episodes"]}
    assert len(rows) == len(report["episodes"]) == len(evaluated)
    episodes = {e.metadata["test_id"]: e for e, _ in evaluated}
    for t, row in rows.items():
        assert row["groups"] == expected[t] and row["file"] == str(episodes[t].path)
        assert set(row) - {"file", "test_id", "groups", "maneuver", "vehicle"} == RUN
    undefined_seen = dynamic_seen = 0
    for est, by in report["scores"].items():
        for g, summary in by.items():
            members = [t for t, r in rows.items() if g in r["groups"] and est in r]
            assert len(members) == summary["episodes"]
            moving = sum(int(np.count_nonzero(episodes[t]["vx"] > 5.0)) for t in members)
            assert summary["beta_samples"] == moving and summary["beta_rms_deg"] >= 0
            for sig in ("vx", "vy"):
                d = summary[sig]
                # NRMS is undefined (nan) where the truth's peak is below MIN_PEAK (vy of a gentle DLC) and
                # left out of the mean; those episodes still count in the pooled RMSE
                for t in members:
                    undefined = np.abs(episodes[t][sig]).max() < MIN_PEAK
                    assert (rows[t][est][sig]["nrms"] is None) == undefined, (t, est, sig)  # null in strict JSON
                values = [rows[t][est][sig]["nrms"] for t in members if rows[t][est][sig]["nrms"] is not None]
                assert d["nrms"]["n"] == len(values)
                undefined_seen += len(values) < len(members)
                if values:
                    assert d["nrms"]["mean"] == pytest.approx(np.mean(values), rel=1e-12)
                    assert d["nrms"]["std"] == pytest.approx(np.std(values), rel=1e-9, abs=1e-12)
                else:
                    assert d["nrms"] == {"mean": None, "std": None, "n": 0}
                n = np.array([len(episodes[t].data) for t in members])
                pooled = math.sqrt(
                    sum(rows[t][est][sig]["rmse"] ** 2 * k for t, k in zip(members, n, strict=True)) / n.sum()
                )
                peak = max(float(np.abs(episodes[t][sig]).max()) for t in members)
                assert d["rmse"] == pytest.approx(pooled, rel=1e-9)
                if peak >= MIN_PEAK:
                    assert d["pooled_nrms"] == pytest.approx(100.0 * pooled / peak, rel=1e-9)
                else:  # a group of gentle DLCs only: no peak to normalise by
                    assert d["pooled_nrms"] is None
                dynamic = [rows[t][est][sig]["nrms"] for t in members if np.abs(episodes[t]["vy"]).max() >= 0.3]
                assert d["nrms_dynamic"]["n"] == len(dynamic)
                if dynamic:
                    assert d["nrms_dynamic"]["mean"] == pytest.approx(np.mean(dynamic), rel=1e-12)
                    dynamic_seen += 1
    assert undefined_seen and dynamic_seen  # both rules are exercised
    # NAIVE is what it says, against the unfiltered truth: vy = 0 scores the rms of the recorded vy, vx the
    # error of the mean R_eff omega_i; the filtered labels would score otherwise
    art = EstimatorArtifact.load(out / "estimator.npz")
    differs = 0
    for t, e in episodes.items():
        rms_vy = float(np.sqrt(np.mean(e["vy"] ** 2)))
        assert rows[t]["naive"]["vy"]["rmse"] == pytest.approx(rms_vy, rel=1e-12)
        wheels = e.select([f"omega_{w}" for w in WHEELS]).mean(axis=1) * e.vehicle["tire_radius"]
        assert rows[t]["naive"]["vx"]["rmse"] == pytest.approx(rmse(e["vx"], wheels), rel=1e-12)
        labels = episode_signals(e, _spec(art)).vy
        differs += abs(float(np.sqrt(np.mean(labels**2))) - rms_vy) > 1e-9 * rms_vy
    assert differs
    # what the report carries over from training
    assert report["split"] == training["split"] and "unfiltered" in report["truth"]
    for est, by in training["budgets"].items():
        for sig, log in by.items():
            assert report["budgets"][est][sig] == {
                k: log[k] for k in ("epochs", "best_epoch", "samples_seen", "wall_s")
            }
    assert report["training"]["validation_episodes"] == len(training["validation_episodes"])
    assert report["training"]["test_episodes"] == len(training["test_episodes"])
    md = (out / "report.md").read_text()
    assert md.startswith("# Velocity estimators") and all(f"| {g} |" in md for g in report["groups"])
    assert all(e.upper() in md for e in RUN) and "could not score" not in md  # every test scored by every one
    pngs = sorted(out.glob("*.png"))
    keys = {e.metadata["maneuver"] + ("" if kind == "heldout" else f" ({kind})") for e, kind in evaluated}
    assert len(pngs) == len(keys)  # one per manoeuvre of the held-out tests, and per manoeuvre of each campaign
    for p in pngs:
        assert p.read_bytes()[:8] == PNG_SIGNATURE, p


def test_report_recomputed_from_predictions(trained, recorded, unseen, extended):
    """The per-episode NRMS / RMSE in report.json are those of the model's own predictions (estimate_episode)
    against the unfiltered truth; the FNN's features are scaled by the stored training maxima (Eq. 7, also for
    unseen cars), TEXTBOOK_GIVEN is the reference filter given the car's true dry effective axle stiffness; a
    one-test group's summary is summarise() of that test's score."""
    from vvenv.estimation.metrics import summarise

    out, report = trained.out, trained.report
    art = EstimatorArtifact.load(out / "estimator.npz")
    training = _json(out / "training.json")
    baselines = load_model(out)[2]
    rows = {r["test_id"]: r for r in report["episodes"]}
    spec = _spec(art)
    split = _json(out / "split.json")
    paths = [split["test"][0], split["test"][-1]] + [str(unseen / f"{t[0]}.mcap") for t in UNSEEN]
    paths.append(str(extended / f"{EXTENDED[0][0]}.mcap"))
    for path in paths:
        episode = read_episode(path)
        estimates, s = estimate_episode(episode, art, baselines, training["args"]["window"])
        assert set(estimates) == RUN
        vx, vy = episode["vx"], episode["vy"]  # the recorded truth, unfiltered
        np.testing.assert_array_equal(s.truth[0], vx)
        np.testing.assert_array_equal(s.truth[1], vy)
        row = rows[episode.metadata["test_id"]]
        for est, (vx_hat, vy_hat) in estimates.items():
            assert vx_hat.shape == vy_hat.shape == vx.shape
            for sig, truth, hat in (("vx", vx, vx_hat), ("vy", vy, vy_hat)):
                expected = nrms(truth, hat)  # undefined (nan) is null in the strict JSON report
                got = math.nan if row[est][sig]["nrms"] is None else row[est][sig]["nrms"]
                assert got == pytest.approx(expected, rel=1e-9, nan_ok=True), (est, sig)
                assert row[est][sig]["rmse"] == pytest.approx(rmse(truth, hat), rel=1e-9), (est, sig)
        # Eq. (7): divided by the training maxima (clipped as trained), vy on the vx FNN's estimate
        vx_fnn = _fnn_vx(art, vx_features(s, spec))
        np.testing.assert_array_equal(estimates["fnn"][0], vx_fnn)
        np.testing.assert_array_equal(estimates["fnn"][1], _fnn_vy(art, vy_features(s, vx_fnn, spec)))
        np.testing.assert_array_equal(estimates["naive"][1], 0.0)
        # the undriven axle: the rear pair of a front-drive car, the front pair of a rear-drive one, else all four
        pairs = {"fwd": ["omega_rl", "omega_rr"], "rwd": ["omega_fl", "omega_fr"]}
        drive = episode.vehicle["drivetrain"]
        cols = pairs.get(drive, ["omega_fl", "omega_fr", "omega_rl", "omega_rr"])
        undriven = episode.select(cols).mean(axis=1) * episode.vehicle["tire_radius"]
        np.testing.assert_allclose(estimates["naive_undriven"][0], undriven, rtol=1e-15)
        np.testing.assert_array_equal(estimates["naive_undriven"][1], 0.0)
        given = with_stiffness(EstimatorVehicle.load(episode.vehicle), *true_stiffness(episode.vehicle))
        want = filter_log(given, {c: episode.select([c])[:, 0] for c in INPUT_SIGNALS}, TEXTBOOK)
        np.testing.assert_array_equal(np.stack(estimates["textbook_given"]), np.stack([want["vx"], want["vy"]]))
        if path.endswith(f"{EXTENDED[0][0]}.mcap"):  # the only test of "extended/unseen cars"
            for est, (vx_hat, vy_hat) in estimates.items():
                one = summarise([score_episode(vx, vy, vx_hat, vy_hat)])
                assert json.loads(json.dumps(one)) == report["scores"][est]["extended/unseen cars"], est
