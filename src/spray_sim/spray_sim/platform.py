"""Platform motion: travel along odom +x at a speed profile, with jolts from obstacles on the path.

Everything is a pure function of time once built from the scenario and its seed: `PlatformMotion.pose(t)`
is the 4x4 odom -> base_link, `velocity(t)` its twist. Jolts are raised-cosine bumps (sin^2) of z, pitch and
roll, placed at obstacle positions along the travelled distance, so they hit at the same place whatever the
speed. No ROS.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spray_core import transforms as tf
from spray_core.errors import InvalidInputError

from .scenario import Scenario


class SpeedProfile:
    """Piecewise-linear forward speed v(t) >= 0 through knots (t_i, v_i); the last speed holds forever.

    `steps` knots are turned into pairs of knots at the same time (a jump). Distance x(t) is exact
    (piecewise quadratic) and `time_at_distance` inverts it.
    """

    def __init__(self, knots):
        k = np.asarray(knots, float)
        if k.ndim != 2 or k.shape[1] != 2 or len(k) < 1 or not np.all(np.isfinite(k)):
            raise InvalidInputError(f"speed profile knots must be [[t, v], ...], got {knots!r}")
        if np.any(np.diff(k[:, 0]) < 0) or k[0, 0] < 0:
            raise InvalidInputError("speed profile knot times must be >= 0 and non-decreasing")
        if np.any(k[:, 1] < 0):
            raise InvalidInputError("speed profile speeds must be >= 0 (the platform drives forward)")
        if k[0, 0] > 0:
            k = np.vstack([[0.0, k[0, 1]], k])
        self.t = k[:, 0]
        self.v = k[:, 1]
        dt = np.diff(self.t)
        self.x = np.concatenate([[0.0], np.cumsum(0.5 * (self.v[:-1] + self.v[1:]) * dt)])

    @classmethod
    def from_config(cls, cfg: dict) -> SpeedProfile:
        kind = cfg.get("type", "ramps")
        if kind == "constant":
            return cls([[0.0, float(cfg["speed"])]])
        if kind == "ramps":
            return cls(cfg["knots"])
        if kind == "steps":
            steps = np.asarray(cfg["knots"], float)
            knots = []
            for i, (t, v) in enumerate(steps):
                if i > 0:
                    knots.append([t, steps[i - 1][1]])
                knots.append([t, v])
            return cls(knots)
        raise InvalidInputError(f"speed profile type must be constant, steps or ramps, got {kind!r}")

    def _segment(self, t: float) -> int:
        return int(np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 1))

    def speed(self, t: float) -> float:
        i = self._segment(t)
        if i == len(self.t) - 1:
            return float(self.v[-1])
        a = (self.v[i + 1] - self.v[i]) / (self.t[i + 1] - self.t[i])
        return float(self.v[i] + a * (t - self.t[i]))

    def accel(self, t: float) -> float:
        i = self._segment(t)
        if i == len(self.t) - 1:
            return 0.0
        return float((self.v[i + 1] - self.v[i]) / (self.t[i + 1] - self.t[i]))

    def distance(self, t: float) -> float:
        t = max(float(t), 0.0)
        i = self._segment(t)
        tau = t - self.t[i]
        a = self.accel(t) if i < len(self.t) - 1 else 0.0
        return float(self.x[i] + self.v[i] * tau + 0.5 * a * tau * tau)

    def time_at_distance(self, s: float) -> float:
        """First time the platform has travelled s metres; inf if it never does."""
        if s <= 0.0:
            return 0.0
        if s > self.x[-1]:
            if self.v[-1] <= 0:
                return float("inf")
            return float(self.t[-1] + (s - self.x[-1]) / self.v[-1])
        # x[i] < s <= x[i + 1]: that segment has a positive length, so it is solvable
        i = int(np.clip(np.searchsorted(self.x, s, side="left") - 1, 0, len(self.t) - 2))
        ds = s - self.x[i]
        a = (self.v[i + 1] - self.v[i]) / (self.t[i + 1] - self.t[i])
        v0 = self.v[i]
        if abs(a) < 1e-12:
            tau = ds / v0
        else:  # 0.5 a tau^2 + v0 tau - ds = 0, smallest non-negative root
            tau = (-v0 + np.sqrt(max(v0 * v0 + 2.0 * a * ds, 0.0))) / a
        return float(self.t[i] + tau)


@dataclass(frozen=True)
class Jolt:
    t0: float  # s, start
    duration: float  # s
    dz: float  # m, peak vertical displacement
    pitch: float  # rad, peak
    roll: float  # rad, peak
    at_distance: float  # m of travel where the obstacle is

    def shape(self, t: float) -> tuple[float, float]:
        """Raised cosine sin^2(pi tau / T) and its time derivative, 0 outside the jolt."""
        tau = t - self.t0
        if tau <= 0.0 or tau >= self.duration:
            return 0.0, 0.0
        w = np.pi / self.duration
        return float(np.sin(w * tau) ** 2), float(w * np.sin(2.0 * w * tau))


def make_jolts(cfg: dict, profile: SpeedProfile, rng: np.random.Generator, max_distance: float) -> list[Jolt]:
    if not cfg.get("enabled", True):
        return []
    lo, hi = (float(v) for v in cfg["spacing"])
    dlo, dhi = (float(v) for v in cfg["duration"])
    if not (0 < lo <= hi and 0 < dlo <= dhi):
        raise InvalidInputError(f"jolt spacing/duration ranges must be positive [min, max]: {cfg!r}")
    fmin = float(cfg.get("min_fraction", 0.25))
    jolts = []
    s = float(cfg.get("first_at", 0.0))
    while True:
        s += rng.uniform(lo, hi)
        if s > max_distance:
            break
        t0 = profile.time_at_distance(s)
        dur = rng.uniform(dlo, dhi)
        amp = rng.uniform(fmin, 1.0, size=3)
        signs = rng.choice([-1.0, 1.0], size=2)
        if not np.isfinite(t0):
            break
        jolts.append(
            Jolt(
                t0,
                dur,
                amp[0] * float(cfg["max_dz"]),
                signs[0] * amp[1] * float(cfg["max_pitch"]),
                signs[1] * amp[2] * float(cfg["max_roll"]),
                s,
            )
        )
    return jolts


class PlatformMotion:
    """odom -> base_link as a function of time: x from the speed profile, y = 0, jolts in z, pitch, roll."""

    def __init__(self, profile: SpeedProfile, jolts: list[Jolt]):
        self.profile = profile
        self.jolts = sorted(jolts, key=lambda j: j.t0)
        self._starts = np.array([j.t0 for j in self.jolts])
        self._memo_t: float | None = None
        self._memo_pose = np.eye(4)

    @classmethod
    def from_scenario(cls, scenario: Scenario, max_distance: float) -> PlatformMotion:
        cfg = scenario.platform
        profile = SpeedProfile.from_config(cfg["speed_profile"])
        return cls(profile, make_jolts(cfg["jolts"], profile, scenario.rng("jolts"), max_distance))

    def _active(self, t: float):
        i = int(np.searchsorted(self._starts, t, side="right"))
        # jolts last <= a few tenths of a second: look back over the recent starts only
        for j in self.jolts[max(0, i - 8) : i]:
            if j.t0 < t < j.t0 + j.duration:
                yield j

    def jolt_state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(z, pitch, roll) and their time derivatives at t."""
        val, der = np.zeros(3), np.zeros(3)
        for j in self._active(t):
            f, df = j.shape(t)
            amp = np.array([j.dz, j.pitch, j.roll])
            val += amp * f
            der += amp * df
        return val, der

    def pose(self, t: float) -> np.ndarray:
        if t != self._memo_t:  # the simulator asks for the same instant several times per event
            (z, pitch, roll), _ = self.jolt_state(t)
            R = tf.rpy_matrix(roll, pitch, 0.0)
            self._memo_pose = tf.make_transform(R, [self.profile.distance(t), 0.0, z])
            self._memo_t = t
        return self._memo_pose.copy()

    def velocity(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(linear, angular) velocity of base_link in odom axes (angular from the small-angle rpy rates)."""
        (_, pitch, roll), (dz, dpitch, droll) = self.jolt_state(t)
        lin = np.array([self.profile.speed(t), 0.0, dz])
        # w = Ry(pitch)-free composition for R = Ry(pitch) Rx(roll): w = e_y pitch' + Ry(pitch) e_x roll'
        ang = np.array([0.0, dpitch, 0.0]) + tf.rot_y(pitch) @ np.array([droll, 0.0, 0.0])
        return lin, ang

    def velocity_in_base(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Twist of base_link in its own axes (what a TwistStamped with frame base_link carries)."""
        R = self.pose(t)[:3, :3]
        lin, ang = self.velocity(t)
        return R.T @ lin, R.T @ ang
