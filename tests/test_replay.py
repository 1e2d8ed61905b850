"""Replay: bad inputs are refused by name; a headless render shows the chosen step."""

from __future__ import annotations

import io

import numpy as np
import psutil
import pytest
import rerun as rr
from PIL import Image

from graphloc.errors import GraphlocError
from graphloc.outputs import viewer as viewer_module
from graphloc.outputs.recording_check import RRD_MAGIC, check_recording
from graphloc.outputs.replay import replay
from graphloc.outputs.viewer import rendering_available

RED = (255, 0, 0)
GREEN = (0, 255, 0)
MARKER_STEP = 3  # the green marker exists from this step on
N_STEPS = 5


def _make_recording(path):
    """A small corridor: static walls, a red robot point per step, a green marker at step 3."""
    rec = rr.RecordingStream("graphloc_replay_test")
    rec.save(path)
    walls = [[[0.0, 0.0], [10.0, 0.0]], [[10.0, 0.0], [10.0, 4.0]], [[10.0, 4.0], [0.0, 4.0]]]
    rec.log("world/walls", rr.LineStrips2D(walls, colors=[200, 200, 200]), static=True)
    for k in range(N_STEPS):
        rec.set_time("step", sequence=k)
        rec.log("world/robot", rr.Points2D([[1.0 + 2.0 * k, 2.0]], radii=0.4, colors=[RED]))
        if k == MARKER_STEP:
            rec.log("world/marker", rr.Points2D([[8.0, 3.0]], radii=0.4, colors=[GREEN]))
        rec.log("metrics/error", rr.Scalars(0.1 * k))
    rec.flush()
    rec.disconnect()
    return path


def _pixels_near(image: np.ndarray, color: tuple[int, int, int], tol: int = 60) -> int:
    return int(np.all(np.abs(image.astype(int) - np.array(color)) <= tol, axis=-1).sum())


def _load_png(path) -> np.ndarray:
    data = path.read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return _make_recording(tmp_path_factory.mktemp("replay") / "run.rrd")


@pytest.fixture(scope="module")
def can_render():
    # Skips only when the viewer binary or Vulkan is missing; a viewer that is installed
    # but fails (say, does not start within 30 s) raises, and the tests using it fail.
    ok, why = rendering_available()
    if not ok:
        pytest.skip(f"headless rendering unavailable: {why}")


def test_a_broken_viewer_is_an_error_not_a_missing_renderer(monkeypatch, tmp_path):
    class ViewerThatNeverStarts:
        def __init__(self, *args, **kwargs):
            raise GraphlocError("the viewer did not start within 30 s", path=tmp_path / "rerun")

    monkeypatch.setattr(viewer_module, "viewer_executable", lambda: tmp_path / "rerun")
    monkeypatch.setattr(viewer_module, "vulkan_problem", lambda: None)
    monkeypatch.setattr(viewer_module, "Viewer", ViewerThatNeverStarts)
    with pytest.raises(GraphlocError, match="did not start"):
        rendering_available.__wrapped__()


def test_a_missing_vulkan_driver_is_a_reason(monkeypatch, tmp_path):
    monkeypatch.setattr(viewer_module, "viewer_executable", lambda: tmp_path / "rerun")
    monkeypatch.setattr(viewer_module, "vulkan_problem", lambda: "no Vulkan driver installed")
    monkeypatch.setattr(viewer_module.sys, "platform", "linux")
    assert rendering_available.__wrapped__() == (False, "no Vulkan driver installed")


def test_recording_is_accepted(recording):
    assert recording.read_bytes()[:4] == RRD_MAGIC
    assert check_recording(recording) == recording.resolve()


def test_missing_file_is_named(tmp_path):
    missing = tmp_path / "nope.rrd"
    with pytest.raises(GraphlocError, match="no such recording") as err:
        replay(missing, screenshot=tmp_path / "x.png")
    assert str(missing) in str(err.value)


def test_text_file_is_not_a_recording(tmp_path):
    text = tmp_path / "notes.rrd"
    text.write_text("this is not a recording\n")
    with pytest.raises(GraphlocError, match="not a Rerun recording") as err:
        replay(text)
    assert str(text) in str(err.value)


def test_truncated_recording_is_refused(recording, tmp_path):
    cut = tmp_path / "cut.rrd"
    data = recording.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(GraphlocError, match="truncated") as err:
        replay(cut, screenshot=tmp_path / "x.png")
    assert str(cut) in str(err.value)
    assert not (tmp_path / "x.png").exists()


def test_a_recording_cut_between_two_messages_is_refused(recording, tmp_path):
    # Only the end-of-stream footer is missing: every message left reads whole.
    cut = tmp_path / "cut.rrd"
    data = recording.read_bytes()
    assert data[-12:].startswith(b"RRF2FOOT")
    cut.write_bytes(data[:-12])
    with pytest.raises(GraphlocError, match="truncated"):
        replay(cut, screenshot=tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_viewer_without_a_display_says_so(recording, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(GraphlocError, match=r"no display.*--screenshot") as err:
        replay(recording)
    assert str(recording.resolve()) in str(err.value)


def test_bad_step_is_refused(recording, tmp_path):
    with pytest.raises(GraphlocError, match="non-negative integer"):
        replay(recording, screenshot=tmp_path / "x.png", step=-1)


def _children() -> set[int]:
    # Processes other tests started and keep (multiprocessing's resource tracker) are not
    # the viewer's: what matters is that a replay leaves none of its own.
    return {p.pid for p in psutil.Process().children(recursive=True)}


def test_screenshot_shows_the_chosen_step(recording, tmp_path, can_render):
    png = tmp_path / "step2.png"
    before = _children()
    assert replay(recording, screenshot=png, step=2) == png
    image = _load_png(png)
    assert image.shape[0] > 100 and image.shape[1] > 100
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50  # not one flat colour
    assert _pixels_near(image, RED) > 50  # the robot is drawn
    assert _pixels_near(image, GREEN) == 0  # the step-3 marker is not there yet
    assert [p.name for p in tmp_path.iterdir()] == ["step2.png"]  # no temporary left
    assert _children() <= before  # the viewer is gone


def test_screenshot_defaults_to_the_last_step(recording, tmp_path, can_render):
    png = tmp_path / "last.png"
    replay(recording, screenshot=png)
    assert _pixels_near(_load_png(png), GREEN) > 50


def test_step_outside_the_recording_is_named(recording, tmp_path, can_render):
    before = _children()
    with pytest.raises(GraphlocError, match=r"step 9 is outside the recording's steps 0\.\.4"):
        replay(recording, screenshot=tmp_path / "x.png", step=9)
    assert not (tmp_path / "x.png").exists()
    assert _children() <= before
