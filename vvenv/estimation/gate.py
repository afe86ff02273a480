"""The plausibility gate: one absurd sample cannot poison the estimate (numpy; the same logic in C is
``c/vvenv_checks.c``, ``vvenv.estimation.checks``: in the C export and the rear-axle filter's compiled step).

Every input of every sample is checked, in front of everything else of the online step, against

- a **range**: what a road car's sensor can read at all (``PlausibilityLimits``, each with its reason), and
- a **rate**: how far the quantity can physically move from the last plausible sample of that channel,
  ``|u - u_last| <= rate_limit * dt * (n + 1)``, n the samples masked since; the bound grows while a channel
  is masked, so that a real level change (a log that resumes after a gap) is re-acquired after
  ``jump / (rate_limit dt)`` samples instead of being refused for good.

An implausible sample is *masked*: replaced by the channel's last plausible value (held), never integrated,
never the Butterworth filter's anchor. A channel without a plausible value yet (the first sample of an episode)
takes the mean of this sample's plausible wheel speeds (a wheel) or 0 (the other channels). Masked samples are
counted per channel (``PlausibilityGate.masked``, ``OnlineEstimator.status["gate"]``; ``vvenv_step`` returns 2).

The gate is for readings no car can produce (a CAN "invalid" marker 0xFFFFFFFF, 1e30 from a broken
conversion, a steering-angle glitch of several radians between two samples). It deliberately passes what the
sensors of a healthy car do produce, tooth spikes of the wheel-speed sensors included (paper Fig. 8, up to
~1,100 m/s^2 of circumferential jump at 130 km/h in our recordings): those are the fault monitor's
(``OnlineEstimator(monitor=True)``), which judges a wheel against the others. On every recorded episode of the
training and test campaigns (5 campaigns, dry to ice, 0-130 km/h) the gate masks nothing, so that the estimates
there are bit for bit those without it (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from vvenv.errors import InvalidParameterError
from vvenv.estimation.features import INPUT_SIGNALS

N_INPUTS = len(INPUT_SIGNALS)
WHEEL_INPUTS = slice(4, 8)  # the wheel speeds among INPUT_SIGNALS


@dataclass(frozen=True)
class PlausibilityLimits:
    """What a road car's sensors can read, per channel, with the reasons (SI units).

    Attributes:
        accel [m/s^2]: |a_x|, |a_y| at most 50 (5 g). Tires give at most ~1.5 g on the road, a kerb strike a few g
            at the body; automotive IMUs (ESC clusters, e.g. Bosch SMI8 family) measure +-5 g or less, so a larger
            reading is not a measurement.
        jerk [m/s^3]: |a(k) - a(k-1)| / dt at most 3000 (30 m/s^2 per 10 ms). The body's acceleration is the tire
            forces through the suspension; the largest one-sample step in the real Ferrari 250 LM track log
            (kerbs at racing speed, ``tests/fixtures/real``) is 12.7 m/s^2 and 4.9 in our recordings.
        yaw_rate [rad/s]: |r| at most 300 deg/s, the range of automotive yaw-rate sensors (Bosch SMI8: +-300 deg/s);
            a spinning car on ice reaches ~2 rad/s (1.7 in our recordings).
        yaw_accel [rad/s^2]: |dr/dt| at most 100. The tires' yaw moment, ~1.5 g m over a lever of ~1.4 m against a
            yaw inertia of ~m l_f l_r, gives ~10 rad/s^2; 0.054 rad/s per 10 ms is the recordings' largest step,
            0.045 the real log's.
        steering [rad]: |steering-wheel angle| at most 1080 deg (3 turns): beyond the lock of any car or pickup
            (passenger cars 1.3-1.8 turns, trucks up to ~2.5) and the range of steering-angle sensors (+-780 deg
            for Bosch's LWS).
        steering_rate [rad/s]: at most 2000 deg/s: a driver's fastest emergency steering is ~1000 deg/s and ISO
            steering robots reach 1500-2000 deg/s; the real log's single-sample glitches (1.8 to 7 rad in 10 ms)
            are 10,000 to 40,000 deg/s.
        wheel_speed [m/s]: |R_eff w| at most 150 (540 km/h), above the top speed of any road car (the issue's
            figure).
        wheel_accel [m/s^2]: |R_eff dw/dt| at most 3000. The fastest a wheel can physically decelerate is full
            brake torque (~4 kN m) with the tire force released, on a wheel inertia of ~1 kg m^2: ~1,300 m/s^2 at
            R = 0.33 m; the sensors' tooth spikes (up to ~1,100 m/s^2 in our recordings) stay below and are left
            to the fault monitor.
    """

    accel: float = 50.0
    jerk: float = 3000.0
    yaw_rate: float = math.radians(300.0)
    yaw_accel: float = 100.0
    steering: float = math.radians(1080.0)
    steering_rate: float = math.radians(2000.0)
    wheel_speed: float = 150.0
    wheel_accel: float = 3000.0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not v > 0 or not math.isfinite(v):
                raise InvalidParameterError(f"PlausibilityLimits.{f.name} must be a positive finite number, got {v!r}")

    def per_channel(self, tire_radius: float, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
        """(range, step): per input of ``INPUT_SIGNALS``, the largest |value| and the largest change per sample
        (rad/s for the wheel speeds: the circumferential limits over ``tire_radius`` [m]) at ``rate_hz`` [Hz]."""
        if not (tire_radius > 0 and rate_hz > 0):
            raise InvalidParameterError(f"tire_radius and rate_hz must be positive, got {tire_radius}, {rate_hz}")
        dt = 1.0 / rate_hz
        wheel, wheel_step = self.wheel_speed / tire_radius, self.wheel_accel / tire_radius * dt
        limit = np.array((self.accel, self.accel, self.yaw_rate, self.steering, *(wheel,) * 4))
        step = np.array(
            (self.jerk * dt, self.jerk * dt, self.yaw_accel * dt, self.steering_rate * dt, *(wheel_step,) * 4)
        )
        return limit, step


class PlausibilityGate:
    """Masks the implausible inputs of each sample (see the module docstring).

    Args:
        tire_radius: R_eff [m] (the wheel-speed limits are circumferential speeds and accelerations).
        rate_hz: the sample rate [Hz].
        limits: the ``PlausibilityLimits`` (defaults: a road car's).

    ``masked``: masked samples per channel since ``reset`` (int array in ``INPUT_SIGNALS`` order);
    ``last_masked``: the channels masked in the last sample (tuple of names).
    """

    def __init__(self, tire_radius: float, rate_hz: float, limits: PlausibilityLimits | None = None):
        self.limits = limits or PlausibilityLimits()
        self.range, self.step = self.limits.per_channel(float(tire_radius), float(rate_hz))
        self.reset()

    def reset(self) -> None:
        """A new episode: no channel has a plausible value yet."""
        self.last = np.zeros(N_INPUTS)
        self.known = np.zeros(N_INPUTS, dtype=bool)
        self.since = np.zeros(N_INPUTS)  # samples masked since the last plausible one
        self.masked = np.zeros(N_INPUTS, dtype=np.int64)
        self.last_masked: tuple[str, ...] = ()
        self._clean = False  # every channel known and none masked since (the common case: checked in fewer steps)

    def __call__(self, u: np.ndarray) -> np.ndarray:
        """The sample ``u`` (finite, in ``INPUT_SIGNALS`` order) with its implausible inputs replaced (a new
        array when any is; ``u`` itself otherwise)."""
        ok = np.abs(u) <= self.range
        if self._clean:  # every channel known, none masked since: the rate bound is the step itself
            ok &= np.abs(u - self.last) <= self.step
        else:
            ok &= ~self.known | (np.abs(u - self.last) <= self.step * (self.since + 1.0))
        if ok.all():
            self.last = u.copy()
            if not self._clean:
                self.known[:], self.since[:], self.last_masked, self._clean = True, 0.0, (), True
            return u
        self._clean = False
        out = np.where(ok, u, self.last)
        fresh = ~ok & ~self.known  # no plausible value yet: the other wheels' mean, or 0
        if fresh.any():
            good = [float(x) for x, g in zip(u[WHEEL_INPUTS], ok[WHEEL_INPUTS], strict=True) if g]
            mean = sum(good) / len(good) if good else 0.0  # summed in order, as the C does
            fill = np.zeros(N_INPUTS)
            fill[WHEEL_INPUTS] = mean
            out = np.where(fresh, fill, out)
        self.last = np.where(ok, u, self.last)
        self.known |= ok
        self.since = np.where(ok, 0.0, self.since + 1.0)
        self.masked += ~ok
        self.last_masked = tuple(n for n, good in zip(INPUT_SIGNALS, ok, strict=True) if not good)
        return out

    def run(self, block: np.ndarray) -> np.ndarray:
        """The gate over (n, 8) finite samples in ``INPUT_SIGNALS`` order, continuing from its state: equal to
        calling it on each sample in turn. While every channel is known and none is masked the gate passes
        samples unchanged, so after the first sample the run up to the first one that fails a check is checked
        at once, and only from there is the gate called sample by sample. Returns ``block`` or a gated copy."""
        x = np.asarray(block, dtype=np.float64)
        if len(x) == 0:
            return x
        row = x[0]
        first = self(row)
        out = x if first is row else x.copy()
        out[0] = first
        start = 1
        if self.known.all() and not self.since.any():
            bad = np.abs(x[1:]) > self.range
            bad |= np.abs(np.diff(x, axis=0)) > self.step
            rows = np.flatnonzero(bad.any(axis=1))
            if len(rows) == 0:
                self.last, self.last_masked = x[-1].copy(), ()
                return out
            start = int(rows[0]) + 1
            self.last = x[start - 1].copy()
        if out is x:
            out = x.copy()
        for k in range(start, len(x)):
            out[k] = self(x[k])
        return out

    @property
    def status(self) -> dict:
        """{"masked": {channel: samples masked since reset} (channels with none left out), "now": the channels
        masked in the last sample}."""
        return {
            "masked": {n: int(c) for n, c in zip(INPUT_SIGNALS, self.masked, strict=True) if c},
            "now": list(self.last_masked),
        }


def gate_log(inputs: np.ndarray, tire_radius: float, rate_hz: float, limits: PlausibilityLimits | None = None):
    """``PlausibilityGate.run`` over a whole log from a fresh gate: (gated inputs, masked samples per channel)."""
    gate = PlausibilityGate(tire_radius, rate_hz, limits)
    return gate.run(inputs), gate.masked
