import jax
import numpy as np
import pytest

from adahvla_jax import registry
from executors import base as B


@pytest.mark.parametrize("name", sorted(registry.EXECUTORS))
def test_every_registered_executor_jits(name):
    ex = registry.make_executor(name)
    cfg = ex.config
    frames = B.Frames(np.zeros((2, cfg.height, cfg.width), np.int16), np.ones((2, cfg.height, cfg.width), np.float32))
    q = {k: np.stack([v, v]) for k, v in ex.encode("walk to the red sofa").items()}
    ctx = B.Context(np.zeros(2, bool), np.ones(2, bool), np.full(2, 4, np.int32))
    s, a = jax.jit(ex.act)(ex.init(2, 0), frames, q, ctx)
    assert a.shape == (2,) and ((np.asarray(a) >= 0) & (np.asarray(a) < len(B.ACTIONS))).all()


def test_unknown_names_list_the_known_ones():
    with pytest.raises(ValueError, match="navila-procedural"):
        registry.make_executor("no-such-vla")
    with pytest.raises(ValueError, match="initial"):
        registry.resolve_harness("no-such-harness")
    with pytest.raises(FileNotFoundError):
        registry.resolve_harness("missing/harness.py")
    with pytest.raises(ValueError, match="navila-lh"):
        registry.load_suite("nope")


def test_register_by_module_attr_is_lazy():
    registry.register_executor("procedural-copy", "executors.navila_procedural:NavilaProcedural")
    try:
        assert registry.make_executor("procedural-copy").name == "navila-procedural"
    finally:
        del registry.EXECUTORS["procedural-copy"]
