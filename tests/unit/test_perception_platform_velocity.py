"""The platform's velocity from the crop tracks (spray_perception.platform_velocity) on constructed track
histories."""

from collections import deque

import numpy as np
import pytest

from spray_perception.crop_tracking import CropTrack
from spray_perception.platform_velocity import VelocityFitConfig, fit_platform_velocity


def test_velocity_fit_rejects_a_jolt_outlier():
    cfg = VelocityFitConfig()
    tracks = []
    for i in range(3):
        tr = CropTrack(i, np.zeros(3), 0.0, 0.0, 1, 0.001, 0.001)
        tr.history = deque((t, 1.0 + 0.5 * i - 0.2 * t, 0.01 * i) for t in np.arange(0.0, 0.55, 0.1))
        tracks.append(tr)
    # A jolt displaces every crop by 3 cm in one frame.
    t_j = 0.3
    for tr in tracks:
        tr.history = type(tr.history)((t, x + (0.03 if abs(t - t_j) < 1e-9 else 0.0), y) for t, x, y in tr.history)
    est = fit_platform_velocity(tracks, 0.5, cfg)
    assert est is not None and est.valid
    assert est.velocity[0] == pytest.approx(0.2, rel=1e-6)
    assert abs(est.velocity[1]) < 1e-9
