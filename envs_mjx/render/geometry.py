"""Ray / primitive intersections in a geom's own frame, and the bounding spheres culling uses.

Every function takes ray origins ``o`` and directions ``d`` already in the geom frame (any leading
shape, last axis 3; ``d`` need not be unit length) and the geom's ``size`` (MuJoCo's geom_size,
broadcast against the rays), and returns the ray parameter ``t`` of the first hit from outside
(``inf`` where the ray misses or starts inside) and the outward unit normal there, in the geom
frame. Meshes are not here: the scene stands a capsule in for each (``scene.py``).
"""

from __future__ import annotations

import jax.numpy as jnp

INF = jnp.inf
PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX = 0, 2, 3, 4, 5, 6  # mjtGeom values
TYPES = (PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX)
EPS = 1e-9


def _valid(t, ok):
    return jnp.where(ok & (t > 0), t, INF)


def _sphere_t(o, d, r):
    """First positive root of |o + t d| = r (the ray starting outside)."""
    a = jnp.sum(d * d, -1)
    b = jnp.sum(o * d, -1)
    c = jnp.sum(o * o, -1) - r * r
    disc = b * b - a * c
    t = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / jnp.maximum(a, EPS)
    return _valid(t, (disc >= 0) & (c > 0))


def plane(o, d, size):
    # One-sided, as MuJoCo draws it: seen from above its z = 0 face only; size > 0 bounds it.
    t = -o[..., 2] / jnp.where(jnp.abs(d[..., 2]) < EPS, EPS, d[..., 2])
    p = o + t[..., None] * d
    inside = ((size[..., 0] <= 0) | (jnp.abs(p[..., 0]) <= size[..., 0])) & \
             ((size[..., 1] <= 0) | (jnp.abs(p[..., 1]) <= size[..., 1]))
    t = _valid(t, (o[..., 2] > 0) & (d[..., 2] < 0) & inside)
    n = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0], o.dtype), p.shape)
    return t, n


def sphere(o, d, size):
    t = _sphere_t(o, d, size[..., 0])
    p = o + jnp.where(jnp.isfinite(t), t, 0.0)[..., None] * d
    return t, _unit(p)


def ellipsoid(o, d, size):
    s = jnp.maximum(size, EPS)
    t = _sphere_t(o / s, d / s, 1.0)  # the same t in the unit-sphere space
    p = o + jnp.where(jnp.isfinite(t), t, 0.0)[..., None] * d
    return t, _unit(p / (s * s))


def _side(o, d, r, h):
    """The curved side of a z-aligned cylinder of radius r between z = -h and h."""
    a = d[..., 0] ** 2 + d[..., 1] ** 2
    b = o[..., 0] * d[..., 0] + o[..., 1] * d[..., 1]
    c = o[..., 0] ** 2 + o[..., 1] ** 2 - r * r
    disc = b * b - a * c
    t = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / jnp.maximum(a, EPS)
    z = o[..., 2] + t * d[..., 2]
    t = _valid(t, (disc >= 0) & (c > 0) & (a > EPS) & (jnp.abs(z) <= h))
    p = o + jnp.where(jnp.isfinite(t), t, 0.0)[..., None] * d
    n = jnp.stack([p[..., 0], p[..., 1], jnp.zeros_like(t)], -1)
    return t, _unit(n)


def capsule(o, d, size):
    r, h = size[..., 0], size[..., 1]
    ts, ns = _side(o, d, r, h)
    best_t, best_n = ts, ns
    for sign in (1.0, -1.0):
        c = jnp.stack([jnp.zeros_like(h), jnp.zeros_like(h), sign * h], -1)
        t = _sphere_t(o - c, d, r)
        p = o - c + jnp.where(jnp.isfinite(t), t, 0.0)[..., None] * d
        closer = t < best_t
        best_t = jnp.where(closer, t, best_t)
        best_n = jnp.where(closer[..., None], _unit(p), best_n)
    return best_t, best_n


def cylinder(o, d, size):
    r, h = size[..., 0], size[..., 1]
    best_t, best_n = _side(o, d, r, h)
    for sign in (1.0, -1.0):
        dz = jnp.where(jnp.abs(d[..., 2]) < EPS, EPS, d[..., 2])
        t = (sign * h - o[..., 2]) / dz
        p = o + t[..., None] * d
        t = _valid(t, (sign * o[..., 2] > h) & (p[..., 0] ** 2 + p[..., 1] ** 2 <= r * r))
        closer = t < best_t
        n = jnp.broadcast_to(jnp.array([0.0, 0.0, sign], o.dtype), p.shape)
        best_t = jnp.where(closer, t, best_t)
        best_n = jnp.where(closer[..., None], n, best_n)
    return best_t, best_n


def box(o, d, size):
    inv = 1.0 / jnp.where(jnp.abs(d) < EPS, jnp.where(d < 0, -EPS, EPS), d)
    t0, t1 = (-size - o) * inv, (size - o) * inv
    near, far = jnp.minimum(t0, t1), jnp.maximum(t0, t1)
    t_in, t_out = jnp.max(near, -1), jnp.min(far, -1)
    axis = jnp.argmax(near, -1)
    t = _valid(t_in, t_in <= t_out)
    sign = -jnp.sign(jnp.take_along_axis(d, axis[..., None], -1))[..., 0]
    n = (jnp.arange(3) == axis[..., None]) * sign[..., None]
    return t, n.astype(o.dtype)


INTERSECT = {PLANE: plane, SPHERE: sphere, CAPSULE: capsule, ELLIPSOID: ellipsoid, CYLINDER: cylinder, BOX: box}


def rbound(gtype: int, size):
    """Bounding-sphere radius about the geom's centre ([...] from size [..., 3]); inf for a plane."""
    if gtype == PLANE:
        return jnp.full(size.shape[:-1], INF, size.dtype)
    if gtype == SPHERE:
        return size[..., 0]
    if gtype == CAPSULE:
        return size[..., 0] + size[..., 1]
    if gtype == CYLINDER:
        return jnp.sqrt(size[..., 0] ** 2 + size[..., 1] ** 2)
    if gtype == ELLIPSOID:
        return jnp.max(size, -1)
    return jnp.linalg.norm(size, axis=-1)


def _unit(v):
    return v / jnp.maximum(jnp.linalg.norm(v, axis=-1, keepdims=True), EPS)
