"""The JAX ray tracer: shapes, projection, analytic depth per primitive, lighting and shadows,
culling against brute force, segmentation codes, and the two backends' frames of one state."""

import math

import jax
import mujoco
import numpy as np
import pytest

from envs_mjx import render as R

W, H = 48, 36


def _scene(kind="sphere", pos=(2.0, 0.3, 0.2), size=(0.3, 0.0, 0.0), light_dir=(0.0, -1.0, -0.2), quat=(1, 0, 0, 0)):
    """A floor, one geom in front of a camera at the origin looking along +x, one directional light."""
    spec = mujoco.MjSpec()
    wb = spec.worldbody
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.1], pos=[0, 0, -1.0], rgba=[0.5, 0.5, 0.5, 1])
    wb.add_geom(name="thing", type=getattr(mujoco.mjtGeom, f"mjGEOM_{kind.upper()}"), size=list(size), pos=list(pos),
                quat=list(quat), rgba=[0.8, 0.3, 0.2, 1])
    wb.add_light(name="sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, dir=list(light_dir), diffuse=[0.7] * 3,
                 ambient=[0.1] * 3, specular=[0.0] * 3, castshadow=True)
    spec.visual.headlight.active = 0
    return spec.compile()


def _cam(w=W, h=H, hfov=60.0):
    return R.RenderCamera(0, (0.0, 0.0, 0.0), R.cameras.look_rot((1.0, 0.0, 0.0)), hfov, w, h, far=10.0)


def _render(model, cam, config=R.RenderConfig(), batch=1):
    r = R.Renderer(model, cam, config)
    d = mujoco.MjData(model)
    mujoco.mj_kinematics(model, d)
    rep = lambda a: np.repeat(np.asarray(a, np.float32)[None], batch, 0)  # noqa: E731
    fr = jax.jit(r.render)(r.looks(batch), rep(d.geom_xpos), rep(d.geom_xmat), rep(d.xpos[0]), rep(d.xmat[0]))
    return r, jax.tree_util.tree_map(np.asarray, fr)


def _pixel_rays(cam):
    return cam.rays()  # [H, W, 3] camera frame == world frame here (camera looks along +x)


def test_shapes_and_dtypes():
    m = _scene()
    _, fr = _render(m, _cam(40, 24), batch=3)
    assert fr.rgb.shape == (3, 24, 40, 3) and fr.rgb.dtype == np.uint8
    assert fr.depth.shape == (3, 24, 40) and fr.depth.dtype == np.float32
    assert fr.seg.shape == (3, 24, 40) and fr.seg.dtype == np.int32
    assert (fr.rgb[0] == fr.rgb[2]).all()


def test_chunks_and_whole_batch_agree():
    m = _scene()
    whole = _render(m, _cam(24, 16), R.RenderConfig(chunk=5), batch=5)[1]
    chunked = _render(m, _cam(24, 16), R.RenderConfig(chunk=2), batch=5)[1]  # 2 + 2 + a remainder of 1
    # the same instances, each once (XLA may vectorise a chunk differently: float rounding only)
    assert (whole.seg == chunked.seg).all()
    assert np.abs(whole.depth - chunked.depth).max() < 1e-5
    assert np.abs(whole.rgb.astype(int) - chunked.rgb).max() <= 1


def test_sphere_projection_depth_and_lit_side():
    c, r = np.array([2.0, 0.3, 0.2]), 0.3
    m = _scene(pos=c)
    cam = _cam()
    _, fr = _render(m, cam)
    seg, depth, rgb = fr.seg[0], fr.depth[0], fr.rgb[0].astype(float)
    sphere = m.geom("thing").id
    fx, fy, cx, cy = cam.intrinsics()
    col, row = cx - fx * c[1] / c[0], cy - fy * c[2] / c[0]
    assert seg[int(row), int(col)] == sphere
    # analytic: every pixel ray against the sphere
    d = _pixel_rays(cam)
    b = d @ c
    disc = b * b - (c @ c - r * r)
    t = b - np.sqrt(np.maximum(disc, 0))
    mask = disc > 0
    agree = (seg == sphere) == mask
    assert agree.mean() > 0.99, agree.mean()
    both = mask & (seg == sphere)
    assert np.abs(depth[both] - (t * d[..., 0])[both]).max() < 1e-4
    # the light comes from +y (image left): the left half of the sphere is brighter
    lum = rgb.sum(-1)
    cols = np.arange(W)[None].repeat(H, 0)
    left, right = both & (cols < col - 1), both & (cols > col + 1)
    assert lum[left].mean() > lum[right].mean() + 40


@pytest.mark.parametrize("kind,size,quat,near", [
    ("box", (0.2, 0.3, 0.25), (1, 0, 0, 0), 0.2),
    ("capsule", (0.15, 0.3, 0.0), (math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0), 0.15),  # along y
    ("cylinder", (0.2, 0.4, 0.0), (1, 0, 0, 0), 0.2),
    ("ellipsoid", (0.25, 0.4, 0.3), (1, 0, 0, 0), 0.25),
    ("sphere", (0.35, 0.0, 0.0), (1, 0, 0, 0), 0.35),
])
def test_depth_on_axis_per_primitive(kind, size, quat, near):
    m = _scene(kind, pos=(2.5, 0.0, 0.0), size=size, quat=quat)
    cam = _cam(33, 25)  # odd sizes: a pixel centre on the optical axis
    _, fr = _render(m, cam)
    assert fr.seg[0, 12, 16] == m.geom("thing").id
    assert abs(fr.depth[0, 12, 16] - (2.5 - near)) < 1e-4


def test_plane_depth_and_shadow():
    # light straight down: the floor under the sphere is in its shadow, the rest is lit
    m = _scene(pos=(3.0, 0.0, -0.5), size=(0.3, 0, 0), light_dir=(0.0, 0.0, -1.0))
    cam = R.RenderCamera(0, (0.0, 0.0, 0.0), R.cameras.look_rot((1.0, 0.0, -0.45)), 70.0, 64, 48, far=10.0)
    r, fr = _render(m, cam)
    floor = m.geom("floor").id
    d = cam.rays() @ np.asarray(cam.rot).T  # world directions
    t = -1.0 / np.where(d[..., 2] < 0, d[..., 2], -1e-9)
    hit = (fr.seg[0] == floor)
    p = d * t[..., None]
    zdepth = t * (d @ np.asarray(cam.rot)[:, 0])
    assert np.abs(fr.depth[0][hit] - zdepth[hit]).max() < 1e-3
    under = hit & (np.hypot(p[..., 0] - 3.0, p[..., 1]) < 0.2)
    away = hit & (np.hypot(p[..., 0] - 3.0, p[..., 1]) > 0.6)
    assert under.sum() > 3 and away.sum() > 50
    lum = fr.rgb[0].astype(float).sum(-1)
    assert lum[under].mean() < 0.5 * lum[away].mean()
    _, flat = _render(m, cam, R.RenderConfig(shadows=False))
    assert flat.rgb[0].astype(float).sum(-1)[under].mean() > 0.9 * lum[away].mean()


def _panda(n=2):
    from envs_mjx.panda import suite
    from envs_mjx.panda.batch import BatchConfig, PandaBatch
    insts = suite.load("arena-lh-l1")["instances"][:n]
    pb = PandaBatch(BatchConfig(backend="mujoco"), insts)
    return pb, pb.init()


def _fields(batch):
    return {k: np.stack([getattr(m, k) for m in batch.physics.models]) for k in ("geom_size", "geom_rgba")}


@pytest.mark.slow
def test_culling_matches_brute_force_and_seg_codes():
    pb, s = _panda()
    cam = R.panda_agentview((64, 48))
    kin = R.kinematics(pb.physics.models, s, cam.body)
    out = {}
    for name, cfg in (("culled", R.RenderConfig()), ("all", R.RenderConfig(k=10_000, k_shadow=10_000))):
        r = R.Renderer(pb.model, cam, cfg)
        out[name] = jax.tree_util.tree_map(np.asarray, jax.jit(r.render)(r.looks(2, _fields(pb)), *kin))
    assert (out["culled"].seg == out["all"].seg).mean() > 0.999
    # shadow rays keep the k_shadow largest occluders: a shadow's edge may move by a pixel
    assert (np.abs(out["culled"].rgb.astype(int) - out["all"].rgb).max(-1) > 2).mean() < 0.005
    assert _psnr(out["culled"].rgb, out["all"].rgb) > 35.0
    # the world's codes through its table: the same pixels, the table's code per geom id
    codes = jax.tree_util.tree_map(np.asarray, jax.jit(r.render)(r.looks(2, _fields(pb), pb.seg_table), *kin)).seg
    gid = out["all"].seg
    expect = np.where(gid >= 0, np.take_along_axis(pb.seg_table, np.maximum(gid, 0).reshape(2, -1), 1).reshape(gid.shape), -1)
    assert (codes == expect).all()
    objects = set(np.unique(codes)) & {int(pb.seg_table[0, g]) for g in pb.slots.object_geom}
    assert len(objects) >= 2  # the camera sees the instance's objects


def _psnr(a, b):
    mse = np.mean((a.astype(float) - b.astype(float)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


def _parity(batch, cam, qpos, layout_fields):
    """The same qpos through MJX kinematics and the C engine's, into the same tracer."""
    from mujoco import mjx

    from envs_mjx.physics import MjxPhysics
    r = R.Renderer(batch.model, cam)
    lk = r.looks(len(qpos), _fields(batch), batch.seg_table)
    state = batch.physics.init(qpos)
    host = jax.jit(r.render)(lk, *R.kinematics(batch.physics.models, state, cam.body))
    fields = {k: np.stack([getattr(m, k) for m in batch.physics.models]) for k in layout_fields}
    px = MjxPhysics(batch.model, fields, batch.camera)

    def run(model, q, looks):
        one = lambda m, qq: mjx.kinematics(m, mjx.make_data(m).replace(qpos=qq))  # noqa: E731
        return r.render_mjx(looks, jax.vmap(one, in_axes=(px.model_axes, 0))(model, q))
    dev = jax.jit(run)(px.model, np.asarray(qpos, np.float32), lk)
    return [jax.tree_util.tree_map(np.asarray, f) for f in (host, dev)]


def _agree(host, dev):
    assert (host.seg == dev.seg).mean() >= 0.99, (host.seg == dev.seg).mean()
    assert _psnr(host.rgb, dev.rgb) >= 30.0, _psnr(host.rgb, dev.rgb)
    same = host.seg == dev.seg
    assert np.abs(host.depth - dev.depth)[same].max() < 1e-3


@pytest.mark.slow
def test_parity_go2_head_mjx_vs_c_engine():
    from envs_mjx.go2 import suite
    from envs_mjx.go2 import world as gw
    from envs_mjx.go2.nav_env import BatchConfig, NavBatch
    su = suite.load()
    layouts = {lay["name"]: lay for lay in su["layouts"]}
    nb = NavBatch(BatchConfig(backend="mujoco"), su["instances"][:3], layouts)
    q = nb.qpos0.copy()
    q[:, 2] += [0.0, 1.5, -2.0]  # look elsewhere
    host, dev = _parity(nb, R.go2_head("base", (64, 48)), q, gw.LAYOUT_FIELDS)
    _agree(host, dev)
    assert len(np.unique(host.seg)) >= 3  # floor, walls and more


@pytest.mark.slow
def test_parity_panda_mjx_vs_c_engine():
    from envs_mjx.panda import world as pw
    pb, _ = _panda()
    q = pb.qpos0.copy()
    q[:, :7] += np.random.default_rng(0).uniform(-0.3, 0.3, (2, 7))
    for cam in (R.panda_agentview((64, 48)), R.panda_wrist((64, 48))):
        _agree(*_parity(pb, cam, q, pw.LAYOUT_FIELDS))
