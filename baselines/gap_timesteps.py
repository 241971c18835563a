"""The gap table's mujoco rows at the envs' 10 ms physics against the scenarios' own 5 ms.

Runs `formation_mj.studies.gap.gap_table` twice (each scenario's own MuJoCo step, then
``--physics-timestep``, default 0.01 s), and writes ``DIR/timesteps.md`` (and prints it): per
scenario, the status, RMS and final place error and collisions at both steps, and whether
the figures hold at the larger step. They hold when the status and the number of
collisions are the same and both errors moved by at most ``TOLERANCE_M`` or
``TOLERANCE_RELATIVE`` of their value, whichever is larger. The kinematic rows do not depend
on the MuJoCo step; the script checks that they came out identical::

    python baselines/gap_timesteps.py --out runs/gap_timesteps --workers 2
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import _needs_venv  # noqa: F401  (a clear message outside the project's virtualenv)

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run from a checkout too

from formation_mj.studies.gap import gap_table  # noqa: E402

TOLERANCE_M = 0.002       # 2 mm
TOLERANCE_RELATIVE = 0.01  # 1 % of the error


def _close(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is b
    return abs(a - b) <= max(TOLERANCE_M, TOLERANCE_RELATIVE * abs(a))


def _mm(x: float | None) -> str:
    return "—" if x is None else f"{1000 * x:.3g}"


def compare(small: list[dict], large: list[dict], step: float) -> tuple[str, int]:
    """The markdown table of the mujoco rows and how many hold."""
    by_key = {(r["scenario"], r["backend"]): r for r in large}
    for row in small:
        if row["backend"] == "kinematic" and row != by_key[(row["scenario"], "kinematic")]:
            raise SystemExit(f"{row['scenario']}: the kinematic row changed with the MuJoCo step")
    lines = [f"| scenario | status | RMS error [mm] 5 ms → {step * 1000:g} ms | final error [mm] "
             f"5 ms → {step * 1000:g} ms | collisions | holds |", "| --- | --- | --- | --- | --- | --- |"]
    held = 0
    for a in (r for r in small if r["backend"] == "mujoco"):
        b = by_key[(a["scenario"], "mujoco")]
        same = a["status"] == b["status"] and a["collisions"] == b["collisions"]
        holds = same and _close(a["rms_error_m"], b["rms_error_m"]) and _close(a["final_error_m"],
                                                                                b["final_error_m"])
        held += holds
        status = a["status"] if a["status"] == b["status"] else f"{a['status']} → {b['status']}"
        lines.append(f"| `{a['scenario']}` | {status} | {_mm(a['rms_error_m'])} → {_mm(b['rms_error_m'])} "
                     f"| {_mm(a['final_error_m'])} → {_mm(b['final_error_m'])} "
                     f"| {a['collisions']} → {b['collisions']} | {'yes' if holds else '**no**'} |")
    return "\n".join(lines) + "\n", held


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, type=Path, help="folder for timesteps.md")
    parser.add_argument("--workers", type=int, default=0)
    parser.add_argument("--physics-timestep", type=float, default=0.01)
    args = parser.parse_args()
    start = time.perf_counter()
    small = gap_table(None, workers=args.workers)
    middle = time.perf_counter()
    large = gap_table(None, workers=args.workers, physics_timestep=args.physics_timestep)
    end = time.perf_counter()
    table, held = compare(small, large, args.physics_timestep)
    n = sum(r["backend"] == "mujoco" for r in small)
    text = (table + f"\n{held} of {n} scenarios hold at {args.physics_timestep * 1000:g} ms "
            f"(tolerance {TOLERANCE_M * 1000:g} mm or {TOLERANCE_RELATIVE:.0%}); both tables "
            f"in {middle - start:.0f} s and {end - middle:.0f} s with {args.workers} workers.\n")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "timesteps.md").write_text(text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
