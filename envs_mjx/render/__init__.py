"""Lit RGB, depth and segmentation at model resolution: a batched JAX ray tracer over the worlds'
geoms (``tracer.Renderer``), fed with MJX data inside a segment or with the C engine's kinematics
on a CPU host (``host``); the worlds' cameras in ``cameras``."""

from envs_mjx.render.cameras import (CAMERAS, REASONER_SIZE, VLA_SIZE, RenderCamera, go2_head,  # noqa: F401
                                     panda_agentview, panda_wrist)
from envs_mjx.render.host import kinematics, render_host  # noqa: F401
from envs_mjx.render.scene import Looks, Scene, build_scene, seg_codes  # noqa: F401
from envs_mjx.render.tracer import Frames, RenderConfig, Renderer  # noqa: F401
