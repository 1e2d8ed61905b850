"""``[faults]``: injected sensor and wheel faults, all off by default."""

from __future__ import annotations

import dataclasses
import math

from graphloc.config.ranges import (
    MAX_GHOST_RATE,
    MAX_STOPS,
    check_in,
)
from graphloc.errors import FieldError

__all__ = ["FaultsConfig"]


@dataclasses.dataclass(frozen=True)
class FaultsConfig:
    """Injected faults, all off by default (see ``graphloc.sensing.faults``).

    Steps are stop indices (0 is the start pose); a negative step turns a fault off.

    Attributes
    ----------
    dropout_start_step, dropout_steps
        The sonar returns nothing for ``dropout_steps`` stops from ``dropout_start_step``.
        ``dropout_start_step`` in ``[-1e6, 1e6]``, ``dropout_steps`` in ``[0, 1e6]``.
    ghost_rate
        Mean number of ghost walls (multipath: a real wall seen mirrored about another,
        at a longer range) added to each sweep's features, in [0, 100].
        ``ghost_rate`` in ``[0, 100]``.
    ghost_start_step, ghost_end_step
        The stops whose sweeps receive ghosts, inclusive (``ghost_end_step = -1``: to the
        last stop). ``ghost_start_step`` in ``[1, 1e6]``, ``ghost_end_step`` in ``[-1, 1e6]``.
    misclassification_rate
        Probability that a feature's class is flipped (wall reported as corner and back),
        in [0, 1]. ``misclassification_rate`` in ``[0, 1]``.
    misclassification_start_step, misclassification_end_step
        The stops whose features may be flipped, inclusive (``-1``: to the last stop).
        ``misclassification_start_step`` in ``[1, 1e6]``,
        ``misclassification_end_step`` in ``[-1, 1e6]``.
    slip_step, slip_m, slip_rad
        Wheel slip: at ``slip_step`` the odometry increment gains a forward error of
        ``slip_m`` metres and a heading error of ``slip_rad`` radians that the robot did
        not move.
        ``slip_step`` in ``[-1e6, 1e6]``, ``slip_m`` in ``[-100, 100]``,
        ``slip_rad`` in ``[-pi, pi]``.
    kidnap_step, kidnap_skip_steps
        Kidnapping: before ``kidnap_step`` the robot is carried ``kidnap_skip_steps`` stops
        ahead along its path; odometry reports only the ordinary step.
        ``kidnap_step`` in ``[-1e6, 1e6]``, ``kidnap_skip_steps`` in ``[0, 1e6]``.
    """

    dropout_start_step: int = -1
    dropout_steps: int = 0
    ghost_rate: float = 0.0
    ghost_start_step: int = 1
    ghost_end_step: int = -1
    misclassification_rate: float = 0.0
    misclassification_start_step: int = 1
    misclassification_end_step: int = -1
    slip_step: int = -1
    slip_m: float = 0.0
    slip_rad: float = 0.0
    kidnap_step: int = -1
    kidnap_skip_steps: int = 0

    def __post_init__(self) -> None:
        for name in ("dropout_start_step", "slip_step", "kidnap_step"):
            check_in(name, getattr(self, name), -MAX_STOPS, MAX_STOPS)
        for name in ("ghost", "misclassification"):
            check_in(f"{name}_start_step", getattr(self, f"{name}_start_step"), 1, MAX_STOPS)
            check_in(f"{name}_end_step", getattr(self, f"{name}_end_step"), -1, MAX_STOPS)
        check_in("dropout_steps", self.dropout_steps, 0, MAX_STOPS)
        check_in("kidnap_skip_steps", self.kidnap_skip_steps, 0, MAX_STOPS)
        check_in("ghost_rate", self.ghost_rate, 0.0, MAX_GHOST_RATE)
        check_in("misclassification_rate", self.misclassification_rate, 0.0, 1.0)
        check_in("slip_m", self.slip_m, -100.0, 100.0)
        check_in("slip_rad", self.slip_rad, -math.pi, math.pi)
        if self.dropout_steps > 0 and self.dropout_start_step < 1:
            raise FieldError("dropout_start_step", "must be >= 1 when dropout_steps > 0")
        if self.kidnap_step == 0:
            raise FieldError("kidnap_step", "must be >= 1 (step 0 is the start pose)")
        if self.kidnap_step > 0 and self.kidnap_skip_steps < 1:
            raise FieldError("kidnap_skip_steps", "must be >= 1 when kidnap_step is set")
        for name in ("ghost", "misclassification"):
            first, last = getattr(self, f"{name}_start_step"), getattr(self, f"{name}_end_step")
            if first < 1:
                raise FieldError(
                    f"{name}_start_step", f"must be >= 1 (step 0 is the start pose), got {first}"
                )
            if last != -1 and last < first:
                raise FieldError(
                    f"{name}_end_step",
                    f"must be -1 (to the last stop) or >= {name}_start_step ({first}), got {last}",
                )

    @property
    def any_active(self) -> bool:
        """Whether any fault is switched on."""
        return (
            self.dropout_steps > 0
            or self.ghost_rate > 0
            or self.misclassification_rate > 0
            or (self.slip_step > 0 and (self.slip_m != 0 or self.slip_rad != 0))
            or self.kidnap_step > 0
        )
