"""Pure-JAX ray-cast camera renderer for MJX scenes.

One primary ray per pixel through the pixel centre, analytic intersection with every
visible geom (plane, box, sphere, capsule, ellipsoid, cylinder), nearest hit wins.
Shading is Lambertian: MuJoCo's default headlight (ambient 0.1, diffuse 0.4, along the
view direction) plus the model's lights (directional, or spot/point treated as a point
source at `light_pos`), no textures; on request (`shadows=True`) hard shadows from every
visible geom for the lights that cast them.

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
    dirs = _local_dirs(tan_half, height, width, jnp) @ mat.T
    return pos, dirs / jnp.linalg.norm(dirs, axis=-1, keepdims=True)


def _local_dirs(tan_half, height: int, width: int, xp):
    """Pixel-centre ray directions in the camera frame [H*W, 3] (unnormalised), row 0 at the top."""
    ys = (1.0 - 2.0 * (np.arange(height) + 0.5) / height) * tan_half
    xs = (2.0 * (np.arange(width) + 0.5) / width - 1.0) * tan_half * (width / height)
    gx, gy = xp.meshgrid(xs, ys)  # [H, W] each, row 0 = top
    return xp.stack([gx, gy, -xp.ones_like(gx)], -1).reshape(-1, 3)


def _unseen_static_geoms(model, camera, height: int, width: int, geoms: np.ndarray) -> np.ndarray:
    """The world body's non-plane geoms that no pixel ray of a world-fixed camera meets
    (ray against the geom's bounding box, float64, inflated by 1 mm), decided at trace
    time: they can never be hit, so the primary cast skips them (the same image for less
    work).  Empty when the camera moves or the model's arrays are traced."""
    cid = camera_id(model, camera)
    if int(np.asarray(model.cam_bodyid)[cid]) != 0 or int(np.asarray(model.cam_mode)[cid]) != 0:
        return geoms[:0]
    try:
        pos, quat = np.asarray(model.cam_pos[cid], np.float64), np.asarray(model.cam_quat[cid], np.float64)
        fovy = float(np.asarray(model.cam_fovy)[cid])
        gpos, gquat = np.asarray(model.geom_pos, np.float64), np.asarray(model.geom_quat, np.float64)
        aabb = np.asarray(model.geom_aabb, np.float64)
    except jax.errors.TracerArrayConversionError:
        return geoms[:0]
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat)
    tan_half = np.tan(np.deg2rad(fovy) / 2)
    dirs = _local_dirs(tan_half, height, width, np) @ mat.reshape(3, 3).T
    static = geoms[(np.asarray(model.geom_bodyid)[geoms] == 0) & (np.asarray(model.geom_type)[geoms] != PLANE)]
    unseen = []
    for g in static:
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, gquat[g])
        rot = rot.reshape(3, 3)
        o = rot.T @ (pos - gpos[g]) - aabb[g, :3]
        d = dirs @ rot  # rows: R^T dir
        half = aabb[g, 3:] + 1e-3
        with np.errstate(divide="ignore", invalid="ignore"):
            ta, tb = (-half - o) / d, (half - o) / d
        t_near = np.nanmax(np.minimum(ta, tb), -1)
        t_far = np.nanmin(np.maximum(ta, tb), -1)
        if not np.any((t_far >= t_near) & (t_far > 0)):
            unseen.append(g)
    return np.asarray(unseen, geoms.dtype)


def _visible_geoms(model, groups: Sequence[int]) -> np.ndarray:
    gtype, ggroup = np.asarray(model.geom_type), np.asarray(model.geom_group)
    unsupported = set(np.unique(gtype[np.isin(ggroup, groups)]).tolist()) - set(SUPPORTED_TYPES)
    if unsupported:
        raise NotImplementedError(f"renderer has no intersection for geom types {sorted(unsupported)}")
    return np.flatnonzero(np.isin(ggroup, groups))


def _quad_roots(a, b, c):
    """Both roots of a t^2 + b t + c = 0 (inf where none); a = None means a = 1."""
    disc = b * b - 4 * c if a is None else b * b - 4 * a * c
    ok = disc >= 0
    sq = jnp.sqrt(jnp.where(ok, disc, 0.0))
    # One reciprocal for both roots: divisions are the slow part of the depth pass.
    inv = 0.5 if a is None else 1.0 / jnp.where(jnp.abs(a) < _EPS, _EPS, 2 * a)
    t0, t1 = (-b - sq) * inv, (-b + sq) * inv
    return jnp.where(ok, t0, _INF), jnp.where(ok, t1, _INF)


def _first_positive(*cands):
    """Smallest positive candidate per element (inf where none)."""
    t = _INF
    for c in cands:
        t = jnp.minimum(t, jnp.where(c > _EPS, c, _INF))
    return t


# Depth pass: ray parameter of the first hit with each geom, in the geom's local frame.
# Components are separate [pixels, geoms] arrays (o: [1, G] each, d: [P, G] each, size:
# [1, G] each), which vectorises far better on a CPU than [P, G, 3].  Normals are
# computed afterwards for the winning geom only (`_local_normal`).

def _t_plane(o, d, size):
    t = -o[2] / jnp.where(jnp.abs(d[2]) < _EPS, _EPS, d[2])
    px, py = o[0] + t * d[0], o[1] + t * d[1]
    inside = ((size[0] <= 0) | (jnp.abs(px) <= size[0])) & ((size[1] <= 0) | (jnp.abs(py) <= size[1]))
    return jnp.where(inside & (t > _EPS), t, _INF)


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _t_ellipsoid(o, d, size):
    os_ = [o[i] / size[i] for i in range(3)]
    ds = [d[i] / size[i] for i in range(3)]
    return _first_positive(*_quad_roots(_dot(ds, ds), 2 * _dot(os_, ds), _dot(os_, os_) - 1))


def _t_sphere(o, d, size):
    b = _dot(o, d)  # d is unit length
    return _first_positive(*_quad_roots(None, 2 * b, _dot(o, o) - size[0] * size[0]))


def _cylinder_side(o, d, r, h):
    t0, t1 = _quad_roots(d[0] * d[0] + d[1] * d[1], 2 * (o[0] * d[0] + o[1] * d[1]),
                         o[0] * o[0] + o[1] * o[1] - r * r)
    z0, z1 = o[2] + t0 * d[2], o[2] + t1 * d[2]
    return jnp.where(jnp.abs(z0) <= h, t0, _INF), jnp.where(jnp.abs(z1) <= h, t1, _INF)


def _t_capsule(o, d, size):
    r, h = size[0], size[1]
    cands = list(_cylinder_side(o, d, r, h))
    b_shared, cc = _dot(o, d), _dot(o, o) - r * r
    for sign in (1.0, -1.0):  # end spheres at z = +-h: |o - s h e_z|^2 expanded
        b = b_shared - sign * h * d[2]
        c = cc - 2 * sign * h * o[2] + h * h
        cands += list(_quad_roots(None, 2 * b, c))
    return _first_positive(*cands)


def _t_cylinder(o, d, size):
    r, h = size[0], size[1]
    cands = list(_cylinder_side(o, d, r, h))
    inv_dz = 1.0 / jnp.where(jnp.abs(d[2]) < _EPS, _EPS, d[2])
    for sign in (1.0, -1.0):
        tc = (sign * h - o[2]) * inv_dz
        px, py = o[0] + tc * d[0], o[1] + tc * d[1]
        cands.append(jnp.where(px * px + py * py <= r * r, tc, _INF))
    return _first_positive(*cands)


def _t_box(o, d, size):
    t_near, t_far = -_INF, _INF
    for i in range(3):
        inv = 1.0 / jnp.where(jnp.abs(d[i]) < _EPS, _EPS, d[i])
        ta, tb = (-size[i] - o[i]) * inv, (size[i] - o[i]) * inv
        t_near = jnp.maximum(t_near, jnp.minimum(ta, tb))
        t_far = jnp.minimum(t_far, jnp.maximum(ta, tb))
    hit = (t_far >= t_near) & (t_far > _EPS)
    return jnp.where(hit, jnp.where(t_near > _EPS, t_near, t_far), _INF)


_DEPTH = {PLANE: _t_plane, SPHERE: _t_sphere, CAPSULE: _t_capsule,
          ELLIPSOID: _t_ellipsoid, CYLINDER: _t_cylinder, BOX: _t_box}


def _local_normal(typ, p, size):
    """Outward normal (unnormalised) of a geom of type `typ` at local surface point p [..., 3]."""
    zero = jnp.zeros_like(p[..., 0])
    if typ == PLANE:
        return jnp.stack([zero, zero, jnp.ones_like(zero)], -1)
    if typ in (SPHERE, ELLIPSOID):
        radii = size[..., :1] if typ == SPHERE else size
        return p / (radii * radii)
    if typ == CAPSULE:
        h = size[..., 1]
        return p - jnp.stack([zero, zero, jnp.clip(p[..., 2], -h, h)], -1)
    if typ == CYLINDER:
        r, h = size[..., 0], size[..., 1]
        on_cap = (h - jnp.abs(p[..., 2])) * r < (r - jnp.hypot(p[..., 0], p[..., 1])) * h
        side = jnp.stack([p[..., 0], p[..., 1], zero], -1)
        cap = jnp.stack([zero, zero, jnp.sign(p[..., 2])], -1)
        return jnp.where(on_cap[..., None], cap, side)
    # box: the face whose slab the point is deepest along
    face = jnp.argmax(jnp.abs(p) / jnp.maximum(size, _EPS), -1)
    return jax.nn.one_hot(face, 3) * jnp.sign(p)


def _world_aligned(model, geoms: np.ndarray) -> np.ndarray:
    """Mask of `geoms` whose frame stays aligned with the world's axes in every state:
    identity geom and body orientations up the whole chain, slide joints only, no mocap
    body (decided at trace time; all False when the model's arrays are traced).  Their
    rays need no rotation into the geom's frame."""
    try:
        parent, mocap = np.asarray(model.body_parentid), np.asarray(model.body_mocapid)
        jnt_adr, jnt_num = np.asarray(model.body_jntadr), np.asarray(model.body_jntnum)
        jnt_type, body_quat = np.asarray(model.jnt_type), np.asarray(model.body_quat)
        geom_body, geom_quat = np.asarray(model.geom_bodyid), np.asarray(model.geom_quat)
    except jax.errors.TracerArrayConversionError:
        return np.zeros(geoms.shape, bool)
    identity = lambda q: bool(np.all(np.abs(np.abs(q) - (1.0, 0.0, 0.0, 0.0)) < 1e-12))

    def aligned_body(b):
        while b != 0:
            joints = jnt_type[jnt_adr[b]:jnt_adr[b] + jnt_num[b]]
            if mocap[b] >= 0 or not identity(body_quat[b]) or np.any(joints != mujoco.mjtJoint.mjJNT_SLIDE):
                return False
            b = parent[b]
        return True

    return np.array([identity(geom_quat[g]) and aligned_body(int(geom_body[g])) for g in geoms], bool)


def _ray_params(model, data, geoms: np.ndarray, origin, dirs):
    """Ray parameter of every ray's first hit with each of `geoms` ([R, G], inf for a
    miss) and the geom ids in column order.  origin: [3] (shared) or [R, 3]; dirs:
    unit [R, 3] or [3] (shared)."""
    gtype = np.asarray(model.geom_type)
    origin, dirs = jnp.atleast_2d(origin), jnp.atleast_2d(dirs)
    aligned = _world_aligned(model, geoms)
    ts, ids = [], []
    for typ in SUPPORTED_TYPES:
        for rotated in (False, True):
            idx = geoms[(gtype[geoms] == typ) & (aligned != rotated)]
            if idx.size == 0:
                continue
            pos = data.geom_xpos[idx]
            if not rotated:  # the world's axes: the rays as they are, shared by all these geoms
                o_l = tuple(origin[:, i:i + 1] - pos[None, :, i] for i in range(3))
                d_l = tuple(dirs[:, i:i + 1] for i in range(3))
            else:
                mat = data.geom_xmat[idx].reshape(-1, 3, 3)
                if origin.shape[0] == 1:
                    o_l = tuple(jnp.einsum("gji,gj->ig", mat, origin - pos)[:, None])  # [3, 1, G]
                else:
                    o_l = tuple(sum(mat[None, :, j, i] * (origin[:, j:j + 1] - pos[None, :, j])
                                    for j in range(3)) for i in range(3))
                # Elementwise, not an einsum: XLA then fuses the rotation into each type's
                # intersection loop instead of writing [3, P, G] to memory first.
                d_l = tuple(sum(mat[None, :, j, i] * dirs[:, j:j + 1] for j in range(3)) for i in range(3))
            size = model.geom_size[idx].T[:, None]  # [3, 1, G]
            ts.append(_DEPTH[typ](o_l, d_l, tuple(size)))
            ids.append(idx)
    return jnp.concatenate(ts, 1), np.concatenate(ids).astype(np.int32)


# The primary cast runs over the pixels in this many sequential chunks (`lax.map`), when
# they divide evenly.  Measured side by side (peg-in-cup, docs/renderer.md): 2 chunks cut the
# time per frame by 15-20% at batch 16 and by about a third at batch 256 against one
# pass; 3, 4, 6 or 12 chunks gained less.
PIXEL_CHUNKS = 2


def cast(model, data, camera, height: int, width: int, groups: Sequence[int] = DEFAULT_GROUPS):
    """Cast the camera's rays: (depth [P], geom id [P] or -1, world normal [P, 3], ray dirs)."""
    origin, dirs = camera_rays(model, data, camera, height, width)
    visible = _visible_geoms(model, groups)
    visible = np.setdiff1d(visible, _unseen_static_geoms(model, camera, height, width, visible))
    n_pix = dirs.shape[0]
    if visible.size == 0:
        return jnp.full(n_pix, _INF), jnp.full(n_pix, -1, jnp.int32), jnp.zeros((n_pix, 3)), dirs
    chunks = PIXEL_CHUNKS if n_pix % PIXEL_CHUNKS == 0 else 1
    depth, geom, normal = jax.lax.map(lambda d: _nearest_hits(model, data, visible, origin, d),
                                      dirs.reshape(chunks, -1, 3))
    return depth.reshape(-1), geom.reshape(-1), normal.reshape(-1, 3), dirs


def _nearest_hits(model, data, visible: np.ndarray, origin, dirs):
    """Depth [R], geom id [R] (-1 for a miss) and world normal [R, 3] of the nearest of
    `visible` along each ray from `origin` (unit dirs [R, 3])."""
    gtype = np.asarray(model.geom_type)
    t_all, ids_all = _ray_params(model, data, visible, origin, dirs)
    best = jnp.argmin(t_all, 1)
    depth = jnp.min(t_all, 1)
    hit = depth < _INF / 2
    g = jnp.asarray(ids_all)[best]
    geom = jnp.where(hit, g, -1)
    # Normals for the winning geom only: its local frame, per type present in the scene.
    pos, mat, size = data.geom_xpos[g], data.geom_xmat[g].reshape(-1, 3, 3), model.geom_size[g]
    point = origin + jnp.where(hit, depth, 0.0)[:, None] * dirs
    p_l = jnp.einsum("pji,pj->pi", mat, point - pos)
    types = sorted(set(gtype[ids_all].tolist()))
    n_l = _local_normal(types[0], p_l, size)
    for typ in types[1:]:
        n_l = jnp.where((jnp.asarray(gtype)[g] == typ)[:, None], _local_normal(typ, p_l, size), n_l)
    normal = jnp.einsum("pij,pj->pi", mat, n_l)
    normal = normal / (jnp.linalg.norm(normal, axis=-1, keepdims=True) + 1e-12)
    return depth, geom, normal


def segmentation(model, data, camera, height: int, width: int,
                 groups: Sequence[int] = DEFAULT_GROUPS) -> jax.Array:
    """Geom id per pixel (int32[H, W]); -1 where the ray hits nothing."""
    _, geom, _, _ = cast(model, data, camera, height, width, groups)
    return geom.reshape(height, width)


def _shadowed(model, data, groups, point, normal, to_light, dist) -> jax.Array:
    """1.0 where a visible geom lies between the surface point and a shadow-casting light
    ([P, L]), else 0.0.  The shadow ray starts just off the surface, on the lit side."""
    visible = _visible_geoms(model, groups)
    origin = point + 1e-4 * normal
    out = []
    for light in range(model.nlight):
        t, _ = _ray_params(model, data, visible, origin, to_light[:, light])
        out.append(jnp.min(t, 1) < dist[:, light])
    cast_shadow = jnp.asarray(model.light_castshadow, jnp.float32)
    return jnp.stack(out, 1).astype(jnp.float32) * cast_shadow[None]


def render(model, data, camera, height: int, width: int,
           groups: Sequence[int] = DEFAULT_GROUPS, background=(0.0, 0.0, 0.0),
           shadows: bool = False) -> jax.Array:
    """Shaded RGB image (uint8[H, W, 3]) from the named or numbered camera.  With
    `shadows`, the model's lights that cast shadows (MuJoCo's default) light only the
    surface points no visible geom hides from them, as MuJoCo's renderer does."""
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
        length = jnp.linalg.norm(to_light, axis=-1, keepdims=True)  # [P, L, 1]
        unit = to_light / (length + 1e-12)
        lam = jnp.clip(jnp.einsum("pi,pli->pl", normal, unit), 0, 1)
        if shadows:
            dist = jnp.where(directional[None], _INF / 2, length[..., 0])  # [P, L]
            lam = lam * (1.0 - _shadowed(model, data, groups, point, normal, unit, dist))
        active = jnp.asarray(model.light_active, jnp.float32)[None, :, None]
        light = light + jnp.sum(active * (model.light_ambient[None] + lam[..., None] * model.light_diffuse[None]), 1)
    rgb = model.geom_rgba[jnp.maximum(geom, 0), :3] * jnp.clip(light, 0, 1)
    rgb = jnp.where(hit[:, None], rgb, jnp.asarray(background, jnp.float32))
    return (jnp.clip(rgb, 0, 1) * 255 + 0.5).astype(jnp.uint8).reshape(height, width, 3)
