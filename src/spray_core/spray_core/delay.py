"""Online estimate of the delay from a command to its effect, from what was commanded and what was measured.

The stack used to assume fixed latencies (a frame period + 10 ms + the motor lag, right for lockstep only); on a
real arm, or in realtime on a busy computer, the delay is what the transport, the scheduler and the motors make
it. `DelayEstimator` identifies it online: it keeps the commands sent (a vector held from its send time until the
next one: the piecewise-constant signal the arm is asked to follow) and the measured responses (e.g. the joint
velocities of /joint_states, stamped when measured), and every `update_interval` fits a first-order-plus-dead-
time model, the response as the command delayed by d and low-passed with the time constant tau (the motor's lag),
to the last `window` of measurements:

    (d*, tau*) = argmin  sum_i || y(t_i) - F_tau[u](t_i - d) ||^2,   d on a grid [min_delay, max_delay] of step
                                                                    `resolution`, tau among `lags`

and reports the model's mean delay d* + tau* (the first moment of its impulse response): the time by which the
response is behind the command, which is what a predictor (where the arm will be once this command has acted)
and a braking rule (how long the joint goes on at its speed) need. A pure-delay fit lands between d and d + tau,
short of the lag (tried: the rendezvous then predicted about 15 ms short and sprayed 4 of 48 leaves fewer at
0.275 m/s in the closed loop). A fit is
taken only when the window holds information: the response varied enough (`min_excitation`, its standard
deviation) and the model explains it (the residual at most `max_fit_ratio` of the response's own
variation); otherwise the previous estimate stands. `value` is the median of the recent fits (the prior until
the first), `upper` a high quantile of them (for rules that must be conservative, like braking).

No ROS; times in seconds on the caller's clock (sim time in lockstep), vectors of any fixed size.
"""

from __future__ import annotations

from collections import deque

import numpy as np

MAX_SAMPLES = 60  # measurements per fit (the window is thinned to about this many)
COARSE = 4  # the coarse grid takes every 4th delay candidate (8 ms at the default 2 ms resolution)


class DelayEstimator:
    def __init__(
        self,
        prior: float,
        min_delay: float = 0.0,
        max_delay: float = 0.25,
        resolution: float = 0.002,
        window: float = 1.5,
        update_interval: float = 1.0,
        min_excitation: float = 0.02,
        max_fit_ratio: float = 0.5,
        history: int = 20,
        upper_quantile: float = 90.0,
        lags=(0.0, 0.015, 0.03, 0.045, 0.06),
    ):
        if not (0.0 <= min_delay <= prior <= max_delay) or not resolution > 0 or not window > 0:
            raise ValueError(
                f"need 0 <= min_delay <= prior <= max_delay, resolution > 0, window > 0 "
                f"(got {min_delay}, {prior}, {max_delay}, {resolution}, {window})"
            )
        self.prior = float(prior)
        self.candidates = np.arange(min_delay, max_delay + 0.5 * resolution, resolution)
        self.lags = np.asarray(lags, dtype=float)
        if np.any(self.lags < 0):
            raise ValueError(f"lags must be >= 0, got {lags}")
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
        self.lag = float("nan")  # the lag tau of the last fit, s
        self._value = self._upper = self.prior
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
        measured = list(self._measured)[:: max(1, len(self._measured) // MAX_SAMPLES)]
        tm = np.array([m[0] for m in measured])
        ym = np.array([m[1] for m in measured])
        # the commands that can matter: from the one in effect a delay and a few lags before the first sample
        first = max(0, int(np.searchsorted(tc, tm[0] - self.candidates[-1] - 5.0 * self.lags.max())) - 1)
        tc, uc = tc[first:], uc[first:]
        if uc.shape[1] != ym.shape[1]:
            raise ValueError(f"commands have {uc.shape[1]} components, measurements {ym.shape[1]}")
        # a sample whose cause would precede the first command kept is no evidence
        keep = tm - self.candidates[-1] >= tc[0]
        tm, y = tm[keep], ym[keep]
        if len(tm) < 8:
            self.skipped += 1
            return
        # Evidence: the response itself varied (a still arm says nothing about delays), and the model explains
        # most of that variation (a plant that does not follow, e.g. a joint held at its stop, is no fit).
        variation = float(np.sum((y - y.mean(axis=0)) ** 2))
        excitation = float(np.sqrt(np.mean(np.var(y, axis=0))))
        if excitation < self.min_excitation:
            self.skipped += 1
            return
        lagged = {lag: _lagged_at_switches(tc, uc, lag) if lag > 0 else uc for lag in self.lags}
        # coarse to fine for each lag: a coarse grid of delays, then the delay to the resolution near its best
        coarse, step = self.candidates[::COARSE], COARSE * (self.candidates[1] - self.candidates[0])
        fits = []
        for lag in self.lags:
            _, d0 = _best(tc, uc, lagged[lag], lag, tm, y, coarse)
            fine = self.candidates[np.abs(self.candidates - d0) <= step]
            fits.append(_best(tc, uc, lagged[lag], lag, tm, y, fine) + (lag,))
        res, d, lag = min(fits)
        if res > self.max_fit_ratio * variation:
            self.skipped += 1
            return
        self._fits.append(d + lag)  # the model's mean delay
        self.lag = lag
        self.fits += 1
        # value and upper are read at every control step: computed here, once a fit
        fits = np.asarray(self._fits)
        self._value = float(np.median(fits))
        self._upper = float(max(np.percentile(fits, self.upper_quantile), self._value))

    # --------------------------------------------------------------------------------------------- output
    @property
    def value(self) -> float:
        """The delay, s: the median of the recent fits (the prior before any)."""
        return self._value

    @property
    def upper(self) -> float:
        """A conservative delay, s: a high quantile of the recent fits, never below the median."""
        return self._upper

    @property
    def measured(self) -> bool:
        return bool(self._fits)


def _best(tc, uc, z, lag, tm, y, delays) -> tuple[float, float]:
    """(residual, delay) of the best of `delays` for the first-order lag `lag` (z: its state at the switches)."""
    shifted = tm[None, :] - delays[:, None]  # (delays, samples): when each sample's cause was sent
    idx = np.clip(np.searchsorted(tc, shifted, side="right") - 1, 0, None)
    if lag > 0:  # the lag's output: from its state when that command began, towards the command
        w = np.exp(-(shifted - tc[idx]) / lag)[:, :, None]
        model = z[idx] * w + uc[idx] * (1.0 - w)
    else:
        model = uc[idx]
    residual = np.sum((y[None, :, :] - model) ** 2, axis=(1, 2))
    k = int(np.argmin(residual))
    return float(residual[k]), float(delays[k])


def _lagged_at_switches(tc: np.ndarray, uc: np.ndarray, lag: float) -> np.ndarray:
    """The first-order lag's output (time constant `lag` > 0, starting at the first command) at each command's
    start time, for the piecewise-constant input uc[j] on [tc[j], tc[j+1]).

    The recursion z[j] = z[j-1] a[j-1] + u[j-1] (1 - a[j-1]), a[k] = exp(-(tc[k+1] - tc[k]) / lag), in closed
    form: z[j] = E[j]^-1 (u[0] + sum_{k<j} u[k] (E[k+1] - E[k])), E[k] = exp((tc[k] - tc[0]) / lag): one cumulative
    sum instead of a Python loop (the window's few seconds keep E far from overflowing above a lag of 5 ms)."""
    e = np.exp((tc - tc[0]) / max(lag, 0.005))
    steps = uc[:-1] * (e[1:] - e[:-1])[:, None]
    z = np.empty_like(uc)
    z[0] = uc[0]
    z[1:] = (uc[0] + np.cumsum(steps, axis=0)) / e[1:, None]
    return z
