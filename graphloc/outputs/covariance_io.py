"""Each estimator's per-step pose covariance in the run folder: ``covariances.json``.

One JSON document (``schema_version`` 1) beside the TUM files, row for row with them:

.. code-block:: json

    {
      "schema_version": 1,
      "frame": "body",
      "order": ["x_m", "y_m", "theta_rad"],
      "estimators": {
        "ekf": {"t": [0, 1, ...], "covariance": [[[xx, xy, xθ], [yx, yy, yθ], [θx, θy, θθ]], ...]}
      }
    }

``t`` is the stamp of the same row of ``<estimator>.tum`` (the step index), ``covariance``
the 3x3 covariance of that row's pose (the final estimate: smoothed for the smoothers) in
GTSAM's Pose2 *body* tangent, ``retract(δ) = x ⊕ Exp(δ)`` with
``δ = [dx_body_m, dy_body_m, dθ_rad]`` (DESIGN.md §2). Its world-frame form is
``blockdiag(R(θ), 1) P blockdiag(R(θ), 1)ᵀ`` with θ the row's heading
(:func:`graphloc.outputs.bag_export.world_covariance_6x6` places it in ROS's 6x6).
Numbers are written as the shortest text that reads back to the same double, so a
reader gets the run's covariances exactly; a value that is not finite is ``null``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graphloc.errors import GraphlocError

__all__ = ["COVARIANCE_FILE", "SCHEMA_VERSION", "RunCovariances", "read_covariances"]

COVARIANCE_FILE = "covariances.json"
SCHEMA_VERSION = 1


def _number(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


@dataclass(frozen=True, eq=False)
class RunCovariances:
    """The per-step body-tangent covariances of a run's estimators.

    Attributes
    ----------
    times_s
        Per estimator, ``(n,)`` the stamps (the rows of its TUM file), seconds.
    covariances
        Per estimator, ``(n, 3, 3)`` Pose2 body-tangent covariances, order ``[x, y, θ]``
        (metres, radians).
    """

    times_s: Mapping[str, np.ndarray]
    covariances: Mapping[str, np.ndarray]

    @classmethod
    def from_localizations(cls, localizations: Mapping[str, Any]) -> RunCovariances:
        """The final covariances of each :class:`~graphloc.estimators.localization.Localization`,
        stamped as :func:`graphloc.outputs.trajectory_io.format_tum` stamps its rows."""
        times, covs = {}, {}
        for name, loc in localizations.items():
            c = np.asarray(loc.covariances, dtype=float).reshape(-1, 3, 3)
            times[name] = np.arange(c.shape[0], dtype=float)
            covs[name] = c
        return cls(times, covs)

    def to_dict(self) -> dict[str, Any]:
        """The JSON document (see the module notes)."""
        estimators = {}
        for name, c in self.covariances.items():
            t = self.times_s[name]
            estimators[name] = {
                "t": [int(v) if float(v).is_integer() else _number(v) for v in t.tolist()],
                "covariance": [
                    [[_number(v) for v in row] for row in m] for m in np.asarray(c).tolist()
                ],
            }
        return {
            "schema_version": SCHEMA_VERSION,
            "frame": "body",
            "order": ["x_m", "y_m", "theta_rad"],
            "estimators": estimators,
        }

    @classmethod
    def from_dict(cls, doc: Any, path: Path | None = None) -> RunCovariances:
        """Read :meth:`to_dict`'s document back.

        Raises
        ------
        GraphlocError
            Naming ``path`` and the field, for a document of another version or shape.
        """

        def bad(field: str, what: str) -> GraphlocError:
            return GraphlocError(what, path=path, field=field)

        if not isinstance(doc, dict):
            raise bad("schema_version", "not a covariance document (expected a JSON object)")
        if doc.get("schema_version") != SCHEMA_VERSION:
            raise bad(
                "schema_version",
                f"is {doc.get('schema_version')!r}; this graphloc reads {SCHEMA_VERSION}",
            )
        if doc.get("frame") != "body":
            raise bad("frame", f"is {doc.get('frame')!r}; expected 'body'")
        entries = doc.get("estimators")
        if not isinstance(entries, dict):
            raise bad("estimators", "missing or not an object")
        times, covs = {}, {}
        for name, entry in entries.items():
            field = f"estimators.{name}"
            try:
                t = np.asarray(entry["t"], dtype=float).reshape(-1)
                raw = entry["covariance"]
                c = np.array(
                    [[[math.nan if v is None else v for v in row] for row in m] for m in raw],
                    dtype=float,
                ).reshape(-1, 3, 3)
            except (KeyError, TypeError, ValueError) as err:
                raise bad(field, f"not a list of stamps and 3x3 matrices ({err})") from None
            if c.shape[0] != t.shape[0]:
                raise bad(field, f"{t.shape[0]} stamps but {c.shape[0]} covariances")
            times[name], covs[name] = t, c
        return cls(times, covs)


def read_covariances(path: str | Path) -> RunCovariances:
    """Read a run folder's ``covariances.json``.

    Raises
    ------
    GraphlocError
        If the file cannot be read or is not a covariance document (naming it and the
        field).
    """
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as err:
        raise GraphlocError(f"cannot read the covariances ({err})", path=p) from None
    except ValueError as err:
        raise GraphlocError(f"not JSON ({err})", path=p) from None
    return RunCovariances.from_dict(doc, p)
