"""The CLI's other modes at a tiny size: the reward check, the paper's interleaved schedule
and the privileged-state diagnostic (their own file, so that two test workers share the CLI's runs)."""
import json
import os

import numpy as np

from experiments.run import main
from tests.cli import TINY, fails, history


def test_reward_check_method_writes_its_outputs(tmp_path, cache, monkeypatch):
    """The reward check end to end through the CLI (media included), at one placement."""
    import functools
    from experiments import pipeline, reward_check
    monkeypatch.setattr(pipeline, "make_reward_check",
                        functools.partial(reward_check.make_reward_check, n_placements=1, n_perturbed=1))
    out = str(tmp_path / "rc")
    argv = [a for a in TINY if a != "--skip-reward-check"]
    res = main(argv[:argv.index("--seeds")] + ["--seeds", "0,"] + argv[argv.index("--seeds") + 2:]
               + ["--method", "reward-check", "--out", out, "--cache-dir", cache])
    for name in ("reward_check.json", "reward_check.png"):
        assert os.path.exists(os.path.join(out, name)), name
    with open(os.path.join(out, "reward_check.json")) as f:
        summary = json.load(f)
    assert set(res) >= {"pairwise_accuracy_mean", "spearman_mean"}
    assert len(summary["per_seed"]) == 1 and summary["per_seed"][0]["pairs"] >= 0


def test_interleaved_schedule(tmp_path, cache, capsys):
    """--parallel-envs 1 --schedule interleaved: updates run inside the episode, same count."""
    argv = [a for a in TINY]
    argv[argv.index("--parallel-envs") + 1] = "1"
    out = str(tmp_path / "inter")
    main(argv + ["--schedule", "interleaved", "--out", out, "--cache-dir", cache, "--no-media"])
    h = history(out)
    assert len(h) == 4 and [r["updates"][0] for r in h] == [0, 0, 10, 20]
    assert all(np.isfinite(r["critic_loss"][0]) for r in h[2:])
    bad_out = tmp_path / "x"
    capsys.readouterr()  # drop the run's progress output
    err = fails(argv + ["--schedule", "interleaved", "--seed-frames", "10", "--out", str(bad_out),
                         "--cache-dir", cache], capsys,
                 "seed_frames >= one round's frames")
    assert len(err.strip().splitlines()) == 1 and not bad_out.exists()


def test_state_observation_diagnostic(tmp_path, cache, capsys):
    """--observation state: privileged features for z, no phase 1 (nothing cached), no frames."""
    out = str(tmp_path / "state")
    before = sorted(os.listdir(os.path.join(cache, "peg_in_cup"))) if os.path.isdir(os.path.join(cache, "peg_in_cup")) else []
    res = main(TINY + ["--observation", "state", "--reward", "oracle", "--out", out, "--cache-dir", cache])
    assert 0 <= res["success_mean"] <= 1 and res["timing_s"]["phase1_bc"] < 1
    with open(os.path.join(out, "config.json")) as f:
        assert json.load(f)["observation"] == "state"
    h = history(out)
    assert h[-1]["updates"][0] == 20 and all(np.isfinite(h[-1]["critic_loss"]))
    assert not os.path.exists(os.path.join(out, "checkpoints", "phase1"))
    assert os.path.exists(os.path.join(out, "learning_curve.png"))
    assert not any(f.startswith("eval_rollouts") for f in os.listdir(out))
    assert [f for f in sorted(os.listdir(os.path.join(cache, "peg_in_cup"))) if f.startswith("bc_")] == \
        [f for f in before if f.startswith("bc_")]
    capsys.readouterr()
    fails(TINY + ["--observation", "state", "--method", "reward-check", "--out", str(tmp_path / "x")], capsys,
           "no meaning with --observation state")
    err = fails(TINY + ["--observation", "state", "--method", "bc", "--out", str(tmp_path / "y"),
                         "--cache-dir", cache], capsys, "vinn or openloop")
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
