"""The agent's config as an operator and an attacker meet it: a real ``kobot-agent`` subprocess.

Typed backend settings (every ``hal.kobot`` / ``hal.sim`` key printed, checked and named),
required calibration, each shared default in one place, values that used to crash (huge
numbers, negative seeds, wrong shapes), YAML bombs and huge files, and bounded echoes.  Every
bad input must end in exit status 2 with one line on stderr naming the key (or the file), fast.
"""

from __future__ import annotations

import ast
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from helpers import one_line_exit_2

ROOT = Path(__file__).resolve().parents[1]
BOMB_6 = "".join(
    [
        'a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]\n',
        *(
            f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join([f'*{chr(97 + i)}'] * 10)}]\n"
            for i in range(5)  # b..f: six levels, 10^6 strings once expanded
        ),
    ]
)
CALIBRATED = [
    "--set",
    "hal.kobot.odometry.ticks_per_rev=1440",
    "--set",
    "hal.kobot.floor.floor=[60, 70, 50, 65]",
    "--set",
    "hal.kobot.floor.bright=[930, 900, 950, 940]",
]


def agent(*args: str | Path, timeout: float = 30) -> subprocess.CompletedProcess[str]:
    """``kobot-agent ARGS`` as a subprocess (no /etc config is read: tests pass --config or none)."""
    argv = [sys.executable, "-m", "kobot_agent.cli", *map(str, args)]
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout)


# --- issue 11 item 2: typed backend settings -------------------------------------------------


def test_print_default_config_lists_every_backend_key_with_its_default_and_meaning() -> None:
    from hal.config import keys
    from hal.kobot.settings import KobotSettings
    from sim_hal.settings import SimSettings

    p = agent("--print-default-config")
    assert p.returncode == 0, p.stderr
    data = yaml.safe_load(p.stdout)
    assert data["hal"]["backend"] == "sim"
    for backend, cls in (("kobot", KobotSettings), ("sim", SimSettings)):
        for key in keys(cls):
            node = data["hal"][backend]
            for part in key.split("."):
                assert part in node, f"hal.{backend}.{key}"
                node = node[part]
    assert data["hal"]["kobot"]["odometry"]["ticks_per_rev"] is None  # required: no default
    assert data["hal"]["kobot"]["drive"]["max_wheel_mm_s"] == 140.0
    lines = p.stdout.splitlines()
    start = lines.index("  kobot:") + 1
    end = next(i for i in range(start, len(lines)) if not lines[i].startswith("    "))
    under_mount = False  # camera.mount's five fields share the comment above mount:
    for i in range(start, end):
        text, indent = lines[i].strip(), len(lines[i]) - len(lines[i].lstrip())
        under_mount = text == "mount:" or (under_mount and indent > 6)
        if text.startswith("#") or text.endswith(":") or under_mount:
            continue
        assert lines[i - 1].strip().startswith("#"), f"no comment above {text}"
    robot = yaml.safe_load(agent("--print-default-config", "--hal", "kobot").stdout)
    assert robot["hal"]["backend"] == "kobot"


@pytest.mark.parametrize("backend", ["sim", "kobot"])
@pytest.mark.parametrize(
    ("override", "needles"),
    [
        ("hal.kobot.serial.prot=/dev/ttyUSB0", ("hal.kobot.serial.prot: unknown key", "port")),
        ("hal.kobot.odometry.ticks_per_rev=lots", ("hal.kobot.odometry.ticks_per_rev", "'lots'")),
        ("hal.kobot.camera.size=[320]", ("hal.kobot.camera.size",)),
        ("hal.sim.robts=3", ("hal.sim.robts: unknown key",)),
        ("hal.sim.robots=zero", ("hal.sim.robots",)),
    ],
)
def test_a_bad_backend_key_exits_2_naming_it_whichever_backend_runs(
    backend: str, override: str, needles: tuple[str, ...]
) -> None:
    p = agent("--hal", backend, *CALIBRATED, "--set", override, "--speed", "max", "--duration", "1")
    one_line_exit_2(p, *needles)


def test_the_kobot_backend_names_missing_calibration_and_sim_does_not_need_it(tmp_path: Path) -> None:
    line = one_line_exit_2(agent("--hal", "kobot"), "hal.kobot.odometry.ticks_per_rev: missing")
    assert "hal.kobot.floor.floor" in line and "hal.kobot.floor.bright" in line and "kobot-calibrate" in line
    only_floor = agent("--hal", "kobot", "--set", "hal.kobot.odometry.ticks_per_rev=1440")
    one_line_exit_2(only_floor, "hal.kobot.floor.floor: missing")
    sim = agent("--hal", "sim", "--speed", "max", "--duration", "5")
    assert sim.returncode == 0, sim.stderr
    config = tmp_path / "robot.yaml"  # the same in a file, as a robot has it
    config.write_text("hal:\n  backend: kobot\n  kobot:\n    odometry: {ticks_per_rev: 1440}\n")
    one_line_exit_2(agent("--config", config), "hal.kobot.floor.floor: missing")


def test_each_shared_default_lives_in_one_place() -> None:
    """The Kobot's numbers are written once (hal.robot.KOBOT) and every layer reads them."""
    from hal.kobot.drive import DiffDrive
    from hal.kobot.odometry import Odometry
    from hal.kobot.settings import KobotSettings
    from hal.robot import KOBOT, RobotSpec
    from kobot_agent.config import AgentConfig
    from kobot_agent.link import DEFAULT_PORT
    from sim_hal.scenario import Scenario
    from tools.inventory import DEFAULTS as INVENTORY

    kobot, scenario, agent_cfg = KobotSettings(), Scenario(), AgentConfig()
    assert RobotSpec().max_speed == scenario.robot.max_speed == KOBOT.max_speed_m_s == 0.14
    assert kobot.drive.max_wheel_mm_s == DiffDrive().max_wheel_mm_s == 1000 * KOBOT.max_speed_m_s
    assert kobot.camera.hfov_deg == scenario.sensing.fov_deg == KOBOT.camera_hfov_deg == 62.2
    assert kobot.landmarks.max_range_m == scenario.sensing.landmark_range == KOBOT.landmark_range_m == 0.5
    assert kobot.rab.max_range_m == scenario.sensing.r_col == KOBOT.proximity_range_m
    assert kobot.odometry.axle_m == DiffDrive().axle_m == Odometry(100).axle_m == KOBOT.axle_m
    assert agent_cfg.link.port == INVENTORY["link_port"] == DEFAULT_PORT == 47800
    # and the literals appear once in the code (docstrings, tests, benchmarks, docs and the
    # experiments' sweep grids aside)
    homes = {
        62.2: {"hal/robot.py"},
        0.14: {"hal/robot.py"},
        140.0: set(),
        0.11: {"hal/robot.py"},
        0.019: {"hal/robot.py"},
        47800: {"kobot_agent/link/wire.py"},
        "/dev/ttyACM0": {"hal/kobot/mcu.py"},
        115200: {"hal/kobot/mcu.py"},
    }
    found: dict[object, set[str]] = {literal: set() for literal in homes}
    sources = [p for d in ("hal", "sim_hal", "kobot_agent", "tools") for p in (ROOT / d).rglob("*.py")]
    # the experiments' grids list values to sweep (62.2 among them) on purpose: data, not defaults
    sources = [p for p in sources if "experiments" not in p.relative_to(ROOT).parts]
    for path in sources:
        tree = ast.parse(path.read_text())
        docstrings = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Expr)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and id(node) not in docstrings:
                for literal in homes:
                    if type(node.value) is type(literal) and node.value == literal:
                        found[literal].add(str(path.relative_to(ROOT)))
    for literal, allowed in homes.items():
        assert found[literal] <= allowed, f"{literal!r} in {sorted(found[literal] - allowed)}"


def test_the_real_presets_take_the_kobots_physics_and_the_paper_presets_table_1s() -> None:
    """docs/model.md §2: the real-robot presets take the ring's 20 cm and the turn rate the wheels
    allow (written in the YAML as numbers, so checked against hal.robot.KOBOT here), Table 2's arena;
    the paper's presets keep Table 1's r_col and Eq. 6's 2 pi rad/s."""
    import math

    from hal.robot import KOBOT
    from sim_hal.scenario import load_scenario

    assert math.isclose(KOBOT.wheel_turn_rate, 2 * 0.14 / 0.110)
    for name, (w, h, r, n) in {"real-4": (2.82, 1.4, 0.3, 4), "real-6": (2.82, 2.82, 0.45, 6)}.items():
        sc = load_scenario(name)
        assert sc.robot.max_turn_rate == KOBOT.wheel_turn_rate
        assert sc.sensing.r_col == KOBOT.ring_range_m == 0.2
        assert (sc.arena.width, sc.arena.height, sc.cue.radius, sc.robots) == (w, h, r, n)
        assert (sc.cue.x, sc.cue.y) == (w / 2, h / 2)
        assert sc.robot.max_speed == 0.14 and sc.controller.beeclust.w_max == 90.0
        assert len(sc.controller.rla.actions) == 6
    for name in ("paper-static", "paper-dynamic"):
        sc = load_scenario(name)
        assert sc.robot.max_turn_rate == 2 * math.pi and sc.sensing.r_col == 0.06


# --- issue 11 item 3: STATUS and --show-state say which backend runs -------------------------


def test_status_and_show_state_carry_the_backend(tmp_path: Path) -> None:
    from kobot_agent.link import LinkClient, Target

    key = tmp_path / "fleet.key"
    key.write_bytes(b"k" * 32)
    key.chmod(0o600)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    config = tmp_path / "config.yaml"
    config.write_text(
        yaml.safe_dump(
            {
                "robot": {"id": "r-backend"},
                "agent": {"autostart": False},
                "link": {"enabled": True, "bind": "127.0.0.1", "port": port, "key_file": str(key)},
                "state": {"dir": str(tmp_path / "state")},
            }
        )
    )
    shown = agent("--config", config, "--show-state")
    assert shown.returncode == 3 and '"backend": "sim"' in shown.stdout, shown
    argv = [sys.executable, "-m", "kobot_agent.cli", "--config", str(config), "--speed", "5"]
    proc = subprocess.Popen(argv, stderr=subprocess.DEVNULL)
    try:
        client = LinkClient(key.read_bytes(), "pytest@config", tmp_path / "counter.json")
        reply = None
        deadline = time.monotonic() + 20
        while reply is None and time.monotonic() < deadline:
            (answer,) = client.request_many([Target("127.0.0.1", port, "r-backend")], "STATUS", 0.5)
            reply = answer if isinstance(answer, dict) and answer.get("ok") else None
        assert reply is not None and reply["backend"] == "sim", reply
    finally:
        proc.terminate()
        proc.wait(10)


# --- issue 12 item 4: values that crashed, issue 12 item 10: values that hung ---------------

BIG = "1" * 400


@pytest.mark.parametrize(
    ("override", "needle"),
    [
        (f"agent.tick_s={BIG}", "agent.tick_s: got '1111"),
        (f"agent.tick_s={'1' * 99}", "agent.tick_s: got 1.11"),
        (f"agent.tick_s={BIG}.0", "agent.tick_s"),
        (f"controller.rla.alpha=0.{BIG}e999", "controller.rla.alpha"),
        (f"hal.kobot.serial.max_age_s={BIG}", "hal.kobot.serial.max_age_s"),
        ("agent.tick_s=" + "9" * 5000, "agent.tick_s"),
        ("agent.seed=-1", "agent.seed: got -1"),
        (f"agent.seed={2**64}", "agent.seed"),
        ("hal.sim.seed=-1", "hal.sim.seed: got -1"),
        ("hal.sim.set=[1]", "hal.sim.set: got [1], expected a mapping"),
        ("hal.sim.set={1: 2}", "hal.sim.set: key 1 is not a string"),
        ("hal.sim.set={robots: 3}", "hal.sim.set.robots: not settable here"),
        ("hal.sim.set={arena.widht: 3}", "hal.sim.set: arena.widht: unknown key"),
        ("hal.sim.robots=100000000", "hal.sim.robots: got 100000000, expected 1..1000"),
        ("hal.sim.robots=1000", "hal.sim.robots: 1000 robots do not fit"),
        ("link.port=1e400", "link.port"),
        ("robot.id=" + "x" * 100_000, "robot.id: a string of 100000 characters"),
        ("robot.id=" + "x" * 100, "robot.id: got 'xxxx"),
        ("robot.id=../../etc", "robot.id"),
        ("state.dir=" + "d" * 5000, "state.dir: a string of 5000 characters"),
        ("a..b=1", "expected a dotted key"),
    ],
)
def test_config_values_that_crashed_or_hung_exit_2_naming_the_key(override: str, needle: str) -> None:
    t0 = time.monotonic()
    p = agent("--set", override, "--speed", "max", "--duration", "1")
    one_line_exit_2(p, needle)
    assert time.monotonic() - t0 < 15


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        (f"state:\n  save_every_s: {BIG}\n", "state.save_every_s"),
        ("agent:\n  tick_s: " + "7" * 5000 + "\n", "agent.tick_s: got '7777"),
        ('state:\n  dir: "/tmp/a\\0b"\n', "state.dir"),
        ("robot:\n  id: 12\n", "robot.id: got 12, expected a string"),
        ("hal:\n  sim: {set: [1]}\n", "hal.sim.set"),
    ],
)
def test_bad_values_in_a_config_file_exit_2_naming_the_key(tmp_path: Path, text: str, needle: str) -> None:
    config = tmp_path / "config.yaml"
    config.write_text(text)
    args = ["--set", "controller.method=rla", "--set", f"state.dir={tmp_path / 'state'}"]
    if "state.dir" in needle:
        args = args[:2]
    one_line_exit_2(agent("--config", config, *args, "--duration", "1"), needle)


# --- issue 12 item 5: YAML bombs and huge files ---------------------------------------------


def _bombs(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    laughs = "".join(
        f"l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * 10)}]\n" if i else 'l0: &l0 ["lol"]\n' for i in range(10)
    )
    cases = {
        "six-level alias bomb (378 bytes)": (BOMB_6, "expands to more than 100000 values"),
        "billion laughs": (laughs, "expands to more than 100000 values"),
        "a recursive alias": ("agent: &a {tick_s: *a}\n", "a recursive alias"),
        "100000 nested lists": ("agent: " + "[" * 100_000 + "]" * 100_000 + "\n", "nested deeper than 32"),
        "a 10 MB scalar": ("robot:\n  id: " + "x" * 10_000_000 + "\n", "larger than 1024 KiB"),
        "a 10 MB robot.id line": ("robot: {id: '" + "y" * 10_000_000 + "'}\n", "larger than 1024 KiB"),
    }
    out = {}
    for i, (name, (text, needle)) in enumerate(cases.items()):
        path = tmp_path / f"bomb-{i}.yaml"
        path.write_text(text)
        out[name] = (path, needle)
    return out


def test_yaml_bombs_and_huge_files_are_refused_fast_in_one_short_line(tmp_path: Path) -> None:
    assert len(BOMB_6.encode()) <= 400
    for name, (path, needle) in _bombs(tmp_path).items():
        t0 = time.monotonic()
        p = agent("--config", path, "--duration", "1")
        one_line_exit_2(p, needle, "config file")
        assert time.monotonic() - t0 < 10, name


def test_an_alias_shared_by_robots_is_fine(tmp_path: Path) -> None:
    """Bounded expansion, not a ban: anchors for shared values (what yaml.safe_dump writes) load."""
    config = tmp_path / "config.yaml"
    config.write_text(
        "controller:\n  landmark_ids: &ids [0, 1, 2, 3, 4, 5]\nhal:\n  kobot:\n    landmarks: {ids: *ids}\n"
    )
    p = agent("--config", config, "--speed", "max", "--duration", "2")
    assert p.returncode == 0, p.stderr


def test_a_bomb_as_scenario_or_inventory_is_refused_the_same_way(tmp_path: Path) -> None:
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(BOMB_6)
    one_line_exit_2(agent("--set", f"hal.sim.scenario={bomb}"), "hal.sim.scenario", "expands to more than")
    sim = subprocess.run(
        [sys.executable, "-m", "sim_hal.cli", "--scenario", str(bomb), "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    one_line_exit_2(sim, "expands to more than")
    fleet = subprocess.run(
        [sys.executable, str(ROOT / "deploy" / "fleet"), "--inventory", str(bomb), "status", "--dry-run"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    one_line_exit_2(fleet, "inventory", "expands to more than")
    huge = tmp_path / "huge.yaml"
    huge.write_text("robots:\n" + "  - {id: a, host: b}\n" * 60_000)
    fleet = subprocess.run(
        [sys.executable, str(ROOT / "deploy" / "fleet"), "--inventory", str(huge), "status", "--dry-run"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    one_line_exit_2(fleet, "larger than 1024 KiB")


def test_the_backend_settings_tables_in_the_docs_are_generated_from_the_code() -> None:
    from tools.docgen import main as docgen

    assert docgen(["--check"]) == 0, "run python tools/docgen.py"
    kobot = (ROOT / "docs" / "kobot-backend.md").read_text()
    assert "| `odometry.ticks_per_rev` | **required** |" in kobot and "`serial.reconnect_window_s`" in kobot
    assert "| `robots` | `10` |" in (ROOT / "docs" / "agent.md").read_text()


def test_the_config_tree_imports_the_settings_modules_but_no_backend() -> None:
    """The registry builds hal.kobot and hal.sim from light modules; cv2, serial and the simulator
    are imported only when a backend is opened."""
    code = (
        "import sys, kobot_agent.config\n"
        "heavy = ['cv2', 'serial', 'sim_hal.swarm', 'sim_hal.backend', 'hal.kobot.backend']\n"
        "print([m for m in heavy if m in sys.modules])\n"
        "print('hal.kobot.settings' in sys.modules and 'sim_hal.settings' in sys.modules)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    assert p.stdout.split("\n")[:2] == ["[]", "True"], p.stdout + p.stderr
