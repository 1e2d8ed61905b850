"""Build hook: compile graphloc's C fast path (graphloc/_kernels.c).

The extension uses only the CPython API (buffers in, buffers out), so it needs a C
compiler and the Python headers, nothing else. Editable installs build it in place, next
to the source; wheels carry it and are tagged for the platform. Without a compiler the
build goes on with a warning and graphloc runs its Python references (graphloc.native).
``CC``, ``CFLAGS`` and ``LDFLAGS`` from the environment are honoured;
``GRAPHLOC_NO_EXTENSION=1`` skips the build.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

from hatchling.builders.hooks.plugin.interface import BuildHookInterface

MODULE = "_kernels"


def compile_extension(source: Path, target: Path) -> None:
    """Compile ``source`` into the extension module ``target`` with the interpreter's compiler.

    Raises
    ------
    OSError, subprocess.CalledProcessError
        No compiler, or the compile failed (its stderr is on the exception).
    """
    cc = shlex.split(os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc")
    include = sysconfig.get_paths()["include"]
    # A loadable module: on macOS a bundle whose Python symbols resolve at load time.
    link = ["-bundle", "-undefined", "dynamic_lookup"] if sys.platform == "darwin" else ["-shared"]
    flags = ["-O2", "-fPIC", "-std=c11", "-ffp-contract=off", "-Wall", *link]
    extra = shlex.split(os.environ.get("CFLAGS", "")) + shlex.split(os.environ.get("LDFLAGS", ""))
    target.unlink(missing_ok=True)  # never leave an old build behind a failed one
    cmd = [*cc, *flags, *extra, f"-I{include}", str(source), "-o", str(target), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)


class KernelBuildHook(BuildHookInterface):
    """Compiles the extension for the wheel and editable targets."""

    PLUGIN_NAME = "custom"

    def initialize(self, version: str, build_data: dict) -> None:
        self._tmp: str | None = None
        if self.target_name != "wheel" or os.environ.get("GRAPHLOC_NO_EXTENSION"):
            return
        source = Path(self.root, "graphloc", f"{MODULE}.c")
        name = f"{MODULE}{sysconfig.get_config_var('EXT_SUFFIX') or '.so'}"
        if version == "editable":
            target = Path(self.root, "graphloc", name)
        else:
            self._tmp = tempfile.mkdtemp(prefix="graphloc-build-")
            target = Path(self._tmp, name)
        try:
            compile_extension(source, target)
        except (OSError, subprocess.CalledProcessError) as exc:
            detail = getattr(exc, "stderr", "") or str(exc)
            print(
                f"graphloc: C fast path not built ({detail.strip()[:200]}); "
                "the Python references will run",
                file=sys.stderr,
            )
            return
        build_data["pure_python"] = False
        build_data["infer_tag"] = True
        if version != "editable":
            build_data["force_include"][str(target)] = f"graphloc/{name}"

    def finalize(self, version: str, build_data: dict, artifact_path: str) -> None:
        if getattr(self, "_tmp", None):
            shutil.rmtree(self._tmp, ignore_errors=True)
