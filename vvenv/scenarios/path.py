"""Reference paths: planar curves sampled uniformly in arc length, with heading and curvature.

A path is what a scripted driver follows and what the env measures the lateral error against. It is built
from any polyline (``ReferencePath.from_points``): resampled every ``ds`` metres, optionally smoothed (a
moving average over a window in metres, used to close the gaps between highway-env lanes), with heading
and curvature from the resampled points.
"""

from __future__ import annotations

import ctypes
import functools
import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from vvenv.compiler import compile_shared
from vvenv.errors import InvalidParameterError
from vvenv.simulator.kernel import FLAGS

_NEAREST_SOURCE = Path(__file__).with_name("path.c")


@functools.cache
def _nearest():
    """``vv_nearest`` of ``path.c``, built at first use with the simulator kernel's flags (``vvenv.compiler``)."""
    library = ctypes.CDLL(str(compile_shared("vvenv_path", _NEAREST_SOURCE.read_text(), FLAGS)))
    function = library.vv_nearest
    pointer, integer, double = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
    function.argtypes = [pointer, pointer, integer, integer, integer, double, double]  # x, y, n, lo, hi, px, py
    function.restype = ctypes.c_int
    return function


def _resample(x: np.ndarray, y: np.ndarray, ds: float, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``ds`` metres of arc length along the polyline (x, y)."""
    if closed:
        x, y = np.append(x, x[0]), np.append(y, y[0])
    seg = np.hypot(np.diff(x), np.diff(y))
    keep = np.concatenate(([True], seg > 1e-9))  # drop repeated points
    x, y = x[keep], y[keep]
    s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))))
    n = max(2, int(round(s[-1] / ds)) + 1)
    grid = np.linspace(0.0, s[-1], n)
    xs, ys = np.interp(grid, s, x), np.interp(grid, s, y)
    if closed:
        xs, ys = xs[:-1], ys[:-1]  # the last point equals the first
    return xs, ys


def _smooth(values: np.ndarray, window: int, closed: bool) -> np.ndarray:
    """Moving average over ``window`` samples; open paths keep their end points (the average shrinks)."""
    if window <= 1:
        return values
    half = window // 2
    if closed:
        padded = np.concatenate((values[-half:], values, values[:half]))
        kernel = np.ones(2 * half + 1) / (2 * half + 1)
        return np.convolve(padded, kernel, mode="valid")
    out = np.empty_like(values)
    csum = np.concatenate(([0.0], np.cumsum(values)))
    n = len(values)
    for i in range(n):
        h = min(half, i, n - 1 - i)
        out[i] = (csum[i + h + 1] - csum[i - h]) / (2 * h + 1)
    return out


@dataclass(frozen=True, eq=False)
class ReferencePath:
    """A planar path in the world frame.

    Attributes:
        x, y: points [m], uniformly spaced in arc length.
        s: arc length of each point [m].
        heading: tangent direction [rad], continuous (unwrapped).
        curvature: d(heading)/ds [1/m], positive turning left.
        closed: whether the path is a loop (the last point connects to the first).
    """

    x: np.ndarray
    y: np.ndarray
    s: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    closed: bool = False

    @classmethod
    def from_points(cls, x, y, ds: float = 0.5, closed: bool = False, smooth_window: float = 0.0) -> ReferencePath:
        """Resample a polyline every ``ds`` [m]; ``smooth_window`` [m] > 0 smooths with a moving average."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        if x.shape != y.shape or x.ndim != 1 or len(x) < 2 or not (np.isfinite(x).all() and np.isfinite(y).all()):
            raise InvalidParameterError("a path needs two equal-length 1-D arrays of at least 2 finite points")
        if ds <= 0:
            raise InvalidParameterError(f"path spacing ds must be > 0 m, got {ds}")
        xs, ys = _resample(x, y, ds, closed)
        if smooth_window > 0:
            window = max(1, int(round(smooth_window / ds)))
            xs, ys = _smooth(xs, window, closed), _smooth(ys, window, closed)
            xs, ys = _resample(xs, ys, ds, closed)  # smoothing shortens corners: restore uniform spacing
        if closed:
            dx = np.roll(xs, -1) - np.roll(xs, 1)
            dy = np.roll(ys, -1) - np.roll(ys, 1)
        else:
            dx, dy = np.gradient(xs), np.gradient(ys)
        heading = np.unwrap(np.arctan2(dy, dx))
        step = np.hypot(np.diff(xs), np.diff(ys))
        s = np.concatenate(([0.0], np.cumsum(step)))
        if closed:
            dh = np.diff(
                np.concatenate(
                    (heading, [heading[0] + 2 * math.pi * round((heading[-1] - heading[0]) / (2 * math.pi))])
                )
            )
            curvature = 0.5 * (dh + np.roll(dh, 1)) / (float(s[-1] + step.mean()) / len(xs))
        else:
            curvature = np.gradient(heading, s)
        return cls(xs, ys, s, heading, curvature, closed)

    def mirrored(self) -> ReferencePath:
        """The path reflected in the x axis (y -> -y): a left turn becomes the same right turn."""
        return ReferencePath(self.x, -self.y, self.s, -self.heading, -self.curvature, self.closed)

    @property
    def length(self) -> float:
        """Arc length [m] (a loop's includes the closing segment)."""
        if self.closed:
            return float(self.s[-1] + math.hypot(self.x[0] - self.x[-1], self.y[0] - self.y[-1]))
        return float(self.s[-1])

    @cached_property
    def ds(self) -> float:
        """Spacing of the points [m]."""
        return float(self.s[1] - self.s[0])

    @cached_property
    def _points(self) -> tuple[list[float], list[float], list[float], list[float]]:
        """x, y, s, heading as Python floats: ``project`` does its scalar arithmetic on them (the same IEEE
        operations as on numpy scalars, several times faster)."""
        return self.x.tolist(), self.y.tolist(), self.s.tolist(), self.heading.tolist()

    @cached_property
    def _c_points(self) -> tuple[np.ndarray, np.ndarray, int, int]:
        """x, y as contiguous float64 arrays (kept alive here) and their addresses, for ``vv_nearest``."""
        x, y = np.ascontiguousarray(self.x, np.float64), np.ascontiguousarray(self.y, np.float64)
        return x, y, x.ctypes.data, y.ctypes.data

    def index_at(self, s: float) -> int:
        """Index of the point nearest to arc length ``s`` [m] (wrapped on loops, clipped on open paths)."""
        i = int(round(s / self.ds))
        return i % len(self.x) if self.closed else min(max(i, 0), len(self.x) - 1)

    def point_at(self, s: float) -> tuple[float, float, float, float]:
        """(x, y, heading, curvature) at arc length ``s`` [m], nearest sample."""
        i = self.index_at(s)
        return float(self.x[i]), float(self.y[i]), float(self.heading[i]), float(self.curvature[i])

    def project(self, x: float, y: float, s_hint: float | None = None, window: float = 30.0) -> tuple[float, float]:
        """Arc length of the nearest point and the signed lateral offset (positive left of the path) [m].

        With ``s_hint`` only points within ``window`` metres of it are searched (a driver's progress is
        local; a loop or a roundabout passes near itself).
        """
        n, x, y = len(self.x), float(x), float(y)
        if s_hint is None:
            lo, hi = 0, n
        else:
            centre, half = int(round(s_hint / self.ds)), int(window / self.ds) + 1
            lo, hi = centre - half, centre + half + 1
            if not self.closed:
                lo, hi = max(lo, 0), min(hi, n)
        _x, _y, x_address, y_address = self._c_points
        k = _nearest()(x_address, y_address, n, lo, hi, x, y)  # the first nearest point of the window (path.c)
        if k < 0:  # a hint beyond an open path's end by more than the window: search it all
            k = _nearest()(x_address, y_address, n, 0, n, x, y)
        xs, ys, ss, hs = self._points
        h = hs[k]
        ch, sh = math.cos(h), math.sin(h)
        ex, ey = x - xs[k], y - ys[k]
        along = ex * ch + ey * sh
        lateral = -ex * sh + ey * ch
        s = ss[k] + along
        if s_hint is not None and self.closed:
            # Keep a loop's progress continuous over laps.
            lap = self.length
            s += lap * round((s_hint - s) / lap)
        return float(s), float(lateral)
