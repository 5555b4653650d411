import numpy as np
import pytest

from envs.demos import load_demos, save_demos


def test_roundtrip(tmp_path, peg_env, peg_demos):
    assert peg_demos.pixels.shape == (3, 21, 84, 84, 3) and peg_demos.pixels.dtype == np.uint8
    assert peg_demos.actions.shape == (3, 20, 3)
    path = str(tmp_path / "d.npz")
    save_demos(path, peg_demos)
    back = load_demos(path, peg_env)
    np.testing.assert_array_equal(back.pixels, peg_demos.pixels)
    np.testing.assert_array_equal(back.actions, peg_demos.actions)


@pytest.mark.parametrize("breakage,match", [
    (lambda d: d._replace(task="other"), "for task"),
    (lambda d: d._replace(pixels=d.pixels[:, :-1]), "pixels has shape"),
    (lambda d: d._replace(pixels=d.pixels.astype(np.float32)), "dtype"),
    (lambda d: d._replace(actions=d.actions[..., :2]), "actions are 2 wide, task 'peg_in_cup' has 3"),
    (lambda d: d._replace(actions=d.actions[:, :15], pixels=d.pixels[:, :16]), "episodes of 15 steps, task 'peg_in_cup' has 20"),
    (lambda d: d._replace(actions=d.actions * 5), "bounds"),
    (lambda d: d._replace(placements=d.placements + 1.0), "outside"),
])
def test_malformed(tmp_path, peg_env, peg_demos, breakage, match):
    path = str(tmp_path / "bad.npz")
    save_demos(path, breakage(peg_demos))
    with pytest.raises(ValueError, match=match):
        load_demos(path, peg_env)


def test_not_an_npz(tmp_path, peg_env):
    p = tmp_path / "junk.npz"
    p.write_text("hello")
    with pytest.raises(ValueError, match="not a readable"):
        load_demos(str(p), peg_env)
    with pytest.raises(ValueError, match="does not exist"):
        load_demos(str(tmp_path / "missing.npz"), peg_env)
