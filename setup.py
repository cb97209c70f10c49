"""The build of kobot-agent beyond pyproject.toml: the optional compiled kernel and shared files.

- The simulator's compiled kernel (``kobot_simkernel``: every ``simkernel/src/*.c``, plain C
  and the CPython C API) is an *optional* extension, as PyYAML and msgpack build theirs: built
  where a C compiler and Python's headers are there, and when it cannot be built the install
  goes on in pure Python with one notice.  ``KOBOT_PURE_PYTHON=1`` leaves it out altogether:
  the wheel ``deploy/fleet`` builds for robots (another architecture) is py3-none-any.
- The git commit it is built from goes into ``hal/BUILD_COMMIT`` (every run folder names it).
- The firmware sources (``firmware/``) and the robot-side deploy files (``deploy/install.sh``,
  the unit, the example inventory) are copied into the packages (``sim_hal/hil/firmware_src``,
  ``tools/deploy_files``), so ``kobot-hil --mcu firmware`` and ``kobot-deploy`` work from an
  installed package; a checkout (an editable install) uses the originals.

The compiler flags are part of the kernel's contract: its results must be the very doubles the
pure-Python simulator computes.  So no fast-math, no contraction of a * b + c into a fused
multiply-add (gcc contracts by default on aarch64, the robots' Raspberry Pis), and the libm
functions Python calls are called as functions, never expanded or merged by the compiler
(pow(x, 2.0) is not always x * x; sin and cos are not merged into sincos).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
KERNEL_SOURCES = sorted(str(p.relative_to(HERE)) for p in (HERE / "simkernel" / "src").glob("*.c"))
KERNEL_HEADERS = sorted(str(p.relative_to(HERE)) for p in (HERE / "simkernel" / "src").glob("*.h"))
#: (folder in the checkout, folder inside the built packages, what to leave out)
SHARED = (
    ("firmware", "sim_hal/hil/firmware_src", ("build", "__pycache__")),
    ("deploy", "tools/deploy_files", ("fleet", "__pycache__")),
)
NOTICE = (
    "kobot-agent: the compiled simulator kernel could not be built ({why}); installing the pure-Python "
    "simulator (the same results, about 5 times slower). For the kernel, install a C compiler and "
    "Python's headers (Debian: sudo apt install gcc python3-dev) and run pip install again."
)

if sys.platform == "win32":  # pragma: no cover - MSVC: strict floating point
    FLAGS = ["/O2", "/fp:strict"]
else:
    FLAGS = [
        "-O2",
        "-ffp-contract=off",
        "-fno-fast-math",
        "-fno-builtin-pow",
        "-fno-builtin-exp",
        "-fno-builtin-sin",
        "-fno-builtin-cos",
        "-fno-builtin-atan2",
        "-fno-builtin-acos",
    ]


class OptionalBuildExt(build_ext):
    """build_ext that never fails the install: a kernel that does not build is one notice."""

    def run(self) -> None:
        try:
            super().run()
        except Exception as exc:  # no compiler at all (DistutilsPlatformError) and the like
            self._notice(exc)

    def build_extension(self, ext: Extension) -> None:
        try:
            super().build_extension(ext)
        except Exception as exc:  # CompileError, LinkError, a missing Python.h
            self._notice(exc)

    def _notice(self, exc: Exception) -> None:
        why = " ".join(str(exc).split()) or type(exc).__name__
        print(NOTICE.format(why=why[:200]), file=sys.stderr)


class BuildPyWithShared(build_py):
    """build_py that also copies the shared folders (SHARED) into the built packages."""

    def run(self) -> None:
        super().run()
        for source, target, skip in SHARED:
            src = HERE / source
            if not src.is_dir():  # an sdist without them: the tools name what is missing
                continue
            dest = Path(self.build_lib) / target
            shutil.rmtree(dest, ignore_errors=True)
            shutil.copytree(src, dest, ignore=shutil.ignore_patterns(*skip))
        commit = _git_commit()
        if commit:  # hal/rundir.py names it in every run folder of an installed package
            (Path(self.build_lib) / "hal" / "BUILD_COMMIT").write_text(commit + "\n")


def _git_commit() -> str:
    """The checkout's short commit (``+dirty`` with local edits), or "" outside git."""
    try:
        git = {"cwd": HERE, "capture_output": True, "text": True}
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], **git)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], **git)
    except OSError:
        return ""
    if head.returncode != 0:
        return ""
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def ext_modules() -> list[Extension]:
    if os.environ.get("KOBOT_PURE_PYTHON") == "1" or not KERNEL_SOURCES:
        return []
    return [
        Extension(
            "kobot_simkernel",
            sources=KERNEL_SOURCES,
            depends=KERNEL_HEADERS,
            extra_compile_args=FLAGS,
            optional=True,
        )
    ]


setup(ext_modules=ext_modules(), cmdclass={"build_ext": OptionalBuildExt, "build_py": BuildPyWithShared})
