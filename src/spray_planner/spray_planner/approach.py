"""Getting the nozzle to a crop before the eye-in-hand camera has its leaf (no ROS): the rendezvous, its latency
prediction, and the test that the leaf in view is the crop's.

The rendezvous is a rest-to-rest move in the crop's frame to the crop's predicted spray pose, braking on the
nozzle position predicted one command latency ahead (`in_flight`), capped at the front of the reachable window:
the arm is over the leaf and up to its speed when the leaf comes into view (PLANNER_DECISIONS.md §9.1-9.2).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from spray_core.camera import PinholeCamera

from .arm_bridge import ArmOnRobot
from .crop_memory import CropMemory, Crops
from .task_config import TaskConfig


class Approach:
    def __init__(self, cfg: TaskConfig, robot_arm: ArmOnRobot, camera: PinholeCamera, crops: Crops):
        self.cfg, self.robot_arm, self.camera, self.crops = cfg, robot_arm, camera, crops
        self.sent: deque = deque(maxlen=32)  # (t, camera velocity in base_link) of the twists returned
        self.v_now = None  # the camera's measured velocity at this frame, base_link
        # (t, camera pose in base_link, base_link's xy over the ground since the start) of the last frames
        self.poses: deque = deque(maxlen=16)
        self._odom = np.zeros(2)
        self.image_delay = float(cfg.hand_image_delay)  # s from a hand image's exposure to its stamp (the task's)
        # s, the frame -> effect latency as measured by the stack (None: not yet); see `latency`
        self.measured_latency: float | None = None

    @property
    def latency(self) -> float:
        """s from a frame to its command taking effect: as measured (`measured_latency`), else the configured.

        The measurement is split where each part can be seen: the frame -> command time where the twist is sent,
        and the command -> effect delay by the driver, which sees its own commands and the joints' response
        (spray_core.delay). A fit of the twists against the camera's motion here would fold the driver's
        acceleration limit into the delay (tried: 80-200 ms in lockstep instead of the 73 ms of a frame + 10 ms +
        the motor lag, and 5 of 48 leaves fewer sprayed at 0.275 m/s)."""
        if self.cfg.measure_latency and self.measured_latency is not None and self.cfg.latency > 0:
            return float(self.measured_latency)
        return self.cfg.latency

    def observe(self, t: float, T_cam: np.ndarray, v_camera, v_platform=None) -> None:
        """The camera's pose in base_link at this frame (for `camera_at`), the platform's velocity over the ground
        (base_link; for `ground_points`) and the camera's measured velocity (its own frame; None: not known), for
        `in_flight`."""
        if self.poses and t < self.poses[-1][0]:
            self.poses.clear()  # time went backwards (a replay restarted)
        if self.poses and v_platform is not None:
            self._odom = self._odom + np.asarray(v_platform, dtype=float)[:2] * (t - self.poses[-1][0])
        self.poses.append((float(t), np.asarray(T_cam, dtype=float), self._odom.copy()))
        self.v_now = None if v_camera is None else T_cam[:3, :3] @ np.asarray(v_camera, dtype=float)[:3]

    def camera_at(self, t: float, q) -> np.ndarray:
        """The camera's pose in base_link at time t, interpolated between the frames observed (the position
        linearly, the nearer frame's orientation: the tool only yaws, slowly); at the latest frame or later, or with
        no history, the pose at `q`. An image exposed before its stamp was taken from there."""
        return self._at(t, q)[0]

    def _at(self, t: float, q):
        """(camera pose in base_link, base_link's ground xy) at time t: see `camera_at`."""
        poses = self.poses
        if not poses or t >= poses[-1][0]:
            return self.robot_arm.camera_in_base(q), (poses[-1][2] if poses else self._odom)
        if t <= poses[0][0]:
            return poses[0][1], poses[0][2]
        k = next(i for i in range(1, len(poses)) if poses[i][0] >= t)
        (t0, T0, o0), (t1, T1, o1) = poses[k - 1], poses[k]
        w = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        T = (T1 if w >= 0.5 else T0).copy()
        T[:3, 3] = (1.0 - w) * T0[:3, 3] + w * T1[:3, 3]
        return T, (1.0 - w) * o0 + w * o1

    def ground_points(self, s, depth: float, stamp: float, q, delays) -> np.ndarray:
        """(len(delays), 2): the leaf centroid `s[:2]` back-projected at `depth` from where the camera was at
        `stamp` − each delay, on the ground (base_link's start pose, xy): the same point for the true delay, as a
        leaf lies still (image_delay.HandDelay)."""
        out = np.empty((len(delays), 2))
        p_cam = self._ray(s, depth)
        for k, tau in enumerate(delays):
            T, odom = self._at(stamp - tau, q)
            out[k] = (T @ p_cam)[:2] + odom
        return out

    def _ray(self, s, depth: float) -> np.ndarray:
        cam = self.camera
        return np.array([(s[0] - cam.cx) * depth / cam.fx, (s[1] - cam.cy) * depth / cam.fy, depth, 1.0])

    def seen_leaf(self, s, depth: float, stamp: float, q, delay: float | None = None) -> np.ndarray:
        """The leaf's centroid (base_link, m) at its exposure, `delay` (default `image_delay`) before `stamp`,
        back-projected from where the camera was then."""
        delay = self.image_delay if delay is None else delay
        return (self.camera_at(stamp - delay, q) @ self._ray(s, depth))[:3]

    def record(self, t: float, v_base: np.ndarray) -> None:
        """The camera velocity (base_link) commanded for the frame at time t."""
        if self.sent and t < self.sent[-1][0]:
            self.sent.clear()  # time went backwards (a replay restarted): the old commands are no history
        self.sent.append((t, v_base))

    def in_flight(self, t: float) -> np.ndarray:
        """Camera displacement (base_link, m) over the next `latency` s, before this frame's command acts.

        Each command acts `latency` s after its frame, so the camera goes on at its velocity measured with this
        frame (from the joints; without one, the command acting now) plus the changes of the commands sent in the
        last `latency` s (each held until the next one) against the one acting now. Only the changes: a command
        the arm does not follow (a joint held at its limit) must not count as motion."""
        tau = self.latency
        if tau <= 0:
            return np.zeros(3)
        sent = list(self.sent)
        acting = next((v for t_k, v in reversed(sent) if t_k <= t - tau), np.zeros(3))
        disp = (acting if self.v_now is None else self.v_now) * tau
        ends = [t_k for t_k, _ in sent[1:]] + [t] if sent else []
        for (t_k, v_k), t_end in zip(sent, ends, strict=True):
            overlap = min(t_end, t) - max(t_k, t - tau)
            if overlap > 0:
                disp += overlap * (v_k - acting)
        return disp

    def twist(self, crop: CropMemory, t: float, q, v_platform) -> np.ndarray:
        """The rendezvous: meet the crop time-optimally, arriving over its predicted spray pose moving with it.

        In the crop's frame a rest-to-rest move: the relative velocity min(V, sqrt(2 a e), k e) towards the aim
        (e: the distance left from where the nozzle will be when this command acts), plus the crop's velocity. The
        window's front edge caps the speed forward (braking to a stop there), so a crop still ahead of the window
        is awaited at its front, and the sqrt law itself starts the arm backwards when the crop is v²/2a away:
        it is up to the crop's speed as the crop reaches it. Returned as a camera twist (the tool only
        translates)."""
        lift = np.array([0.0, 0.0, self.crops.height_factor * crop.diameter])
        return self.meet(crop.predicted(t + self.latency, v_platform) + lift, crop, t, q, v_platform)

    def measured_aim(self, s, depth: float, diameter: float, stamp: float, t: float, q, v_platform) -> np.ndarray:
        """The spray pose (base_link, m) `latency` s ahead, from the eye-in-hand camera's view of the leaf: its
        centroid pixel `s[:2]` back-projected at `depth` (the camera looks straight down at a flat leaf, so the
        leaf lies at that optical depth), `height_factor`·`diameter` above it, carried on with the crop's
        velocity. More exact than the scene camera's prediction (its few mm along the row are 20-40 px here).
        The image was exposed `image_delay` s before its stamp: back-projected from where the camera was then."""
        exposed = stamp - self.image_delay
        lift = np.array([0.0, 0.0, self.crops.height_factor * diameter])
        return (
            self.seen_leaf(s, depth, stamp, q)
            + lift
            - np.asarray(v_platform, dtype=float) * (t - exposed + self.latency)
        )

    def meet(self, aim: np.ndarray, crop: CropMemory, t: float, q, v_platform) -> np.ndarray:
        """The camera twist of the rendezvous towards `aim` (base_link, where the nozzle must be `latency` s from
        now), capped by `crop`'s reachable window; see `twist`."""
        cfg = self.cfg
        v_crop = -np.asarray(v_platform, dtype=float)
        nozzle = self.robot_arm.nozzle_in_base(q)[:3, 3] + self.in_flight(t)
        err = aim - nozzle
        dist = float(np.linalg.norm(err))
        rel = min(
            cfg.preposition_speed + float(np.linalg.norm(v_crop)),
            np.sqrt(2.0 * cfg.rendezvous_accel * dist),
            cfg.rendezvous_gain * dist,
        )
        v = v_crop + (rel * err / dist if dist > 1e-9 else 0.0)
        window = self.crops.window(crop)
        if window is not None:
            room = window[1] - nozzle[0]
            v[0] = min(v[0], np.sqrt(2.0 * cfg.rendezvous_accel * max(room, 0.0)), cfg.rendezvous_gain * max(room, 0.0))
        speed = np.linalg.norm(v)
        if speed > cfg.preposition_speed:
            v *= cfg.preposition_speed / speed
        return self.robot_arm.camera_in_base(q)[:3, :3].T @ v

    def in_view(self, crop: CropMemory, s, t: float, q, v_platform) -> bool:
        """Whether the blob with features `s` is the crop's leaf: within `acquire_gate` of the image size from
        the pixel where the crop is predicted."""
        pix = self._predicted_pixel(crop, t, q, v_platform)
        gate = self.cfg.acquire_gate * max(self.camera.width, self.camera.height)
        return pix is not None and bool(np.linalg.norm(s[:2] - pix) < gate)

    def _predicted_pixel(self, crop: CropMemory, t: float, q, v_platform) -> np.ndarray | None:
        T = self.robot_arm.camera_in_base(q)
        p_cam = (np.linalg.inv(T) @ np.append(crop.predicted(t, v_platform), 1.0))[:3]
        if p_cam[2] <= 1e-3:
            return None
        return self.camera.project(p_cam[None, :])[0]
