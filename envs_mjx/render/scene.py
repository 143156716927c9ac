"""What the tracer needs of a compiled MjModel, gathered once on the host (numpy).

- The rendered geoms: those in the camera's geom groups with alpha > 0, grouped by primitive type
  (the tracer intersects each type with its own code, over its own culled candidates). A mesh
  geom is stood in for by a capsule along its bounding box's longest axis (tiny parts dropped):
  the Panda's links are visual meshes only, and a capsule per part reads as the arm.
- Looks per geom: colour (MuJoCo's rule: the material's rgba where the geom has a material and
  kept the default rgba), specular, shininess, emission, and a 2D texture for planes
  (texrepeat / texuniform as the material says).
- Lights: the model's lights on the world body (spot, directional, point) and the headlight.

Per-instance data (sizes and colours of a layout) is ``Looks``, a pytree with a batch axis, made
from the batch's model fields (``looks``).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from flax import struct

from envs_mjx.render import geometry as G

_MESH = int(mujoco.mjtGeom.mjGEOM_MESH)
_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], np.float32)
MIN_PART = 0.02  # m: mesh parts smaller than this (screws, rims, badges) are not stood in for
DIRECTIONAL = int(mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
SPOT = int(mujoco.mjtLightType.mjLIGHT_SPOT)


@struct.dataclass
class Looks:
    """Per instance ([B, Gs, ...] over the scene's rendered geoms Gs)."""

    size: np.ndarray  # [B, Gs, 3]
    rgb: np.ndarray  # [B, Gs, 3]
    seg: np.ndarray  # [B, Gs + 1] int32: the code of each geom; the last entry is "no geom"


@dataclass(frozen=True, eq=False)
class Scene:
    geom: np.ndarray  # [Gs] model geom id of each rendered geom
    gtype: np.ndarray  # [Gs] primitive type (meshes already replaced)
    by_type: dict  # primitive type -> [n] indices into the rendered geoms
    local_pos: np.ndarray  # [Gs, 3] a stand-in's centre in its geom's frame (zero for primitives)
    local_rot: np.ndarray  # [Gs, 3, 3] a stand-in's axes in its geom's frame
    proxy_size: np.ndarray  # [Gs, 3] a stand-in's size (NaN for primitives: the model's size)
    specular: np.ndarray  # [Gs]
    shininess: np.ndarray  # [Gs] Phong exponent
    emission: np.ndarray  # [Gs]
    tex: np.ndarray  # [Gs, 6] adr, width, height, repeat x, repeat y, uniform (adr -1: none)
    tex_data: np.ndarray  # [N, 3] float32 texels of every used 2D texture
    lights: dict  # name -> [L, ...]: pos, dir, directional, ambient, diffuse, specular, ...
    headlight: dict  # ambient, diffuse, specular [3]
    ngeom: int


def build_scene(model: mujoco.MjModel, geomgroup=(1, 1, 1, 1, 1, 1), mesh_groups=(2,),
                exclude_body: int = -1) -> Scene:
    """The rendered part of ``model``: geoms of the enabled groups; mesh geoms only from
    ``mesh_groups`` (collision meshes are usually in group 3 beside primitives); none of
    ``exclude_body``'s (the camera's own body, as mj_ray's bodyexclude)."""
    keep, gtypes, lpos, lrot, psize = [], [], [], [], []
    for g in range(model.ngeom):
        grp = int(model.geom_group[g])
        if exclude_body > 0 and model.geom_bodyid[g] == exclude_body:
            continue
        if grp >= len(geomgroup) or not geomgroup[grp] or _rgba(model, g)[3] <= 0:
            continue
        t = int(model.geom_type[g])
        if t == _MESH:
            if grp not in mesh_groups:
                continue
            part = _mesh_capsule(model, g)
            if part is None:
                continue
            keep.append(g)
            gtypes.append(G.CAPSULE)
            lpos.append(part[0]), lrot.append(part[1]), psize.append(part[2])
        elif t in G.TYPES:
            keep.append(g)
            gtypes.append(t)
            lpos.append(np.zeros(3)), lrot.append(np.eye(3)), psize.append(np.full(3, np.nan))
        else:
            raise ValueError(f"geom {g} ({model.geom(g).name!r}) has type {t}, which the renderer "
                             f"cannot draw; leave its group out of the camera's geomgroup")
    keep = np.array(keep, np.int32)
    gtype = np.array(gtypes, np.int32)
    mat = model.geom_matid[keep]
    has = mat >= 0
    spec = np.where(has, _mat(model, "mat_specular", mat), 0.5)
    shin = np.where(has, _mat(model, "mat_shininess", mat), 0.5)
    emis = np.where(has, _mat(model, "mat_emission", mat), 0.0)
    tex, tex_data = _textures(model, keep, gtype)
    return Scene(
        geom=keep, gtype=gtype, by_type={t: np.flatnonzero(gtype == t) for t in G.TYPES if (gtype == t).any()},
        local_pos=np.array(lpos, np.float32).reshape(-1, 3), local_rot=np.array(lrot, np.float32).reshape(-1, 3, 3),
        proxy_size=np.array(psize, np.float32).reshape(-1, 3), specular=spec.astype(np.float32),
        shininess=np.maximum(shin * 128.0, 1.0).astype(np.float32), emission=emis.astype(np.float32),
        tex=tex, tex_data=tex_data, lights=_lights(model), headlight=_headlight(model), ngeom=model.ngeom)


def looks(scene: Scene, model: mujoco.MjModel, batch: int, fields: dict | None = None,
          seg_table: np.ndarray | None = None) -> Looks:
    """Per-instance looks from the batch's model fields (``geom_size`` / ``geom_rgba`` [B, ngeom, ...]
    where a layout sets them; else the model's). seg_table [B, ngeom] maps geom ids to the
    world's codes (default: the geom id itself); "no geom" is -1 there unless the table's
    world says otherwise through ``seg_none`` in its last column (see ``seg_codes``)."""
    fields = fields or {}
    size = np.broadcast_to(fields.get("geom_size", model.geom_size), (batch, model.ngeom, 3))[:, scene.geom]
    size = np.where(np.isnan(scene.proxy_size), size, scene.proxy_size)
    rgba = np.broadcast_to(fields.get("geom_rgba", model.geom_rgba), (batch, model.ngeom, 4))[:, scene.geom]
    mat = model.geom_matid[scene.geom]
    default = np.all(rgba == _DEFAULT_RGBA, axis=-1) & (mat >= 0)
    rgb = np.where(default[..., None], _mat(model, "mat_rgba", mat)[None], rgba)[..., :3]
    if seg_table is None:
        seg = np.broadcast_to(np.append(scene.geom, -1), (batch, len(scene.geom) + 1))
    else:
        seg = seg_codes(scene, seg_table)
    return Looks(size=np.ascontiguousarray(size, np.float32), rgb=np.ascontiguousarray(rgb, np.float32),
                 seg=np.ascontiguousarray(seg, np.int32))


def seg_codes(scene: Scene, seg_table: np.ndarray, none: int = -1) -> np.ndarray:
    """[B, Gs + 1]: a world's per-geom codes for the rendered geoms, then the code of "no geom"."""
    seg_table = np.asarray(seg_table)
    b = seg_table.shape[0]
    return np.concatenate([seg_table[:, scene.geom], np.full((b, 1), none)], axis=1).astype(np.int32)


def _mat(model, name, mat):
    """A material field for each of the material ids ``mat`` (-1: zeros; a model may have none)."""
    a = getattr(model, name)
    a = np.concatenate([a, np.zeros((1, *a.shape[1:]), a.dtype)])
    return a[np.where(mat >= 0, mat, -1)]


def _rgba(model, g):
    m = model.geom_matid[g]
    if m >= 0 and np.all(model.geom_rgba[g] == _DEFAULT_RGBA):
        return model.mat_rgba[m]
    return model.geom_rgba[g]


def _mesh_capsule(model, g):
    """(centre, axes, size) of a capsule standing in for mesh geom g, in the geom's frame."""
    centre, half = model.geom_aabb[g, :3].astype(np.float64), model.geom_aabb[g, 3:].astype(np.float64)
    if half.max() < MIN_PART:
        return None
    order = np.argsort(half)  # two short axes, then the long one (the capsule's z)
    rot = np.eye(3)[:, order]
    if np.linalg.det(rot) < 0:
        rot[:, 0] *= -1
    r = float(np.mean(half[order[:2]]))
    return centre, rot, np.array([r, max(half[order[2]] - r, 0.0), 0.0])


def _textures(model, keep, gtype):
    """2D textures of planes (the only geoms the tracer maps one on)."""
    tex = np.full((len(keep), 6), -1.0, np.float32)
    chunks, adr = [], 0
    for i, g in enumerate(keep):
        m = model.geom_matid[g]
        if gtype[i] != G.PLANE or m < 0:
            continue
        tid = int(model.mat_texid[m][int(mujoco.mjtTextureRole.mjTEXROLE_RGB)])
        if tid < 0 or model.tex_type[tid] != int(mujoco.mjtTexture.mjTEXTURE_2D):
            continue
        w, h, c = int(model.tex_width[tid]), int(model.tex_height[tid]), int(model.tex_nchannel[tid])
        data = model.tex_data[model.tex_adr[tid]:model.tex_adr[tid] + w * h * c].reshape(h * w, c)
        chunks.append(data[:, :3].astype(np.float32) / 255.0)
        rep = model.mat_texrepeat[m]
        tex[i] = [adr, w, h, rep[0], rep[1], float(model.mat_texuniform[m])]
        adr += w * h
    data = np.concatenate(chunks) if chunks else np.ones((1, 3), np.float32)
    return tex, data


def _lights(model):
    # Lights on moving bodies would need the data's light poses; the worlds here have none.
    ids = [i for i in range(model.nlight) if model.light_active[i] and model.light_bodyid[i] == 0]
    f = lambda a: np.asarray(a[ids], np.float32).reshape(len(ids), *np.shape(a)[1:2])  # noqa: E731
    d = f(model.light_dir)
    return {"pos": f(model.light_pos), "dir": d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9),
            "directional": (f(model.light_type) == DIRECTIONAL).astype(np.float32),
            "spot": (f(model.light_type) == SPOT).astype(np.float32),
            "ambient": f(model.light_ambient), "diffuse": f(model.light_diffuse), "specular": f(model.light_specular),
            "attenuation": f(model.light_attenuation), "cutoff": np.cos(np.radians(f(model.light_cutoff))),
            "exponent": f(model.light_exponent), "shadow": f(model.light_castshadow)}


def _headlight(model):
    h = model.vis.headlight
    on = float(h.active)
    return {k: np.asarray(getattr(h, k), np.float32) * on for k in ("ambient", "diffuse", "specular")}
