"""What ``pip install .`` gives (the README's Quick start is the product) and what robots get.

- The compiled simulator kernel is built with the project where a C compiler is there, as an
  optional extension: without a compiler the install goes on, pure Python, with one notice.
- The wheel deploy/fleet ships to robots is pure Python (py3-none-any, no kernel).
- The firmware sources and the robot-side deploy files ship inside the packages, and every
  package with a console script runs as ``python -m`` too.

``KOBOT_REQUIRE_KERNEL=1`` (set by .ci/run, which installs gcc and Python's headers) makes a
machine that cannot build the kernel a failure instead of a skip.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
IGNORE = shutil.ignore_patterns(
    ".git", ".venv*", "build", "dist", "*.egg-info", "__pycache__", ".*cache", "*.so", "out"
)


def _can_compile() -> str:
    """Why the kernel cannot be built here, or "" when it can."""
    if not (shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")):
        return "no C compiler"
    if not (Path(sysconfig.get_paths()["include"]) / "Python.h").is_file():
        return "no Python.h (python3-dev)"
    return ""


def require_compiler() -> None:
    why = _can_compile()
    if why:
        if os.environ.get("KOBOT_REQUIRE_KERNEL") == "1":
            pytest.fail(f"the compiled kernel cannot be built here: {why}")
        pytest.skip(f"the compiled kernel cannot be built here: {why}")


def _tree(tmp_path: Path) -> Path:
    tree = tmp_path / "src"
    shutil.copytree(ROOT, tree, ignore=IGNORE)
    return tree


def _wheel(
    tree: Path, out: Path, env: dict[str, str] | None = None, verbose: bool = False
) -> tuple[Path, str]:
    argv = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", str(out), str(tree)]
    argv.insert(5, "-v" if verbose else "-q")
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (wheel,) = out.glob("kobot_agent-*.whl")
    return wheel, proc.stdout + proc.stderr


def test_the_install_builds_the_kernel_and_ships_the_shared_sources(tmp_path: Path) -> None:
    require_compiler()
    wheel, _ = _wheel(_tree(tmp_path), tmp_path / "out")
    names = zipfile.ZipFile(wheel).namelist()
    assert [n for n in names if n.startswith("kobot_simkernel") and n.endswith(".so")], names
    # the firmware builds from the package (kobot-hil --mcu firmware), the deploy tool finds its files
    for name in (
        "sim_hal/hil/firmware_src/CMakeLists.txt",
        "sim_hal/hil/firmware_src/core/src/protocol.cpp",
        "sim_hal/hil/firmware_src/host/sim_main.cpp",
        "tools/deploy_files/install.sh",
        "tools/deploy_files/kobot-agent.service",
        "tools/deploy.py",
    ):
        assert name in names, name
    assert not [n for n in names if n.startswith("sim_hal/hil/firmware_src/build/")]


def test_without_a_compiler_the_install_goes_on_in_pure_python_with_one_notice(tmp_path: Path) -> None:
    env = {**os.environ, "CC": "/bin/false", "LDSHARED": "/bin/false"}
    wheel, log = _wheel(_tree(tmp_path), tmp_path / "out", env=env, verbose=True)
    names = zipfile.ZipFile(wheel).namelist()
    assert not [n for n in names if n.endswith(".so")]
    assert "sim_hal/kernel.py" in names
    notices = [line for line in log.splitlines() if "compiled simulator kernel could not be built" in line]
    assert len(notices) == 1, log[-3000:]
    assert "pure-Python" in notices[0] and "python3-dev" in notices[0]


def test_the_robots_wheel_from_deploy_fleet_is_pure_python(tmp_path: Path) -> None:
    """A robot is another architecture: the wheel deploy/fleet builds carries no compiled code."""
    from tools.deploy import build_wheel

    wheel = build_wheel(_tree(tmp_path), tmp_path / "out")
    assert wheel.name.startswith("kobot_agent-") and wheel.name.endswith("-py3-none-any.whl"), wheel.name
    names = zipfile.ZipFile(wheel).namelist()
    assert not [n for n in names if n.endswith((".so", ".pyd"))], names
    assert "sim_hal/kernel.py" in names and "tools/deploy_files/install.sh" in names


def test_the_installed_kernel_is_the_projects_when_a_compiler_is_here() -> None:
    """This install (the test venv) steps in C where it can: the Quick start's default."""
    require_compiler()
    from sim_hal import kernel

    assert kernel.available(), kernel.notice()
    assert kernel.notice() is None


def test_an_old_separate_kernel_distribution_is_named_in_the_fix(monkeypatch: pytest.MonkeyPatch) -> None:
    from importlib import metadata

    from sim_hal import kernel

    def found(name: str) -> object:
        if name == kernel.OLD_DISTRIBUTION:
            return object()
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(metadata, "distribution", found)
    assert "pip uninstall kobot-simkernel" in kernel._reinstall()


def _console_scripts() -> dict[str, str]:
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return data["project"]["scripts"]


def _modules() -> list[str]:
    """Every module behind a console script, and its package when the module is the package's cli."""
    out = []
    for target in _console_scripts().values():
        module = target.split(":")[0]
        out.append(module)
        if module.endswith(".cli"):
            out.append(module.removesuffix(".cli"))
    return sorted(set(out))


def test_kobot_deploy_is_a_console_script() -> None:
    assert _console_scripts()["kobot-deploy"] == "tools.deploy:main"


@pytest.mark.parametrize("module", _modules())
def test_python_dash_m_runs_every_tool(module: str) -> None:
    p = subprocess.run(
        [sys.executable, "-m", module, "--version"], capture_output=True, text=True, timeout=60, cwd="/"
    )
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().endswith(__import__("kobot_agent").__version__)


def test_deploy_fleet_needs_no_activated_venv(tmp_path: Path) -> None:
    """Run by the system's python3 (no venv on PATH), deploy/fleet finds the checkout's .venv."""
    venv_python = ROOT / ".venv" / "bin" / "python"
    system = Path("/usr/bin/python3")
    if not venv_python.exists() or not system.exists():
        pytest.skip("needs the checkout's .venv (the README's operator venv) and /usr/bin/python3")
    probe = subprocess.run([str(system), "-c", "import kobot_agent"], capture_output=True, cwd=tmp_path)
    if probe.returncode == 0:
        pytest.skip("the system's python3 has the project installed: nothing to find")
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env["PATH"] = "/usr/bin:/bin"
    p = subprocess.run(
        [str(system), str(ROOT / "deploy" / "fleet"), "--version"],
        capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == f"deploy/fleet {__import__('kobot_agent').__version__}"


def test_ci_fails_instead_of_skipping_what_it_installs(tmp_path: Path) -> None:
    """Finding 1: a missing kernel or sshd skipped its tests silently.  ``needs`` skips naming why
    (pytest -rs lists it), and fails when .ci/run's KOBOT_REQUIRE_* says CI provides the thing."""
    shutil.copy(ROOT / "tests" / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "pytest.ini").write_text(
        "[pytest]\naddopts = -rs\nmarkers =\n    needs(available, reason, env): see conftest\n"
    )
    (tmp_path / "test_x.py").write_text(
        "import pytest\n\n"
        "@pytest.mark.needs(False, 'the widget is not installed', 'KOBOT_REQUIRE_WIDGET')\n"
        "def test_widget():\n    pass\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "KOBOT_REQUIRE_WIDGET"}
    argv = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", str(tmp_path)]
    skipped = subprocess.run(argv, capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120)
    assert skipped.returncode == 0, skipped.stdout
    assert "SKIPPED [1]" in skipped.stdout and "the widget is not installed" in skipped.stdout
    failed = subprocess.run(
        argv,
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**env, "KOBOT_REQUIRE_WIDGET": "1"},
        timeout=120,
    )
    assert failed.returncode == 1 and "KOBOT_REQUIRE_WIDGET=1" in failed.stdout, failed.stdout
    ci = (ROOT / ".ci" / "run").read_text()
    last = ci.rindex(".venv/bin/python -m pytest")
    assert ci.rindex("export KOBOT_REQUIRE_KERNEL=1 KOBOT_REQUIRE_SSHD=1") < last
    addopts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]["addopts"]
    assert re.search(r"-r\w*s", addopts), addopts  # the summary names every skip and why
