"""Rendering throughput (images/s) of the worlds' cameras against the same batch's physics.

    python -m bench.render --batch 16 64 --size 64 128 224 --out bench/results        # this CPU
    python -m bench.render --backend mjx --batch 1024 4096 --size 64 128 224 --out $OUT   # a GPU
    python -m bench.render --mujoco-renderer --batch 16 --size 64 224                 # + MuJoCo's GL
    python -m bench.render --pictures docs/img                                        # 320x240 PNGs
    python -m bench.render --rollout --backend mjx --batch 4096 --size 224 --out $OUT    # whole segments

Per world (``nav``: navila-lh instances, the Go2 head camera on the ``base`` body; ``arm``:
arena-lh-l1 instances, the Panda's agent view and wrist) and batch size, first the physics-only
rate (the batch holding still: zero velocity commands / the home pose, ``nsub`` physics steps a
control step; C engine threads on ``mujoco``, one jitted program on ``mjx``), then per camera and
image size the tracer's images/s: on ``mujoco`` the C engine's kinematics per instance plus the
tracer jitted on the CPU, on ``mjx`` kinematics and tracer inside one jitted program, as a segment
would run them. ``frame_cost`` is the fraction of the physics-only control-step rate left with a
frame every control step: 1 / (1 + ctrl_steps_per_s / images_per_s); ``frame_cost_per_tick`` the
same with a frame every executor tick (the Go2's 0.5 s: 25 control steps).

``--mujoco-renderer`` adds MuJoCo's own OpenGL renderer (``mujoco.Renderer``; MUJOCO_GL=egl
unless set, which on a host without a GPU is Mesa's software rasteriser), one instance after
the other, with its default scene (meshes, shadows) and with shadows off.

``--rollout`` times the worlds' real segments instead (adahvla_jax.worlds: executor, locomotion or
IK, physics, the low-resolution ray-cast): once with the stand-in executor (``navila-procedural``,
``arena-procedural-high``: no rendered frames) and once per size with a pixel policy (the
``navila-tiny-pixels`` / ``arena-tiny-pixels`` network at that size, untrained weights: the same
arithmetic) that gets a lit RGB frame of each of its cameras every executor tick (``every_tick``:
an evaluation renders only the instances that infer, executors.chunked); env-steps/s
(physics steps x batch / s) of each against the same batch's physics-only ceiling
(``rollout_<device>_<backend>.json``).

Results are one JSON per backend and device (``device_info()``, the host's load from other
processes while measuring: ``HostLoad``), written after every measurement.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

from bench.common import HostLoad, device_info, median, now, prepare_jax

WORLDS = ("nav", "arm")


def _nav(backend: str, batch: int):
    from envs_mjx.go2 import suite
    from envs_mjx.go2 import world
    from envs_mjx.go2.nav_env import BatchConfig, NavBatch
    su = suite.load()
    layouts = {lay["name"]: lay for lay in su["layouts"]}
    pool = su["instances"]
    env = NavBatch(BatchConfig(backend=backend), [pool[b % len(pool)] for b in range(batch)], layouts)
    return env, world.LAYOUT_FIELDS, np.zeros((batch, env.model.nu)), {"go2_head": "go2_head"}


def _arm(backend: str, batch: int):
    from envs_mjx.panda import suite
    from envs_mjx.panda import world
    from envs_mjx.panda.batch import BatchConfig, PandaBatch
    pool = suite.load("arena-lh-l1")["instances"]
    env = PandaBatch(BatchConfig(backend=backend), [pool[b % len(pool)] for b in range(batch)])
    return env, world.LAYOUT_FIELDS, env.home_ctrl.copy(), {"agentview": "panda_agentview", "wrist": "panda_wrist"}


def _fields(env, names):
    if env.config.backend == "mujoco":
        return {k: np.stack([getattr(m, k) for m in env.physics.models]) for k in names}
    model = env.physics.model
    return {k: np.broadcast_to(np.asarray(getattr(model, k)), (env.batch, *getattr(env.model, k).shape))
            for k in names}


def _time(fn, repeats: int) -> tuple[float, float]:
    """(first call, median of the next ``repeats``) in seconds."""
    t = now()
    fn()
    first = now() - t
    times = []
    for _ in range(repeats):
        t = now()
        fn()
        times.append(now() - t)
    return first, median(times)


def physics_rate(env, ctrl, steps: int, repeats: int) -> dict:
    import jax
    nsub = env.nsub
    if env.config.backend == "mujoco":
        state = env.init()
        first, dt = _time(lambda: [env.physics.step(state, ctrl, nsub) for _ in range(steps)], repeats)
    else:
        model, phys = env.physics.model, env.physics
        u = jax.numpy.asarray(ctrl, jax.numpy.float32)
        data = jax.jit(phys.init)(model, env.qpos0)
        run = jax.jit(lambda m, d: jax.lax.fori_loop(0, steps, lambda _, x: phys.step(m, x, u, nsub), d))
        first, dt = _time(lambda: jax.block_until_ready(run(model, data).qpos), repeats)
    return {"ctrl_steps_per_s": env.batch * steps / dt, "physics_steps_per_s": env.batch * steps * nsub / dt,
            "nsub": nsub, "steps": steps, "first_s": first}


def render_rate(env, field_names, cam_fn, size: int, repeats: int, config=None) -> dict:
    import jax

    from envs_mjx import render as R
    cam = getattr(R, cam_fn)(size=(size, size))
    r = R.Renderer(env.model, cam, config or R.RenderConfig())
    lk = r.looks(env.batch, _fields(env, ("geom_size", "geom_rgba")), env.seg_table)
    if env.config.backend == "mujoco":
        state = env.init()
        fn = jax.jit(r.render)
        scratch = env.physics._scratch
        go = lambda: jax.block_until_ready(  # noqa: E731
            fn(lk, *R.kinematics(env.physics.models, state, cam.body, scratch)).rgb)
    else:
        from mujoco import mjx
        phys = env.physics
        data = jax.jit(phys.init)(phys.model, env.qpos0)

        def seg(m, d, looks):  # kinematics and frames in one program, as a segment runs them
            d = jax.vmap(mjx.kinematics, in_axes=(phys.model_axes, 0))(m, d)
            return r.render_mjx(looks, d).rgb
        fn = jax.jit(seg)
        go = lambda: jax.block_until_ready(fn(phys.model, data, lk))  # noqa: E731
    first, dt = _time(go, repeats)
    return {"images_per_s": env.batch / dt, "first_s": first, "tile": r.tile, "geoms": len(r.scene.geom)}


def rollout_rate(world: str, backend: str, batch: int, executor, repeats: int, segments: int = 2) -> dict:
    """Env-steps/s (physics steps x batch / s) of the world's real segment with this executor."""
    import jax

    from adahvla_jax.config import EnvConfig
    from adahvla_jax.engine import make_world
    from adahvla_jax.worlds import get_world, load_suite, with_camera
    from executors.base import Context
    suite = load_suite("navila-lh" if world == "nav" else "arena-lh-l1")
    pool = suite["instances"]
    insts = [pool[b % len(pool)] for b in range(batch)]
    env_config = with_camera(EnvConfig(suite=suite["name"], backend=backend), get_world(suite["world"]))
    w = make_world(suite, env_config, insts, executor)
    carry = w.init(jax.random.split(jax.random.PRNGKey(0), batch))
    rows = [executor.encode(i["instruction"]) for i in insts]
    query = {k: np.stack([r[k] for r in rows]) for k in rows[0]}
    ctx = Context(refresh=np.zeros(batch, bool), new_query=np.zeros(batch, bool), n_frames=np.full(batch, 4, np.int32))
    active = np.ones(batch, bool)
    state = {"carry": carry}

    def go():
        for _ in range(segments):
            state["carry"], _, _ = w.run(state["carry"], query, ctx, active)
    first, dt = _time(go, repeats)
    if world == "nav":
        from envs_mjx.go2 import constants as C
        per_segment = w.env.nsub * w.env.steps_per_tick * C.TICKS_PER_DECISION
    else:
        from envs_mjx.panda import constants as C
        per_segment = w.env.nsub * C.DECISION_STEPS
    w.close()
    return {"env_steps_per_s": batch * segments * per_segment / dt, "first_s": first,
            "physics_steps_per_segment": per_segment}


def rollouts(args, backend: str, path: Path, result: dict) -> None:
    from dataclasses import replace

    from adahvla_jax.worlds import get_world, load
    from executors.openpi import openpi_executor
    from executors.vla import pixels
    for world in args.world:
        name = "navigation" if world == "nav" else "tabletop"
        for batch in args.batch:
            load_ = HostLoad()
            env, _, ctrl, _ = (_nav if world == "nav" else _arm)(backend, batch)
            phys = physics_rate(env, ctrl, args.steps, args.repeats)
            if hasattr(env, "close"):
                env.close()
            ceiling = phys["physics_steps_per_s"]
            if world == "nav":
                from executors.navila_procedural import NavilaConfig, NavilaProcedural
                stand_in = NavilaProcedural(NavilaConfig(noise=0.0))
            else:
                from executors.arena_procedural import high
                stand_in = high()
            run = {"world": world, "batch": batch, "physics": phys, "rollout": []}
            execs = [("stand-in, no frames", None, stand_in)]
            for size in args.size:
                spec = replace(pixels.SPECS[name], size=(size, size))
                execs.append((f"{spec.name} {size}x{size}", size,
                              openpi_executor(pixels.PixelPolicy(spec), load(get_world(name).policy_io),
                                              every_tick=True)))
            for label, size, ex in execs:
                r = {"executor": label, "size": size, **rollout_rate(world, backend, batch, ex, args.repeats)}
                r["ratio_to_physics"] = r["env_steps_per_s"] / ceiling
                run["rollout"].append(r)
                print(world, batch, label, {k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()},
                      flush=True)
                run["host_load"] = load_.read()
                path.write_text(json.dumps({**result, "runs": result["runs"] + [run]}, indent=1))
            result["runs"].append(run)
            path.write_text(json.dumps(result, indent=1))


def mujoco_renderer_rate(env, size: int, repeats: int, shadows: bool) -> dict:
    import mujoco
    m = env.model
    m.vis.global_.offwidth, m.vis.global_.offheight = max(m.vis.global_.offwidth, size), max(m.vis.global_.offheight, size)
    r = mujoco.Renderer(m, size, size)
    r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(shadows)
    state = env.init()
    datas = []
    for b in range(env.batch):
        d = mujoco.MjData(env.physics.models[b])
        mujoco.mj_setState(env.physics.models[b], d, state[b], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        mujoco.mj_kinematics(env.physics.models[b], d)
        datas.append(d)

    def go():
        for d in datas:
            r.update_scene(d)
            r.render()
    first, dt = _time(go, repeats)
    r.close()
    return {"images_per_s": env.batch / dt, "first_s": first, "shadows": shadows, "gl": os.environ.get("MUJOCO_GL")}


def pictures(out: Path) -> list[str]:
    """320x240 frames: the Go2 head camera in a navila-lh layout, the Panda's agent view and wrist
    in an arena-lh-l1 instance. The Go2 faces the direction (of 8) that shows most landmarks."""
    import jax

    from envs_mjx import render as R
    from envs_mjx.go2 import constants as GC
    from envs_mjx.physics import CPhysics
    out.mkdir(parents=True, exist_ok=True)
    names = []
    env, names_nav, _, _ = _nav("mujoco", 1)
    cam = R.go2_head("base", R.REASONER_SIZE)
    r = R.Renderer(env.model, cam)
    f8 = {k: np.repeat(v, 8, 0) for k, v in _fields(env, names_nav).items()}
    q = np.repeat(env.qpos0, 8, 0)
    q[:, 2] += np.arange(8) * np.pi / 4
    phys = CPhysics(env.model, f8, env.camera, nthread=1)
    fr = jax.jit(r.render)(r.looks(8, f8, np.repeat(env.seg_table, 8, 0)), *R.kinematics(phys.models, phys.init(q), cam.body))
    phys.close()
    best = int(np.argmax([(np.asarray(s) >= GC.SEG_OBJECT_BASE).sum() for s in fr.seg]))
    names.append(_save(out / "render_go2_head.png", fr.rgb[best]))
    env, _, _, cams = _arm("mujoco", 1)
    for short, fn in cams.items():
        cam = getattr(R, fn)(R.REASONER_SIZE)
        r = R.Renderer(env.model, cam)
        lk = r.looks(1, _fields(env, ("geom_size", "geom_rgba")), env.seg_table)
        fr = jax.jit(r.render)(lk, *R.kinematics(env.physics.models, env.init(), cam.body))
        names.append(_save(out / f"render_panda_{short}.png", fr.rgb[0]))
    return names


def _save(path: Path, rgb) -> str:
    from PIL import Image
    Image.fromarray(np.asarray(rgb)).save(path)
    return str(path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--backend", choices=("mujoco", "mjx"), default=None, help="default: mjx on an accelerator")
    ap.add_argument("--world", nargs="+", choices=WORLDS, default=list(WORLDS))
    ap.add_argument("--batch", nargs="+", type=int, default=[16, 64])
    ap.add_argument("--size", nargs="+", type=int, default=[64, 128, 224])
    ap.add_argument("--steps", type=int, default=10, help="control steps per physics timing")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--chunk", type=int, default=0, help="instances traced at once (RenderConfig.chunk)")
    ap.add_argument("--mujoco-renderer", action="store_true", help="also time mujoco.Renderer (OpenGL)")
    ap.add_argument("--rollout", action="store_true", help="time whole segments, stand-in vs pixel policy")
    ap.add_argument("--pictures", type=Path, default=None, help="write the 320x240 PNGs here and stop")
    ap.add_argument("--out", type=Path, default=Path("bench/results"))
    args = ap.parse_args(argv)
    if args.mujoco_renderer:
        os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported
    prepare_jax()
    if args.pictures:
        for name in pictures(args.pictures):
            print(name)
        return
    from envs_mjx.physics import default_backend
    backend = args.backend or default_backend()
    info = device_info()
    tag = "cpu" if info["platform"] == "cpu" else info["device_kind"].lower().replace(" ", "-")
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"{'rollout' if args.rollout else 'render'}_{tag}_{backend}.json"
    result = {"device": info, "backend": backend, "runs": [],
              "note": "CPU shared with other processes while measuring: see host_load" if info["platform"] == "cpu" else ""}
    if args.rollout:
        rollouts(args, backend, path, result)
        print(path)
        return
    for world in args.world:
        for batch in args.batch:
            load = HostLoad()
            env, names, ctrl, cams = (_nav if world == "nav" else _arm)(backend, batch)
            run = {"world": world, "batch": batch, "physics": physics_rate(env, ctrl, args.steps, args.repeats),
                   "render": []}
            print(world, batch, "physics", {k: round(v, 1) for k, v in run["physics"].items()}, flush=True)
            for short, fn in cams.items():
                for size in args.size:
                    from envs_mjx.render import RenderConfig
                    rr = {"camera": short, "size": size,
                          **render_rate(env, names, fn, size, args.repeats, RenderConfig(chunk=args.chunk))}
                    ctrl = run["physics"]["ctrl_steps_per_s"]
                    rr["frame_cost"] = 1.0 / (1.0 + ctrl / rr["images_per_s"])
                    tick = getattr(env, "steps_per_tick", 1)  # control steps per executor tick
                    rr["frame_cost_per_tick"] = 1.0 / (1.0 + ctrl / tick / rr["images_per_s"])
                    if args.mujoco_renderer and backend == "mujoco":
                        rr["mujoco_renderer"] = [mujoco_renderer_rate(env, size, args.repeats, s) for s in (True, False)]
                    run["render"].append(rr)
                    print(world, batch, short, size, {k: v for k, v in rr.items() if k not in ("camera", "size")},
                          flush=True)
                    run["host_load"] = load.read()
                    path.write_text(json.dumps({**result, "runs": result["runs"] + [run]}, indent=1))
            if hasattr(env, "close"):
                env.close()
            result["runs"].append(run)
            path.write_text(json.dumps(result, indent=1))
    print(path)


if __name__ == "__main__":
    main()
