"""One page per paper (seed 000-004): the reference; what is implemented, equation by
equation, with the readings the text extraction forced (one hand-written section per
controller module, docs/gen/papers/<module>.md; the module docstrings keep a summary, the
equation tags and a line per reading); what is reproduced and the command that makes it
(docs/gen/papers/sNNN.md, written by hand); and the rows of the gap table (docs/results/gap.md)
for the paper's scenarios."""

from __future__ import annotations

import common

PAPERS_DIR = common.DOCS / "gen" / "papers"  # the hand-written parts

# seed -> reference as the extraction gives it (../shared/seeds/README.md of the project), the
# controller modules, and what the project takes from it
PAPERS = {
    "000": {
        "title": "Formation control of differential-drive robots with input saturation and constraints "
                 "on formation size",
        "reference": "Lecture slides (the author is not named in the text extraction): virtual structure, "
                     "warehouse box transport by TurtleBot-class robots.",
        "modules": ["s000_saturated"],
        "takes": "saturated tracking controller (7)–(8), gain conditions (9)–(10), circular virtual-structure "
                 "formation (14)–(19), formation-size conditions (16)–(17), Examples 1–3 with Table 1",
    },
    "001": {
        "title": "Review of formation control approaches and their implementation considering a realistic "
                 "model of mobile robots",
        "reference": "Studienarbeit (the author is not named in the text extraction).",
        "modules": ["s001_cascade", "s001_lpsi", "s001_ll", "s001_psd_avoid"],
        "takes": "DC-motor model (3.3)–(3.8), wheel-speed PID (3.10)–(3.11), odometry (2.1)–(2.2), cascade "
                 "formation tracking (4.1)–(4.5), l–ψ (4.8)–(4.13), l–l (4.16)–(4.18), PSD collision "
                 "avoidance (4.20)–(4.21); sampling rate, packet loss, encoder noise and missing ticks",
    },
    "002": {
        "title": "Leader–follower formation control of nonholonomic mobile robots with input constraints",
        "reference": "L. Consolini, F. Morbidi, D. Prattichizzo, M. Tosques (the extraction gives the "
                     "authors and title, not the venue).",
        "modules": ["s002_consolini"],
        "takes": "(d, φ)-formation in the follower's frame, Theorem 1 feasibility conditions (4)–(7), "
                 "control (8), Theorem 2 stabilizer (27)–(29), the simulation of Sect. 5",
    },
    "003": {
        "title": "Differentially-driven robots moving in formation — leader–follower approach",
        "reference": "M. Kiełczewski, W. Kowalczyk, B. Krysiak, Institute of Automatic Control and "
                     "Robotics, Poznan University of Technology (MTracker robots, OptiTrack, ROS).",
        "modules": ["s003_apf_chain"],
        "takes": "chain leader–follower controller (14) with APF collision avoidance (2)–(3), (9)–(13), "
                 "reference freeze (Assumption 2), minimum speed rule (Assumption 4), experiments EX1/EX2",
    },
    "004": {
        "title": "Decentralized leader–follower formation control within obstacle cluttered environments "
                 "under field of view constraints",
        "reference": "Diploma thesis, School of Mechanical Engineering (supervised by Prof. Konstantinos "
                     "Kyriakopoulos; the author is not named in the text extraction).",
        "modules": ["s004_fov"],
        "takes": "bounded barrier functions (3.1)–(3.4), tracking law (3.5)–(3.12), multiregional obstacle "
                 "avoidance (Table 1, (3.13)–(3.23)), leader-loss path following (3.24)–(3.36), "
                 "Simulation Studies A–C",
    },
}


def gap_rows(seed: str) -> list[str]:
    """The header and this seed's rows of the gap table on docs/results/gap.md."""
    text = (common.DOCS / "results" / "gap.md").read_text()
    table = [line for line in text.splitlines() if line.startswith("| ")]
    return table[:2] + [line for line in table[2:] if f"| seed {seed} |" in line]


def generate() -> list:
    from formation_mj.control.controllers import CONTROLLERS

    written = []
    index = ["# Papers", "",
             "The analytical controllers come from five sources (\"seed NNN\" in the docstrings; equation "
             "numbers such as `seed 001 (4.9)` refer to the text extractions of these sources, kept in "
             "the project's `shared/seeds/`). One page each: the reference, what is implemented equation "
             "by equation, what is reproduced and with which command, and the kinematic-vs-physics gap "
             "of its scenarios.", "", "| seed | source | controllers |", "| --- | --- | --- |"]
    by_module = {type(c).__module__ if not isinstance(c, type) else c.__module__: n
                 for n, c in CONTROLLERS.items()}
    for seed, paper in PAPERS.items():
        names = [n for m, n in by_module.items() if m.rsplit(".", 1)[-1] in paper["modules"]]
        page = [f"# Seed {seed}: {paper['title']}", "",
                f"**Reference.** *{paper['title']}.* {paper['reference']} Text extraction: "
                f"`shared/seeds/{seed}_*.txt`. See also `CITATION.cff` for citing this testbed.", "",
                f"**What the project takes from it:** {paper['takes']}.", "",
                "**Controllers:** " + ", ".join(f"`{n}`" for n in names) + ".", ""]
        page += ["## What is implemented, equation by equation", "",
                 "Equation tags as in the text extraction. Where the extraction lost something "
                 "(a sign, a digit, a fraction bar), the section says what was read and why; "
                 "each module's docstring (in the [API reference](../../api/control.md)) keeps "
                 "the summary, the tags and one line per reading.", ""]
        for module in paper["modules"]:
            page += [f"### `formation_mj.control.controllers.{module}`", "",
                     f"Source: `formation_mj/control/controllers/{module}.py`.", "",
                     (PAPERS_DIR / f"{module}.md").read_text().strip(), ""]
        page += ["## What is reproduced, and the command that makes it", "",
                 (PAPERS_DIR / f"s{seed}.md").read_text().strip(), ""]
        page += ["## The gap the unicycle hides", "",
                 "This paper's scenarios on both backends, from the [gap table](../../results/gap.md) "
                 "(`formation-mj gap --out runs/gap --workers 2`; the columns are explained there):", "",
                 *gap_rows(seed), ""]
        page.append(common.footer("docs/gen/gen_papers.py"))
        written.append(common.write(f"papers/s{seed}.md", "\n".join(page)))
        index.append(f"| [{seed}](s{seed}.md) | {paper['title']} | {', '.join(f'`{n}`' for n in names)} |")
    index.append(common.footer("docs/gen/gen_papers.py"))
    written.append(common.write("papers/index.md", "\n".join(index)))
    return written
