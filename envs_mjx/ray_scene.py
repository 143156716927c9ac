"""What the C engine's camera rays are cast against: one instance's static geoms that a ray can hit.

``mj_multiRay`` visits every geom of the model for every ray, also those no ray can ever report
(geoms of groups the camera does not see, invisible ones, unused layout slots parked far below the
floor). A ``RayScene`` holds only the others, in the same order, with what a cast reads of them (sizes,
bounding volumes, group, world poses), and casts against a small model of just those geoms (one per
thread and geom-type sequence, filled in before each cast), so it reports the hits of the full model
exactly (ties go to the lower geom index in both); its geom ids are mapped back.
tests/envs_mjx/test_ray_scene.py compares the two ray for ray.

An instance gets no RayScene (and is cast against its full model) where a geom the camera sees
sits on a moving body (other than the camera's own, which casts exclude), or has a type other than
the primitives below. A parked geom is left out only where it is provably out of reach: its
bounding sphere lies more than the cast's cutoff below z = 0, so a ray from an origin at z >= 0
never reaches it (MuJoCo eliminates it by the same cutoff); a cast from below z = 0 uses the full
model.
"""

from __future__ import annotations

import mujoco
import numpy as np

_TYPES = {mujoco.mjtGeom.mjGEOM_PLANE: "plane", mujoco.mjtGeom.mjGEOM_SPHERE: "sphere",
          mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule", mujoco.mjtGeom.mjGEOM_ELLIPSOID: "ellipsoid",
          mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder", mujoco.mjtGeom.mjGEOM_BOX: "box"}
_READ = ("geom_size", "geom_aabb", "geom_rbound", "geom_group")  # what mj_multiRay reads of a geom


class RayScene:
    """One instance's kept geoms: ``geoms`` (their ids in the full model), their types, and what a
    cast reads of them (model fields, world poses, the world body's bound)."""

    def __init__(self, geoms: np.ndarray, m: mujoco.MjModel, d: mujoco.MjData):
        self.geoms = geoms
        self.types = tuple(int(t) for t in m.geom_type[geoms])
        self.fields = {f: getattr(m, f)[geoms].copy() for f in _READ}
        self.xpos, self.xmat = d.geom_xpos[geoms].copy(), d.geom_xmat[geoms].copy()
        self.bound = m.bvh_aabb[m.body_bvhadr[0]].copy()

    def cast(self, work: dict, origin, vec, geomgroup, nray: int, cutoff: float, gid: np.ndarray,
             dist: np.ndarray) -> None:
        """mj_multiRay against the kept geoms, gid as the full model's geom ids; ``work`` is the
        calling thread's own (small models by geom types)."""
        if self.types not in work:
            work[self.types] = _small(self.types)
        m, d = work[self.types]
        for f, v in self.fields.items():
            getattr(m, f)[:] = v
        if len(self.geoms):
            m.bvh_aabb[m.body_bvhadr[0]] = self.bound
        d.geom_xpos[:], d.geom_xmat[:] = self.xpos, self.xmat
        mujoco.mj_multiRay(m, d, origin, vec, geomgroup, 1, -1, gid, dist, None, nray, cutoff)
        hit = gid >= 0
        gid[hit] = self.geoms[gid[hit]]


def ray_scene(m: mujoco.MjModel, d: mujoco.MjData, camera_body: int, geomgroup, cutoff: float) -> RayScene | None:
    """The RayScene of model m, d after its kinematics; None where the full model must be used."""
    alpha = m.geom_rgba[:, 3].copy()
    has_mat = m.geom_matid >= 0
    alpha[has_mat] = m.mat_rgba[m.geom_matid[has_mat], 3]
    plane = np.isin(m.geom_type, [mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_HFIELD])
    grouped = np.asarray(geomgroup, bool)[np.clip(m.geom_group, 0, mujoco.mjNGROUP - 1)]
    seen = (alpha != 0) & (plane | grouped) & (m.geom_bodyid != camera_body)  # as mj_ray eliminates
    if (seen & (m.geom_bodyid != 0)).any():
        return None
    out_of_reach = d.geom_xpos[:, 2] + m.geom_rbound + cutoff < 0
    geoms = np.flatnonzero(seen & ~out_of_reach)
    if any(int(m.geom_type[g]) not in _TYPES for g in geoms):
        return None
    return RayScene(geoms, m, d)


def _small(types: tuple) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A world body holding visible geoms of these types, in this order (what a cast reads of them
    is set before each cast), and its data."""
    geoms = "".join(f"<geom type='{_TYPES[t]}' size='1 1 1'/>" for t in types)
    m = mujoco.MjModel.from_xml_string(f"<mujoco><size memory='{16 + len(types) // 8}K'/>"
                                       f"<worldbody>{geoms}</worldbody></mujoco>")
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    return m, d
