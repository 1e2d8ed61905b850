"""One sonar sweep as the receiver reports it, and the check of a sweep from user data.

A :class:`Scan` holds, per bearing of a 360° sweep, the beam axis in the sensor frame
(radians), the range of the nearest detected echo (metres, NaN when none) and its
amplitude (receiver units, 0 when none), plus the ground truth of what produced it
(``SOURCE_*`` codes and the wall or corner index; all "none" for real data). The
simulator (:mod:`graphloc.sensing.sonar`) builds scans directly; :meth:`Scan.from_arrays`
validates data from elsewhere and raises :class:`~graphloc.errors.GraphlocError`
naming the offending element.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from graphloc.errors import GraphlocError

__all__ = [
    "SOURCE_CORNER",
    "SOURCE_NONE",
    "SOURCE_SPURIOUS",
    "SOURCE_WALL",
    "Scan",
]

# Codes of Scan.source_kind: what produced each bearing's echo (ground truth).
SOURCE_NONE = 0
SOURCE_WALL = 1
SOURCE_CORNER = 2
SOURCE_SPURIOUS = 3


@dataclass(frozen=True)
class Scan:
    """One 360° sweep as the receiver reports it.

    A bearing without an echo has ``range_m = NaN`` and ``amplitude = 0``.

    Attributes
    ----------
    bearings_rad
        ``(n,)`` beam axis of each step in the sensor frame, radians.
    range_m
        ``(n,)`` range of the nearest detected echo, metres; NaN when none.
    amplitude
        ``(n,)`` its amplitude (receiver units, the scale of ``A0``); 0 when none.
    source_kind
        ``(n,)`` int, ground truth of what produced the echo: 0 none, 1 wall, 2 corner,
        3 spurious (all 0 for real data).
    source_index
        ``(n,)`` int, index of the wall (kind 1) or corner (kind 2) in the map, else -1.
    time_s
        ``(n,)`` time of each ping relative to the sweep's middle, seconds, for a sweep
        taken while moving; ``None`` for a sweep at a stop.
    """

    bearings_rad: np.ndarray
    range_m: np.ndarray
    amplitude: np.ndarray
    source_kind: np.ndarray
    source_index: np.ndarray
    time_s: np.ndarray | None = None

    @property
    def n_bearings(self) -> int:
        """Number of bearings in the sweep."""
        return int(self.bearings_rad.shape[0])

    @classmethod
    def from_arrays(
        cls,
        bearings_rad: Any,
        range_m: Any,
        amplitude: Any,
        source_kind: Any = None,
        source_index: Any = None,
    ) -> Scan:
        """A validated scan from user data (a log of a real sensor, a test).

        Parameters
        ----------
        bearings_rad, range_m, amplitude
            Equal-length 1-D sequences; see the class attributes. ``range_m`` may be NaN
            only where ``amplitude`` is 0 (no echo).
        source_kind, source_index
            Optional ground truth; zeros and -1 when omitted.

        Raises
        ------
        GraphlocError
            Naming the field (``range_m[17]``) on a wrong shape, a non-finite bearing, a
            negative, zero or infinite range, a NaN range with a positive amplitude, or a
            negative or non-finite amplitude.
        """
        arrays = {}
        for name, value in (
            ("bearings_rad", bearings_rad),
            ("range_m", range_m),
            ("amplitude", amplitude),
        ):
            try:
                a = np.array(value, dtype=float)
            except (TypeError, ValueError):
                raise GraphlocError("must be a sequence of numbers", field=name) from None
            if a.ndim != 1 or a.shape[0] < 1:
                raise GraphlocError(
                    f"must be a non-empty 1-D array, got shape {a.shape}", field=name
                )
            arrays[name] = a
        n = arrays["bearings_rad"].shape[0]
        for name in ("range_m", "amplitude"):
            if arrays[name].shape[0] != n:
                raise GraphlocError(
                    f"has {arrays[name].shape[0]} values, bearings_rad has {n}", field=name
                )
        b, r, a = arrays["bearings_rad"], arrays["range_m"], arrays["amplitude"]

        def fail(name: str, mask: np.ndarray, what: str, values: np.ndarray) -> None:
            i = int(np.flatnonzero(mask)[0])
            raise GraphlocError(f"{what}, got {values[i]}", field=f"{name}[{i}]")

        if not np.all(np.isfinite(b)):
            fail("bearings_rad", ~np.isfinite(b), "must be finite", b)
        if not np.all(np.isfinite(a) & (a >= 0)):
            fail("amplitude", ~(np.isfinite(a) & (a >= 0)), "must be finite and >= 0", a)
        nan_r = np.isnan(r)
        bad_r = ~nan_r & ~(np.isfinite(r) & (r > 0))
        if np.any(bad_r):
            fail("range_m", bad_r, "must be finite and > 0 (NaN for no echo)", r)
        orphan = nan_r & (a > 0)
        if np.any(orphan):
            i = int(np.flatnonzero(orphan)[0])
            raise GraphlocError(
                f"is NaN but amplitude[{i}] = {a[i]} reports an echo", field=f"range_m[{i}]"
            )
        kind = (
            np.zeros(n, dtype=np.int8)
            if source_kind is None
            else np.asarray(source_kind, dtype=np.int8)
        )
        index = (
            np.full(n, -1, dtype=np.int32)
            if source_index is None
            else np.asarray(source_index, dtype=np.int32)
        )
        for name, arr in (("source_kind", kind), ("source_index", index)):
            if arr.shape != (n,):
                raise GraphlocError(f"must have shape ({n},), got {arr.shape}", field=name)
        return cls(b, r, a, kind, index)
