import jax
import numpy as np
import pytest

from adahvla_jax import registry
from adahvla_jax.worlds import get_world, load_suite
from executors import base as B

BUILT_IN = {**get_world("navigation").executors, **get_world("tabletop").executors}
# the pixel VLAs are policy objects (interface v2): tests/executors/test_pixel_vla.py runs them
EXECUTORS = {n: t for n, t in BUILT_IN.items() if not t.startswith("executors.vla.pixels:")}


def test_the_worlds_executors_are_known_by_name():
    assert len(BUILT_IN) == 7 and len(EXECUTORS) == 5 and set(BUILT_IN) <= set(registry.known_executors())


@pytest.mark.parametrize("name", sorted(EXECUTORS))
def test_every_registered_executor_jits(name):
    ex = registry.make_executor(name)
    cfg = ex.config
    arm = name.startswith("arena")  # table top: 7-D actions from frames + the arm's joints
    proprio = np.tile(np.array([0.0, 0.3, 0.0, -1.57, 0.0, 2.0, -0.785, 0.04, 0.04], np.float32), (2, 1))
    frames = B.Frames(np.zeros((2, cfg.height, cfg.width), np.int16), np.ones((2, cfg.height, cfg.width), np.float32),
                      proprio if arm else None)
    text = "put the apple in the bowl" if arm else "walk to the red sofa"
    q = {k: np.stack([v, v]) for k, v in ex.encode(text).items()}
    ctx = B.Context(np.zeros(2, bool), np.ones(2, bool), np.full(2, 4, np.int32))
    s, a = jax.jit(ex.act)(ex.init(2, 0), frames, q, ctx)
    if arm:
        assert a.shape == (2, 7) and np.isfinite(np.asarray(a)).all()
    else:
        assert a.shape == (2,) and ((np.asarray(a) >= 0) & (np.asarray(a) < len(B.ACTIONS))).all()


def test_unknown_names_list_the_known_ones():
    with pytest.raises(ValueError, match="navila-procedural"):
        registry.make_executor("no-such-vla")
    with pytest.raises(ValueError, match="initial"):
        registry.resolve_harness("no-such-harness", get_world("navigation"))
    with pytest.raises(FileNotFoundError):
        registry.resolve_harness("missing/harness.py", get_world("navigation"))
    with pytest.raises(ValueError, match="navila-lh"):
        load_suite("nope")


def test_register_by_module_attr_is_lazy():
    registry.register_executor("procedural-copy", "executors.navila_procedural:NavilaProcedural")
    try:
        assert registry.make_executor("procedural-copy").name == "navila-procedural"
    finally:
        del registry.EXECUTORS["procedural-copy"]
