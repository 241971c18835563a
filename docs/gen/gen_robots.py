"""One page per robot model: the numbers of `formation_mj.physics.robots.ROBOTS`, a picture
rendered off-screen from the robot's own `assets/<name>/scene.xml`, and its asset README
(every number with its source)."""

from __future__ import annotations

import dataclasses

import common
import numpy as np

WIDTH, HEIGHT = 400, 300


def render_picture(name: str, path) -> None:
    """The robot alone on its floor, seen from the front left (MuJoCo's off-screen renderer)."""
    import mujoco
    from PIL import Image

    model = mujoco.MjModel.from_xml_path(str(common.ROOT / "assets" / name / "scene.xml"))
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, WIDTH)
    model.vis.global_.offheight = max(model.vis.global_.offheight, HEIGHT)
    data = mujoco.MjData(model)
    if model.nkey:
        mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    size = max(float(model.stat.extent), 0.2)
    camera.lookat[:] = model.stat.center
    camera.distance = 0.9 * size
    camera.azimuth, camera.elevation = 135.0, -25.0
    with mujoco.Renderer(model, HEIGHT, WIDTH) as renderer:
        renderer.update_scene(data, camera)
        pixels = renderer.render()
    Image.fromarray(np.ascontiguousarray(pixels)).save(path, optimize=True)


def _value(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def generate() -> list:
    from formation_mj.physics.robots import ROBOTS

    key = common.cache_key(render_picture)
    written = []
    index = ["# Robots", "",
             "The robot models, one folder each in `assets/` (MuJoCo Menagerie's layout: `<robot>.xml`, "
             "`scene.xml`, a README giving every number with its source). The numbers below are "
             "`formation_mj.physics.robots.ROBOTS`, which the MJCF is checked against "
             "(`tests/test_robot_models.py`, `tests/test_asset_readmes.py`). `formation-mj list` prints them too.",
             "",
             "| type | robot | r [m] | L [m] | mass [kg] | v_max [m/s] | ω_max [rad/s] | wheel limit [rad/s] "
             "| motor v = r·ω₀ [m/s] | payload [kg] |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, spec in ROBOTS.items():
        motor_v = spec.wheel_radius * spec.motor.no_load_speed
        index.append(f"| [`{name}`]({name}.md) | {spec.description} | {spec.wheel_radius:g} | "
                     f"{spec.wheel_separation:g} | {spec.mass:g} | {spec.v_max:g} | {spec.omega_max:g} | "
                     f"{spec.wheel_speed_limit:.3g} | {motor_v:.3g} | {spec.payload_max:g} |")
        picture = common.OUT / "robots" / f"{name}.png"
        picture.parent.mkdir(parents=True, exist_ok=True)
        if not common.cached(picture, key):
            render_picture(name, picture)
            common.mark_cached(picture, key)
        written.append(picture)
        rows = ["| field | value |", "| --- | --- |"]
        for f in dataclasses.fields(spec):
            value = getattr(spec, f.name)
            if dataclasses.is_dataclass(value):
                for g in dataclasses.fields(value):
                    rows.append(f"| `{f.name}.{g.name}` | {_value(getattr(value, g.name))} |")
            elif f.name not in ("name", "description"):
                rows.append(f"| `{f.name}` | {_value(value)} |")
        readme = (common.ROOT / "assets" / name / "README.md").read_text()
        title, _, rest = readme.partition("\n")
        page = [title, "", f"![{name} rendered from assets/{name}/scene.xml]({name}.png)", "",
                f"*Rendered off-screen from `assets/{name}/scene.xml` by `docs/gen/gen_robots.py`.*", "",
                f"## `ROBOTS[\"{name}\"]`", "", f"{spec.description}.", "", *rows, "",
                f"## From `assets/{name}/README.md`", "",
                common.escape_html(rest.replace("\n## ", "\n### ")).strip(), "",
                common.footer("docs/gen/gen_robots.py")]
        written.append(common.write(f"robots/{name}.md", "\n".join(page)))
    index += ["", "The payload box and the floor are in `assets/payloads/` and `assets/arenas/`; "
              "`assets/README.md` explains the modelling choices (motors, wheels, castors, friction).",
              common.footer("docs/gen/gen_robots.py")]
    written.append(common.write("robots/index.md", "\n".join(index)))
    return written
