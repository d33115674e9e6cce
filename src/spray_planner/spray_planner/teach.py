"""The teach-in of s* (no ROS): the paper's way of setting the desired features, by moving the nozzle by hand over a
crop to its spray pose and recording what the eye-in-hand camera sees there. The teleop keys (`parse_key`,
`Jog`), the taught record (`TaughtSStar`: built from the recorded features and the measured nozzle height,
saved to and loaded from YAML) and the rule that turns it into the planner's spray pose (`TaughtSStar.pose`).

The file (`save_taught` / `load_taught`):

    taught_s_star:
      version: 1
      u: 264.6              # px, s* at teach time: the leaf's centroid (mean over `frames` frames)
      v: 205.2              # px
      s3: 137.8             # px, its size s3
      enclosing_diameter: 202.1  # px, the leaf's enclosing diameter d_px, imaged
      diameter: 0.045       # m, d = d_px·(h − h1)/fx
      nozzle_height: 0.126  # m, h − h1: the nozzle above the leaf, measured (height_source)
      height_source: typed  # typed (the user's measurement) | truth (the simulator's)
      frames: 5
      camera: {width: 640, height: 480, fx: 566.0, fy: 566.0, cx: 319.5, cy: 239.5}  # the K it was taught with
      date: "2026-12-17T20:30:00+00:00"

The rule (`TaughtSStar.pose`, then `targeting.desired_features`): the taught features say where the nozzle is in
the camera frame and how high it sprays, relative to the leaf's size:

    k = (h − h1) / d                                             (instead of the paper's 2.8)
    nozzle_xy = ((u − cx)/fx · (h − h1), (v − cy)/fy · (h − h1))  (the camera is level with the nozzle)

and the planner's s* for a leaf of diameter d' and shape ratio r' (its s3/d_px), with the live camera's K', is

    u* = cx' + fx'·nx/(k·d'),  v* = cy' + fy'·ny/(k·d'),  s3* = r'·fx'/k

which for the taught leaf itself gives back the taught (u, v, s3), and for a file taught at the computed s*
(k = 2.8, nozzle_xy = the URDF's) today's s*.
"""

from __future__ import annotations

import datetime
import math
import os
import queue
import threading
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml

from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError

from .targeting import COMPUTED_POSE, SprayPose

VERSION = 1
HEIGHT_SOURCES = ("typed", "truth")
MAX_NOZZLE_HEIGHT = 2.0  # m: a nozzle height above this is a typing error, not a spray pose
HEIGHT_FACTOR_RANGE = (0.5, 20.0)  # (h − h1)/d outside this is no spray pose of this arm's camera

# Jog keys (teleop_twist_keyboard's layout): the direction of the camera's motion in hand_camera_optical
# (x right and y down in the image, z along the view, down to the leaf)
JOG_KEYS = {
    "i": (0.0, -1.0, 0.0),  # the image's top
    ",": (0.0, 1.0, 0.0),  # the image's bottom
    "j": (-1.0, 0.0, 0.0),  # the image's left
    "l": (1.0, 0.0, 0.0),  # the image's right
    "t": (0.0, 0.0, -1.0),  # up, away from the leaf
    "b": (0.0, 0.0, 1.0),  # down, towards the leaf
}
STOP_KEYS = ("k", "s")
FASTER, SLOWER = "q", "z"  # speed x / ÷ the speed step
RECORD, HEIGHT, QUIT, HELP = "r", "h", "x", "?"

HELP_TEXT = """teach-in keys (one per line from a pipe; in a terminal, press them):
  i / ,   move the camera towards the image's top / bottom
  j / l   ... its left / right
  t / b   up (away from the leaf) / down (towards it)
  k or s  stop
  q / z   speed up / down by the speed step
  h 0.126 the nozzle's height above the leaf, m (height_source typed: measure it, type it)
  r       stop and record s* of the leaf under the camera (height: height_source's; r 0.126: this one)
  x       quit (end of input too)
  ?       this help"""


class KeyReader:
    """The keys, read in a thread into a queue (`start`), None at the end of input. `mode` lines: one key per
    line (a pipe, a test); terminal: single key presses (cbreak; after 'h' or 'r' the height is read as a line).
    `close` gives the terminal its settings back (a stop signal does not wait for the reading thread)."""

    def __init__(self, mode: str, stream=None):
        import sys

        if mode not in ("lines", "terminal"):
            raise InvalidInputError(f"key input must be lines or terminal, got {mode!r}")
        self.mode, self.stream = mode, stream or sys.stdin
        self.keys: queue.Queue = queue.Queue()
        self._saved = None  # the terminal's settings

    def start(self) -> queue.Queue:
        if self.mode == "terminal":
            import termios
            import tty

            fd = self.stream.fileno()
            self._saved = termios.tcgetattr(fd)
            tty.setcbreak(fd, termios.TCSADRAIN)
        threading.Thread(target=self._run, name="keys", daemon=True).start()
        return self.keys

    def _run(self) -> None:
        try:
            if self.mode == "lines":
                for line in self.stream:
                    self.keys.put(line)
            else:
                self._presses()
        except OSError:  # the terminal hung up: the end of input as well
            pass
        finally:
            self.keys.put(None)

    def _presses(self) -> None:
        import termios
        import tty

        fd = self.stream.fileno()
        while (ch := os.read(fd, 1).decode(errors="replace")) not in ("", "\x04"):  # end of input, Ctrl-D
            if ch in (HEIGHT, RECORD):
                termios.tcsetattr(fd, termios.TCSADRAIN, self._saved)  # the height as an echoed line
                more = " (enter: the last one)" if ch == RECORD else ""
                print(f"\nnozzle height above the leaf, m{more}: ", end="", flush=True)
                ch = f"{ch} {os.read(fd, 64).decode(errors='replace').strip()}"
                tty.setcbreak(fd, termios.TCSADRAIN)  # (TCSAFLUSH, the default, would drop keys typed ahead)
            self.keys.put(ch)  # after the terminal is back in key presses

    def close(self) -> None:
        if self._saved is not None:
            import termios

            termios.tcsetattr(self.stream.fileno(), termios.TCSADRAIN, self._saved)
            self._saved = None


@dataclass(frozen=True)
class Key:
    """One parsed key: `kind` jog | stop | faster | slower | record | height | quit | help; `direction` for a jog,
    `height` (m) for height and, optionally, record."""

    kind: str
    direction: tuple = (0.0, 0.0, 0.0)
    height: float | None = None


def _height(text: str, line: str) -> float:
    try:
        h = float(text)
    except ValueError:
        raise InvalidInputError(f"{line!r}: the height must be a number in m, got {text!r}") from None
    if not (math.isfinite(h) and 0.0 < h <= MAX_NOZZLE_HEIGHT):
        raise InvalidInputError(f"{line!r}: the nozzle height must be in (0, {MAX_NOZZLE_HEIGHT}] m, got {h}")
    return h


def parse_key(line: str) -> Key | None:
    """A key line -> Key; None for an empty line; InvalidInputError for an unknown key or a bad height."""
    text = line.strip()
    if not text:
        return None
    key, _, rest = text.partition(" ")
    rest = rest.strip()
    if key in JOG_KEYS and not rest:
        return Key("jog", JOG_KEYS[key])
    simple = {**dict.fromkeys(STOP_KEYS, "stop"), FASTER: "faster", SLOWER: "slower", QUIT: "quit", HELP: "help"}
    if key in simple and not rest:
        return Key(simple[key])
    if key == RECORD:
        return Key("record", height=_height(rest, text) if rest else None)
    if key == HEIGHT:
        if not rest:
            raise InvalidInputError(f"{text!r}: give the height in m, e.g. 'h 0.126'")
        return Key("height", height=_height(rest, text))
    raise InvalidInputError(f"unknown key {text!r} ('?' lists the keys)")


@dataclass
class Jog:
    """The teleop's motion: a direction held at `speed` (m/s) until the next key; stop zeroes it, faster/slower
    scale the speed by `step` within (0, max_speed]."""

    speed: float
    step: float
    max_speed: float
    direction: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def apply(self, key: Key) -> None:
        if key.kind == "jog":
            self.direction = np.asarray(key.direction, dtype=float)
        elif key.kind in ("stop", "record", "quit"):
            self.direction = np.zeros(3)
        elif key.kind == "faster":
            self.speed = min(self.speed * self.step, self.max_speed)
        elif key.kind == "slower":
            self.speed = self.speed / self.step

    def twist(self) -> np.ndarray:
        """(vx, vy, vz, wx, wy, wz) in hand_camera_optical: the held translation, no rotation."""
        return np.concatenate([self.speed * self.direction, np.zeros(3)])


def _positive(name: str, value) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise InvalidInputError(f"taught s*: {name} must be a positive number, got {value!r}")
    return v


@dataclass(frozen=True)
class TaughtSStar:
    """The taught spray pose: the features at it, the nozzle height and the leaf's diameter, the K it was taught
    with (module docstring: the file and the rule)."""

    u: float
    v: float
    s3: float
    enclosing_diameter: float
    diameter: float
    nozzle_height: float
    height_source: str
    frames: int
    camera: PinholeCamera
    date: str

    def __post_init__(self):
        for name in ("s3", "enclosing_diameter", "diameter", "nozzle_height"):
            _positive(name, getattr(self, name))
        cam = self.camera
        if not (0.0 <= self.u <= cam.width - 1 and 0.0 <= self.v <= cam.height - 1):
            raise InvalidInputError(
                f"taught s*: the centroid ({self.u}, {self.v}) px lies outside the {cam.width}x{cam.height} image"
            )
        if self.height_source not in HEIGHT_SOURCES:
            raise InvalidInputError(f"taught s*: height_source must be one of {HEIGHT_SOURCES}")
        if self.nozzle_height > MAX_NOZZLE_HEIGHT:
            raise InvalidInputError(f"taught s*: nozzle height {self.nozzle_height} m above {MAX_NOZZLE_HEIGHT} m")
        lo, hi = HEIGHT_FACTOR_RANGE
        if not lo <= self.height_factor <= hi:
            raise InvalidInputError(
                f"taught s*: (h − h1)/d = {self.height_factor:.2f} outside [{lo}, {hi}] "
                f"(nozzle height {self.nozzle_height} m, diameter {self.diameter} m)"
            )

    @property
    def height_factor(self) -> float:
        """k = (h − h1)/d: the spray height in leaf diameters (the paper's 2.8)."""
        return self.nozzle_height / self.diameter

    def pose(self) -> SprayPose:
        """The spray pose the planner's s* follows (module docstring: the rule)."""
        cam, h = self.camera, self.nozzle_height
        return SprayPose(((self.u - cam.cx) / cam.fx * h, (self.v - cam.cy) / cam.fy * h), self.height_factor)

    def to_dict(self) -> dict:
        out = {k: v for k, v in asdict(self).items() if k != "camera"}
        out = {k: (float(v) if isinstance(v, float | np.floating) else v) for k, v in out.items()}
        cam = self.camera
        out["camera"] = {
            "width": int(cam.width),
            "height": int(cam.height),
            **{k: float(getattr(cam, k)) for k in ("fx", "fy", "cx", "cy")},
        }
        return {"taught_s_star": {"version": VERSION, **out}}

    @classmethod
    def from_dict(cls, data, where: str = "taught s*") -> TaughtSStar:
        """From `to_dict`'s mapping; InvalidInputError naming what is missing or wrong."""
        body = data.get("taught_s_star") if isinstance(data, dict) else None
        if not isinstance(body, dict):
            raise InvalidInputError(f"{where}: no 'taught_s_star' mapping")
        if body.get("version") != VERSION:
            raise InvalidInputError(f"{where}: version {body.get('version')!r}, this planner reads {VERSION}")
        names = [f for f in cls.__dataclass_fields__ if f != "camera"]
        missing = [k for k in (*names, "camera") if k not in body]
        if missing:
            raise InvalidInputError(f"{where}: missing {', '.join(missing)}")
        unknown = sorted(set(body) - {*names, "camera", "version"})
        if unknown:
            raise InvalidInputError(f"{where}: unknown keys {', '.join(unknown)}")
        cam = body["camera"]
        try:
            camera = PinholeCamera(
                int(cam["width"]), int(cam["height"]), *(float(cam[k]) for k in ("fx", "fy", "cx", "cy"))
            )
            values = {k: float(body[k]) for k in ("u", "v", "s3", "enclosing_diameter", "diameter", "nozzle_height")}
            return cls(
                **values,
                height_source=str(body["height_source"]),
                frames=int(body["frames"]),
                camera=camera,
                date=str(body["date"]),
            )
        except (TypeError, ValueError, KeyError) as exc:
            raise InvalidInputError(f"{where}: bad value ({exc!r})") from None
        except InvalidInputError as exc:
            raise InvalidInputError(f"{where}: {exc}") from None


def teach_from_samples(
    samples, camera: PinholeCamera, nozzle_height: float, height_source: str, date: str | None = None
) -> TaughtSStar:
    """The taught s* from `samples` ((u, v, s3, enclosing_diameter) px of the leaf, one per frame, at rest) and
    the nozzle's height above the leaf (m): their mean, and d = d_px·(h − h1)/fx (the camera level with the
    nozzle)."""
    s = np.asarray(samples, dtype=float).reshape(-1, 4)
    if len(s) == 0 or not np.all(np.isfinite(s)):
        raise InvalidInputError(f"teach-in: no valid feature samples ({len(s)})")
    u, v, s3, enc = (float(x) for x in s.mean(axis=0))
    h = _positive("nozzle height", nozzle_height)
    date = date or datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    return TaughtSStar(u, v, s3, enc, enc * h / camera.fx, h, height_source, len(s), camera, date)


def save_taught(path, taught: TaughtSStar) -> Path:
    """Write the YAML (atomically: a planner never reads half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(
        "# taught s* (spray_planner teach-in; spray_planner/teach.py documents the fields and the rule)\n"
        + yaml.safe_dump(taught.to_dict(), sort_keys=False)
    )
    tmp.replace(path)
    return path


def load_taught(path) -> TaughtSStar:
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise InvalidInputError(f"taught s* file {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise InvalidInputError(f"taught s* file {path}: not YAML ({exc})") from None
    return TaughtSStar.from_dict(data, where=f"taught s* file {path}")


def taught_nozzle_height_from_truth(nozzle_xyz, leaves) -> tuple[float, int]:
    """Simulator only: (h − h1, leaf id) of the leaf nearest the nozzle in x, y; `nozzle_xyz` and `leaves`
    ((id, (x, y, z) of its centroid)) in one frame (odom)."""
    nozzle = np.asarray(nozzle_xyz, dtype=float)
    best = min(leaves, key=lambda lf: float(np.hypot(*(np.asarray(lf[1][:2]) - nozzle[:2]))), default=None)
    if best is None:
        raise InvalidInputError("teach-in: no leaves from the simulator's truth yet")
    return float(nozzle[2] - best[1][2]), int(best[0])


def spray_pose_from_file(path: str) -> SprayPose:
    """The planner's spray pose: the taught file's (`taught_s_star_file`), or the computed one for ""."""
    return load_taught(path).pose() if path else COMPUTED_POSE
