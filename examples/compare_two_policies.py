"""Compare two policies over a grid: the seed 000 law with the paper's gains against its
tuned parameter set, on two floors, paired episodes, with the report a reviewer reads.

    .venv/bin/python examples/compare_two_policies.py [OUT]    # default runs/example_compare

FORMATION_MJ_EXAMPLE_EPISODES (default 10) and FORMATION_MJ_EXAMPLE_STEPS (default 300, the
full episode) make it shorter (the tests set 2 and 20). `formation-mj compare` is the same
from the command line.
"""

import os
import sys

from formation_mj.studies.compare import compare

episodes = int(os.environ.get("FORMATION_MJ_EXAMPLE_EPISODES", "10"))
steps = int(os.environ.get("FORMATION_MJ_EXAMPLE_STEPS", "300"))
out = sys.argv[1] if len(sys.argv) > 1 else "runs/example_compare"

if __name__ == "__main__":
    result = compare("transport", ["paper=s000_saturated_tracking", "tuned=s000_saturated_tracking_tuned"],
                     [("floor_friction", [1.0, 0.1])], out=out, episodes=episodes, max_steps=steps)
    print(open(os.path.join(out, "report.md")).read().split("\n## ")[0])
    print(f"report: {out}/report.md, episodes: {out}/episodes.csv")
