"""Whole-run solves in a thread with a deep stack (iSAM2's and batch's ``finish``).

GTSAM frees and eliminates a whole graph recursively, one stack frame per pose on a chain;
:func:`with_deep_stack` gives such a solve a thread whose stack is deep enough.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")

__all__ = ["SOLVE_STACK_BYTES", "with_deep_stack"]


#: Stack of the thread a whole-run solve runs in (reserved, touched only as deep as used).
SOLVE_STACK_BYTES = 1 << 30


#: ``threading.stack_size`` is process-wide: one setter at a time (dask runs trials in threads).
_STACK_LOCK = threading.Lock()


def with_deep_stack(fn: Callable[[], T]) -> T:
    """Run ``fn()`` in a thread with a ``SOLVE_STACK_BYTES`` stack and return its result.

    GTSAM recurses along the elimination tree when it eliminates or frees a whole graph,
    one frame per pose on a chain: a run of 100,000 poses overflows the main thread's
    default 8 MB stack (the process dies, no exception). The online steps touch a few
    cliques and need none of this; the whole-run solves at ``finish`` do.

    Parameters
    ----------
    fn
        The solve, without arguments.

    Returns
    -------
    T
        What ``fn`` returned.

    Raises
    ------
    BaseException
        Whatever ``fn`` raised, re-raised in the calling thread. Where the system refuses
        a thread with that stack (an address-space limit), ``fn`` runs in the calling
        thread instead.
    """
    out: list[tuple[bool, object]] = []

    def target() -> None:
        try:
            out.append((True, fn()))
        except BaseException as exc:  # handed back to the caller
            out.append((False, exc))

    with _STACK_LOCK:
        try:
            old = threading.stack_size(SOLVE_STACK_BYTES)
        except (ValueError, RuntimeError):  # stack size not settable here
            return fn()
        try:
            # A daemon: a Ctrl-C in the caller does not wait for the solve to end.
            worker = threading.Thread(target=target, name="graphloc-solve", daemon=True)
            worker.start()
        except RuntimeError:  # the stack could not be reserved
            worker = None
        finally:
            threading.stack_size(old)
    if worker is None:
        return fn()
    worker.join()
    ok, value = out[0]
    if not ok:
        raise value
    return value  # type: ignore[return-value]
