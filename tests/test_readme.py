"""The README's Python examples run as written (the evaluate example used to raise "a Policy
acts in the env it was made for")."""

from __future__ import annotations

import math
import re
from pathlib import Path

README = (Path(__file__).resolve().parent.parent / "README.md").read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", README, flags=re.S)


def _block(marker: str) -> str:
    found = [b for b in BLOCKS if marker in b]
    assert len(found) == 1, f"expected one README python block with {marker!r}, got {len(found)}"
    return found[0]


def test_the_environment_example_builds_both_envs():
    namespace: dict = {}
    exec(compile(_block('gymnasium.make("formation_mj/Tracking-v0"'), "README", "exec"), namespace)
    env = namespace["env"]  # the last one made: transport_v0
    observations, _ = env.reset(seed=0)
    assert len(observations) == 5


def test_the_evaluate_example_runs_as_written(capsys):
    namespace: dict = {}
    exec(compile(_block("evaluation.evaluate("), "README", "exec"), namespace)
    result = namespace["result"]
    assert result["seed"] == 0 and len(result["per_episode"]) == 2
    assert all(e["length"] == 50 for e in result["per_episode"])
    assert math.isfinite(result["mean_return"]) and 0.0 < result["mean_rms_error"] < 1.0
    printed = capsys.readouterr().out.split()
    assert len(printed) == 2 and all(math.isfinite(float(x)) for x in printed)


def test_the_policy_loop_runs_as_written(capsys):
    namespace: dict = {}
    exec(compile(_block("while env.agents:"), "README", "exec"), namespace)
    assert namespace["env"].steps == 100 and namespace["total"] > 0
    printed = capsys.readouterr().out
    assert printed.startswith("return ") and "in 100 steps" in printed


def test_the_scenario_example_is_a_valid_scenario(tmp_path):
    """The README's scenario TOML (the first toml block) loads as written."""
    from formation_mj.pipeline.scenario import load_scenario

    block = re.findall(r"```toml\n(.*?)```", README, flags=re.S)[0]
    path = tmp_path / "my_run.toml"
    path.write_text(block)
    scenario = load_scenario(path)
    assert scenario.name == "my_run" and scenario.n_robots == 2


def test_the_supersuit_block_imports_what_it_uses():
    block = _block("import supersuit as ss")
    assert "from formation_mj.envs import transport_v0" in block
    compile(block, "README", "exec")  # (tests/test_supersuit.py trains it)


def test_every_python_block_runs():
    """Every README python block executes as written (the SuperSuit block trains PPO for 100k
    steps: tests/test_supersuit.py runs that path; here it is compiled, above)."""
    for block in BLOCKS:
        if "import supersuit" in block:
            continue
        exec(compile(block, "README", "exec"), {})


def test_the_effects_fragment_is_valid_in_a_scenario():
    """The README's real-robot effects block (the second toml block) is valid in the first
    block's scenario."""
    import tomllib

    from formation_mj.pipeline.scenario import scenario_from_dict

    first, fragment = (tomllib.loads(b) for b in re.findall(r"```toml\n(.*?)```", README, flags=re.S)[:2])
    data = {**first, **fragment, "conditions": {**first.get("conditions", {}), **fragment["conditions"]}}
    scenario = scenario_from_dict(data)
    assert scenario.effects.encoders is not None and scenario.conditions.wheel_stiction == 0.2


def _commands():
    """Every `formation-mj ...` command of the README's sh blocks (continuations joined,
    comments cut; those with a ... placeholder left out)."""
    import shlex

    for block in re.findall(r"```sh\n(.*?)```", README, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split("  #")[0].split(" # ")[0].strip()
            if line.startswith("formation-mj ") and "..." not in line and "[--" not in line:  # (synopses)
                yield shlex.split(line)[1:]


def test_every_formation_mj_command_in_the_readme_parses():
    """The README's commands use options the CLI has (run for real in the tests of each
    command; here: that none has drifted from the parser)."""
    from formation_mj import cli
    from formation_mj.studies import gap

    commands = list(_commands())
    assert len(commands) >= 10
    for args in commands:
        parser = gap._parser() if args[0] == "gap" else cli._parser()
        try:
            parser.parse_args(args[1:] if args[0] == "gap" else args)
        except SystemExit as stop:
            raise AssertionError(f"formation-mj {' '.join(args)}: refused by the parser") from stop
