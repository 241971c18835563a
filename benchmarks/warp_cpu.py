"""MuJoCo Warp and MJX on this machine's CPU against CPU MuJoCo, on the transport scene.

Needs a virtualenv with ``mujoco-warp`` (and, for ``--mjx``, ``mujoco-mjx`` and ``jax[cpu]``)
besides formation_mj; see docs/scaling.md. Prints figures, asserts nothing about time.

    python benchmarks/warp_cpu.py [--worlds 32] [--steps 200] [--speed-loop physics|discrete]
                                  [--mjx --mjx-worlds 32 1024]

The scene is the transport_v0 default: five Burgers on a circle of radius 0.25 m under a
0.6 x 0.6 x 0.1 m box. It settles on CPU MuJoCo first (box resting on the top plates); then
every world gets its own command (all robots alike: a forward and a turn wheel speed), and
each engine steps from that same state:

- ``physics`` speed loop (the scene's dcmotor with inputs "pos vel voltage" and its own
  controller): per control step of 0.1 s, the position input is set to where the wheel-angle
  ramp ends and the slew limit (``actuator_dynprm[:, 7]``, one per world) to |ω_ref|, the way
  formation_mj.physics.mujoco_backend drives it (its anti-windup cut-back is left out);
- ``discrete``: the dcmotor takes constant terminal voltages.

MJX's JAX implementation has neither contact sensors matched by body nor dcmotor, so
``--mjx`` runs on a copy of the model without the contact sensors and with every dcmotor
replaced by the same quasi-static torque law as a general actuator (gain K/R, bias −K²/R·ω),
and compares with CPU MuJoCo on that same copy.
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import time

import mujoco
import numpy as np

from formation_mj.physics.conditions import Conditions
from formation_mj.physics.robots import get_robot
from formation_mj.physics.scene import build_scene
from formation_mj.physics.world import PayloadSpec, RobotPlacement

N_ROBOTS, RADIUS, BOX = 5, 0.25, (0.6, 0.6, 0.1)
SETTLE_STEPS = 100
CONTROL_DT = 0.1  # transport_v0's default
POS, VEL, FF, VOLTAGE = (int(mujoco.mjtCtrlInput.mjINPUT_POS), int(mujoco.mjtCtrlInput.mjINPUT_VEL),
                         int(mujoco.mjtCtrlInput.mjINPUT_FF), int(mujoco.mjtCtrlInput.mjINPUT_VOLTAGE))


def transport_model(speed_loop: str | None = None, range_sensors: bool = False) -> mujoco.MjModel:
    return transport_scene(speed_loop, range_sensors).model


def transport_scene(speed_loop: str | None = None, range_sensors: bool = False):
    robot = get_robot("burger")
    angles = 2.0 * np.pi * np.arange(N_ROBOTS) / N_ROBOTS
    placements = [RobotPlacement(robot, RADIUS * np.cos(a), RADIUS * np.sin(a), 0.0) for a in angles]
    conditions = Conditions()
    if speed_loop is not None and "speed_loop" in {f.name for f in dataclasses.fields(Conditions)}:
        conditions = dataclasses.replace(conditions, speed_loop=speed_loop)
    return build_scene(placements, conditions, payload=PayloadSpec(BOX), range_sensors=range_sensors)


def settled_data(model: mujoco.MjModel) -> mujoco.MjData:
    data = mujoco.MjData(model)
    for _ in range(SETTLE_STEPS):
        mujoco.mj_step(model, data)
    return data


def uses_controller(model: mujoco.MjModel) -> bool:
    return bool((model.actuator_ctrlspec & (POS | VEL | FF)).any())


@dataclasses.dataclass
class Command:
    """Per-world controls. ``ctrl[k]`` (nworld, nu) and ``slew[k]`` (nworld, nactuator) or None,
    written at physics step k when ``k % hold == 0``."""
    ctrl: np.ndarray
    slew: np.ndarray | None
    hold: int

    @property
    def nworld(self) -> int:
        return self.ctrl.shape[1]


def make_command(model: mujoco.MjModel, start: mujoco.MjData, nworld: int, nstep: int,
                 seed: int = 0) -> Command:
    """Wheel speeds ω (rad/s) per world: forward ± turn, left/right wheel of every robot alike
    (actuators ordered robot_i/left, robot_i/right, checked). Without a controller the same
    numbers are volts, held the whole rollout."""
    names = [model.actuator(i).name for i in range(model.nactuator)]
    assert all(n.endswith("left_wheel_motor") for n in names[0::2]), names
    rng = np.random.default_rng(seed)
    forward, turn = rng.uniform(1.0, 4.5, nworld), rng.uniform(-1.0, 1.0, nworld)
    omega = np.empty((nworld, model.nactuator))
    omega[:, 0::2], omega[:, 1::2] = (forward - turn)[:, None], (forward + turn)[:, None]
    nctrl = model.nu  # controls; several per actuator with the controller's inputs
    if not uses_controller(model):
        ctrl = np.zeros((nstep, nworld, nctrl))
        ctrl[:, :, _input_index(model, VOLTAGE)] = 1.6 * omega  # volts
        return Command(ctrl, None, nstep)
    hold = int(round(CONTROL_DT / model.opt.timestep))
    # the slewed position setpoint starts at its activation (the settled state's)
    theta0 = start.act[_slew_act(model)]
    ctrl = np.zeros((nstep, nworld, nctrl))
    slew = np.zeros((nstep, nworld, model.nactuator))
    for k in range(0, nstep, hold):
        ctrl[k][:, _input_index(model, POS)] = theta0 + omega * (k + hold) * model.opt.timestep
        ctrl[k][:, _input_index(model, VEL)] = omega
        slew[k] = np.abs(omega) * (1.0 + 1e-9)
    return Command(ctrl, slew, hold)


def _input_index(model, flag):
    """ctrl index of input ``flag`` for every actuator (inputs are stored in flag order)."""
    spec = model.actuator_ctrlspec
    assert ((spec & flag) != 0).all(), f"every actuator needs input {flag}"
    lower = np.array([bin(int(s) & (flag - 1)).count("1") for s in spec])
    return model.actuator_ctrladr + lower


def _slew_act(model):
    """Activation index of the slew-limited setpoint (first dcmotor slot when slew > 0)."""
    assert (model.actuator_dynprm[:, 7] > 0).all()
    return model.actuator_actadr


def cpu_rollout(model, start, cmd: Command):
    """Reference: one MjData per world, mj_step. Returns qpos (nworld, nq), seconds, max ncon/nefc."""
    nstep = cmd.ctrl.shape[0]
    qpos = np.empty((cmd.nworld, model.nq))
    ncon = nefc = 0
    data = mujoco.MjData(model)
    seconds = 0.0
    slew0 = model.actuator_dynprm[:, 7].copy()
    try:
        for w in range(cmd.nworld):
            mujoco.mj_copyData(data, model, start)
            t0 = time.perf_counter()
            for k in range(nstep):
                if k % cmd.hold == 0:
                    data.ctrl[:] = cmd.ctrl[k, w]
                    if cmd.slew is not None:
                        model.actuator_dynprm[:, 7] = cmd.slew[k, w]
                mujoco.mj_step(model, data)
                ncon, nefc = max(ncon, data.ncon), max(nefc, data.nefc)
            seconds += time.perf_counter() - t0
            qpos[w] = data.qpos
    finally:
        model.actuator_dynprm[:, 7] = slew0
    return qpos, seconds, ncon, nefc


def warp_rollout(model, start, cmd: Command, nconmax, njmax, device="cpu"):
    """Batched rollout on MuJoCo Warp. Returns qpos (nworld, nq), the first step's seconds
    (kernel compilation included), the remaining steps' seconds and the contacts used."""
    import mujoco_warp as mjw
    import warp as wp

    wp.config.quiet = True
    nstep, nworld = cmd.ctrl.shape[0], cmd.nworld
    with wp.ScopedDevice(device):
        batch = {"actuator_dynprm": nworld} if cmd.slew is not None else None
        m = mjw.put_model(model, batch_sizes=batch)
        d = mjw.put_data(model, start, nworld=nworld, nconmax=nconmax, njmax=njmax)
        dynprm = np.repeat(model.actuator_dynprm[None].astype(np.float32), nworld, 0)

        def write(k):
            d.ctrl.assign(cmd.ctrl[k].astype(np.float32))
            if cmd.slew is not None:
                dynprm[:, :, 7] = cmd.slew[k]
                m.actuator_dynprm.assign(dynprm)

        write(0)
        t0 = time.perf_counter()
        mjw.step(m, d)
        wp.synchronize()
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        for k in range(1, nstep):
            if k % cmd.hold == 0:
                write(k)
            mjw.step(m, d)
        wp.synchronize()
        rest = time.perf_counter() - t0
        qpos = d.qpos.numpy().astype(np.float64)
        used = {"nacon": int(d.nacon.numpy()[0]), "nefc_max": int(d.nefc.numpy().max())}
    return qpos, first, rest, used


def mjx_compatible() -> mujoco.MjModel:
    """The discrete-loop scene as MJX's JAX implementation accepts it: contact sensors removed
    (read contact forces from efc_force instead), every dcmotor replaced by a general actuator
    with the same quasi-static law τ = (K/R) u − (K²/R) ω (voltage input u)."""
    scene = transport_scene("discrete")
    spec = scene.spec
    for sensor in list(spec.sensors):
        if sensor.type == mujoco.mjtSensor.mjSENS_CONTACT:
            spec.delete(sensor)
    m = spec.compile()
    assert m.na == 0 and not uses_controller(m)
    R, K = m.actuator_gainprm[:, 0].copy(), m.actuator_gainprm[:, 1].copy()
    m.actuator_dyntype[:] = mujoco.mjtDyn.mjDYN_NONE
    m.actuator_gaintype[:] = mujoco.mjtGain.mjGAIN_FIXED
    m.actuator_biastype[:] = mujoco.mjtBias.mjBIAS_AFFINE
    m.actuator_gainprm[:] = 0.0
    m.actuator_biasprm[:] = 0.0
    m.actuator_dynprm[:] = 0.0
    m.actuator_gainprm[:, 0] = K / R
    m.actuator_biasprm[:, 2] = -K * K / R
    return m


def mjx_rollout(model, start, cmd: Command):
    """Batched rollout on MJX (JAX): vmap over worlds, scan over steps, jit (constant ctrl)."""
    import jax
    from mujoco import mjx

    assert cmd.slew is None and cmd.hold == cmd.ctrl.shape[0]
    nstep = cmd.ctrl.shape[0]
    m = mjx.put_model(model)
    d0 = mjx.put_data(model, start)

    def rollout(c):
        d = d0.replace(ctrl=c)
        d, _ = jax.lax.scan(lambda d, _: (mjx.step(m, d), None), d, None, length=nstep)
        return d.qpos

    batched = jax.jit(jax.vmap(rollout))
    c = jax.numpy.asarray(cmd.ctrl[0], dtype=jax.numpy.float32)
    t0 = time.perf_counter()
    compiled = batched.lower(c).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    qpos = np.asarray(jax.block_until_ready(compiled(c)), dtype=np.float64)
    run_s = time.perf_counter() - t0
    return qpos, compile_s, run_s


def position_error(model, qpos, reference) -> float:
    """Max over worlds and free bodies (robots, box) of the distance between positions [m]."""
    err = 0.0
    for j in range(model.njnt):
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            a = model.jnt_qposadr[j]
            err = max(err, float(np.max(np.linalg.norm(qpos[:, a:a + 3] - reference[:, a:a + 3], axis=1))))
    return err


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, default=32)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--speed-loop", choices=("physics", "discrete"), default=None,
                    help="Conditions.speed_loop of the scene (default: the scene's default)")
    ap.add_argument("--skip-warp", action="store_true")
    ap.add_argument("--mjx", action="store_true", help="also run MJX on JAX's default backend")
    ap.add_argument("--mjx-worlds", type=int, nargs="*", default=[32],
                    help="batch sizes for MJX (its CPU jit took 264 s and 86 ms per world-step here)")
    args = ap.parse_args()

    model = transport_model(args.speed_loop)
    start = settled_data(model)
    cmd = make_command(model, start, args.worlds, args.steps)
    ref, cpu_s, ncon, nefc = cpu_rollout(model, start, cmd)
    moved = position_error(model, ref, np.repeat(start.qpos[None], args.worlds, 0))
    print(f"scene: nq={model.nq} nv={model.nv} nactuator={model.nactuator} nu={model.nu} na={model.na} "
          f"ngeom={model.ngeom}; "
          f"timestep {model.opt.timestep} s; motor inputs "
          f"{'controller (pos vel voltage)' if uses_controller(model) else 'voltage'}")
    print(f"CPU MuJoCo {mujoco.__version__}: {args.worlds} worlds x {args.steps} steps, "
          f"{1e6 * cpu_s / (args.worlds * args.steps):.1f} us per world-step (one thread); "
          f"max ncon {ncon}, max nefc {nefc}; bodies moved up to {moved:.3f} m")
    if not args.skip_warp and importlib.util.find_spec("mujoco_warp") is None:
        print("mujoco_warp not importable: the Warp rows are skipped (pip install mujoco-warp "
              "into a virtualenv to run them; docs/scaling.md)")
    elif not args.skip_warp:
        import mujoco_warp
        import warp
        nconmax, njmax = 2 * ncon, 2 * nefc
        qpos, first, rest, used = warp_rollout(model, start, cmd, nconmax, njmax)
        print(f"MuJoCo Warp {mujoco_warp.__version__} (warp {warp.__version__}) on CPU, "
              f"nconmax={nconmax} njmax={njmax}: first step {first:.1f} s (incl. compile), then "
              f"{1e6 * rest / (args.worlds * (args.steps - 1)):.1f} us per world-step; "
              f"used {used}; max position difference vs CPU MuJoCo "
              f"{position_error(model, qpos, ref):.2e} m")
    if args.mjx and importlib.util.find_spec("mujoco.mjx") is None:
        print("mujoco.mjx not importable: the MJX rows are skipped (pip install mujoco-mjx jax)")
    elif args.mjx:
        import jax
        mm = mjx_compatible()
        mstart = settled_data(mm)
        for n in args.mjx_worlds:
            c = make_command(mm, mstart, n, args.steps)
            qpos, compile_s, run_s = mjx_rollout(mm, mstart, c)
            line = (f"MJX (jax {jax.__version__}, {jax.default_backend()}) {n} worlds x {args.steps} "
                    f"steps: jit compile {compile_s:.1f} s, then {1e6 * run_s / (n * args.steps):.1f} "
                    f"us per world-step")
            if n <= 64:
                mref, mcpu_s, *_ = cpu_rollout(mm, mstart, c)
                line += (f"; CPU MuJoCo on the same model {1e6 * mcpu_s / (n * args.steps):.1f} us; "
                         f"max position difference {position_error(mm, qpos, mref):.2e} m")
            print(line)


if __name__ == "__main__":
    main()
