"""The spray task's settings (no ROS): one flat dataclass, so the planner's parameters keep their flat names
(spray_planner/config.py groups it with the potential field's). The crop memory, the approach and the targeting
rules read their part of it."""

from __future__ import annotations

from dataclasses import dataclass

from spray_core.config import setting
from spray_core.methods import METHODS


@dataclass
class TaskConfig:
    """The spray task's settings (the planner's parameters) and its finer tuning (plain fields, not parameters)."""

    method: str = setting(
        "potential_field",
        "the servo: potential_field (the paper's method), baseline (ref. [6]) or "
        "an ablation variant (spray_core.methods)",
        choices=METHODS,
    )
    # 12 converged in time a little more often at 0.275 m/s, but sprayed 10 % fewer leaves effectively at
    # 0.125 m/s: 24 vs 27 of 30 over seeds 11-13; 16 oscillates
    servo_gain: float = setting(8.0, "IBVS gain λ", unit="1/s", range=(0.1, 30.0))
    spray_duration: float = setting(0.5, "nozzle open time per crop", unit="s", range=(0.05, 5.0))
    target_timeout: float = setting(2.5, "time allowed to converge, from entering TARGET", unit="s", range=(0.1, 30.0))
    lost_timeout: float = setting(
        0.25, "time without valid features before the target is lost", unit="s", range=(0.0, 5.0)
    )
    feature_max_age: float = 0.1  # s: older features never keep the nozzle open
    # ≈ 0.08 d at the spray height: 0.1 d = 20 px; the stopping test (converge_stop_accel) keeps it from
    # starting on a centroid swinging through (PLANNER_DECISIONS.md §9.16: 12 px waited a frame more for nothing)
    converge_px: float = setting(16.0, "centroid error to start spraying", unit="px", range=(0.1, 100.0))
    converge_px_hurried: float = setting(
        16.0,
        "centroid error to start spraying once the crop has less than "
        "hurry_time + the spray left in its window (0: converge_px always)",
        unit="px",
        range=(0.0, 100.0),
    )
    # 0.3 (was 0.5): the leaf is in view after a cut, so a respray converges in ~0.15-0.2 s; 99 / 100 / 67 / 44 of
    # 100 at 100-150 / 250-300 / 330-370 / 400-500 mm/s against 99 / 99 / 65 / 42, two arms 66 against 60 % at
    # 400-500 (PLANNER_DECISIONS.md §9.18)
    hurry_time: float = setting(
        0.3,
        "a spray a jolt cut short is done again only with the spray + this left in the window (given up "
        "otherwise); see also converge_px_hurried",
        unit="s",
        range=(0.0, 10.0),
    )
    # the 5 % height tolerance itself: the size goes on converging during the spray (§9.16)
    converge_size: float = setting(0.05, "relative size error to start spraying", range=(0.001, 0.5))
    # the rate test below needs two frames anyway
    converge_frames: int = setting(1, "consecutive frames within the tolerances to spray", range=(1, 30))
    # an error swinging through zero is no convergence
    converge_rate_px: float = setting(
        4.0, "... with the centroid moving less than this per frame (0: not checked)", unit="px", range=(0.0, 100.0)
    )
    # the rendezvous' braking: 0.20 s from the whole view to the spray at 250-300 mm/s against 0.27 with the rate
    # test, 50 against 47 of 50 leaves (PLANNER_DECISIONS.md §9.13)
    converge_stop_accel: float = setting(
        1.2,
        "... or, instead of that rate, with the centroid coming to rest within the tolerance if the arm brakes at "
        "this (0: the rate test)",
        unit="m/s²",
        range=(0.0, 10.0),
    )
    shape_frames: int = 8  # valid frames averaged for the leaf's shape ratio s3/d_px (then s* is held)
    # The eye-in-hand diameter is d_px·(z_camera − z_leaf)/fx, averaged over the same frames
    hand_diameter_weight: float = setting(
        0.7,
        "weight of the eye-in-hand camera's leaf diameter against the scene "
        "camera's in the d that sets s* (0: the scene camera's alone)",
        range=(0.0, 1.0),
    )
    settle_frames: int = 8  # ... or spray once the error has stopped changing for this many frames
    settle_rate_px: float = 1.0  # px per frame: "stopped changing"
    settle_max_px: float = 0.0  # but never with the centroid further than this from s*, px (0: the spray
    # tolerance itself, 0.1 d at the spray height, fx·0.1/2.8 px), nor the size further than the height tolerance:
    # no rule opens the nozzle where the spray could not be effective
    # reach + converge + spray
    min_window_time: float = setting(
        1.2, "a crop must stay reachable this long to be started", unit="s", range=(0.0, 10.0)
    )
    # marked "skipped: cannot be finished in the window", so the arm goes for the next one in time
    acquire_deadline: float = setting(
        1.0,
        "a crop not yet in view with less than this left in its reachable window is skipped (0: off)",
        unit="s",
        range=(0.0, 10.0),
    )
    joint_margin: float = setting(
        0.05, "reachable window: every joint this far inside its range", unit="rad", range=(0.0, 0.5)
    )
    preposition_speed: float = setting(0.6, "pre-positioning speed bound", unit="m/s", range=(0.01, 2.0))
    # Lockstep: the frame period + 10 ms, plus the motor lag. The rendezvous acts on the nozzle position predicted
    # that far ahead from the twists already sent (a Smith predictor), so it brakes in time
    latency: float = setting(
        0.075,
        "from a frame's exposure to its command taking effect; the rendezvous "
        "predicts the nozzle that far ahead (0: off)",
        unit="s",
        range=(0.0, 1.0),
    )
    # A camera driver that stamps its images late (at readout, or on arrival) shows the world that long before the
    # stamp: the task back-projects the hand camera's leaf from where the camera was then, and dates the scene
    # camera's crops back by theirs (image_delay.py: both estimated online unless told)
    hand_image_delay: float = setting(
        0.0,
        "the hand camera's delay from an image's exposure to its stamp (the estimate's start)",
        unit="s",
        range=(0.0, 0.1),
    )
    scene_image_delay: float = setting(
        0.0,
        "the scene camera's delay from an image's exposure to its stamp (the estimate's start)",
        unit="s",
        range=(0.0, 0.2),
    )
    estimate_image_delays: bool = setting(
        True, "estimate both cameras' delays from the leaves (image_delay.py); false: hold the values above"
    )
    # below the arm's ~1.8 m/s² along the row
    rendezvous_accel: float = setting(1.2, "braking of the rendezvous", unit="m/s²", range=(0.1, 10.0))
    # 12 with the hand-over (§9.10): the rendezvous then converges on the leaf itself; 6 before
    rendezvous_gain: float = setting(12.0, "linear zone of the rendezvous near its aim", unit="1/s", range=(0.1, 50.0))
    # The rendezvous goes on in TARGET, aimed by the eye-in-hand camera's view of the leaf, while the centroid is
    # further than this from s*; the servo then converges the rest (PLANNER_DECISIONS.md §9.10)
    handover_px: float = setting(
        20.0,
        "the rendezvous, aimed from the eye-in-hand view, goes on while the centroid is further than this "
        "from s*; then the visual servo (0: the servo from the first whole view)",
        unit="px",
        range=(0.0, 500.0),
    )
    # 0.09 d at the spray height (the spray's tolerance: 0.1 d = 20 px); PLANNER_DECISIONS.md §9.11
    respray_px: float = setting(
        18.0,
        "during a spray, a centroid further than this from s* closes the nozzle and the leaf is converged on and "
        "sprayed anew (0: never)",
        unit="px",
        range=(0.0, 500.0),
    )
    # A twist acts a latency after its frame, the nozzle's closing too: the frame before the spray's end turns the
    # arm to the next crop, which then leaves the leaf a frame before the nozzle closes (~1 mm at the arm's
    # 1.8 m/s²). 61 against 57 of 100 leaves at 330-370 mm/s; two frames: 59, more sprays off the centroid
    # (PLANNER_DECISIONS.md §9.14)
    release_lead: float = setting(
        0.034,
        "the twist turns to the next crop this long before the spray ends (0: on the frame it ends)",
        unit="s",
        range=(0.0, 0.2),
    )
    max_sprays: int = 3  # sprays per crop, the ones cut short by `respray_px` included
    # the measured latency (`measured_latency`, set by the shell: the frame -> command time plus the driver's
    # measured command -> effect delay) once there is one; `latency` until then
    measure_latency: bool = setting(
        True, "use the measured frame -> effect latency for the rendezvous' prediction (`latency` until there is one)"
    )
    plan_alpha1: float = 0.0  # α1 of the plans this task makes (0: the PotentialFieldParams' own)
    plan_step_max: float = 0.0  # ε_max of the plans, m (0: the PotentialFieldParams' own)
    acquire_gate: float = 0.45  # image fraction: a blob further than this from the crop's predicted pixel is not it
    default_diameter: float = setting(
        0.045, "leaf diameter when the scene camera gives none", unit="m", range=(0.005, 0.5)
    )
    forget_after: float = 10.0  # s without a sighting before a crop is dropped from memory
