"""What every robot's batch shares: engine start-up and turning camera ray hits into frames.

Segmentation / depth come straight from the ray hits (pure JAX on `mjx`, numpy on `mujoco`); RGB
is shaded on the host at decision boundaries only, from each instance's geom colours.
"""

from __future__ import annotations

import numpy as np


class CameraBatch:
    """Mixin. Needs: config (backend, width, height), physics, qpos0, seg_table [B, ngeom],
    rgb_table [B, ngeom, 3]; class attributes SKY, FALLOFF (m), AMBIENT, SEG_NONE."""

    SKY = np.array([0.62, 0.70, 0.80], np.float32)
    FALLOFF = 9.0
    AMBIENT = 0.35
    SEG_NONE = -1

    def init(self):
        if self.config.backend == "mjx":
            return self.physics.init(self.physics.model, self.qpos0)
        return self.physics.init(self.qpos0)

    def close(self):
        if hasattr(self.physics, "close"):
            self.physics.close()

    def _frames(self, xp, gid, dist, seg_table):
        seg = xp.where(gid >= 0, xp.take_along_axis(seg_table, xp.maximum(gid, 0), axis=1), self.SEG_NONE)
        shape = (gid.shape[0], self.config.height, self.config.width)
        return seg.reshape(shape).astype(xp.int16), dist.reshape(shape).astype(xp.float32), gid

    def frames_jax(self, model, data, seg_table):
        """Pure JAX: segmentation [B, H, W] int16, depth [B, H, W], geom ids [B, H*W]."""
        import jax.numpy as jnp
        gid, dist = self.physics.cast(model, data)
        return self._frames(jnp, gid, dist, seg_table)

    def frames_host(self, state, active=None):
        """The C engine's equivalent of frames_jax, in numpy (inactive rows: nothing hit)."""
        gid, dist = self.physics.cast(state, active)
        if active is None or active.all():
            return self._frames(np, gid, dist, self.seg_table)
        rows = np.flatnonzero(active)
        seg_r, depth_r, _ = self._frames(np, gid[rows], dist[rows], self.seg_table[rows])
        seg = np.full((len(gid), *seg_r.shape[1:]), self.SEG_NONE, seg_r.dtype)
        depth = np.full(seg.shape, self.physics.camera.range, depth_r.dtype)
        seg[rows], depth[rows] = seg_r, depth_r
        return seg, depth, gid

    def rgb(self, gid: np.ndarray, depth: np.ndarray, rows=None) -> np.ndarray:
        """Host: a shaded RGB image [n, H, W, 3] uint8 from ray hits (flat colour, distance fog) of
        the instances ``rows`` (default: all B), gid / depth given for those rows only."""
        gid = np.asarray(gid)
        table = self.rgb_table if rows is None else self.rgb_table[rows]
        col = np.take_along_axis(table, np.maximum(gid, 0)[..., None], axis=1)
        fog = np.exp(-np.asarray(depth).reshape(gid.shape) / self.FALLOFF)[..., None]
        img = np.where(gid[..., None] >= 0, col * (self.AMBIENT + (1 - self.AMBIENT) * fog), self.SKY)
        h, w = self.config.height, self.config.width
        return (np.clip(img, 0, 1) * 255).astype(np.uint8).reshape(gid.shape[0], h, w, 3)
