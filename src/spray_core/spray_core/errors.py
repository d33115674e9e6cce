"""Errors raised by the algorithm core. All are ValueErrors, so a caller may catch either."""


class InvalidInputError(ValueError):
    """An input is malformed: wrong shape, non-finite values, impossible geometry."""


class StaleInputError(InvalidInputError):
    """An input is well formed but too old to act on (it answers a frame older than the bound)."""


class NoTargetError(ValueError):
    """The image holds no target (empty mask, zero area)."""


class UnreachableError(ValueError):
    """A pose lies outside the arm's workspace or joint ranges."""


def require_finite(name: str, value) -> None:
    """Raise InvalidInputError when `value` (scalar or array) holds NaN or infinity."""
    import numpy as np

    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(f"{name} has non-finite values: {arr!r}")
