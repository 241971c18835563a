"""Every code block of the README and the documentation pages runs as written.

A fenced block is an example by its language: ``python`` blocks execute, ``toml`` blocks load
(a whole scenario, or a fragment merged into the first scenario of its page), ``sh`` blocks'
`formation-mj` commands parse with the CLI's own parser and the quick ones run
(`QUICK_COMMANDS`; the long ones — a full comparison, a training — are run by the tests of
each command at small size). ``text`` blocks are output and equations, not code. Pages:
README.md, CONTRIBUTING.md, docs/**/*.md written by hand (docs/generated/ is made by docs/gen/ from the code)
and the hand-written parts of the paper pages (docs/gen/papers/*.md)."""

from __future__ import annotations

import math
import re
import shlex
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
# docs/extending.md is one program in five blocks that registers a robot and a controller:
# tests/test_extending.py runs it in order, in one namespace, and puts the registries back
PAGES = sorted([REPO / "README.md", REPO / "CONTRIBUTING.md",
                *(p for p in (REPO / "docs").rglob("*.md")
                  if "generated" not in p.parts and p.name != "extending.md"),
                *(REPO / "docs" / "gen" / "papers").glob("*.md")])
# a fence at the start of a line, or indented inside a list item (its body dedented)
FENCE = re.compile(r"^( *)```(\w+)[^\n]*\n(.*?)^\1```", flags=re.S | re.M)
# the sh commands run for real here (seconds each); every other one is parsed
QUICK_COMMANDS = ("formation-mj check ",)


def blocks(language: str, page: Path | None = None) -> list[tuple[Path, str]]:
    return [(p, textwrap.dedent(m.group(3))) for p in ([page] if page else PAGES)
            for m in FENCE.finditer(p.read_text()) if m.group(2) == language
            and "--8<--" not in m.group(3)]  # (included files: the examples, run by test_examples)


def _block(marker: str) -> str:
    found = [b for _, b in blocks("python") if marker in b]
    assert len(found) == 1, f"expected one python block with {marker!r}, got {len(found)}"
    return found[0]


def test_the_pages_have_blocks():
    assert len(blocks("python")) >= 6 and len(blocks("toml")) >= 2 and len(blocks("sh")) >= 8
    readme = (REPO / "README.md").read_text()
    assert len(readme.splitlines()) < 200


def test_the_environment_example_builds_both_envs():
    namespace: dict = {}
    exec(compile(_block('gymnasium.make("formation_mj/Tracking-v0"'), "docs", "exec"), namespace)
    env = namespace["env"]  # the last one made: transport_v0
    observations, _ = env.reset(seed=0)
    assert len(observations) == 5


def test_the_evaluate_example_runs_as_written(capsys):
    namespace: dict = {}
    exec(compile(_block("# or let evaluate build the env"), "docs", "exec"), namespace)
    result = namespace["result"]
    assert result["seed"] == 0 and len(result["per_episode"]) == 2
    assert all(e["length"] == 50 for e in result["per_episode"])
    assert math.isfinite(result["mean_return"]) and 0.0 < result["mean_rms_error"] < 1.0
    printed = capsys.readouterr().out.split()
    assert len(printed) == 2 and all(math.isfinite(float(x)) for x in printed)


def test_the_readme_example_runs_as_written(capsys):
    namespace: dict = {}
    exec(compile(_block("# a paper's controller as a policy"), "README", "exec"), namespace)
    result = namespace["result"]
    assert [e["length"] for e in result["per_episode"]] == [50, 50]
    assert 0.0 < result["mean_rms_error"] < 1.0
    assert capsys.readouterr().out.startswith("return ")


def test_the_policy_loop_runs_as_written(capsys):
    namespace: dict = {}
    exec(compile(_block("while env.agents:"), "docs", "exec"), namespace)
    assert namespace["env"].steps == 100 and namespace["total"] > 0
    printed = capsys.readouterr().out
    assert printed.startswith("return ") and "in 100 steps" in printed


def test_the_supersuit_block_imports_what_it_uses():
    block = _block("import supersuit as ss")
    assert "from formation_mj.envs import transport_v0" in block
    compile(block, "docs", "exec")  # (tests/test_supersuit.py trains it)


def test_every_python_block_runs():
    """Every python block executes as written (the SuperSuit block trains PPO for 100k steps:
    tests/test_supersuit.py runs that path; here it is compiled, above; the BenchMARL block
    runs where the `benchmarl` extra is installed)."""
    import importlib.util

    has_benchmarl = importlib.util.find_spec("benchmarl") is not None
    for page, block in blocks("python"):
        if "import supersuit" in block:
            continue
        if "formation_mj.benchmarl" in block and not has_benchmarl:
            continue  # (the `benchmarl` extra; make test installs it)
        exec(compile(block, str(page), "exec"), {})


def test_the_scenario_example_is_a_valid_scenario(tmp_path):
    """The scenario page's TOML (its first toml block) loads as written."""
    from formation_mj.pipeline.scenario import load_scenario

    block = blocks("toml", REPO / "docs" / "scenarios.md")[0][1]
    path = tmp_path / "my_run.toml"
    path.write_text(block)
    scenario = load_scenario(path)
    assert scenario.name == "my_run" and scenario.n_robots == 2


def test_every_toml_block_is_valid():
    """Each toml block is a scenario, or a fragment valid in the first scenario of its page
    (the real-robot effects block of docs/scenarios.md)."""
    import tomllib

    from formation_mj.pipeline.scenario import scenario_from_dict

    checked = 0
    for page in PAGES:
        found = [tomllib.loads(b) for _, b in blocks("toml", page)]
        if not found:
            continue
        first = found[0]
        for data in found:
            merged = data if "name" in data else {
                **first, **data, "conditions": {**first.get("conditions", {}), **data.get("conditions", {})}}
            scenario = scenario_from_dict(merged)
            checked += 1
            if "effects" in data:
                assert scenario.effects.odometry is not None and scenario.conditions.wheel_stiction == 0.2
    assert checked >= 2


def _commands():
    """Every `formation-mj ...` command of the sh blocks (continuations joined, comments cut;
    those with a ... placeholder left out)."""
    for page, block in blocks("sh"):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split("  #")[0].split(" # ")[0].strip()
            if line.startswith("formation-mj ") and "..." not in line and "[--" not in line:
                yield page, line


def test_every_formation_mj_command_parses():
    """The pages' commands use options the CLI has (run for real in the tests of each
    command; here: that none has drifted from the parser)."""
    from formation_mj import cli

    sys.path.insert(0, str(REPO / "docs" / "gen"))
    from gen_cli import gap_module

    commands = list(_commands())
    assert len(commands) >= 10
    for page, line in commands:
        args = shlex.split(line)[1:]
        parser = gap_module()._parser() if args[0] == "gap" else cli._parser()
        try:
            parser.parse_args(args[1:] if args[0] == "gap" else args)
        except SystemExit as stop:
            raise AssertionError(f"{page.name}: {line}: refused by the parser") from stop


@pytest.mark.parametrize("prefix", QUICK_COMMANDS)
def test_the_quick_commands_run(prefix, tmp_path):
    """`check` as the pages write it (the s000_ex3_square check exits 1 by design:
    its (16) fails)."""
    lines = sorted({line for _, line in _commands() if line.startswith(prefix)
                    and not any(w.isupper() and len(w) > 2 for w in line.split())})  # (synopses)
    assert lines
    for line in lines:
        proc = subprocess.run([sys.executable, "-m", "formation_mj", *shlex.split(line)[1:]],
                              cwd=tmp_path, capture_output=True, text=True, timeout=120)
        expected = 1 if "s000_ex3_square" in line else 0
        assert proc.returncode == expected, (line, proc.stderr)
        assert proc.stdout.strip()


def test_every_env_card_import_block_runs():
    """The generated env cards' python block (docs/gen/gen_envs.py's CARDS, what the card
    prints) builds the env it names."""
    sys.path.insert(0, str(REPO / "docs" / "gen"))
    from gen_envs import CARDS

    for slug, card in CARDS.items():
        namespace: dict = {}
        exec(compile(card["import"], f"card {slug}", "exec"), namespace)
        env = namespace["env"]
        env.reset(seed=0)
        env.close()
