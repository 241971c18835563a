"""MuJoCo Warp on Warp's CPU device steps the batched transport scene like CPU MuJoCo.

Skipped unless ``mujoco_warp`` is installed (the ``warp`` extra, which ``make test`` installs;
docs/scaling.md). The rollout code is the one of
benchmarks/warp_cpu.py, so the figures printed there and the bound asserted here share it.

The bounds. MuJoCo Warp computes in float32 (epsilon 1.2e-7, i.e. 3e-8 m at the scene's 0.3 m),
CPU MuJoCo in float64, and the contact solver amplifies the difference. CPU MuJoCo itself is not
sensitive at that level: rounding its start state or controls to float32 moves it by 1e-8 m.
Measured after 40 steps (docs/scaling.md):

- voltage input (speed_loop "discrete"): at most 5e-6 m, median over worlds below 1e-6 m.
  Asserted: median < 1e-5 m (about 10x; a wrong motor or contact law would shift every world)
  and max < 1e-4 m (20x, 1/330 of the wheel radius);
- the dcmotor's own loop ("physics", inputs pos vel voltage): up to 1.5e-4 m, median 3e-5 m
  over 8 worlds. It is larger in the worlds that turn hard. It is not the voltage clamp (checked
  with it off) and not the controller (single-world traces agree to 1e-6 rad), and the cause is
  not isolated yet. Asserted: max < 1e-3 m only (7x), which still catches blow-ups, a missing
  dcmotor law, and overflowing contact buffers.

The bodies must travel more than 10x the max bound (they travel 2–3 cm in 0.2 s), so the
comparison cannot pass on a scene that stands still.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("mujoco_warp")

from conftest import load_benchmark  # noqa: E402

from formation_mj.physics.conditions import Conditions  # noqa: E402

# [m] (median over worlds, max), see the module docstring
BOUNDS = {"discrete": (1e-5, 1e-4), "physics": (None, 1e-3), None: (None, 1e-3)}
NWORLD, NSTEP = 8, 40  # 40 physics steps = 0.2 s = two control steps of the physics loop

SPEED_LOOPS = (["physics", "discrete"] if "speed_loop" in {f.name for f in dataclasses.fields(Conditions)}
               else [None])


@pytest.mark.slow
@pytest.mark.parametrize("speed_loop", SPEED_LOOPS)
def test_warp_cpu_matches_cpu_mujoco(speed_loop):
    bench = load_benchmark("warp_cpu")
    model = bench.transport_model(speed_loop)
    start = bench.settled_data(model)
    cmd = bench.make_command(model, start, NWORLD, NSTEP)
    reference, _, ncon, nefc = bench.cpu_rollout(model, start, cmd)
    nconmax, njmax = 2 * ncon, 2 * nefc
    qpos, _, _, used = bench.warp_rollout(model, start, cmd, nconmax, njmax, device="cpu")

    assert used["nacon"] <= NWORLD * nconmax and used["nefc_max"] <= njmax  # no overflow
    assert np.isfinite(qpos).all()
    median_bound, max_bound = BOUNDS[speed_loop]
    travelled = bench.position_error(model, reference, np.repeat(start.qpos[None], NWORLD, 0))
    assert travelled > 10 * max_bound, f"the bodies barely moved ({travelled:.2e} m)"
    per_world = np.array([bench.position_error(model, qpos[w:w + 1], reference[w:w + 1])
                          for w in range(NWORLD)])
    if median_bound is not None:
        assert np.median(per_world) < median_bound, f"median difference {np.median(per_world):.2e} m"
    assert per_world.max() < max_bound, (f"Warp (CPU) vs CPU MuJoCo: {per_world.max():.2e} m "
                                         f"after {NSTEP} steps")
