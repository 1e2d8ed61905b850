"""The compiled fast paths, or ``None`` where this install has no C build.

``graphloc/_kernels.c`` is compiled when graphloc is installed (``hatch_build.py``). Each of
its functions mirrors a Python/NumPy reference in the module that owns the step:

- ``check_features``: :func:`graphloc.measurements.stack_features`'s validity test;
- ``multipath``: :func:`graphloc.estimators.kidnap.multipath_candidates`;
- ``collapse_lines``: :func:`factors.line_priors.collapse_line_measurements`;
- ``line_variable_error``: :func:`factors.line_variable_factors.stacked_line_variable_error`;
- ``associate``: :func:`graphloc.association.gate.associate`.

Callers take ``COMPILED`` when it is not ``None`` and the reference otherwise; the tests
hold each pair to the same results. ``GRAPHLOC_PURE_PYTHON=1`` in the environment, read at
import, runs the references even where the build exists.
"""

from __future__ import annotations

import os
import warnings
from types import ModuleType

__all__ = ["API_VERSION", "COMPILED", "available"]

#: The interface the Python side calls; a build reporting another is stale and not used.
API_VERSION = 2


def _load() -> ModuleType | None:
    if os.environ.get("GRAPHLOC_PURE_PYTHON", "") not in ("", "0"):
        return None
    try:
        from graphloc import _kernels
    except ImportError:  # no C compiler at install time: the references run
        return None
    if getattr(_kernels, "API_VERSION", None) != API_VERSION:
        warnings.warn(
            "graphloc: the compiled fast path is stale (reinstall graphloc to rebuild it); "
            "running the Python references",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    return _kernels


#: The compiled extension module ``graphloc._kernels``, or ``None`` (the references run).
COMPILED: ModuleType | None = _load()


def available() -> bool:
    """Whether the compiled fast paths are in use."""
    return COMPILED is not None
