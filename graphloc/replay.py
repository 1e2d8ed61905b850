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
4. move the time cursor to step K of the timeline ``step`` and pause playback;
5. let the viewer settle: paint small frames until two in a row are identical (data
   loaded, start-up notifications expired), then take the full-size screenshot;
6. write the PNG atomically, then quit the viewer and reap its whole process group.

On a machine without a GPU the viewer renders in software through Mesa's Vulkan driver
(lavapipe, Debian package ``mesa-vulkan-drivers``) and the Vulkan loader (``libvulkan1``).
No X server is needed. The OpenGL backend does not work on such a machine (headless the
viewer panics with "Failed to get render context"; in a window llvmpipe's GL cannot draw
to ``R32Float`` textures), so Vulkan is selected unless ``WGPU_BACKEND`` says otherwise.
:func:`rendering_available` reports whether this machine can render, and why not.

Checking the ``.rrd`` file itself is :mod:`graphloc.recording_check`
(:func:`check_recording` and :data:`RRD_MAGIC` are re-exported here).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import importlib.util
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import IO, Any

from graphloc.atomic import write_bytes
from graphloc.entities import TIMELINE
from graphloc.errors import GraphlocError
from graphloc.recording_check import RRD_MAGIC as RRD_MAGIC
from graphloc.recording_check import check_recording as check_recording

__all__ = ["RRD_MAGIC", "check_recording", "rendering_available", "replay", "viewer_executable"]

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# Logical points; the viewer's default (1920x1080) costs twice the time in software.
WINDOW_SIZE = (1280, 800)

# Frames painted at most while waiting for the viewer to settle before the screenshot.
MAX_SETTLE_FRAMES = 40

_ADAPTER_HINT = (
    "; without a GPU, install the Debian packages mesa-vulkan-drivers and libvulkan1"
    if sys.platform.startswith("linux")
    else ""
)

_VULKAN_ICD_DIRS = (
    "/usr/share/vulkan/icd.d",
    "/etc/vulkan/icd.d",
    "/usr/local/share/vulkan/icd.d",
)


# ---------------------------------------------------------------------------------------
# The viewer binary and the platform
# ---------------------------------------------------------------------------------------


def viewer_executable() -> Path | None:
    """The Rerun viewer binary of the installed ``rerun-sdk``, or ``None`` if absent.

    The wheel ships the native binary inside the ``rerun_cli`` package; the ``rerun``
    script on PATH is a Python shim that starts it as a child process. Running the
    binary itself leaves one process to manage instead of two.
    """
    override = os.environ.get("RERUN_CLI_PATH")
    if override and Path(override).is_file():
        return Path(override)
    suffix = ".exe" if sys.platform.startswith("win") else ""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        candidate = Path(spec.origin).parent / f"rerun{suffix}"
        if candidate.is_file():
            return candidate
    # Fall back to the shim next to this interpreter, then to PATH.
    beside = Path(sys.executable).parent / f"rerun{suffix}"
    if beside.is_file():
        return beside
    found = shutil.which("rerun")
    return Path(found) if found else None


def _vulkan_problem() -> str | None:
    """Why Vulkan cannot work on this Linux machine, or ``None`` if it may."""
    if os.environ.get("WGPU_BACKEND", "vulkan").lower() != "vulkan":
        return None
    try:
        ctypes.CDLL("libvulkan.so.1")
    except OSError:
        return "no Vulkan loader (libvulkan.so.1): install the Debian package libvulkan1"
    icd_env = os.environ.get("VK_DRIVER_FILES") or os.environ.get("VK_ICD_FILENAMES")
    if icd_env:
        if not any(Path(p).is_file() for p in icd_env.split(os.pathsep) if p):
            return f"the Vulkan driver files named by VK_ICD_FILENAMES do not exist ({icd_env})"
        return None
    if not any(Path(d).is_dir() and any(Path(d).glob("*.json")) for d in _VULKAN_ICD_DIRS):
        return (
            "no Vulkan driver installed: install the Debian package mesa-vulkan-drivers "
            "(the lavapipe software renderer)"
        )
    return None


@functools.lru_cache(maxsize=1)
def rendering_available() -> tuple[bool, str]:
    """Whether this machine can render a recording headless, and if not, why.

    Checks for the viewer binary, then (on Linux) for the Vulkan loader and a Vulkan
    driver, then starts a headless viewer and takes one small screenshot. The answer is
    cached for the life of the process.

    Returns
    -------
    tuple[bool, str]
        ``(True, "")`` or ``(False, reason)``, the reason naming what is missing (the
        viewer binary or Vulkan).

    Raises
    ------
    GraphlocError
        When everything is installed but the headless viewer fails (it does not start in
        time, or returns no image): a broken renderer, not a missing one.
    """
    exe = viewer_executable()
    if exe is None:
        return False, "the Rerun viewer binary is missing from the rerun-sdk installation"
    if sys.platform.startswith("linux"):
        problem = _vulkan_problem()
        if problem is not None:
            return False, problem
    with _Viewer(exe, headless=True, timeout_s=30.0, size=(320, 200)) as viewer:
        png = viewer.client.take_screenshot(max_size=64)
    if not png.startswith(PNG_MAGIC):
        raise GraphlocError("the headless viewer returned no PNG image", path=exe)
    return True, ""


# ---------------------------------------------------------------------------------------
# The headless viewer session
# ---------------------------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _viewer_env(headless: bool) -> dict[str, str]:
    env = dict(os.environ)
    # Marks the viewer as started by an application: no analytics opt-in banner.
    env.setdefault("RERUN_APP_ONLY", "true")
    if headless:
        # INFO and WARN log lines become toasts over the picture; keep only errors.
        env.setdefault("RUST_LOG", "error")
        if sys.platform.startswith("linux"):
            env.setdefault("WGPU_BACKEND", "vulkan")
    return env


def _reason_from_log(log: IO[bytes]) -> str:
    """The most telling line of the viewer's stderr: its panic message or last error."""
    log.flush()
    log.seek(0)
    lines = [ln.strip() for ln in log.read().decode("utf-8", "replace").splitlines()]
    for i, line in enumerate(lines):
        if "panicked" in line:
            # Rust prints the message on the panic line or the one after it.
            detail = line if "'" in line else " ".join(lines[i : i + 2])
            return detail[:300]
    errors = [ln for ln in lines if "ERROR" in ln or ln.startswith("Error")]
    if errors:
        return errors[-1][:300]
    return lines[-1][:300] if lines else "no output"


# Windows has no SIGKILL; there _signal_group ends the process with kill() whatever the signal.
_SIGKILL = getattr(signal, "SIGKILL", signal.SIGTERM)


def _signal_group(process: subprocess.Popen[bytes], sig: int) -> None:
    """Send ``sig`` to the viewer's whole process group (the process alone off POSIX)."""
    with contextlib.suppress(ProcessLookupError, PermissionError, OSError):
        if os.name == "posix":
            os.killpg(process.pid, sig)
        else:
            process.kill()


class _Viewer:
    """A Rerun viewer process and a control client to it, as a context manager.

    The viewer runs in a process group of its own, listens for viewer control on a free
    local port, and is connected to before the block starts. Leaving the block quits the
    viewer and reaps its process group, whatever happened inside.

    Parameters
    ----------
    exe
        The viewer binary.
    headless
        No window: draw offscreen at ``size`` (logical points).
    timeout_s
        Longest time start-up plus the work in the block may take, in seconds.
    """

    def __init__(
        self,
        exe: Path,
        *,
        headless: bool,
        timeout_s: float,
        size: tuple[int, int] = WINDOW_SIZE,
    ):
        self.exe = exe
        self.headless = headless
        self.deadline = time.monotonic() + timeout_s
        self.size = size
        self.process: subprocess.Popen[bytes] | None = None
        self.log: IO[bytes] | None = None
        self.client: Any = None

    @property
    def _what(self) -> str:
        return "the headless Rerun viewer" if self.headless else "the Rerun viewer"

    def __enter__(self) -> _Viewer:
        from rerun.experimental import ViewerClient

        self.log = tempfile.TemporaryFile(prefix="graphloc-viewer-")
        port = _free_port()
        args = [str(self.exe), "--bind", "127.0.0.1", "--port", str(port)]
        if self.headless:
            args += ["--headless", "--window-size", f"{self.size[0]}x{self.size[1]}"]
            args += ["--hide-welcome-screen"]
        try:
            self.process = subprocess.Popen(
                args,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=self.log,
                env=_viewer_env(headless=self.headless),
                start_new_session=True,  # its own process group, reaped as one on exit
            )
        except OSError as err:
            self.log.close()
            raise GraphlocError(f"cannot start the Rerun viewer ({err})", path=self.exe) from None
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        try:
            while True:
                if self.process.poll() is not None:
                    hint = _ADAPTER_HINT if self.headless else ""
                    raise GraphlocError(
                        f"{self._what} cannot run on this machine (exit status "
                        f"{self.process.returncode}: {_reason_from_log(self.log)}){hint}"
                    )
                try:
                    client = ViewerClient(url)
                    client.get_state()
                    self.client = client
                    break
                except (ConnectionError, RuntimeError, OSError):
                    pass
                if time.monotonic() > self.deadline:
                    raise GraphlocError(
                        f"{self._what} did not start in time ({_reason_from_log(self.log)})"
                    )
                time.sleep(0.1)
        except BaseException:
            self._shutdown()
            raise
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._shutdown()

    def check_alive(self) -> None:
        """Raise a GraphlocError naming the viewer's reason if it has died."""
        if self.process is not None and self.process.poll() is not None and self.log is not None:
            raise GraphlocError(
                f"{self._what} stopped (exit status {self.process.returncode}: "
                f"{_reason_from_log(self.log)})"
            )

    def wait_closed(self) -> None:
        """Wait for the user to close the viewer; raise if it failed."""
        assert self.process is not None and self.log is not None
        status = self.process.wait()
        if status != 0:
            raise GraphlocError(
                f"the Rerun viewer failed (exit status {status}: {_reason_from_log(self.log)})"
            )

    def _shutdown(self) -> None:
        process, self.process = self.process, None
        if process is not None and process.poll() is None:
            if self.client is not None:
                # A polite quit first: both the window and the headless loop close on it.
                with contextlib.suppress(Exception):
                    self.client.run_command("ui.quit")
                with contextlib.suppress(subprocess.TimeoutExpired):
                    process.wait(timeout=3.0)
            for sig in (signal.SIGTERM, _SIGKILL):
                if process.poll() is not None:
                    break
                _signal_group(process, sig)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    process.wait(timeout=5.0)
        if process is not None:
            # Anything the viewer left behind in its group goes with it.
            _signal_group(process, _SIGKILL)
        self.client = None
        if self.log is not None:
            self.log.close()
            self.log = None


# ---------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------


def _load(viewer: _Viewer, rrd: Path) -> tuple[Any, Any]:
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


def _go_to_step(viewer: _Viewer, rrd: Path, step: int | None) -> tuple[Any, int]:
    """Load ``rrd``, move the time cursor to ``step`` (default: the last) and pause."""
    recording, timeline = _load(viewer, rrd)
    first, last = int(timeline.start), int(timeline.end)
    k = last if step is None else step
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


def _settle(viewer: _Viewer) -> None:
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
        problem = _vulkan_problem()
        if problem is not None:
            raise GraphlocError(f"cannot render headless: {problem}", path=png)
    with _Viewer(exe, headless=True, timeout_s=timeout_s) as viewer:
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
    with _Viewer(exe, headless=False, timeout_s=timeout_s) as viewer:
        if step is None:
            _load(viewer, rrd)
        else:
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
        The step of timeline ``step`` to show, paused (default: the last one).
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
