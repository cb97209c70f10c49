"""Methods are plugins: the package of docs/extending.md, built and installed in a fresh venv, runs
through every tool with no file of the project changed.

The package's files are taken from docs/extending.md itself (each block after a line
``File `kobot-examples/NAME`:``), so the page cannot drift from what works.  The venv is made
by this interpreter with ``--system-site-packages`` and a ``.pth`` that adds this environment's
site-packages and the project's source root (so the project and its dependencies are the ones
under test); pip then installs only the plugin, offline, without build isolation.  Where
setuptools cannot build a wheel offline (no ``wheel`` package and setuptools < 70.1), setuptools
still reads the pyproject (``egg_info``: name, version, entry points) and the wheel is zipped here
from that metadata; pip installs it either way.
"""

from __future__ import annotations

import base64
import csv
import hashlib
import importlib.util
import json
import re
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

import kobot_agent

ROOT = Path(kobot_agent.__file__).resolve().parents[1]
DOC = ROOT / "docs" / "extending.md"
FILE_BLOCK = re.compile(r"^File `kobot-examples/([^`]+)`:\n\n```\w*\n(.*?)^```", re.M | re.S)
TIMEOUT = 120


def doc_files() -> dict[str, str]:
    """The plugin package's files as docs/extending.md gives them."""
    return dict(FILE_BLOCK.findall(DOC.read_text()))


def _setuptools_builds_wheels() -> bool:
    import setuptools

    major, minor = (int(x) for x in setuptools.__version__.split(".")[:2])
    return importlib.util.find_spec("wheel") is not None or (major, minor) >= (70, 1)


def _zip_wheel(src: Path, python: Path, out: Path) -> Path:
    """A wheel of ``src`` from the metadata setuptools writes for its pyproject (egg_info)."""
    meta = tomllib.loads((src / "pyproject.toml").read_text())
    name, version = meta["project"]["name"], meta["project"]["version"]
    egg = out / "egg"
    egg.mkdir(parents=True)
    setup = [str(python), "-c", "from setuptools import setup; setup()"]
    subprocess.run(
        [*setup, "-q", "egg_info", "--egg-base", str(egg)],
        cwd=src,
        check=True,
        capture_output=True,
        timeout=TIMEOUT,
    )
    info = next(egg.glob("*.egg-info"))
    dist = f"{name.replace('-', '_')}-{version}.dist-info"
    files = {f"{m}.py": (src / f"{m}.py").read_bytes() for m in meta["tool"]["setuptools"]["py-modules"]}
    files[f"{dist}/METADATA"] = (info / "PKG-INFO").read_bytes()
    files[f"{dist}/entry_points.txt"] = (info / "entry_points.txt").read_bytes()
    files[f"{dist}/WHEEL"] = (
        b"Wheel-Version: 1.0\nGenerator: tests\nRoot-Is-Purelib: true\nTag: py3-none-any\n"
    )
    digest = {
        p: base64.urlsafe_b64encode(hashlib.sha256(d).digest()).rstrip(b"=").decode()
        for p, d in files.items()
    }
    record = [f"{p},sha256={digest[p]},{len(d)}" for p, d in files.items()] + [f"{dist}/RECORD,,"]
    files[f"{dist}/RECORD"] = ("\n".join(record) + "\n").encode()
    wheel = out / f"{name.replace('-', '_')}-{version}-py3-none-any.whl"
    with zipfile.ZipFile(wheel, "w") as z:
        for path, data in files.items():
            z.writestr(path, data)
    return wheel


@pytest.fixture(scope="module")
def plugin(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The docs' package installed into a fresh venv beside the project: its python and the package."""
    if importlib.util.find_spec("setuptools") is None:
        pytest.skip("building the plugin offline needs setuptools in this environment")
    base = tmp_path_factory.mktemp("plugin")
    src = base / "kobot-examples"
    src.mkdir()
    files = doc_files()
    assert set(files) == {"pyproject.toml", "kobot_examples.py", "test_kobot_examples.py"}
    for name, text in files.items():
        (src / name).write_text(text)
    venv = base / "venv"
    subprocess.run(
        [sys.executable, "-m", "venv", "--without-pip", "--system-site-packages", str(venv)],
        check=True, timeout=TIMEOUT,
    )  # fmt: skip
    python = venv / "bin" / "python"
    site = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True, capture_output=True, text=True, timeout=TIMEOUT,
    ).stdout.strip()  # fmt: skip
    ours = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    lines = [str(ROOT), *(f"import site; site.addsitedir({p!r})" for p in ours)]
    (Path(site) / "kobot-project.pth").write_text("\n".join(lines) + "\n")
    target = src if _setuptools_builds_wheels() else _zip_wheel(src, python, base / "wheel")
    pip = [str(python), "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index"]
    subprocess.run([*pip, "--disable-pip-version-check", str(target)], check=True, timeout=TIMEOUT)
    return {"python": python, "src": src, "base": base}


def run(plugin: dict[str, Path], module: str, *args: str, code: int = 0) -> subprocess.CompletedProcess:
    """``python -m MODULE ARGS`` in the plugin's venv (what the tool's console script calls)."""
    p = subprocess.run(
        [str(plugin["python"]), "-m", module, *args],
        capture_output=True, text=True, timeout=TIMEOUT, cwd=plugin["base"],
    )  # fmt: skip
    assert p.returncode == code, (p.returncode, p.stderr[-2000:])
    assert "Traceback" not in p.stderr
    return p


def summary(p: subprocess.CompletedProcess) -> dict:
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_the_docs_package_registers_through_the_entry_point_group_and_its_own_tests_pass(plugin):
    meta = tomllib.loads((plugin["src"] / "pyproject.toml").read_text())
    assert set(meta["project"]["entry-points"]["kobot_agent.methods"]) == {"fixedwait", "repeat"}
    run(plugin, "pytest", "-q", "-p", "no:cacheprovider", str(plugin["src"] / "test_kobot_examples.py"))


def test_kobot_sim_runs_a_plugin_method_measured_from_its_events(plugin):
    args = ("--duration", "3000", "--seed", "2", "--json", "--quiet")
    fixed = summary(run(plugin, "sim_hal.cli", "--method", "fixedwait", *args))
    bee = summary(run(plugin, "sim_hal.cli", "--method", "beeclust", *args))
    assert fixed["method"] == "fixedwait" and fixed["actions"] == 0
    assert fixed["nas_mean"] != bee["nas_mean"]  # the wait hook is in effect
    short = summary(
        run(plugin, "sim_hal.cli", "--method", "fixedwait", "--set", "controller.fixedwait.wait_s=0", *args)
    )
    assert short["nas_mean"] != fixed["nas_mean"]  # and reads its own section
    out = plugin["base"] / "sim-repeat"
    rep = summary(run(plugin, "sim_hal.cli", "--method", "repeat", *args, "--out", str(out)))
    rows = list(csv.DictReader((out / "trace.csv").open()))
    assert rep["actions"] > 0 and len(rows) > 0
    rewards = [float(r["reward"]) for r in rows if r["outcome"] == "reached"]
    assert rep["mean_reward"] == pytest.approx(sum(rewards) / len(rewards), rel=1e-3, abs=1e-3)
    assert {float(r["epsilon"]) for r in rows} <= {1.0, 0.2}  # printed rounded to 4 decimals
    state = json.loads((out / "learning" / "robot-000.json").read_text())
    assert state["method"] == "repeat" and state["epoch"] > 0


def test_kobot_agent_runs_a_plugin_method_and_keeps_its_learning_state(plugin):
    state_dir = plugin["base"] / "agent-state"
    args = ["--hal", "sim", "--set", "controller.method=repeat", "--set", f"state.dir={state_dir}"]
    shown = []
    for _ in range(2):
        run(plugin, "kobot_agent.cli", *args, "--duration", "400", "--speed", "max", "--log-level", "WARNING")
        shown.append(json.loads(run(plugin, "kobot_agent.cli", *args, "--show-state").stdout))
    assert all(s["method"] == "repeat" and s["matches_config"] for s in shown)
    assert 0 < shown[0]["epoch"] < shown[1]["epoch"]  # the second run went on from the saved state
    other = run(plugin, "kobot_agent.cli", "--hal", "sim", "--set", "controller.method=rla",
                "--set", f"state.dir={state_dir}", "--duration", "10", "--speed", "max", code=1)  # fmt: skip
    assert "for method 'repeat'" in other.stderr  # never applied to another method; the file stays
    assert (state_dir / "state.json").exists()
    none_dir = plugin["base"] / "no-state"
    run(plugin, "kobot_agent.cli", "--hal", "sim", "--set", "controller.method=fixedwait",
        "--set", f"state.dir={none_dir}", "--duration", "200", "--speed", "max")  # fmt: skip
    assert not none_dir.exists()  # it learns nothing: nothing to store


def test_kobot_experiments_sweeps_a_plugin_method_and_its_key(plugin):
    out = plugin["base"] / "sweep"
    run(plugin, "tools.experiments.cli", "sweep", "--methods", "beeclust,fixedwait",
        "--set", "controller.fixedwait.wait_s=5,30", "--trials", "1", "--duration", "300",
        "--workers", "1", "--out", str(out))  # fmt: skip
    rows = list(csv.DictReader((out / "results.csv").open()))
    # the plugin's own key is crossed with the plugin only: BEECLUST runs once, the key's cell empty
    assert sorted((r["method"], r["controller.fixedwait.wait_s"]) for r in rows) == [
        ("beeclust", ""), ("fixedwait", "30.0"), ("fixedwait", "5.0"),
    ]  # fmt: skip
    assert (out / "sweep.png").stat().st_size > 0


def test_a_plugin_section_is_typed_documented_and_checked_and_the_project_docs_do_not_change(plugin):
    text = run(plugin, "kobot_agent.cli", "--print-default-config").stdout
    assert "  fixedwait:\n    # how long an encounter on the cue waits (s)" in text and "  repeat:\n" in text
    bad = run(
        plugin, "sim_hal.cli", "--method", "fixedwait", "--set", "controller.fixedwait.wiat_s=3", code=2
    )
    assert bad.stderr.count("\n") == 1 and "controller.fixedwait.wiat_s: unknown key" in bad.stderr
    bad = run(
        plugin, "sim_hal.cli", "--method", "fixedwait", "--set", "controller.fixedwait.wait_s=-1", code=2
    )
    assert bad.stderr.count("\n") == 1 and "wait_s" in bad.stderr
    help_text = run(plugin, "sim_hal.cli", "--help").stdout
    assert "fixedwait" in help_text and "repeat" in help_text
    table = run(plugin, "tools.docgen", "--method", "fixedwait").stdout
    assert "| `controller.fixedwait.wait_s` | `10.0` | how long an encounter on the cue waits" in table
    run(plugin, "tools.docgen", "--check")  # the project's own tables list the built-ins only


CLAIMS_SCRIPT = """
import sys
from pathlib import Path

from tools.experiments import claims, figures, grids, report

grids.METHODS = (*grids.METHODS, "fixedwait", "repeat")
exps = grids.build(quick=True, trials=5)  # verdicts from 5 trials up
chosen = [exps[n] for n in ("environment", "noise", "fov")]
nas_of = {"beeclust": 0.37, "lba": 0.7, "rla-cyclical": 0.68, "rla-vdbe": 0.6}
nas_of |= {"fixedwait": 0.2, "repeat": 0.55}
keys = ["nas_steady", "nas_tail_mean"]
keys += [f"{k}_{w}_change" for k in keys for w in ("before", "after")]
results = {}
for e in chosen:
    for c in e.conditions:
        for k, r in enumerate(e.runs_of(c)):
            nas = nas_of[c.tag("method")] + 0.01 * k
            results[r] = {
                "summary": {**dict.fromkeys(keys, nas), "sim_seconds": r.duration},
                "change_time": r.duration / 2 if c.scenario == grids.DYNAMIC else None,
                "nas": {"t": [0.0, r.duration / 2], "v": [nas, nas]},
            }
written = figures.draw_all(Path(sys.argv[1]), chosen, results)
text = report.render(chosen, results, {"command": "t", "git": "g", "code_version": "v"}, written)
print("learners", ",".join(claims.learners()))
print("figures", len(written))
for line in text.splitlines():
    if line.startswith("|") and "every learning method" in line:
        print(line)
"""


def test_claims_and_figures_take_a_new_method_without_miscounting_it(plugin):
    """A researcher adds fixedwait (learns nothing, aggregates worse than BEECLUST) and repeat (learns)
    to the paper's grids: no KeyError, a figure for each, and fixedwait is no learning method."""
    script = plugin["base"] / "claims.py"
    script.write_text(CLAIMS_SCRIPT)
    figs = plugin["base"] / "figures"
    figs.mkdir()
    p = subprocess.run(
        [str(plugin["python"]), str(script), str(figs)], capture_output=True, text=True, timeout=TIMEOUT
    )
    assert p.returncode == 0, p.stderr[-2000:]
    lines = p.stdout.splitlines()
    assert lines[:2] == ["learners lba,rla-cyclical,rla-vdbe,repeat", "figures 3"]
    verdicts = [line for line in lines[2:] if "above BEECLUST" in line or "better than BEECLUST" in line]
    assert len(verdicts) == 2 and all(line.endswith("| holds | holds |") for line in verdicts)


@pytest.mark.robot
def test_kobot_hil_runs_a_plugin_method_on_the_kobot_path(plugin):
    pytest.importorskip("cv2")
    pytest.importorskip("serial")
    out = summary(run(plugin, "sim_hal.hil", "--method", "repeat", "--duration", "30", "--json", "--quiet"))
    assert out["method"] == "repeat" and out["hil_ticks"] > 0
