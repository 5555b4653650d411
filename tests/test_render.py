"""Renderer geometry against MuJoCo's own OpenGL renderer (segmentation), and purity."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs import render as R
from experiments.benchmarks.bench import random_peg_datas
from tests.calibration import renderer_agreement
from tests.scenes import ALL_GEOMS_XML


def test_all_geom_types_body_camera():
    m = mujoco.MjModel.from_xml_string(ALL_GEOMS_XML)
    assert set(np.unique(m.geom_type)) >= set(R.SUPPORTED_TYPES)
    rng = np.random.default_rng(0)
    qs = [np.array([rng.uniform(-0.25, 0.25), rng.uniform(-0.5, 0.5)]) for _ in range(10)]
    scores = renderer_agreement(m, qs, "eye")
    assert scores.min() >= 0.97, scores


def test_peg_in_cup_camera(peg_env):
    rng = np.random.default_rng(1)
    lo, hi = peg_env.mj_model.jnt_range[:, 0], peg_env.mj_model.jnt_range[:, 1]
    qs = [rng.uniform(lo, hi) for _ in range(10)]
    cups = [np.array([[*rng.uniform(-0.08, 0.08, 2), 0.0]]) for _ in range(10)]
    scores = renderer_agreement(peg_env.mj_model, qs, peg_env.camera, cups)
    assert scores.min() >= 0.97, scores


def _c_forward(m, qpos):
    """mjx.Data after MuJoCo C's forward pass (eager mjx.forward is far slower)."""
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    return mjx.put_data(m, d)


def test_hidden_group_and_background():
    m = mujoco.MjModel.from_xml_string(ALL_GEOMS_XML)
    mm = mjx.put_model(m)
    d = _c_forward(m, np.zeros(m.nq))
    seg = np.asarray(R.segmentation(mm, d, "eye", 32, 32))
    hidden = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "hidden")
    assert hidden not in seg
    assert (seg == -1).any() and (seg >= 0).any()
    assert (np.asarray(R.segmentation(mm, d, "eye", 32, 32, groups=(0, 3))) == hidden).any()


def test_render_jit_vmap_and_rows():
    m = mujoco.MjModel.from_xml_string(ALL_GEOMS_XML)
    mm = mjx.put_model(m)
    qs = np.array([[0.0, 0.0], [0.1, 0.2], [-0.1, -0.3]])
    batch = jax.tree.map(lambda *x: jnp.stack(x), *[_c_forward(m, q) for q in qs])
    f = jax.jit(jax.vmap(lambda d: R.render(mm, d, "eye", 40, 48)))
    imgs = np.asarray(f(batch))
    assert imgs.shape == (3, 40, 48, 3) and imgs.dtype == np.uint8
    single = np.asarray(R.render(mm, _c_forward(m, qs[1]), "eye", 40, 48))
    assert np.abs(imgs[1].astype(int) - single.astype(int)).max() <= 1
    # The floor is below the horizon: the bottom row is floor-coloured, the top row background.
    assert imgs[0, -1].mean() > 50 and imgs[0, 0].max() == 0
    # Shading: the lit floor is not one flat colour once the sphere's shading is seen.
    assert len(np.unique(imgs[0].reshape(-1, 3), axis=0)) > 20


def test_bad_camera():
    m = mujoco.MjModel.from_xml_string(ALL_GEOMS_XML)
    mm = mjx.put_model(m)
    with pytest.raises(ValueError, match="not found"):
        R.camera_id(mm, "nope")


def _shadowrenderer_agreement(mj_model, data, camera, size=64):
    """Pixels the shadows darken (render with against without) vs MuJoCo's own ray
    caster (`mj_ray`) from each visible surface point towards each light."""
    mm, dx = mjx.put_model(mj_model), mjx.put_data(mj_model, data)
    shaded = np.asarray(R.render(mm, dx, camera, size, size, shadows=True)).astype(int)
    lit = np.asarray(R.render(mm, dx, camera, size, size)).astype(int)
    darker = (np.abs(lit - shaded).max(-1) > 0).reshape(-1)
    depth, geom, normal, dirs = (np.asarray(x, np.float64) for x in R.cast(mm, dx, camera, size, size))
    normal = np.where((normal * dirs).sum(-1, keepdims=True) > 0, -normal, normal)
    point = data.cam_xpos[R.camera_id(mm, camera)] + depth[:, None] * dirs
    groups, gid = np.array([1, 1, 1, 0, 0, 0], np.uint8), np.zeros(1, np.int32)
    expected, judged = np.zeros(len(depth), bool), geom >= 0
    for p in np.flatnonzero(geom >= 0):
        for light in range(mj_model.nlight):
            if mj_model.light_type[light] == R.LIGHT_DIRECTIONAL:
                vec, dist = -mj_model.light_dir[light], np.inf
            else:
                vec = mj_model.light_pos[light] - point[p]
                dist = np.linalg.norm(vec)
            vec = vec / np.linalg.norm(vec)
            hit = mujoco.mj_ray(mj_model, data, point[p] + 1e-4 * normal[p], vec, groups, 1, -1, gid)
            if 0 <= hit < dist:
                lam = normal[p] @ vec
                expected[p] |= lam > 0.1
                judged[p] &= not 0 < lam <= 0.1  # too faint to darken a uint8 pixel reliably
    return (darker == expected)[judged].mean(), int(expected.sum())


def test_shadows_match_mujoco_ray_casts(peg_env):
    for d in random_peg_datas(peg_env, 3, seed=3):
        agree, n_shadowed = _shadowrenderer_agreement(peg_env.mj_model, d, peg_env.camera)
        assert agree >= 0.99 and n_shadowed > 100, (agree, n_shadowed)


def test_point_light_shadows_match_mujoco_ray_casts():
    xml = ALL_GEOMS_XML.replace("<worldbody>", '<worldbody><light pos="0.3 0.2 1.0" dir="0 0 -1"/>', 1)
    m = mujoco.MjModel.from_xml_string(xml)
    assert m.nlight == 2 and R.LIGHT_DIRECTIONAL in m.light_type and not m.light_type.all()
    m.light_diffuse[:] = 0.25  # keep the lit sum below 1 so no light's loss is clipped away
    d = mujoco.MjData(m)
    d.qpos[:] = [0.1, 0.2]
    mujoco.mj_forward(m, d)
    agree, n_shadowed = _shadowrenderer_agreement(m, d, "eye")
    assert agree >= 0.99 and n_shadowed > 50, (agree, n_shadowed)


def test_static_geoms_out_of_view_are_skipped_and_the_image_is_unchanged(peg_env, monkeypatch):
    m, mm = peg_env.mj_model, peg_env.mjx_model
    visible = R._visible_geoms(mm, R.DEFAULT_GROUPS)
    skipped = R._unseen_static_geoms(mm, peg_env.camera_id, 84, 84, visible)
    names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g)) for g in skipped}
    assert names == {"rail_left", "rail_right"}  # high above the table, outside the front view
    states = [mjx.put_data(m, d) for d in random_peg_datas(peg_env, 4, seed=4)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *states)
    draw = lambda: np.asarray(jax.jit(jax.vmap(lambda x: R.render(mm, x, peg_env.camera_id, 84, 84)))(batch))
    culled = draw()
    monkeypatch.setattr(R, "_unseen_static_geoms", lambda model, cam, h, w, geoms: geoms[:0])
    np.testing.assert_array_equal(culled, draw())
    # A camera that moves (the all-geom scene's body camera) skips nothing.
    scene = mjx.put_model(mujoco.MjModel.from_xml_string(ALL_GEOMS_XML))
    monkeypatch.undo()
    assert R._unseen_static_geoms(scene, "eye", 32, 32, R._visible_geoms(scene, R.DEFAULT_GROUPS)).size == 0


def test_world_aligned_geoms_skip_the_rotation_and_the_image_is_unchanged(peg_env, monkeypatch):
    m, mm = peg_env.mj_model, peg_env.mjx_model
    visible = R._visible_geoms(mm, R.DEFAULT_GROUPS)
    name = lambda g: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g))
    rotated = {name(g) for g in visible[~R._world_aligned(mm, visible)]}
    assert rotated == {"cup_body", "cup_rim", "cup_opening"}  # the mocap cup could turn; the gantry cannot
    states = [mjx.put_data(m, d) for d in random_peg_datas(peg_env, 4, seed=5)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *states)
    draw = lambda: np.asarray(jax.jit(jax.vmap(lambda x: R.render(mm, x, peg_env.camera_id, 84, 84)))(batch))
    fast = draw()
    monkeypatch.setattr(R, "_world_aligned", lambda model, geoms: np.zeros(geoms.shape, bool))
    np.testing.assert_array_equal(fast, draw())
    monkeypatch.undo()
    # Turned geoms and anything below a hinge are rotated (the all-geom scene).
    scene = mujoco.MjModel.from_xml_string(ALL_GEOMS_XML)
    geoms = np.arange(scene.ngeom)
    aligned = {mujoco.mj_id2name(scene, mujoco.mjtObj.mjOBJ_GEOM, int(g)) for g in geoms[R._world_aligned(scene, geoms)]}
    assert aligned == {"floor", "sphere", "hidden"}
