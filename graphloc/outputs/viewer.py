"""The Rerun viewer process: its binary, whether this machine can render, running it.

The viewer is the native binary that ships inside the ``rerun-sdk`` wheel
(:func:`viewer_executable`); :class:`Viewer` runs it, in a window or headless, with the
``rerun.experimental.ViewerClient`` that drives it. What is shown in it, and the
screenshot, is :mod:`graphloc.outputs.replay`.

On a machine without a GPU the viewer renders in software through Mesa's Vulkan driver
(lavapipe, Debian package ``mesa-vulkan-drivers``) and the Vulkan loader (``libvulkan1``).
No X server is needed. The OpenGL backend does not work on such a machine (headless the
viewer panics with "Failed to get render context"; in a window llvmpipe's GL cannot draw
to ``R32Float`` textures), so Vulkan is selected unless ``WGPU_BACKEND`` says otherwise.
:func:`rendering_available` reports whether this machine can render, and why not.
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

from graphloc.errors import GraphlocError

__all__ = [
    "PNG_MAGIC",
    "WINDOW_SIZE",
    "Viewer",
    "rendering_available",
    "viewer_executable",
    "vulkan_problem",
]

#: The first bytes of a PNG file: what a viewer screenshot must start with.
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# Logical points; the viewer's default (1920x1080) costs twice the time in software.
WINDOW_SIZE = (1280, 800)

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


def vulkan_problem() -> str | None:
    """Why Vulkan cannot work on this Linux machine, or ``None`` if it may.

    Returns
    -------
    str | None
        What is missing (the Vulkan loader, or a Vulkan driver), naming the Debian package
        to install; ``None`` also when ``WGPU_BACKEND`` selects another backend.
    """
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
        problem = vulkan_problem()
        if problem is not None:
            return False, problem
    with Viewer(exe, headless=True, timeout_s=30.0, size=(320, 200)) as viewer:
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


class Viewer:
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
    size
        The headless drawing's size, in logical points.

    Attributes
    ----------
    client
        The ``rerun.experimental.ViewerClient`` connected to the viewer, inside the block.
    deadline
        The ``time.monotonic()`` by which start-up and the work in the block must be done.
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

    def __enter__(self) -> Viewer:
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
