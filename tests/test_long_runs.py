"""Whole-run solves of long runs do not depend on the main thread's stack.

GTSAM recurses one frame per pose when it eliminates or frees a chain; a 100,000-pose run
overflowed the default 8 MB stack and the process died. The same overflow shows at 6,000
poses under a 256 KB stack, which is what these tests use: ``finish`` must complete.
"""

from __future__ import annotations

import resource
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import sys
    from graphloc import estimators
    from graphloc.config import EstimatorsConfig
    from graphloc.sensing import synthetic as syn
    config = EstimatorsConfig()
    est = estimators.create(sys.argv[1], syn.octagon_map(), config, sonar=syn.OCTAGON_SONAR)
    est.initialize(syn.octagon_loop_poses(0), config.initial_covariance)
    for d in syn.octagon_loop_steps(6000):
        est.step(d)
    print(est.finish().poses.shape)
    """
)


def _small_stack() -> None:
    _, hard = resource.getrlimit(resource.RLIMIT_STACK)
    resource.setrlimit(resource.RLIMIT_STACK, (256 * 1024, hard))


@pytest.mark.parametrize("name", ["isam2", "batch"])
def test_finish_of_a_long_run_survives_a_small_main_stack(name):
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT, name],
        capture_output=True,
        text=True,
        preexec_fn=_small_stack,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-500:]
    assert proc.stdout.strip() == "(6000, 3)"
