"""Online estimate of the delay from a command to its effect, from what was commanded and what was measured.

The stack used to assume fixed latencies (a frame period + 10 ms + the motor lag, right for lockstep only); on a
real arm, or in realtime on a busy computer, the delay is what the transport, the scheduler and the motors make
it. `DelayEstimator` identifies it online: it keeps the commands sent (a vector held from its send time until the
next one: the piecewise-constant signal the arm is asked to follow) and the measured responses (e.g. the joint
velocities of /joint_states, stamped when measured), and every `update_interval` finds the delay d that best
explains the last `window` of measurements as the commands shifted by d:

    d* = argmin_d  sum_i || y(t_i) - u(t_i - d) ||^2,   d on a grid [min_delay, max_delay] of step `resolution`

For a first-order motor lag the best pure delay is about the transport delay plus the lag's time constant: the
time by which the response is behind the command, which is what a predictor or a braking rule needs. A fit is
taken only when the window holds information: the response varied enough (`min_excitation`, its standard
deviation) and the shifted commands explain it (the residual at most `max_fit_ratio` of the response's own
variation); otherwise the previous estimate stands. `value` is the median of the recent fits (the prior until
the first), `upper` a high quantile of them (for rules that must be conservative, like braking).

No ROS; times in seconds on the caller's clock (sim time in lockstep), vectors of any fixed size.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class DelayEstimator:
    def __init__(self, prior: float, min_delay: float = 0.0, max_delay: float = 0.25, resolution: float = 0.002,
                 window: float = 1.5, update_interval: float = 0.25, min_excitation: float = 0.02,
                 max_fit_ratio: float = 0.5, history: int = 20, upper_quantile: float = 90.0):
        if not (0.0 <= min_delay <= prior <= max_delay) or not resolution > 0 or not window > 0:
            raise ValueError(f"need 0 <= min_delay <= prior <= max_delay, resolution > 0, window > 0 "
                             f"(got {min_delay}, {prior}, {max_delay}, {resolution}, {window})")
        self.prior = float(prior)
        self.candidates = np.arange(min_delay, max_delay + 0.5 * resolution, resolution)
        self.window = float(window)
        self.update_interval = float(update_interval)
        self.min_excitation = float(min_excitation)
        self.max_fit_ratio = float(max_fit_ratio)
        self.upper_quantile = float(upper_quantile)
        self._commands: deque = deque()  # (t, vector)
        self._measured: deque = deque()
        self._fits: deque = deque(maxlen=int(history))
        self._next_update = -np.inf
        self.fits = 0  # fits taken
        self.skipped = 0  # windows without enough information

    # ---------------------------------------------------------------------------------------------- input
    def command(self, t: float, value) -> None:
        """The command `value` was sent at time t (held until the next one)."""
        v = np.asarray(value, dtype=float).reshape(-1)
        if not np.all(np.isfinite(v)) or not np.isfinite(t):
            return
        if self._commands and t < self._commands[-1][0]:  # time went back (a replay restarted): start over
            self._commands.clear()
            self._measured.clear()
        self._commands.append((float(t), v))
        self._trim(t)

    def measure(self, t: float, value) -> None:
        """The response `value` was measured at time t; fits now and then (see the module docstring)."""
        y = np.asarray(value, dtype=float).reshape(-1)
        if not np.all(np.isfinite(y)) or not np.isfinite(t):
            return
        if self._measured and t < self._measured[-1][0]:
            self._measured.clear()
        self._measured.append((float(t), y))
        self._trim(t)
        if t >= self._next_update:
            self._next_update = t + self.update_interval
            self._fit()

    def _trim(self, t: float) -> None:
        horizon = t - self.window - self.candidates[-1] - 1.0
        while len(self._commands) > 1 and self._commands[1][0] < horizon:
            self._commands.popleft()
        while self._measured and self._measured[0][0] < t - self.window:
            self._measured.popleft()

    # ---------------------------------------------------------------------------------------------- fit
    def _fit(self) -> None:
        if len(self._measured) < 8 or len(self._commands) < 3:
            self.skipped += 1
            return
        tc = np.array([c[0] for c in self._commands])
        uc = np.array([c[1] for c in self._commands])
        tm = np.array([m[0] for m in self._measured])
        ym = np.array([m[1] for m in self._measured])
        if uc.shape[1] != ym.shape[1]:
            raise ValueError(f"commands have {uc.shape[1]} components, measurements {ym.shape[1]}")
        shifted = tm[None, :] - self.candidates[:, None]  # (candidates, samples): when each sample's cause was sent
        idx = np.searchsorted(tc, shifted, side="right") - 1
        known = idx >= 0  # a sample whose cause precedes the first command kept is no evidence
        cols = np.all(known, axis=0)
        if np.count_nonzero(cols) < 8:
            self.skipped += 1
            return
        u = uc[np.clip(idx[:, cols], 0, None)]  # (candidates, samples, dims)
        y = ym[cols][None, :, :]
        residual = np.sum((y - u) ** 2, axis=(1, 2))
        best = int(np.argmin(residual))
        # Evidence: the response itself varied (a still arm says nothing about delays), and the shifted commands
        # explain most of that variation (a plant that does not follow, e.g. a joint held at its stop, is no fit).
        variation = float(np.sum((y[0] - y[0].mean(axis=0)) ** 2))
        excitation = float(np.sqrt(np.mean(np.var(y[0], axis=0))))
        if excitation < self.min_excitation or residual[best] > self.max_fit_ratio * variation:
            self.skipped += 1
            return
        self._fits.append(float(self.candidates[best]))
        self.fits += 1

    # --------------------------------------------------------------------------------------------- output
    @property
    def value(self) -> float:
        """The delay, s: the median of the recent fits (the prior before any)."""
        return float(np.median(self._fits)) if self._fits else self.prior

    @property
    def upper(self) -> float:
        """A conservative delay, s: a high quantile of the recent fits, never below the median."""
        if not self._fits:
            return self.prior
        return float(max(np.percentile(self._fits, self.upper_quantile), self.value))

    @property
    def measured(self) -> bool:
        return bool(self._fits)
