"""Write the site's generated pages into docs/generated/ (run by `make docs` before
`mkdocs build --strict`; run from the repository root with MUJOCO_GL=egl).

    python docs/gen/build.py            # every generator below
    python docs/gen/build.py cli envs   # some of them

Each page comes from the code's own specs, so it cannot drift from them:

- ``cli``: the CLI reference from `formation_mj.cli`'s argparse parser (`gen_cli.py`);
- ``scenarios``: the scenario keys, conditions and shipped scenario files (`gen_scenarios.py`);
- ``robots``: one page per `ROBOTS` entry with its asset README and a picture rendered from
  the MJCF (`gen_robots.py`);
- ``envs``: one card per environment from the env class's docstring and a live instance,
  with a short video of a controller acting in it (`gen_envs.py`);
- ``papers``: one page per seed 000-004 from the hand-written sections (docs/gen/papers/), the
  references, the scenarios and their rows of the gap table (`gen_papers.py`).

Videos and pictures are cached in docs/generated/ under a key of the inputs they depend on
(the generator's source and the package version); ``FORMATION_MJ_DOCS_FORCE=1`` renders them
again.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path.insert(0, str(HERE))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import common  # noqa: E402

GENERATORS = ("cli", "scenarios", "robots", "envs", "papers")


def main(argv: list[str]) -> int:
    names = argv or list(GENERATORS)
    unknown = [n for n in names if n not in GENERATORS]
    if unknown:
        print(f"error: unknown generator {', '.join(unknown)}; allowed: {', '.join(GENERATORS)}",
              file=sys.stderr)
        return 2
    common.OUT.mkdir(parents=True, exist_ok=True)
    for name in names:
        start = time.perf_counter()
        module = __import__(f"gen_{name}")
        written = module.generate()
        print(f"docs/gen: {name}: {len(written)} files in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
