"""One card per environment: the import line, agents and spaces read from a live instance, the
class docstring (which the env module generates from its ARGUMENTS, observation layouts and
reward terms) as Markdown, and a short video of a controller acting in it.

The videos are small on purpose (VIDEO_STEPS control steps at 320 x 240, H.264): they show what
the task looks like, not a result."""

from __future__ import annotations

from pathlib import Path

import common
import numpy as np

VIDEO_STEPS = 40
WIDTH, HEIGHT = 320, 240

# card -> (title, how it is made, the keywords, the controller acting in the video, what it is)
CARDS: dict[str, dict] = {
    "transport_v0": {
        "title": "transport_v0",
        "import": "from formation_mj.envs import transport_v0\n"
                  "env = transport_v0.parallel_env()        # or transport_v0.env() (AEC), "
                  "pettingzoo.make(\"parallel\", \"formation_mj/Transport-v0\")",
        "make": lambda: __import__("formation_mj.envs.transport_v0", fromlist=["x"]).parallel_env(
            render_mode="rgb_array"),
        "controller": "s000_saturated_tracking",
        "vector": "`transport_v0.vector_env(num_envs=32, threads=2, preset=\"slippery\")` steps B copies "
                  "together: arrays shaped `[B, N, …]`, auto-reset in the same step; copy b of "
                  "`reset(seed=s)` is `parallel_env(...)` reset with seed s + b, bit for bit "
                  "(`tests/test_transport_vector.py`). `formation-mj train transport` trains on it.",
        "doc": "formation_mj.envs.transport_v0:TransportEnv",
    },
    "tracking_v0": {
        "title": "Tracking-v0",
        "import": "import gymnasium, formation_mj          # importing formation_mj registers the ids\n"
                  "env = gymnasium.make(\"formation_mj/Tracking-v0\", robot=\"burger\", preset=\"slippery\")",
        "make": lambda: __import__("gymnasium").make("formation_mj/Tracking-v0", render_mode="rgb_array"),
        "controller": "s000_saturated_tracking",
        "vector": "`gymnasium.make_vec(\"formation_mj/Tracking-v0\", num_envs=32, "
                  "vectorization_mode=\"vector_entry_point\")` returns a `TrackingVectorEnv`: copy b of "
                  "`reset(seed=s)` is bit for bit `gymnasium.make(...)` reset with seed s + b "
                  "(`tests/test_tracking_vector.py`).",
        "doc": "formation_mj.envs.tracking_v0:TrackingEnv",
    },
    "follow_v0": {
        "title": "follow_v0 (l–ψ, seed 001)",
        "import": "from formation_mj.envs import follow_v0\n"
                  "env = follow_v0.parallel_env(controller=\"s001_lpsi\")   # or pettingzoo.make(\"parallel\", "
                  "\"formation_mj/Follow-v0\")",
        "kwargs": {"controller": "s001_lpsi"},
        "controller": "s001_lpsi",
        "vector": "`follow_v0.vector_env(num_envs=32, threads=2, controller=\"s001_lpsi\")` steps B "
                  "copies together (every family, the camera included): arrays shaped `[B, N, …]`, "
                  "auto-reset in the same step; copy b of `reset(seed=s)` is `parallel_env(...)` reset "
                  "with seed s + b, bit for bit (`tests/test_follow_vector.py`). `formation-mj train "
                  "follow` trains on it.",
        "doc": "formation_mj.envs.follow_v0:FollowEnv",
    },
    "follow_v0_ll": {
        "title": "follow_v0, family ll (seed 001's l–l)",
        "import": "from formation_mj.envs import follow_v0\nenv = follow_v0.parallel_env(controller=\"s001_ll\")",
        "kwargs": {"controller": "s001_ll"}, "controller": "s001_ll",
    },
    "follow_v0_dphi": {
        "title": "follow_v0, family dphi (seed 002, Consolini et al.)",
        "import": "from formation_mj.envs import follow_v0\nenv = follow_v0.parallel_env(controller=\"s002_consolini\")",
        "kwargs": {"controller": "s002_consolini"}, "controller": "s002_consolini",
    },
    "follow_v0_offset": {
        "title": "follow_v0, family offset (seed 003's APF chain)",
        "import": "from formation_mj.envs import follow_v0\nenv = follow_v0.parallel_env(controller=\"s003_apf_chain\")",
        "kwargs": {"controller": "s003_apf_chain"}, "controller": "s003_apf_chain",
    },
    "follow_v0_camera": {
        "title": "follow_v0 with the camera (seed 004 Study C)",
        "import": "from formation_mj.envs import follow_v0\nenv = follow_v0.parallel_env(controller=\"s004_fov\")",
        "kwargs": {"controller": "s004_fov"}, "controller": "s004_fov",
    },
}


def _make(card: dict):
    if "make" in card:
        return card["make"]()
    from formation_mj.envs import follow_v0

    return follow_v0.parallel_env(render_mode="rgb_array", **card["kwargs"])


def render_video(card: dict, path: Path) -> dict:
    """VIDEO_STEPS steps of the card's controller acting in the env, one frame a step."""
    import imageio.v2 as imageio
    from PIL import Image

    from formation_mj.rl import policies

    env = _make(card)
    frames = []
    try:
        if hasattr(env, "possible_agents"):
            observations, infos = env.reset(seed=0)
            policy = policies.make(card["controller"], env)
            policy.reset(observations, infos)
            for _ in range(VIDEO_STEPS):
                frames.append(env.render())
                observations, _, _, _, infos = env.step(policy.act(observations, infos))
                if not env.agents:
                    break
        else:
            observation, info = env.reset(seed=0)
            policy = policies.make(card["controller"], env)
            policy.reset(observation, info)
            for _ in range(VIDEO_STEPS):
                frames.append(env.render())
                observation, _, terminated, truncated, info = env.step(policy.act(observation, info))
                if terminated or truncated:
                    break
        fps = env.metadata.get("render_fps", 10)
    finally:
        env.close()
    small = [np.asarray(Image.fromarray(f).resize((WIDTH, HEIGHT), Image.BILINEAR)) for f in frames]
    imageio.mimwrite(path, small, fps=fps, codec="libx264", quality=6, macro_block_size=16,
                     ffmpeg_params=["-movflags", "+faststart"])
    return {"frames": len(small), "fps": fps}


def _space(space) -> str:
    low, high = getattr(space, "low", None), getattr(space, "high", None)
    if low is not None and (np.ptp(low) > 0 or np.ptp(high) > 0):  # per-field bounds: the layout has them
        return f"`Box(shape={space.shape}, dtype={space.dtype})`, bounds per field (the layout table)"
    return f"`{space}`".replace("\n", " ")


def _facts(env) -> list[str]:
    base = getattr(env, "unwrapped", env)
    lines = ["| | |", "| --- | --- |"]
    if hasattr(base, "possible_agents"):
        agents = base.possible_agents
        first = agents[0]
        lines += [f"| agents | {len(agents)}: {', '.join(f'`{a}`' for a in agents)} |",
                  f"| action space (each agent) | {_space(base.action_space(first))} |",
                  f"| observation space (each agent) | {_space(base.observation_space(first))} |"]
        if hasattr(base, "state_space"):
            lines.append(f"| state space (`state()`) | {_space(base.state_space)} |")
    else:
        lines += [f"| action space | {_space(env.action_space)} |",
                  f"| observation space | {_space(env.observation_space)} |"]
    metadata = {k: v for k, v in base.metadata.items() if k in ("name", "render_fps", "render_modes")}
    lines.append(f"| metadata | `{metadata}` |")
    return lines


def _doc(target: str) -> str:
    module, _, name = target.partition(":")
    cls = getattr(__import__(module, fromlist=[name]), name)
    return common.escape_html(common.docstring_markdown(cls.__doc__))


def _layout(env) -> list[str]:
    base = getattr(env, "unwrapped", env)
    layout = getattr(base, "observation_layout", None)
    if layout is None or not hasattr(layout, "table"):
        return []
    return ["**This set-up's observation** (per agent):", "", common.escape_html(common.rst_tables_to_markdown(layout.table())), ""]


def generate() -> list:
    from formation_mj.envs import follow_v0, tracking_v0, transport_v0

    key = common.cache_key(render_video, _make, transport_v0, follow_v0, tracking_v0)
    written = []
    index = ["# Environments", "",
             "One card per environment and set-up: what to import, the agents and spaces (read from a "
             "live instance), the action, observation and state layouts with units and ranges, the "
             "reward terms, when an episode ends, the keywords and a short video of an analytical "
             "controller acting in it. The text of each card is the env class's docstring, which the "
             "env module generates from the same specs its code uses (`help(TransportEnv)` prints it).",
             "", "| card | video: the controller acting | frames |", "| --- | --- | --- |"]
    for slug, card in CARDS.items():
        video = common.OUT / "envs" / f"{slug}.mp4"
        video.parent.mkdir(parents=True, exist_ok=True)
        if not common.cached(video, key + slug):
            facts = render_video(card, video)
            common.mark_cached(video, key + slug, **facts)
        meta = __import__("json").loads(video.with_suffix(".mp4.json").read_text())
        written.append(video)
        env = _make(card)
        try:
            page = [f"# {card['title']}", "",
                    f'<video src="{slug}.mp4" controls loop muted playsinline width="{WIDTH}" '
                    f'height="{HEIGHT}"></video>', "",
                    f"*`{card['controller']}` acting for {meta['frames']} steps from `reset(seed=0)` "
                    f"({meta['frames'] / meta['fps']:.0f} s at {meta['fps']} frames/s; "
                    "rendered by `docs/gen/gen_envs.py`).*", "",
                    "```python", card["import"], "```", "", *_facts(env), ""]
            if "kwargs" in card:
                from formation_mj.envs import follow_v0

                setup = follow_v0.controller_setups().get(card["controller"], {})
                shown = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in setup.items()}
                page += [f"`controller=\"{card['controller']}\"` sets the task up in that controller's "
                         f"terms (`follow_v0.controller_setups()`): `{shown}`. "
                         f"`policies.make(\"{card['controller']}\", env)` acts in it.", ""]
                page += _layout(env)
            if "vector" in card:
                page += ["**Vector form.** " + card["vector"], ""]
            if "doc" in card:
                page += ["## The environment's documentation", "",
                         f"The docstring of `{card['doc'].replace(':', '.')}`:", "", _doc(card["doc"])]
            else:
                page += ["The rest of the task (reward terms, episode end, keywords) is on the "
                         "[follow_v0 card](follow_v0.md).", ""]
        finally:
            env.close()
        page.append(common.footer("docs/gen/gen_envs.py"))
        written.append(common.write(f"envs/{slug}.md", "\n".join(page)))
        index.append(f"| [{card['title']}]({slug}.md) | `{card['controller']}` | {meta['frames']} |")
    index.append(common.footer("docs/gen/gen_envs.py"))
    written.append(common.write("envs/index.md", "\n".join(index)))
    return written

