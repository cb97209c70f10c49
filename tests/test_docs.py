"""The reference docs keep up with the code they describe."""

from pathlib import Path

from hal.config import keys
from kobot_agent.config import AgentConfig, default_config_yaml
from sim_hal.scenario import Scenario
from tools.docgen import render

ROOT = Path(__file__).resolve().parents[1]


def test_the_scenario_reference_lists_every_key_with_its_default():
    text = (ROOT / "docs" / "scenarios.md").read_text()
    assert render(text) == text, "run python tools/docgen.py"
    assert all(f"`{k}`" in text for k in keys(Scenario))


def test_the_default_config_names_every_agent_key():
    text = default_config_yaml()
    leaves = {k.rsplit(".", 1)[-1] for k in keys(AgentConfig)}
    assert all(f"{leaf}:" in text for leaf in leaves)


def test_readme_quick_start_is_the_install_and_run_then_the_test_command():
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    blocks = section.split("```sh\n")[1:]
    commands = [b.split("```", 1)[0].strip() for b in blocks]
    assert len(commands) == 2
    install, run = commands[0].splitlines()  # the run on a line of its own (tests/test_readme.py runs it)
    assert install == "python3 -m venv .venv && .venv/bin/pip install -q ." and "kobot-agent --hal sim" in run
    assert "\n" not in commands[1]
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()[-1]
    assert ci == commands[1]  # CI runs exactly the README's test command
