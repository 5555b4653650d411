"""The CLI end to end at a tiny size: outputs, determinism, resume, bad input."""
import json
import os

import numpy as np
import pytest

from experiments import common
from experiments.run import main
from tests.cli import TINY, fails, history


@pytest.fixture(scope="module")
def full_run(tmp_path_factory, cache):
    out = str(tmp_path_factory.mktemp("full") / "run")
    res = main(TINY + ["--out", out, "--cache-dir", cache])
    return out, res


def test_tiny_run_outputs(full_run):
    out, res = full_run
    for name in ("config.json", "metrics.json", "metrics.csv", "history.json", "history.csv",
                 "learning_curve.png", "reward_vs_success.png", "placements_metrics.png", "eval_rollouts_metrics.gif"):
        assert os.path.exists(os.path.join(out, name)), name
    for ck in ("phase1", "latest", "final"):
        assert os.path.isdir(os.path.join(out, "checkpoints", ck))
    assert len(res["success_per_seed"]) == 2 and 0 <= res["success_mean"] <= 1
    h = history(out)
    assert len(h) == 2 and h[-1]["frames"] == [80, 80]
    assert h[-1]["updates"][0] == 20  # one update per 2 frames after the 40 seed frames


def test_resume_equals_uninterrupted_and_is_deterministic(full_run, tmp_path, cache, monkeypatch):
    out_full, res_full = full_run
    out = str(tmp_path / "run")
    real_save = common.save_tree
    calls = {"n": 0}

    def interrupt_after_first_round(path, tree, meta=None):
        real_save(path, tree, meta)
        if path.endswith("latest"):
            calls["n"] += 1
            raise KeyboardInterrupt

    monkeypatch.setattr(common, "save_tree", interrupt_after_first_round)
    with pytest.raises(SystemExit) as e:
        main(TINY + ["--out", out, "--cache-dir", cache])
    assert e.value.code == 130 and calls["n"] == 1
    monkeypatch.setattr(common, "save_tree", real_save)
    assert len(history(out)) == 1
    res = main(TINY + ["--out", out, "--cache-dir", cache, "--resume"])
    assert history(out) == history(out_full)
    assert res["success_per_seed"] == res_full["success_per_seed"]


def test_eval_placements_file(full_run, tmp_path, cache):
    out, _ = full_run
    p = tmp_path / "fresh.npy"
    np.save(p, np.array([[0.01, 0.02], [-0.05, 0.06], [0.07, -0.07]], np.float32))
    res = main(TINY + ["--out", out, "--cache-dir", cache, "--resume", "--eval-placements", str(p)])
    assert res["n_placements"] == 3
    assert os.path.exists(os.path.join(out, "metrics_fresh.json"))


def test_bad_input(tmp_path, capsys, cache, full_run):
    out = str(tmp_path / "never")
    fails(["--task", "nope", "--out", out], capsys, "peg_in_cup")
    fails(["--method", "nope", "--out", out], capsys, "fish, openloop, vinn, bc")
    fails(["--base", "nope", "--out", out], capsys, "invalid choice")
    fails(["--bc-pad", "-1", "--out", out], capsys, "--bc-pad must be >= 0")
    fails(["--bc-aux", "-1", "--out", out], capsys, "--bc-aux must be >= 0")
    fails(["--encoder", "pooled", "--out", out], capsys, "invalid choice")
    fails(["--encoder-filters", "0", "--out", out], capsys, "--encoder-filters must be >= 1")
    fails(["--ot-dims", "2,x", "--out", out], capsys, "--ot-dims must be a comma list of integers")
    fails(["--ot-dims", "2,99", "--out", out], capsys, "ot_dims must be")
    fails(["--privileged", "agent,critic", "--out", out], capsys, "agent, base")
    fails(["--privileged", "agent", "--observation", "state", "--out", out], capsys, "privileged throughout")
    assert not os.path.exists(out)
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "x").write_text("keep")
    fails(TINY + ["--out", str(existing)], capsys, "--resume")
    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros((4, 3)))
    err = fails(TINY + ["--out", out, "--eval-placements", str(bad)], capsys, "shape")
    assert len(err.strip().splitlines()) == 1
    far = tmp_path / "far.npy"
    np.save(far, np.full((2, 2), 0.5))
    fails(TINY + ["--out", out, "--eval-placements", str(far)], capsys, "outside the region")
    junk = tmp_path / "junk.npz"
    junk.write_text("not a zip")
    err = fails(TINY + ["--out", out, "--demos", str(junk)], capsys, "not a readable")
    assert len(err.strip().splitlines()) == 1
    assert not os.path.exists(out)


def test_corrupt_checkpoint_on_resume(full_run, tmp_path, cache, capsys):
    import shutil
    out_full, _ = full_run
    out = str(tmp_path / "copy")
    shutil.copytree(out_full, out)
    state_dir = os.path.join(out, "checkpoints", "latest", "state")
    for root, _, files in os.walk(state_dir):
        for f in files:
            with open(os.path.join(root, f), "wb") as fh:
                fh.write(b"garbage")
    before = {os.path.join(r, f): open(os.path.join(r, f), "rb").read() for r, _, fs in os.walk(out) for f in fs}
    # Also a mismatched config: a different DDPG width cannot restore this checkpoint.
    fails(TINY + ["--out", out, "--cache-dir", cache, "--resume"], capsys, "checkpoint")
    after = {os.path.join(r, f): open(os.path.join(r, f), "rb").read() for r, _, fs in os.walk(out) for f in fs}
    assert before == after
    argv = [a if a != "32" else "48" for a in TINY]
    fails(argv + ["--out", out, "--cache-dir", cache, "--resume"], capsys, "different config")


def test_nan_is_reported_with_seed_and_round(tmp_path, cache, capsys, full_run):
    """NaN weights in seed 1's cached encoder (and so in its features, actions and rewards)
    stop the run with an error naming seed 1; same program as the tiny run, so no compile."""
    import glob
    import shutil
    poisoned = str(tmp_path / "cache")
    shutil.copytree(cache, poisoned)
    [path] = glob.glob(os.path.join(poisoned, "peg_in_cup", "bc_seed1_*"))
    raw = common._checkpointer().restore(os.path.join(path, "state"))
    with open(os.path.join(path, "meta.json")) as f:
        meta = json.load(f)
    common.save_tree(path, [np.full_like(raw[k], np.nan) for k in sorted(raw)], meta)
    err = fails(TINY + ["--out", str(tmp_path / "nan"), "--cache-dir", poisoned], capsys, "non-finite")
    assert "seed 1" in err and "round 0" in err


def test_resume_config_check_tolerates_fields_added_since_at_their_defaults():
    from experiments.pipeline import config_differences
    record = {"frames": 2000, "object_frame": "each", "ddpg": {"std": 0.3}, "seeds": [0, 1]}
    old = {k: v for k, v in record.items() if k != "object_frame"}  # saved before the field existed
    assert config_differences(old, record) == set()
    assert config_differences(old, {**record, "object_frame": "first"}) == {"object_frame"}
    assert config_differences({**old, "frames": 1000}, record) == {"frames"}
    assert config_differences({**record, "gone": 1}, record) == {"gone"}
    assert config_differences({k: v for k, v in record.items() if k != "seeds"}, record) == {"seeds"}
