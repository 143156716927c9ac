"""Goal predicates on hand-set states, numpy and their pure-JAX twin."""

import jax.numpy as jnp
import numpy as np

from envs_mjx.panda import constants as C
from envs_mjx.panda import predicates as P
from envs_mjx.panda import suite, world


def _inst():
    return next(i for i in suite.load("arena-lh-l1")["instances"])


def _tables(inst, terms):
    inst = dict(inst, goal=terms, stages=[{"text": "", "goal": [t], "requires": []} for t in terms[:P.MAX_STAGES]])
    return P.GoalTables.stack([P.compile_goals(inst)])


def _qpos(inst):
    m, s = world.build_model()
    return world.instance_arrays(m, s, inst)[2][None], s


def _put(q, s, k, xyz):
    a = s.object_qadr[k]
    q[0, a:a + 3] = xyz


def test_on_in_open_closed_not():
    inst = _inst()
    q, s = _qpos(inst)
    names = [o["name"] for o in inst["objects"]]
    apple, block = names[0], names[4]
    px, py = inst["containers"]["plate"]
    bx, by = inst["containers"]["box"]
    r = world.object_look(apple)[0][0]
    terms = [["On", apple, "plate"], ["In", apple, "box"], ["Open"], ["Closed"], ["Not", ["On", apple, "plate"]],
             ["On", block, "plate"], ["In", apple, "drawer"], ["On", apple, block]]
    t = _tables(inst, terms)
    ev = lambda: P.evaluate(q, t.goal, t)[0].tolist()  # noqa: E731
    assert ev() == [False, False, False, True, True, False, False, False]
    _put(q, s, 0, [px + 0.03, py - 0.02, C.CONTAINERS["plate"][1] + r])  # apple resting on the plate
    assert ev()[0] and not ev()[4]
    _put(q, s, 0, [px, py, 0.25])  # held high above it: not on
    assert not ev()[0]
    _put(q, s, 0, [bx, by, C.CONTAINERS["box"][1] + r])  # in the box
    assert ev()[1] and not ev()[0]
    q[0, s.drawer_qadr] = 0.18  # slid out
    assert ev()[2] and not ev()[3]
    # In the drawer follows the drawer: its centre moved 0.18 m towards the robot.
    _put(q, s, 0, [C.CABINET_POS[0] - 0.18, C.CABINET_POS[1], C.DRAWER_FLOOR_Z + r])
    assert ev()[6]
    q[0, s.drawer_qadr] = 0.0
    assert not ev()[6]
    bz = C.BLOCK_HALF
    _put(q, s, 4, [px, py, C.CONTAINERS["plate"][1] + bz])  # block on plate, apple on block
    _put(q, s, 0, [px, py, C.CONTAINERS["plate"][1] + 2 * bz + r])
    assert ev()[5] and ev()[7]
    # The JAX twin agrees.
    tj = P.GoalTables(*(jnp.asarray(getattr(t, f)) for f in P.GoalTables.__dataclass_fields__))
    assert np.asarray(P.evaluate(jnp.asarray(q), tj.goal, tj, jnp))[0].tolist() == ev()


def test_stages_latch_only_after_their_requirements():
    inst = next(i for i in suite.load("arena-lh-l2")["instances"] if i["stages"][0]["goal"] == [["Open"]]
                and i["drawer"] == 0.0 and i["stages"][1]["goal"][0][::2] == ["In", "drawer"])
    drawer = inst["stages"][:3]  # open, put in, close (a later, independent stage left out)
    inst = {**inst, "stages": drawer, "goal": suite._final_goal(drawer)}
    t = P.GoalTables.stack([P.compile_goals(inst)])
    q, s = _qpos(inst)
    obj = inst["stages"][1]["goal"][0][1]
    k = [o["name"] for o in inst["objects"]].index(obj)
    r = world.object_look(obj)[0][0]
    done = np.zeros((1, P.MAX_STAGES), bool)
    # Put the object in the closed drawer without ever opening it: stage 1 must not latch.
    _put(q, s, k, [C.CABINET_POS[0], C.CABINET_POS[1], C.DRAWER_FLOOR_Z + r])
    done = P.advance_stages(done, P.stages_now(q, t), t)
    assert not done[0, 0] and not done[0, 1]
    assert P.success(q, t)[0]  # the end state alone would pass; the stages tell the difference
    q[0, s.drawer_qadr] = 0.18
    _put(q, s, k, [C.CABINET_POS[0] - 0.18, C.CABINET_POS[1], C.DRAWER_FLOOR_Z + r])
    done = P.advance_stages(done, P.stages_now(q, t), t)
    assert done[0, 0] and not done[0, 1]  # open latched; the placement needs open done before
    done = P.advance_stages(done, P.stages_now(q, t), t)
    assert done[0, 1] and not done[0, 2]
    q[0, s.drawer_qadr] = 0.0
    _put(q, s, k, [C.CABINET_POS[0], C.CABINET_POS[1], C.DRAWER_FLOOR_Z + r])
    done = P.advance_stages(done, P.stages_now(q, t), t)
    assert done[0, :3].all() and P.success(q, t)[0]
