"""A batched ray tracer in pure JAX: lit RGB, depth and segmentation from geom poses.

One primary ray per pixel. The image is cut into square tiles; per tile and per primitive type,
the geoms whose bounding spheres meet the tile's cone of rays are culled down to the nearest
``k`` and only those are intersected (planes always are). Shading is MuJoCo's fixed-function
model: emission + per light (the headlight along the view, and the model's lights) ambient,
Lambertian diffuse and Phong specular, with a spot light's cone and distance attenuation. A
shadow ray per pixel and casting light tests the ``k_shadow`` geoms nearest the segment from
the tile's hit points to the light.

``Renderer.render`` is traced by its caller (inside a jitted segment on MJX, or jitted on the
CPU over the C engine's kinematics: ``host.py``); it uses full float32 matrix products whatever
the platform's default (TF32 would move hit points by millimetres).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from flax import struct

from envs_mjx.jax_setup import physics_precision
from envs_mjx.render import geometry as G
from envs_mjx.render.cameras import RenderCamera
from envs_mjx.render.scene import Looks, build_scene, looks

FAR_LIGHT = 100.0  # m: how far a shadow ray toward a directional light is tested
PLANE_BIAS = 1e-4  # m added to plane hits
# A tile's cone must be narrow enough that its k nearest geoms cover it: wide tiles over the
# Panda's arm (a cluster of stand-ins) dropped links at k = 12. Below 4 pixels a side the
# per-tile culling costs as much as the rays it saves.
TILE_DEG = 2.0
PAIR_BUDGET = {"cpu": 2 ** 16, "gpu": 2 ** 27}  # (ray, candidate) pairs traced at once (CPU: one instance)




@dataclass(frozen=True)
class RenderConfig:
    tile: int = 0  # pixels per tile side; 0: about TILE_DEG of view (4 to 16 pixels)
    k: int = 12  # candidates per tile and primitive type
    k_shadow: int = 12  # shadow-ray candidates per tile, type and light
    shadows: bool = True
    specular: bool = True
    textures: bool = True
    sky_top: tuple = (0.55, 0.66, 0.80)  # where a ray hits nothing: a gradient by elevation
    sky_bottom: tuple = (0.80, 0.82, 0.85)
    chunk: int = 0  # instances traced at once (lax.map over chunks); 0: Renderer.auto_chunk


@struct.dataclass
class Frames:
    rgb: object  # [B, H, W, 3] uint8
    depth: object  # [B, H, W] float32, metres along the optical axis; camera.far where nothing
    seg: object  # [B, H, W] int32: Looks.seg codes (default: geom id, -1 where nothing)


class Renderer:
    """One camera over one compiled model. Host-side set-up only; ``render`` is pure JAX."""

    def __init__(self, model: mujoco.MjModel, camera: RenderCamera, config: RenderConfig = RenderConfig()):
        self.model, self.camera, self.config = model, camera, config
        self.scene = build_scene(model, camera.geomgroup, camera.mesh_groups,
                                 camera.body if camera.exclude_body else -1)
        if len(self.scene.geom) == 0:
            raise ValueError("the camera sees no geom: check its geomgroup against the model's geom groups")
        ts = config.tile or int(np.clip(round(TILE_DEG * camera.width / camera.hfov_deg), 4, 16))
        self.tile = ts
        self.tiles_hw = (-(-camera.height // ts), -(-camera.width // ts))
        rays = camera.rays(self.tiles_hw[1] * ts, self.tiles_hw[0] * ts)  # [Hp, Wp, 3]
        th, tw = self.tiles_hw
        rays = rays.reshape(th, ts, tw, ts, 3).transpose(0, 2, 1, 3, 4).reshape(th * tw, ts * ts, 3)
        axis = rays.mean(1)
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        half = np.arccos(np.clip(np.einsum("tpi,ti->tp", rays, axis), -1, 1)).max(1)
        self._rays = rays.astype(np.float32)  # [T, P, 3] camera frame
        self._tile_axis = axis.astype(np.float32)
        self._tile_half = (half + 1e-3).astype(np.float32)
        self._cast = tuple(i for i in range(len(self.scene.lights["pos"])) if self.scene.lights["shadow"][i] > 0)

    def looks(self, batch: int, fields: dict | None = None, seg_table=None) -> Looks:
        """Per-instance looks (scene.looks) for this renderer's geoms."""
        return looks(self.scene, self.model, batch, fields, seg_table)

    # ---- the traced part ------------------------------------------------------------------------
    def render(self, lk: Looks, geom_xpos, geom_xmat, body_xpos, body_xmat, active=None) -> Frames:
        """Frames of a batch from its kinematics: geom_xpos [B, ngeom, 3], geom_xmat [B, ngeom, 3, 3]
        (or [..., 9]), the camera body's xpos [B, 3] and xmat [B, 3, 3] (or [B, 9]). ``active`` [B]
        bool: trace only those, one after the other (zeros elsewhere): on a CPU host, where a C-engine
        batch carries padding and finished instances."""
        import jax
        import jax.numpy as jnp
        b = geom_xpos.shape[0]
        args = (jnp.asarray(lk.size), jnp.asarray(lk.rgb), jnp.asarray(lk.seg),
                jnp.asarray(geom_xpos, jnp.float32), jnp.asarray(geom_xmat, jnp.float32).reshape(b, -1, 3, 3),
                jnp.asarray(body_xpos, jnp.float32), jnp.asarray(body_xmat, jnp.float32).reshape(b, 3, 3))
        chunk = self.config.chunk or self.auto_chunk(jax.default_backend())
        with physics_precision():
            if active is not None:
                shapes = jax.eval_shape(self._one, *(x[0] for x in args))
                blank = lambda: jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)  # noqa: E731
                out = jax.lax.map(lambda a: jax.lax.cond(a[0], lambda: self._one(*a[1:]), blank),
                                  (jnp.asarray(active, bool), *args))
            elif chunk < b:
                out = jax.lax.map(lambda a: self._one(*a), args, batch_size=chunk)
            else:
                out = jax.vmap(self._one)(*args)
        return Frames(*out)

    def auto_chunk(self, platform: str) -> int:
        """Instances per traced chunk: the (ray, candidate) pairs of a chunk within the platform's
        budget. On this 2-core CPU a whole batch of 16 at once ran 2-5 times slower than one
        instance after the other at 64-128 pixels (the intermediates leave the caches); on a GPU the budget
        bounds memory (B = 4096 at 224 x 224 in one go would need tens of GiB)."""
        pairs = self.camera.width * self.camera.height * self.config.k
        return max(1, PAIR_BUDGET.get(platform, PAIR_BUDGET["gpu"]) // pairs)

    def render_mjx(self, lk: Looks, data) -> Frames:
        """From a batched ``mjx.Data`` (kinematics done)."""
        body = self.camera.body
        return self.render(lk, data.geom_xpos, data.geom_xmat, data.xpos[:, body], data.xmat[:, body])

    def _one(self, size, rgb, seg, gxpos, gxmat, bpos, bmat):
        import jax.numpy as jnp
        sc, cam, cfg = self.scene, self.camera, self.config
        gid = jnp.asarray(sc.geom)
        R = gxmat[gid] @ jnp.asarray(sc.local_rot)  # [Gs, 3, 3] geom axes (columns) in the world
        P = gxpos[gid] + jnp.einsum("gij,gj->gi", gxmat[gid], jnp.asarray(sc.local_pos))
        axes = bmat @ jnp.asarray(cam.rot, jnp.float32)  # camera forward / left / up in the world
        origin = bpos + bmat @ jnp.asarray(cam.offset, jnp.float32)
        dirs = jnp.einsum("tpj,ij->tpi", jnp.asarray(self._rays), axes)  # [T, P, 3]
        t_axis = jnp.asarray(self._tile_axis) @ axes.T
        t, n, g, lp = self._first_hit(origin, dirs, t_axis, P, R, size)
        hit = t < cam.far
        t = jnp.where(hit, t, cam.far)
        p = origin + t[..., None] * dirs
        depth = jnp.where(hit, t * (dirs @ axes[:, 0]), cam.far)
        n = jnp.where(jnp.sum(n * dirs, -1, keepdims=True) > 0, -n, n)
        base = rgb[g] * self._texture(g, lp, size)
        colour = self._shade(p, n, dirs, g, base, hit, axes[:, 0], P, R, size)
        up = dirs[..., 2:3] * 0.5 + 0.5
        sky = jnp.asarray(cfg.sky_bottom) * (1 - up) + jnp.asarray(cfg.sky_top) * up
        colour = jnp.where(hit[..., None], colour, sky)
        code = seg[jnp.where(hit, g, seg.shape[0] - 1)]
        img = jnp.round(jnp.clip(colour, 0.0, 1.0) * 255.0).astype(jnp.uint8)
        return self._image(img), self._image(depth.astype(jnp.float32)), self._image(code.astype(jnp.int32))

    def _image(self, x):
        th, tw = self.tiles_hw
        ts = self.tile
        x = x.reshape(th, tw, ts, ts, *x.shape[2:]).swapaxes(1, 2).reshape(th * ts, tw * ts, *x.shape[2:])
        return x[:self.camera.height, :self.camera.width]

    def _candidates(self, ids, centre, radius, score_fn, k):
        """Per tile, the (at most) k geoms of one type with the lowest score (inf: culled)."""
        import jax
        import jax.numpy as jnp
        score = score_fn(centre[ids], radius)  # [T, n]
        k = min(k, len(ids))
        neg, idx = jax.lax.top_k(-score, k)
        return jnp.asarray(ids)[idx], jnp.isfinite(neg)  # [T, k] scene geom indices, valid

    def _first_hit(self, origin, dirs, t_axis, P, R, size):
        import jax.numpy as jnp
        sc, cfg = self.scene, self.config
        half = jnp.asarray(self._tile_half)
        best = None
        for gtype, ids in sc.by_type.items():
            radius = G.rbound(gtype, size[ids])
            if gtype == G.PLANE:  # unbounded: every tile meets every plane
                cand = jnp.broadcast_to(jnp.asarray(ids), (dirs.shape[0], len(ids)))
                valid = jnp.ones(cand.shape, bool)
            else:
                def cone(c, r):
                    v = c - origin
                    dist = jnp.linalg.norm(v, axis=-1)
                    ang = jnp.arccos(jnp.clip(t_axis @ v.T / jnp.maximum(dist, 1e-9), -1, 1))
                    reach = jnp.arcsin(jnp.clip(r / jnp.maximum(dist, 1e-9), 0, 1))
                    ok = ((ang <= half[:, None] + reach) | (dist <= r)) & (dist - r < self.camera.far)
                    return jnp.where(ok, dist - r, jnp.inf)
                cand, valid = self._candidates(ids, P, radius, cone, cfg.k)
            t = self._intersect(gtype, origin, dirs, cand, P, R, size)[0]  # [T, P, k]
            t = jnp.where(valid[:, None, :], t, jnp.inf)
            j = jnp.argmin(t, -1)  # [T, P]
            tb = jnp.take_along_axis(t, j[..., None], -1)[..., 0]
            gb = jnp.take_along_axis(cand, j, -1)
            # the normal and the geom-frame point of each ray's nearest candidate only (k times less)
            _, n, lp = self._intersect(gtype, origin, dirs[:, :, None], gb[:, :, None], P, R, size)
            one = (tb, n[:, :, 0], gb, lp[:, :, 0])
            if best is None:
                best = one
            else:
                closer = one[0] < best[0]
                best = tuple(jnp.where(closer if a.ndim == closer.ndim else closer[..., None], a, o)
                             for a, o in zip(one, best))
        return best

    def _intersect(self, gtype, origin, dirs, cand, P, R, size):
        """Rays against candidates: each tile's ([T, P, 3] rays, [T, k] candidates) or each ray's
        own ([T, P, 1, 3], [T, P, 1]). t [T, P, k], world normals and hit points in the geom frame
        [T, P, k, 3]."""
        import jax.numpy as jnp
        Rc, Pc, sz = R[cand], P[cand], size[cand]  # [T, (P,) k, 3, 3], [T, (P,) k, 3], [T, (P,) k, 3]
        if cand.ndim == 2:
            o_l = jnp.einsum("tki,tkij->tkj", origin - Pc, Rc)[:, None]  # [T, 1, k, 3]
            d_l = jnp.einsum("tpi,tkij->tpkj", dirs, Rc)  # [T, P, k, 3]
            Rc, sz = Rc[:, None], sz[:, None]
        else:
            o_l = jnp.einsum("tpki,tpkij->tpkj", origin - Pc, Rc)
            d_l = jnp.einsum("tpki,tpkij->tpkj", dirs, Rc)
        t, n_l = G.INTERSECT[gtype](o_l, d_l, sz)
        if gtype == G.PLANE:  # a box or sphere resting on a plane wins the tie where they touch
            t = t + PLANE_BIAS
        n = jnp.sum(Rc * n_l[..., None, :], -1)  # R @ n_l
        return t, n, o_l + jnp.where(jnp.isfinite(t), t, 0.0)[..., None] * d_l

    def _texture(self, g, lp, size):
        import jax.numpy as jnp
        sc = self.scene
        if not self.config.textures or not (sc.tex[:, 0] >= 0).any():
            return jnp.ones(lp.shape, jnp.float32)
        tex = jnp.asarray(sc.tex)[g]  # [T, P, 6]
        adr, w, h, rx, ry, uni = (tex[..., i] for i in range(6))
        # texuniform (or an infinite plane): texrepeat per metre; else per plane width
        sg = size[g][..., :2]
        span = jnp.where(((uni > 0) | (sg <= 0).any(-1))[..., None], 1.0, 2 * sg)
        u = lp[..., 0] * rx / span[..., 0] + 0.5
        v = lp[..., 1] * ry / span[..., 1] + 0.5
        col = jnp.floor((u - jnp.floor(u)) * w).clip(0, w - 1)
        row = jnp.floor((v - jnp.floor(v)) * h).clip(0, h - 1)
        texel = jnp.asarray(sc.tex_data)[jnp.maximum(adr + row * w + col, 0).astype(jnp.int32)]
        return jnp.where((adr >= 0)[..., None], texel, 1.0)

    def _shade(self, p, n, dirs, g, base, hit, forward, P, R, size):
        import jax.numpy as jnp
        sc, cfg = self.scene, self.config
        L = sc.lights
        view = -dirs
        spec = jnp.asarray(sc.specular)[g][..., None] if cfg.specular else 0.0
        shin = jnp.asarray(sc.shininess)[g][..., None]
        out = jnp.asarray(sc.emission)[g][..., None] * base

        def light(to_light, amb, dif, spc, gain):
            lam = jnp.maximum(jnp.sum(n * to_light, -1, keepdims=True), 0.0)
            h = to_light + view
            h = h / jnp.maximum(jnp.linalg.norm(h, axis=-1, keepdims=True), 1e-9)
            phong = jnp.where(lam > 0, jnp.maximum(jnp.sum(n * h, -1, keepdims=True), 0.0) ** shin, 0.0)
            return amb * base + gain * (dif * base * lam + spc * spec * phong)

        hl = sc.headlight
        out = out + light(-forward, jnp.asarray(hl["ambient"]), jnp.asarray(hl["diffuse"]),
                          jnp.asarray(hl["specular"]), 1.0)
        for i in range(len(L["pos"])):
            pos, d = jnp.asarray(L["pos"][i]), jnp.asarray(L["dir"][i])
            if L["directional"][i]:
                to_light = jnp.broadcast_to(-d, p.shape)
                dist = jnp.full(p.shape[:-1], FAR_LIGHT)
                gain = jnp.ones(p.shape[:-1] + (1,))
            else:
                v = pos - p
                dist = jnp.linalg.norm(v, axis=-1)
                to_light = v / jnp.maximum(dist, 1e-9)[..., None]
                a = L["attenuation"][i]
                gain = 1.0 / (a[0] + a[1] * dist + a[2] * dist * dist)
                if L["spot"][i]:
                    cos = jnp.sum(-to_light * d, -1)
                    gain = gain * jnp.where(cos >= L["cutoff"][i], jnp.maximum(cos, 0.0) ** L["exponent"][i], 0.0)
                gain = gain[..., None]
            if cfg.shadows and i in self._cast:
                lit = self._unshadowed(p + 1e-4 * n, to_light, dist, hit, pos, d, bool(L["directional"][i]), P, R, size)
                gain = gain * lit[..., None]
            out = out + light(to_light, jnp.asarray(L["ambient"][i]), jnp.asarray(L["diffuse"][i]),
                              jnp.asarray(L["specular"][i]), gain)
        return out

    def _unshadowed(self, start, to_light, dist, hit, lpos, ldir, directional, P, R, size):
        """1 where nothing lies between a hit point [T, P, 3] and the light, else 0."""
        import jax.numpy as jnp
        w = hit[..., None].astype(jnp.float32)
        cnt = jnp.maximum(w.sum(1), 1.0)
        centre = (start * w).sum(1) / cnt  # [T, 3] the tile's hit points
        spread = jnp.max(jnp.where(hit, jnp.linalg.norm(start - centre[:, None], axis=-1), 0.0), 1)
        end = centre - FAR_LIGHT * ldir if directional else jnp.broadcast_to(lpos, centre.shape)
        seg = end - centre
        blocked = jnp.zeros(hit.shape, bool)
        for gtype, ids in self.scene.by_type.items():
            if gtype == G.PLANE:  # one-sided and below everything drawn: never an occluder here
                continue

            def capsule(c, r):
                s = jnp.clip(jnp.einsum("tgi,ti->tg", c[None] - centre[:, None], seg)
                             / jnp.maximum(jnp.sum(seg * seg, -1), 1e-9)[:, None], 0, 1)
                closest = centre[:, None] + s[..., None] * seg[:, None]
                gap = jnp.linalg.norm(c[None] - closest, axis=-1) - r[None] - spread[:, None]
                # where more than k might cast the shadow, the largest are kept (links over crumbs)
                return jnp.where(gap <= 0, -r[None], jnp.inf)
            radius = G.rbound(gtype, size[ids])
            cand, valid = self._candidates(ids, P, radius, capsule, self.config.k_shadow)
            Rc, Pc, sz = R[cand], P[cand], size[cand]
            o_l = jnp.einsum("tpki,tkij->tpkj", start[:, :, None] - Pc[:, None], Rc)
            d_l = jnp.einsum("tpi,tkij->tpkj", to_light, Rc)
            t, _ = G.INTERSECT[gtype](o_l, d_l, sz[:, None])
            blocked = blocked | ((t < dist[..., None]) & valid[:, None]).any(-1)
        return jnp.where(hit & blocked, 0.0, 1.0)
