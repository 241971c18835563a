"""The README's picture: one frame of `formation-mj demo --compare`'s side-by-side video (the
seed 000 controller and the shipped ppo_transport_nominal policy on the slippery floor).

    MUJOCO_GL=egl .venv/bin/python docs/gen/readme_picture.py [COMPARE_MP4]

Without an argument it runs `formation-mj demo --compare` into a temporary folder first (about
a minute on two cores; `make docs` does not run it, the picture is committed). Writes
docs/figures/side_by_side.jpg (frame FRAME, 960 px wide).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent.parent
FRAME = 300
OUT = ROOT / "docs" / "figures" / "side_by_side.jpg"


def main(argv: list[str]) -> int:
    import imageio.v2 as imageio
    from PIL import Image

    with tempfile.TemporaryDirectory() as tmp:
        if argv:
            video = Path(argv[0])
        else:
            subprocess.run([sys.executable, "-m", "formation_mj", "demo", "--out", f"{tmp}/demo",
                            "--compare", "--no-progress"], check=True)
            video = Path(tmp) / "demo" / "compare.mp4"
        frame = imageio.get_reader(video).get_data(FRAME)
    image = Image.fromarray(frame)
    image = image.resize((960, round(960 * image.height / image.width)), Image.LANCZOS)
    image.save(OUT, quality=82, optimize=True)
    print(f"wrote {OUT.relative_to(ROOT)} ({OUT.stat().st_size // 1024} KiB) from {video}, frame {FRAME}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
