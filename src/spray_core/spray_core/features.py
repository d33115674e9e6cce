"""The moment features' status codes, defined once: the values of spray_interfaces/MomentFeatures.msg's STATUS_*
constants (a unit test keeps them equal)."""

from __future__ import annotations

import enum


class FeatureStatus(enum.IntEnum):
    """A MomentFeatures message's status."""

    OK = 0  # a leaf blob, all features valid
    NO_TARGET = 1  # no leaf blob (or a rejected image): every feature field is meaningless
    TOUCHES_BORDER = 2  # the blob touches the image border: moments are biased, use with care


STATUS_OK = FeatureStatus.OK
STATUS_NO_TARGET = FeatureStatus.NO_TARGET
STATUS_TOUCHES_BORDER = FeatureStatus.TOUCHES_BORDER
