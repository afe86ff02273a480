"""Scores of an estimate against the truth (DESIGN.md section 7), shared by the offline evaluation and the
online loop."""

from __future__ import annotations

import math

import numpy as np

MIN_PEAK = 0.05  # [m/s]: below this peak |y| (a car at standstill, vy of a straight run) NRMS is undefined


def rmse(y_true: np.ndarray, y_hat: np.ndarray) -> float:
    """Root mean square error [unit of y]."""
    return float(np.sqrt(np.mean((np.asarray(y_hat) - np.asarray(y_true)) ** 2)))


def nrms(y_true: np.ndarray, y_hat: np.ndarray) -> float:
    """NRMS of an episode [%]: 100 RMSE / max|y_true|; nan when max|y_true| is below ``MIN_PEAK`` (the ratio
    would measure noise against nothing; such episodes still have their RMSE)."""
    peak = float(np.max(np.abs(y_true)))
    return 100.0 * rmse(y_true, y_hat) / peak if peak >= MIN_PEAK else math.nan


# The truth every score is taken against, offline and online alike: the simulator's CG velocity in the body
# frame at the sample instant, unfiltered (the recorded ``vx``, ``vy`` columns; ``info["vx"]``, ``info["vy"]``
# online). Labels may be filtered for training; scores never use filtered truth.
SIDESLIP_MIN_SPEED = 5.0  # [m/s]: the sideslip angle error is scored where vx > this (atan2 is noise below)
DYNAMIC_PEAK = 0.3  # [m/s]: episodes with peak |vy| >= this are "dynamic" (a lateral estimate is needed)
LIMIT_SIDESLIP_DEG = 3.0  # [deg]: samples with a true |sideslip| above this are "at the limit" (a slide)


def score_episode(vx, vy, vx_hat, vy_hat) -> dict:
    """Everything the group summaries need from one episode, against the truth ``vx``, ``vy`` [m/s]: per
    signal its NRMS [%], RMSE [m/s], sum of squared errors, sample count and peak |y|; the squared sideslip
    angle errors [deg^2] where vx > SIDESLIP_MIN_SPEED, and at the limit (true |sideslip| > LIMIT_SIDESLIP_DEG,
    with the count of samples whose estimated sideslip has the right sign); whether peak |vy| >= DYNAMIC_PEAK."""
    out = {}
    for sig, truth, hat in (("vx", vx, vx_hat), ("vy", vy, vy_hat)):
        truth, hat = np.asarray(truth, dtype=float), np.asarray(hat, dtype=float)
        err = hat - truth
        out[sig] = {
            "nrms": nrms(truth, hat),
            "rmse": rmse(truth, hat),
            "sse": float(np.sum(err * err)),
            "n": len(truth),
            "peak": float(np.max(np.abs(truth))),
        }
    moving = np.asarray(vx) > SIDESLIP_MIN_SPEED
    beta = np.degrees(np.arctan2(np.asarray(vy)[moving], np.asarray(vx)[moving]))
    beta_hat = np.degrees(np.arctan2(np.asarray(vy_hat)[moving], np.asarray(vx_hat)[moving]))
    out["beta"] = {"sse": float(np.sum((beta_hat - beta) ** 2)), "n": int(np.count_nonzero(moving))}
    sliding = np.abs(beta) > LIMIT_SIDESLIP_DEG
    out["limit"] = {
        "sse": float(np.sum((beta_hat[sliding] - beta[sliding]) ** 2)),
        "n": int(np.count_nonzero(sliding)),
        "sign_ok": int(np.count_nonzero(np.sign(beta_hat[sliding]) == np.sign(beta[sliding]))),
    }
    out["dynamic"] = out["vy"]["peak"] >= DYNAMIC_PEAK
    return out


def _mean_std(values) -> dict:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(np.mean(finite)), "std": float(np.std(finite)), "n": len(finite)}


def summarise(scores: list[dict]) -> dict:
    """A group of episodes (``score_episode`` results): per signal the paper's per-episode NRMS (mean, std and
    count of the episodes where it is defined), the pooled NRMS (RMSE over all samples / the group's peak |y|)
    [%], the pooled RMSE [m/s] and the per-episode NRMS over the dynamic episodes; the sideslip angle error RMS
    [deg]; at the limit (true |sideslip| > LIMIT_SIDESLIP_DEG) its error RMS [deg], the share of samples with the
    right sign and their count; the episode count."""
    out: dict = {"episodes": len(scores)}
    for sig in ("vx", "vy"):
        parts = [s[sig] for s in scores]
        n = sum(p["n"] for p in parts)
        pooled = math.sqrt(sum(p["sse"] for p in parts) / n) if n else math.nan
        peak = max((p["peak"] for p in parts), default=0.0)
        out[sig] = {
            "nrms": _mean_std([p["nrms"] for p in parts]),
            "pooled_nrms": 100.0 * pooled / peak if peak >= MIN_PEAK else None,
            "rmse": pooled if n else None,
            "nrms_dynamic": _mean_std([s[sig]["nrms"] for s in scores if s["dynamic"]]),
        }
    n_beta = sum(s["beta"]["n"] for s in scores)
    out["beta_rms_deg"] = math.sqrt(sum(s["beta"]["sse"] for s in scores) / n_beta) if n_beta else None
    out["beta_samples"] = n_beta
    n_limit = sum(s.get("limit", {}).get("n", 0) for s in scores)
    out["limit"] = {
        "samples": n_limit,
        "beta_rms_deg": math.sqrt(sum(s["limit"]["sse"] for s in scores if "limit" in s) / n_limit)
        if n_limit
        else None,
        "sign_share": sum(s["limit"]["sign_ok"] for s in scores if "limit" in s) / n_limit if n_limit else None,
    }
    return out


def coverage(error, sigma, k: float = 1.0) -> float:
    """Share [-] of samples whose |error| is below ``k`` standard deviations ``sigma`` (same units): 0.683 for
    k = 1 and 0.954 for k = 2 when the errors are Gaussian with that sigma."""
    error, sigma = np.asarray(error, dtype=float), np.asarray(sigma, dtype=float)
    return float(np.mean(np.abs(error) < k * sigma)) if error.size else math.nan
