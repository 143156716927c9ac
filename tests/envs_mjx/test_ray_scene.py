"""The C engine's camera cast against each instance's RayScene reports what the full model reports,
ray for ray: the same geom ids and bit-identical distances (envs_mjx.ray_scene)."""

import numpy as np
import pytest

from envs_mjx.go2 import suite
from envs_mjx.go2.nav_env import BatchConfig, NavBatch


def _batch(body):
    d = suite.load()
    layouts = {lay["name"]: lay for lay in d["layouts"]}
    insts = list({i["layout"]: i for i in d["instances"]}.values())[:6]  # one per layout
    return NavBatch(BatchConfig(body=body, backend="mujoco"), insts, layouts)


def _poses(env, rng):
    """States over the rooms: planar position and heading drawn at random (the base stays upright)."""
    s = env.init().copy()
    B = env.batch
    s[:, 1] += rng.uniform(-1.0, 9.0, B)
    s[:, 2] += rng.uniform(-1.0, 5.0, B)
    yaw = rng.uniform(-np.pi, np.pi, B)
    if env.config.body == "base":
        s[:, 3] = yaw
    else:  # the free joint's quaternion (w, x, y, z) after its position
        s[:, 4:8] = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], 1)
    return s


@pytest.mark.parametrize("body", ["base", "go2"])
def test_ray_scene_casts_what_the_full_model_casts(body):
    env = _batch(body)
    phys, rng = env.physics, np.random.default_rng(0)
    for _ in range(4):
        state = _poses(env, rng)
        phys._scenes = {}
        gid, dist = phys.cast(state)
        scenes = dict(phys._scenes)
        phys._scenes = {b: None for b in range(env.batch)}  # every instance against its full model
        gid_full, dist_full = phys.cast(state)
        assert np.array_equal(gid, gid_full)
        assert np.array_equal(dist, dist_full)
    assert all(s is not None for s in scenes.values())
    assert all(len(s.geoms) < phys.mj_model.ngeom for s in scenes.values())  # it leaves geoms out
    assert (gid >= 0).mean() > 0.5 and len(np.unique(gid)) > 5  # the rooms are seen


def test_what_a_ray_scene_keeps():
    import mujoco
    from envs_mjx.ray_scene import ray_scene
    xml = """<mujoco><worldbody>
      <geom type='plane' size='5 5 0.1'/>
      <geom type='box' size='1 1 1' pos='2 0 1'/>
      <geom type='box' size='1 1 1' pos='2 0 -50'/>
      <geom type='box' size='1 1 1' pos='-2 0 1' group='3'/>
      <geom type='box' size='1 1 1' pos='0 2 1' rgba='1 1 1 0'/>
      <body name='robot' pos='0 0 0.5'><freejoint/><geom type='sphere' size='0.1' group='3'/></body>
    </worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    scene = ray_scene(m, d, 1, (1, 1, 0, 0, 0, 0), 12.0)
    assert list(scene.geoms) == [0, 1]  # not: parked below reach, an unseen group, invisible
    m.geom_group[-1] = 0  # a geom the camera sees on a moving body: the full model is cast against
    assert ray_scene(m, d, 2, (1, 1, 0, 0, 0, 0), 12.0) is None
