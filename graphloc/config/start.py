"""``[start]``: what the estimators know of the start pose."""

from __future__ import annotations

import dataclasses

from graphloc.config.ranges import check_in

__all__ = ["StartConfig"]


@dataclasses.dataclass(frozen=True)
class StartConfig:
    """What the estimators know of the start pose (the ``[start]`` table).

    Attributes
    ----------
    known
        ``true`` (default): from the true pose perturbed by the prior; ``false``: the map only.
    declare_weight
        Share of the weight that declares a hypothesis the pose. ``declare_weight`` in
        ``[0.5, 1)``.
    relocalize
        After a declared kidnapping, find the pose again from the sweeps (``false``: stay lost).
    """

    known: bool = True
    declare_weight: float = 0.99
    relocalize: bool = False

    def __post_init__(self) -> None:
        check_in("declare_weight", self.declare_weight, 0.5, 1.0, hi_open=True)
