"""Replay a run's Rerun recording: in the viewer, or rendered headless to a PNG.

Without a screenshot path the recording opens in the Rerun viewer that ships inside the
``rerun-sdk`` wheel, in the foreground, until the user closes it; with a step, the viewer
opens paused at that step (set through its viewer-control server, as below).

With a screenshot path nothing is shown on screen. The same viewer binary runs with
``--headless``: it draws through an offscreen ``egui_kittest`` harness on ``wgpu``, and
keeps its gRPC viewer-control server, which ``rerun.experimental.ViewerClient`` drives:

1. start ``rerun --headless --bind 127.0.0.1 --port P --window-size WxH`` in its own
   process group, and connect to ``rerun+http://127.0.0.1:P/proxy``;
2. open the ``.rrd`` and wait until it has loaded;
3. collapse the blueprint and selection panels (the recording's own views are kept);
4. move the time cursor to step K of the timeline ``step`` and pause playback (default:
   the recording's featured step, ``run/featured_step``, where every kind of thing the
   views draw is on screen; the last step for a recording without one);
5. let the viewer settle: paint small frames until two in a row are identical (data
   loaded, start-up notifications expired), then take the full-size screenshot;
6. write the PNG atomically, then quit the viewer and reap its whole process group.

Running the viewer process, and whether this machine can render at all
(:func:`~graphloc.outputs.viewer.rendering_available`), is :mod:`graphloc.outputs.viewer`.

Checking the ``.rrd`` file itself is :mod:`graphloc.outputs.recording_check`.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from pathlib import Path
from typing import Any

from graphloc.atomic import write_bytes
from graphloc.errors import GraphlocError
from graphloc.outputs.entities import FEATURED_STEP, TIMELINE
from graphloc.outputs.recording_check import check_recording
from graphloc.outputs.viewer import PNG_MAGIC, Viewer, viewer_executable, vulkan_problem

__all__ = ["featured_step", "replay"]

# Frames painted at most while waiting for the viewer to settle before the screenshot.
MAX_SETTLE_FRAMES = 40


# ---------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------


def featured_step(rrd_path: str | Path) -> int | None:
    """The step a recording opens on by default (``run/featured_step``), or ``None``.

    Parameters
    ----------
    rrd_path
        A checked recording (:func:`~graphloc.outputs.recording_check.check_recording`).
    """
    from rerun.chunk import RrdReader

    for chunk in RrdReader(Path(rrd_path)).stream().to_chunks():
        if chunk.entity_path != f"/{FEATURED_STEP}":
            continue
        values = chunk.to_record_batch().column("step_index").to_pylist()
        flat = [v for row in values if row for v in row]
        return int(flat[-1]) if flat else None
    return None


def _load(viewer: Viewer, rrd: Path) -> tuple[Any, Any]:
    """Open ``rrd`` in the viewer; return its recording and timeline once fully loaded."""
    client = viewer.client
    opened = client.open(str(rrd))
    if not opened.store_ids:
        raise GraphlocError("the Rerun viewer could not open the recording", path=rrd)
    store_id = opened.store_ids[0]
    while True:
        state = client.get_state()
        recording = next((r for r in state.recordings if r.store_id == store_id), None)
        if not state.loading and recording is not None:
            timeline = next((t for t in recording.timelines if t.name == TIMELINE), None)
            if timeline is None or timeline.start is None or timeline.end is None:
                raise GraphlocError(f"the recording has no timeline {TIMELINE!r}", path=rrd)
            return recording, timeline
        viewer.check_alive()
        if time.monotonic() > viewer.deadline:
            raise GraphlocError("the Rerun viewer did not finish loading in time", path=rrd)
        time.sleep(0.1)


def _go_to_step(viewer: Viewer, rrd: Path, step: int | None) -> tuple[Any, int]:
    """Load ``rrd``, move the time cursor to ``step`` and pause.

    Without a step: the recording's featured step if it has one inside its steps, else
    the last.
    """
    recording, timeline = _load(viewer, rrd)
    first, last = int(timeline.start), int(timeline.end)
    k = step
    if k is None:
        featured = featured_step(rrd)
        k = featured if featured is not None and first <= featured <= last else last
    if not first <= k <= last:
        raise GraphlocError(
            f"step {k} is outside the recording's steps {first}..{last}", path=rrd, field="step"
        )
    viewer.client.set_time(TIMELINE, sequence=k, play_state="paused", recording=recording.store_id)
    return recording, k


def _collapse_side_panels(client: Any, store_id: str) -> None:
    """Collapse the blueprint and selection panels and shrink the time panel to its bar.

    The recording's own blueprint (views, layout) is read and written back with only the
    panel states changed, so the picture shows the recording's views at full size.
    """
    blueprint = client.get_blueprint(store_id=store_id).blueprint
    for panel in ("blueprint_panel", "selection_panel"):
        blueprint.setdefault(f"/{panel}", {}).setdefault("PanelBlueprint", {})["state"] = (
            "Collapsed"
        )
    time_panel = blueprint.setdefault("/time_panel", {}).setdefault("TimePanelBlueprint", {})
    time_panel["state"] = "Collapsed"
    client.set_blueprint(blueprint, store_id=store_id)


def _settle(viewer: Viewer) -> None:
    """Paint small frames until two in a row are identical.

    Start-up notifications fade out per painted frame, not per second, and an idle
    headless viewer paints about once a second, so the frames are asked for.
    """
    previous = b""
    for _ in range(MAX_SETTLE_FRAMES):
        frame = viewer.client.take_screenshot(max_size=256)
        if frame == previous or time.monotonic() > viewer.deadline:
            return
        previous = frame


def _render(rrd: Path, png: Path, step: int | None, timeout_s: float) -> Path:
    exe = viewer_executable()
    if exe is None:
        raise GraphlocError("the Rerun viewer binary is missing from the rerun-sdk installation")
    if sys.platform.startswith("linux"):
        problem = vulkan_problem()
        if problem is not None:
            raise GraphlocError(f"cannot render headless: {problem}", path=png)
    with Viewer(exe, headless=True, timeout_s=timeout_s) as viewer:
        recording, k = _go_to_step(viewer, rrd, step)
        client = viewer.client
        with contextlib.suppress(RuntimeError):
            # Cosmetic only: if the viewer rejects the blueprint, render with its panels.
            _collapse_side_panels(client, recording.store_id)
        _settle(viewer)
        state = client.get_state()
        now = next((r for r in state.recordings if r.store_id == recording.store_id), None)
        if now is None or now.current_timeline != TIMELINE or now.current_time != k:
            raise GraphlocError(f"the Rerun viewer did not move to step {k}", path=rrd)
        image = client.take_screenshot()
    if not image.startswith(PNG_MAGIC):
        raise GraphlocError("the Rerun viewer returned no PNG image", path=rrd)
    try:
        write_bytes(png, image)
    except OSError as err:
        raise GraphlocError(
            f"cannot write the screenshot ({err.strerror or err})", path=png
        ) from None
    return png


def _show(rrd: Path, step: int | None, timeout_s: float) -> None:
    """Show ``rrd`` in the Rerun viewer, in the foreground, until the user closes it."""
    exe = viewer_executable()
    if exe is None:
        raise GraphlocError("the Rerun viewer binary is missing from the rerun-sdk installation")
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise GraphlocError(
            "no display (neither DISPLAY nor WAYLAND_DISPLAY is set); "
            "use --screenshot PNG to render headless",
            path=rrd,
        )
    with Viewer(exe, headless=False, timeout_s=timeout_s) as viewer:
        _go_to_step(viewer, rrd, step)
        try:
            viewer.wait_closed()
        except KeyboardInterrupt:
            # Ctrl-C in the terminal is a way to close a foreground viewer: leaving the
            # block quits it (it has its own process group, so it never saw the signal).
            return


def replay(
    rrd_path: str | Path,
    screenshot: str | Path | None = None,
    step: int | None = None,
    *,
    timeout_s: float = 60.0,
) -> Path | None:
    """Open a recording in the Rerun viewer, or render it headless to a PNG at a step.

    Parameters
    ----------
    rrd_path
        The run's ``.rrd`` recording.
    screenshot
        Where to write the PNG. ``None`` opens the interactive viewer instead and returns
        when the user closes it.
    step
        The step of timeline ``step`` to show, paused (default: the recording's featured
        step, one where the views show everything they draw; else the last step).
    timeout_s
        Longest time the viewer may take to start and load the recording, plus (headless)
        to render, in seconds.

    Returns
    -------
    Path | None
        The PNG written, or ``None`` for the interactive viewer.

    Raises
    ------
    GraphlocError
        The file is missing, not a Rerun recording or truncated; the step is out of range;
        the PNG cannot be written; there is no display for the interactive viewer; or the
        platform cannot render (naming why).
    """
    rrd = check_recording(rrd_path)
    if step is not None and (isinstance(step, bool) or not isinstance(step, int) or step < 0):
        raise GraphlocError(f"step must be a non-negative integer, got {step!r}", field="step")
    if screenshot is None:
        _show(rrd, step, timeout_s)
        return None
    png = Path(screenshot)
    if png.suffix.lower() != ".png":
        raise GraphlocError("the screenshot must be a .png file", path=png)
    if not png.parent.is_dir():
        raise GraphlocError("the screenshot's folder does not exist", path=png)
    if not os.access(png.parent, os.W_OK):
        raise GraphlocError("cannot write in the screenshot's folder", path=png)
    return _render(rrd, png, step, timeout_s)
