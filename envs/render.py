"""Pure-JAX ray-cast camera renderer for MJX scenes.

One primary ray per pixel through the pixel centre, analytic intersection with every
visible geom (plane, box, sphere, capsule, ellipsoid, cylinder), nearest hit wins.
Shading is Lambertian: MuJoCo's default headlight (ambient 0.1, diffuse 0.4, along the
view direction) plus the model's lights (directional, or spot/point treated as a point
source at `light_pos`), no shadows or textures.

Geom types and groups are read from the model as static NumPy arrays, so the per-type
intersection code is chosen at trace time; everything else is traced, which makes
`render` and `segmentation` jit- and vmap-safe over `mjx.Data` (and over the model's
array fields).  Lights are taken to be fixed in the world (`light_pos`, `light_dir`).
"""
from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX = (
    int(mujoco.mjtGeom.mjGEOM_PLANE),
    int(mujoco.mjtGeom.mjGEOM_SPHERE),
    int(mujoco.mjtGeom.mjGEOM_CAPSULE),
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID),
    int(mujoco.mjtGeom.mjGEOM_CYLINDER),
    int(mujoco.mjtGeom.mjGEOM_BOX),
)
SUPPORTED_TYPES = (PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX)
DEFAULT_GROUPS = (0, 1, 2)  # MuJoCo's renderer shows groups 0-2 by default
_INF = 1e10
_EPS = 1e-6
HEADLIGHT_AMBIENT = 0.1
HEADLIGHT_DIFFUSE = 0.4
LIGHT_DIRECTIONAL = int(mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)


def camera_id(model, camera) -> int:
    """Resolve a camera given by name or id (static)."""
    if isinstance(camera, str):
        from mujoco import mjx

        cid = mjx.name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cid < 0:
            raise ValueError(f"camera {camera!r} not found in the model")
        return int(cid)
    cid = int(camera)
    if not 0 <= cid < model.ncam:
        raise ValueError(f"camera id {cid} out of range (model has {model.ncam})")
    return cid


def camera_rays(model, data, camera, height: int, width: int):
    """World-space ray origin [3] and unit directions [H*W, 3], row 0 at the top."""
    cid = camera_id(model, camera)
    pos, mat = data.cam_xpos[cid], data.cam_xmat[cid].reshape(3, 3)
    tan_half = jnp.tan(jnp.deg2rad(model.cam_fovy[cid]) / 2)
    ys = (1.0 - 2.0 * (np.arange(height) + 0.5) / height) * tan_half
    xs = (2.0 * (np.arange(width) + 0.5) / width - 1.0) * tan_half * (width / height)
    gx, gy = jnp.meshgrid(xs, ys)  # [H, W] each, row 0 = top
    local = jnp.stack([gx, gy, -jnp.ones_like(gx)], -1).reshape(-1, 3)
    dirs = local @ mat.T
    return pos, dirs / jnp.linalg.norm(dirs, axis=-1, keepdims=True)


def _visible_geoms(model, groups: Sequence[int]) -> np.ndarray:
    gtype, ggroup = np.asarray(model.geom_type), np.asarray(model.geom_group)
    unsupported = set(np.unique(gtype[np.isin(ggroup, groups)]).tolist()) - set(SUPPORTED_TYPES)
    if unsupported:
        raise NotImplementedError(f"renderer has no intersection for geom types {sorted(unsupported)}")
    return np.flatnonzero(np.isin(ggroup, groups))


def _quad_roots(a, b, c):
    """Both roots of a t^2 + b t + c = 0 (inf where none)."""
    disc = b * b - 4 * a * c
    ok = disc >= 0
    sq = jnp.sqrt(jnp.where(ok, disc, 0.0))
    a2 = jnp.where(jnp.abs(a) < _EPS, _EPS, 2 * a)
    t0, t1 = (-b - sq) / a2, (-b + sq) / a2
    return jnp.where(ok, t0, _INF), jnp.where(ok, t1, _INF)


def _first_positive(*cands):
    """Smallest positive candidate per element, with the index of its candidate."""
    t = jnp.stack([jnp.where(c > _EPS, c, _INF) for c in cands], -1)
    return jnp.min(t, -1), jnp.argmin(t, -1)


def _hit_plane(o, d, size):
    t = -o[..., 2] / jnp.where(jnp.abs(d[..., 2]) < _EPS, _EPS, d[..., 2])
    p = o + t[..., None] * d
    inside = ((size[..., 0] <= 0) | (jnp.abs(p[..., 0]) <= size[..., 0])) & (
        (size[..., 1] <= 0) | (jnp.abs(p[..., 1]) <= size[..., 1]))
    t = jnp.where(inside & (t > _EPS), t, _INF)
    return t, jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), p.shape)


def _hit_ellipsoid(o, d, radii):
    os_, ds = o / radii, d / radii
    t0, t1 = _quad_roots(jnp.sum(ds * ds, -1), 2 * jnp.sum(os_ * ds, -1), jnp.sum(os_ * os_, -1) - 1)
    t, _ = _first_positive(t0, t1)
    p = o + t[..., None] * d
    return t, p / (radii * radii)


def _hit_sphere(o, d, size):
    return _hit_ellipsoid(o, d, jnp.repeat(size[..., :1], 3, -1))


def _cylinder_side(o, d, r, h):
    t0, t1 = _quad_roots(d[..., 0] ** 2 + d[..., 1] ** 2,
                         2 * (o[..., 0] * d[..., 0] + o[..., 1] * d[..., 1]),
                         o[..., 0] ** 2 + o[..., 1] ** 2 - r * r)
    z0, z1 = o[..., 2] + t0 * d[..., 2], o[..., 2] + t1 * d[..., 2]
    return jnp.where(jnp.abs(z0) <= h, t0, _INF), jnp.where(jnp.abs(z1) <= h, t1, _INF)


def _hit_capsule(o, d, size):
    r, h = size[..., 0], size[..., 1]
    s0, s1 = _cylinder_side(o, d, r, h)
    caps = []
    for sign in (1.0, -1.0):
        oc = o - jnp.stack([jnp.zeros_like(h), jnp.zeros_like(h), sign * h], -1)
        c0, c1 = _quad_roots(jnp.sum(d * d, -1), 2 * jnp.sum(oc * d, -1), jnp.sum(oc * oc, -1) - r * r)
        caps += [c0, c1]
    t, _ = _first_positive(s0, s1, *caps)
    p = o + t[..., None] * d
    axis_z = jnp.clip(p[..., 2], -h, h)
    n = p - jnp.stack([jnp.zeros_like(axis_z), jnp.zeros_like(axis_z), axis_z], -1)
    return t, n


def _hit_cylinder(o, d, size):
    r, h = size[..., 0], size[..., 1]
    s0, s1 = _cylinder_side(o, d, r, h)
    dz = jnp.where(jnp.abs(d[..., 2]) < _EPS, _EPS, d[..., 2])
    disks = []
    for sign in (1.0, -1.0):
        tc = (sign * h - o[..., 2]) / dz
        pc = o + tc[..., None] * d
        disks.append(jnp.where(pc[..., 0] ** 2 + pc[..., 1] ** 2 <= r * r, tc, _INF))
    t, which = _first_positive(s0, s1, *disks)
    p = o + t[..., None] * d
    side = jnp.stack([p[..., 0], p[..., 1], jnp.zeros_like(t)], -1)
    cap = jnp.stack([jnp.zeros_like(t), jnp.zeros_like(t), jnp.where(which == 2, 1.0, -1.0)], -1)
    return t, jnp.where((which < 2)[..., None], side, cap)


def _hit_box(o, d, size):
    dd = jnp.where(jnp.abs(d) < _EPS, _EPS, d)
    ta, tb = (-size - o) / dd, (size - o) / dd
    tmin, tmax = jnp.minimum(ta, tb), jnp.maximum(ta, tb)
    t_near, t_far = jnp.max(tmin, -1), jnp.min(tmax, -1)
    hit = (t_far >= t_near) & (t_far > _EPS)
    t = jnp.where(hit, jnp.where(t_near > _EPS, t_near, t_far), _INF)
    face = jnp.argmax(tmin, -1)
    n = jax.nn.one_hot(face, 3) * -jnp.sign(dd)
    return t, n


_HIT = {PLANE: _hit_plane, SPHERE: _hit_sphere, CAPSULE: _hit_capsule,
        ELLIPSOID: _hit_ellipsoid, CYLINDER: _hit_cylinder, BOX: _hit_box}


def cast(model, data, camera, height: int, width: int, groups: Sequence[int] = DEFAULT_GROUPS):
    """Cast the camera's rays: (depth [P], geom id [P] or -1, world normal [P, 3], ray dirs)."""
    origin, dirs = camera_rays(model, data, camera, height, width)
    visible = _visible_geoms(model, groups)
    gtype = np.asarray(model.geom_type)
    ts, ns, ids = [], [], []
    for typ in SUPPORTED_TYPES:
        idx = visible[gtype[visible] == typ]
        if idx.size == 0:
            continue
        pos, mat = data.geom_xpos[idx], data.geom_xmat[idx].reshape(-1, 3, 3)
        size = model.geom_size[idx]
        # Ray into each geom's local frame: [P, G, 3].
        o_l = jnp.einsum("gji,gj->gi", mat, origin[None] - pos)[None]
        d_l = jnp.einsum("gji,pj->pgi", mat, dirs)
        t, n_l = _HIT[typ](jnp.broadcast_to(o_l, d_l.shape), d_l, size[None])
        ts.append(t)
        ns.append(jnp.einsum("gij,pgj->pgi", mat, n_l))
        ids.append(idx)
    n_pix = dirs.shape[0]
    if not ts:
        return jnp.full(n_pix, _INF), jnp.full(n_pix, -1, jnp.int32), jnp.zeros((n_pix, 3)), dirs
    t_all, n_all = jnp.concatenate(ts, 1), jnp.concatenate(ns, 1)
    ids_all = np.concatenate(ids).astype(np.int32)
    best = jnp.argmin(t_all, 1)
    depth = jnp.take_along_axis(t_all, best[:, None], 1)[:, 0]
    normal = jnp.take_along_axis(n_all, best[:, None, None], 1)[:, 0]
    normal = normal / (jnp.linalg.norm(normal, axis=-1, keepdims=True) + 1e-12)
    geom = jnp.where(depth < _INF / 2, jnp.asarray(ids_all)[best], -1)
    return depth, geom, normal, dirs


def segmentation(model, data, camera, height: int, width: int,
                 groups: Sequence[int] = DEFAULT_GROUPS) -> jax.Array:
    """Geom id per pixel (int32[H, W]); -1 where the ray hits nothing."""
    _, geom, _, _ = cast(model, data, camera, height, width, groups)
    return geom.reshape(height, width)


def render(model, data, camera, height: int, width: int,
           groups: Sequence[int] = DEFAULT_GROUPS, background=(0.0, 0.0, 0.0)) -> jax.Array:
    """Shaded RGB image (uint8[H, W, 3]) from the named or numbered camera."""
    depth, geom, normal, dirs = cast(model, data, camera, height, width, groups)
    cid = camera_id(model, camera)
    hit = geom >= 0
    # Shade the side facing the camera (planes and caps are two-sided here).
    normal = jnp.where((jnp.sum(normal * dirs, -1) > 0)[:, None], -normal, normal)
    point = data.cam_xpos[cid] + depth[:, None] * dirs
    light = HEADLIGHT_AMBIENT + HEADLIGHT_DIFFUSE * jnp.clip(-jnp.sum(normal * dirs, -1), 0, 1)
    light = jnp.repeat(light[:, None], 3, 1)
    if model.nlight:
        directional = jnp.asarray(model.light_type) == LIGHT_DIRECTIONAL  # [L]
        to_light = jnp.where(directional[None, :, None], -model.light_dir[None],
                             model.light_pos[None] - point[:, None])  # [P, L, 3]
        to_light = to_light / (jnp.linalg.norm(to_light, axis=-1, keepdims=True) + 1e-12)
        lam = jnp.clip(jnp.einsum("pi,pli->pl", normal, to_light), 0, 1)
        active = jnp.asarray(model.light_active, jnp.float32)[None, :, None]
        light = light + jnp.sum(active * (model.light_ambient[None] + lam[..., None] * model.light_diffuse[None]), 1)
    rgb = model.geom_rgba[jnp.maximum(geom, 0), :3] * jnp.clip(light, 0, 1)
    rgb = jnp.where(hit[:, None], rgb, jnp.asarray(background, jnp.float32))
    return (jnp.clip(rgb, 0, 1) * 255 + 0.5).astype(jnp.uint8).reshape(height, width, 3)
