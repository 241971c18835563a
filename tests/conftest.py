"""Shared set-up of the test suite."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

from formation_mj.errors import SimulationDiverged
from formation_mj.physics.kinematic_backend import KinematicSimulator

# Test files that import the `rl` extra (stable-baselines3, SuperSuit) at module level: a
# suite installed with `pip install -e .[dev]` alone collects without them (`make test` and
# CI install every extra and run them all). Tests elsewhere that need it importorskip it.
NEEDS_RL = ["test_policy_files.py", "test_shipped_policies.py", "test_supersuit.py", "test_train_seeds.py",
            "test_training.py"]


def _installed(*modules: str) -> bool:
    try:
        for name in modules:
            importlib.import_module(name)
    except ImportError:
        return False
    return True


collect_ignore = [] if _installed("stable_baselines3", "supersuit") else NEEDS_RL

# Tests load scripts of baselines/ as modules; those import their helper `_needs_venv` from
# their own folder, which is on sys.path when a script runs as a script.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "baselines"))


@pytest.fixture(autouse=True, scope="session")
def mujoco_log_file(tmp_path_factory):
    """MuJoCo appends its warnings (the divergence tests provoke some) to MUJOCO_LOG.TXT in
    the current folder — the repository root under pytest. Point it into the session's
    temporary folder instead; yields that file's path."""
    import mujoco

    log = mujoco.MjLogConfig.get()
    previous = log.logfile
    path = tmp_path_factory.mktemp("mujoco") / "MUJOCO_LOG.TXT"
    log.logfile = str(path)
    log.set()
    yield path
    log = mujoco.MjLogConfig.get()
    log.logfile = previous
    log.set()


def _live_children(pid: int) -> list[tuple[int, str]]:
    """(pid, command name) of the live processes whose parent is ``pid``, from /proc."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        name = text[text.index("(") + 1:text.rindex(")")]
        state, ppid = text[text.rindex(")") + 2:].split()[:2]
        if int(ppid) == pid and state != "Z":
            found.append((int(stat.parent.name), name))
    return found


@pytest.fixture
def live_children():
    """``live_children(pid)``: (pid, name) of the live child processes of ``pid`` (to check
    that no encoder outlives a run)."""
    return _live_children


def load_benchmark(name: str):
    """The script ``benchmarks/<name>.py`` as a module, for tests that assert on the very
    probe a benchmark prints (so a table and its test bound cannot measure different things)."""
    import importlib.util
    import sys

    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    module_name = f"benchmark_{name}"
    if module_name not in sys.modules:
        sys.path.insert(0, str(path.parent))  # a benchmark may import its sibling scripts
        spec = importlib.util.spec_from_file_location(module_name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module
        spec.loader.exec_module(module)
    return sys.modules[module_name]


class DivergesAt(KinematicSimulator):
    """A kinematic simulator whose physics 'blows up' at control step ``at``: its state turns
    to NaN and it raises `SimulationDiverged`, as a MuJoCo blow-up would."""

    def __init__(self, *args, at: int, **kwargs):
        super().__init__(*args, **kwargs)
        self.at = at

    def step(self, command, mode="unicycle"):
        if self.steps == self.at:
            self._x = self._x * np.nan  # the state is garbage now...
            raise SimulationDiverged(self.at, self.at * self.control_dt, "NaN in qacc (test)")
        super().step(command, mode)


def assert_sb3_vec_envs_equal(batched, reference, steps: int = 14, seed: int = 2) -> None:
    """Two SB3 vector envs of the same copies (``BatchedVecEnv`` and the process adapter)
    give the same observations, rewards, dones and terminal observations for the same
    random actions; both are closed after."""
    assert np.array_equal(batched.reset(), reference.reset())
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        actions = rng.uniform(-1, 1, (batched.num_envs, 2)).astype(np.float32)
        batched.step_async(actions)
        reference.step_async(actions)
        (o1, r1, d1, i1), (o2, r2, d2, i2) = batched.step_wait(), reference.step_wait()
        assert np.array_equal(o1, o2) and np.array_equal(r1, r2) and np.array_equal(d1, d2)
        for a, b in zip(i1, i2):
            if "terminal_observation" in b:
                assert np.array_equal(a["terminal_observation"], b["terminal_observation"])
                assert a["TimeLimit.truncated"] == b["TimeLimit.truncated"]
    batched.close()
    reference.close()


def assert_vector_copies_equal_singles(module, kwargs, copy_info, agent_info, n_envs=3, steps=30,
                                       seed=7, threads=1) -> int:
    """Copy b of ``module.vector_env`` against ``module.parallel_env`` reset with seed + b,
    action for action, through auto-resets (the single env reset without a seed when its
    episode ends): observations, rewards, flags, the infos ``copy_info`` (one value a copy)
    and ``agent_info`` (one an agent), ``diverged`` and every copy's ``state()``. Returns how
    many episodes ended."""
    def rows(d, agents):
        return np.stack([d[a] for a in agents])

    venv = module.vector_env(num_envs=n_envs, threads=threads, **kwargs)
    singles = [module.parallel_env(**kwargs) for _ in range(n_envs)]
    obs, _ = venv.reset(seed=seed)
    agents = singles[0].possible_agents
    first = agents[0]
    for b, single in enumerate(singles):
        assert np.array_equal(obs[b], rows(single.reset(seed=seed + b)[0], agents))
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(steps):
        actions = rng.uniform(-1.2, 1.2, (n_envs, len(agents), 2))
        obs, rewards, terms, truncs, info = venv.step(actions)
        for b, single in enumerate(singles):
            o, r, te, tr, inf = single.step({a: actions[b, i] for i, a in enumerate(agents)})
            done = te[first] or tr[first]
            assert bool(info["_final_observation"][b]) == done
            last = info["final_observation"][b] if done else obs[b]
            assert np.array_equal(last, rows(o, agents))
            assert np.array_equal(rewards[b], rows(r, agents))
            assert (np.array_equal(terms[b], rows(te, agents))
                    and np.array_equal(truncs[b], rows(tr, agents)))
            for key in copy_info:
                assert info[key][b] == inf[first][key], key
            for key in agent_info:
                assert np.array_equal(info[key][b], [inf[a][key] for a in agents]), key
            assert info["diverged"][b] == inf[first]["diverged"]
            if done:
                ends += 1
                assert np.array_equal(info["final_state"][b], single.state())  # before its reset
                assert np.array_equal(obs[b], rows(single.reset()[0], agents))
            assert np.array_equal(venv.state()[b], single.state())
    venv.close()
    return ends
