"""The reference docs keep up with the code they describe."""

import re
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


def _slugs(text: str) -> set[str]:
    """The anchors GitHub gives a markdown file's headings (lower case, punctuation dropped)."""
    out: set[str] = set()
    seen: dict[str, int] = {}
    for m in re.finditer(r"^#{1,6} (.+)$", re.sub(r"```.*?```", "", text, flags=re.S), re.M):
        slug = re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def test_every_relative_link_in_the_docs_reaches_a_file_and_its_heading():
    """A page folded into another (arena-overhead.md into arena.md) leaves no dangling link."""
    broken = []
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        prose = re.sub(r"`[^`\n]*`", "", re.sub(r"```.*?```", "", page.read_text(), flags=re.S))
        for target in re.findall(r"\]\(([^)\s]+)\)", prose):
            if re.match(r"[a-z]+:", target):
                continue
            path, _, anchor = target.partition("#")
            dest = page.parent / path if path else page
            if not dest.exists():
                broken.append(f"{page.name}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in _slugs(dest.read_text()):
                broken.append(f"{page.name}: {target} (no such heading)")
    assert not broken, broken
