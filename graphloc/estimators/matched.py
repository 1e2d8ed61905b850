r"""The step's matched measurements as the arrays of the stacked measurement model.

An :class:`~graphloc.association.gate.Association` pairs features with map walls and corners;
the EKF's stacked update and the graphs' factors read those pairs as arrays: the matched
map lines with their wall measurements and covariances, the matched corner points with
theirs. A filter keeps the map out of its state, so with a map-line covariance ``C_W`` each
wall measurement's covariance gains the map's share (the source paper's eq. 5) at the
predicted pose:

.. math::

    R' = R + J_{z,line} C_W J_{z,line}ᵀ.
"""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np

from factors.lines import predict_lines
from graphloc.association.gate import Association
from graphloc.measurements import Feature, FeatureStack, as_stack

__all__ = ["measurement_arrays"]


def measurement_arrays(
    association: Association,
    features: Sequence[Feature] | FeatureStack,
    world_map,
    C_line: np.ndarray | None = None,
    pose: gtsam.Pose2 | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The matched measurements as arrays for the stacked model.

    Parameters
    ----------
    association
        The step's association.
    features
        The step's features, or their ``FeatureStack`` (``StepData.feature_stack``: no
        re-stacking).
    world_map
        The ``LineMap``.
    C_line, pose
        With a map-line covariance, each line's covariance gains ``J_z_line C_W J_z_lineᵀ``
        evaluated at ``pose`` (eq. 5; used by the filter, which keeps the map out of its
        state).

    Returns
    -------
    wall_idx, lines (k, 2), z (k, 2), cov (k, 2, 2), corners (m, 2), z_c (m, 2), cov_c (m, 2, 2)
    """
    stack = as_stack(features)
    w = association.is_wall
    rows_w, rows_c = association.stack_rows[w], association.stack_rows[~w]
    wall_idx = association.map_index[w]
    lines = world_map.lines[wall_idx]
    z, cov = stack.z[rows_w], stack.covariance[rows_w]
    if C_line is not None and len(wall_idx):
        _, _, J_line = predict_lines(pose.x(), pose.y(), pose.theta(), lines)
        cov = cov + J_line @ C_line @ J_line.transpose(0, 2, 1)
    pts = world_map.corner_points[association.map_index[~w]].reshape(-1, 2)
    return wall_idx, lines, z, cov, pts, stack.z[rows_c], stack.covariance[rows_c]
