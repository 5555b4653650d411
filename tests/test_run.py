"""The CLI end to end at a tiny size: outputs, determinism, resume, bad input."""
import json
import os
import shutil
from types import SimpleNamespace

import numpy as np
import pytest

from experiments import common
from experiments.run import main

# Three rounds of 2 episodes x 20 steps; updates start in round 1 (after 40 seed frames).
TINY = ["--seeds", "2", "--frames", "120", "--parallel-envs", "2", "--bc-steps", "5", "--bc-batch", "8",
        "--seed-frames", "40", "--ddpg-hidden", "32", "--ddpg-batch", "16", "--chunk", "1",
        "--skip-reward-check"]


@pytest.fixture(scope="module")
def cache(tmp_path_factory, peg_env, peg_demos):
    """The CLI's cache dir, holding conftest's demos (the same scripted rollouts)."""
    from envs.demos import save_demos
    path = str(tmp_path_factory.mktemp("cache"))
    save_demos(common.demos_cache_path(peg_env, path), peg_demos)
    return path


@pytest.fixture(scope="module")
def full_run(tmp_path_factory, cache):
    out = str(tmp_path_factory.mktemp("full") / "run")
    res = main(TINY + ["--out", out, "--cache-dir", cache])
    return out, res


def _history(out):
    with open(os.path.join(out, "history.json")) as f:
        return json.load(f)


def test_tiny_run_outputs(full_run):
    out, res = full_run
    for name in ("config.json", "metrics.json", "metrics.csv", "history.json", "history.csv",
                 "learning_curve.png", "reward_vs_success.png", "placements_metrics.png", "eval_rollouts_metrics.gif"):
        assert os.path.exists(os.path.join(out, name)), name
    for ck in ("phase1", "latest", "final"):
        assert os.path.isdir(os.path.join(out, "checkpoints", ck))
    assert len(res["success_per_seed"]) == 2 and 0 <= res["success_mean"] <= 1
    assert res["machine"]["cpu"] and res["machine"]["jax"]  # what the floats depend on beyond the config
    h = _history(out)
    assert len(h) == 3 and h[-1]["frames"] == [120, 120]
    assert [r["updates"][0] for r in h] == [0, 40, 80]  # one update per frame after the 40 seed frames


def _final_carries(outs, env, demos):
    """The carries TINY runs checkpointed last (agent, replay, rng, ...), in their structure."""
    import jax
    from experiments.pipeline import build_config
    from experiments.run import parse_args
    from fish_jax.train import make_train
    args = parse_args(TINY)
    cfg = build_config(args, env)
    program = make_train(*common.train_inputs(env, demos, cfg), cfg)
    _, k_bc, k_rl = common.seed_keys(args.seed_list)
    bc_like = jax.eval_shape(jax.vmap(lambda k: program.pretrain(k)[0]), k_bc)
    carry_like, _ = jax.eval_shape(jax.vmap(program.init), k_rl, bc_like)
    return [common.load_tree(os.path.join(out, "checkpoints", "final"), carry_like)[0] for out in outs]


def test_resume_after_updates_equals_uninterrupted(full_run, tmp_path, cache, monkeypatch, peg_env, peg_demos):
    """Interrupted after round 1's checkpoint (40 updates done), then resumed: the last round
    runs from the checkpoint, and the final agent (actor, critic, target, optimiser states),
    replay and rng equal the uninterrupted run's bit for bit. A resume that re-initialised
    any of them, or started over, would fail."""
    import jax
    out_full, res_full = full_run
    out = str(tmp_path / "run")
    real_save = common.save_tree
    saved = []

    def interrupt_after_the_second_round(path, tree, meta=None):
        real_save(path, tree, meta)
        saved.append(os.path.basename(path))
        if saved.count("latest") == 2:  # --chunk 1: one checkpoint per round
            raise KeyboardInterrupt

    monkeypatch.setattr(common, "save_tree", interrupt_after_the_second_round)
    with pytest.raises(SystemExit) as e:
        main(TINY + ["--out", out, "--cache-dir", cache])
    assert e.value.code == 130 and saved == ["phase1", "latest", "latest"]
    assert [r["updates"] for r in _history(out)] == [[0, 0], [40, 40]]  # updates had begun
    saved.clear()
    res = main(TINY + ["--out", out, "--cache-dir", cache, "--resume"])
    assert saved == ["latest", "final"]  # one round run: continued, not started over
    assert _history(out) == _history(out_full)
    assert res["success_per_seed"] == res_full["success_per_seed"]
    full, resumed = _final_carries([out_full, out], peg_env, peg_demos)
    assert int(full.updates[0]) == 80 and int(full.replay.size[0]) == 6
    parts = [(f"agent.{k}", getattr(full.agent, k), getattr(resumed.agent, k)) for k in full.agent._fields]
    parts += [(k, getattr(full, k), getattr(resumed, k)) for k in full._fields if k != "agent"]
    for name, want, got in parts:
        assert jax.tree.structure(got) == jax.tree.structure(want), name
        for x, y in zip(jax.tree.leaves(want), jax.tree.leaves(got)):
            np.testing.assert_array_equal(np.asarray(y), np.asarray(x), err_msg=name)


def test_eval_placements_file(full_run, tmp_path, cache, peg_env):
    """Another set of placements, as many as the fixed set's: the run's compiled evaluation
    runs them (the placements are its argument), and their metrics go beside the fixed set's."""
    import jax
    from experiments import pipeline
    out, _ = full_run
    p = tmp_path / "fresh.npy"
    fresh = np.asarray(peg_env.sample_placements(jax.random.PRNGKey(5), len(peg_env.eval_placements)))
    np.save(p, fresh)
    evaluations = lambda: [k for k in pipeline._COMPILED if k[1].startswith("final_eval")]
    before = evaluations()
    res = main(TINY + ["--out", out, "--cache-dir", cache, "--resume", "--eval-placements", str(p)])
    assert evaluations() == before  # not compiled again
    assert res["n_placements"] == len(fresh) and res["eval_placements"].endswith("fresh.npy")
    assert os.path.exists(os.path.join(out, "metrics_fresh.json"))
    with open(os.path.join(out, "metrics_fresh.csv")) as f:
        assert f.readline().strip().split(",") == ["seed", "success"] + [f"placement_{i}" for i in range(len(fresh))]


def test_resume_from_demos_with_other_bytes_reads_the_runs_own_encoders(full_run, tmp_path, cache, monkeypatch,
                                                                         capsys):
    """A finished run copied to a machine whose scripted demos come out with other bytes (the
    same source): --resume evaluates with the run's phase-1 checkpoint, never BC on this
    machine's demos, and gets the run's success; without that checkpoint it refuses."""
    from experiments import pipeline
    out_full, res_full = full_run
    out = str(tmp_path / "copied")
    shutil.copytree(out_full, out)
    config = os.path.join(out, "config.json")
    with open(config) as f:
        record = json.load(f)
    with open(config, "w") as f:
        json.dump({**record, "demos": "0" * 10}, f)
    monkeypatch.setattr(pipeline, "phase1", lambda *a, **k: pytest.fail("BC ran on this machine's demos"))
    res = main(TINY + ["--out", out, "--cache-dir", cache, "--resume"])
    assert res["success_per_seed"] == res_full["success_per_seed"]
    with open(config) as f:
        assert json.load(f)["demos"] == "0" * 10  # the bytes the run was made from
    shutil.rmtree(os.path.join(out, "checkpoints", "phase1"))
    _fails(TINY + ["--out", out, "--cache-dir", cache, "--resume"], capsys, "phase-1 checkpoint")


# What the CLI itself writes on a run (experiments/pipeline.py's progress lines and
# final summary); anything else is a library's warning or log line.
PROJECT_LINES = ("phase 1: ", "reward check: ", "phase 2: ", "compiling the evaluation",
                 "writing figures and GIFs", "fish on peg_in_cup: success ", "outputs in ")


def _as_a_terminal_shows(text: str) -> list[str]:
    """The lines a terminal leaves on screen: each carriage return overwrites from column 0."""
    shown = []
    for line in text.split("\n"):
        row = []
        for part in line.split("\r"):
            row[:len(part)] = part
        shown.append("".join(row).rstrip())
    return [l for l in shown if l]


def test_a_finished_phase_keeps_its_line_and_no_residue(capsys, monkeypatch):
    import sys
    from experiments.pipeline import _progress
    monkeypatch.setenv("COLUMNS", "60")
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)  # as on a terminal 60 columns wide
    _progress("phase 1: BC pretraining, 5 seed(s), 2 at a time, 100/5000 steps  [0.5 min]")
    _progress("phase 1: done in 9 s\n")
    _progress("reward check: running 320 rollouts (compiled in 115 s) ...")
    _progress("reward check: pairwise accuracy 0.979\n")
    err = capsys.readouterr().err
    assert _as_a_terminal_shows(err) == ["phase 1: done in 9 s", "reward check: pairwise accuracy 0.979"]
    assert max(len(l) for l in err.replace("\r", "\n").split("\n")) == 59  # never wider than the terminal
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False)  # into a log: whole lines
    _progress("x" * 100 + "\n")
    assert capsys.readouterr().err.strip() == "x" * 100


def test_forgetting_the_compiled_programs_frees_their_memory_maps(monkeypatch):
    """The tables' matrix compiles every cell's programs in one process; past the kernel's
    limit on memory maps LLVM cannot allocate and the process crashes. `forget_compiled`
    drops them (their maps go), and `run_cell` calls it when the limit nears."""
    import jax.numpy as jnp
    from experiments import pipeline, run, tables

    if pipeline.memory_map_count() is None:
        pytest.skip("no /proc here")
    # the other tests' programs stay (and JAX's caches, which these programs are not in)
    monkeypatch.setattr(pipeline, "_COMPILED", {})
    monkeypatch.setattr(pipeline.jax, "clear_caches", lambda: None)
    for i in range(40):
        pipeline.compiled("maps-test", f"program {i}", lambda x, i=i: jnp.sin(x * i) @ x + i, jnp.ones((32, 32)))
    before = pipeline.memory_map_count()
    pipeline.forget_compiled()
    assert not pipeline._COMPILED and pipeline.memory_map_count() < before - 100
    assert pipeline.memory_maps_near_limit(0.0) and not pipeline.memory_maps_near_limit(1.0)
    calls = []
    monkeypatch.setattr(pipeline, "forget_compiled", lambda: calls.append("forgot"))
    monkeypatch.setattr(run, "main", lambda argv: calls.append("ran"))
    cell = SimpleNamespace(argv=(), out="unused")
    for near in (False, True):
        monkeypatch.setattr(pipeline, "memory_maps_near_limit", lambda near=near: near)
        tables.run_cell(cell, "todo")
    assert calls == ["ran", "forgot", "ran"]


def test_a_cli_run_prints_only_the_projects_lines(full_run, tmp_path, cache):
    """`python -m experiments.run` in a fresh process: every line on stdout and stderr, split
    at \\r and \\n, is one of the project's; no Warp, absl or XLA lines. TINY's config, so
    its BC encoders are cached; its online programs compile once (a fresh process lowers
    them to other text than this one, which has lowered other programs first) and come
    from the persistent compilation cache on later runs of this test."""
    import subprocess
    import sys
    out = str(tmp_path / "run")
    root = os.path.join(os.path.dirname(__file__), "..")
    proc = subprocess.run([sys.executable, "-m", "experiments.run"] + TINY + ["--out", out, "--cache-dir", cache],
                          cwd=root, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "MUJOCO_GL": "egl"})
    assert proc.returncode == 0, proc.stderr
    for stream, text in (("stdout", proc.stdout), ("stderr", proc.stderr)):
        lines = [l.strip() for l in text.replace("\r", "\n").split("\n") if l.strip()]
        foreign = [l for l in lines if not l.startswith(PROJECT_LINES)]
        assert not foreign, f"{stream}: {foreign}"
    assert [l.split(":")[0] for l in proc.stdout.splitlines()] == ["fish on peg_in_cup", f"outputs in {out}"]
    assert "frames 120/120" in proc.stderr
    with open(os.path.join(out, "metrics.json")) as f:
        assert json.load(f)["success_per_seed"] == full_run[1]["success_per_seed"]


def _fails(argv, capsys, match):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code != 0
    err = capsys.readouterr().err
    assert match in err, err
    return err


def test_bad_input(tmp_path, capsys, cache, full_run):
    out = str(tmp_path / "never")
    _fails(["--task", "nope", "--out", out], capsys, "peg_in_cup")
    _fails(["--method", "nope", "--out", out], capsys, "fish, openloop, vinn, bc")
    _fails(["--base", "nope", "--out", out], capsys, "invalid choice")
    _fails(["--bc-pad", "-1", "--out", out], capsys, "bc_pad=-1: must be >= 0")
    _fails(["--bc-aux", "-1", "--out", out], capsys, "bc_aux_weight=-1.0: must be >= 0")
    _fails(["--encoder", "pooled", "--out", out], capsys, "invalid choice")
    _fails(["--ot-dims", "2,x", "--out", out], capsys, "ot_dims must be a non-empty tuple of feature indices")
    _fails(["--ot-dims", "2,99", "--out", out], capsys, "ot_dims must be")
    assert not os.path.exists(out)
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "x").write_text("keep")
    _fails(TINY + ["--out", str(existing)], capsys, "--resume")
    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros((4, 3)))
    err = _fails(TINY + ["--out", out, "--eval-placements", str(bad)], capsys, "shape")
    assert len(err.strip().splitlines()) == 1
    far = tmp_path / "far.npy"
    np.save(far, np.full((2, 2), 0.5))
    _fails(TINY + ["--out", out, "--eval-placements", str(far)], capsys, "outside the region")
    junk = tmp_path / "junk.npz"
    junk.write_text("not a zip")
    err = _fails(TINY + ["--out", out, "--demos", str(junk)], capsys, "not a readable")
    assert len(err.strip().splitlines()) == 1
    err = _fails(TINY + ["--out", out, "--cache-dir", cache, "--encoder-weights", str(junk)], capsys,
                 "encoder weights")
    assert len(err.strip().splitlines()) == 1 and "not a readable .npz" in err
    assert not os.path.exists(out)


def test_bad_set_and_recipe_are_refused_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "never"
    err = _fails(["--set", "nope=1", "--out", str(out)], capsys, "unknown field 'nope'; valid fields: ")
    for name in ("frames", "bc_steps", "ddpg.std", "ddpg.noise_corr", "ddpg.hidden"):
        assert name in err.split("valid fields: ")[1]
    _fails(["--set", "ddpg.std=abc", "--out", str(out)], capsys, "--set ddpg.std=abc: expected a float")
    _fails(["--set", "ddpg.hidden=1.5", "--out", str(out)], capsys, "--set ddpg.hidden=1.5: expected an int")
    _fails(["--set", "ddpg.noise_corr=1.5", "--out", str(out)], capsys, "--set ddpg.noise_corr=1.5: must be in [0, 1)")
    _fails(["--set", "ddpg.std", "--out", str(out)], capsys, "expected FIELD=VALUE")
    _fails(["--recipe", "nope", "--out", str(out)], capsys, "unknown recipe 'nope'; valid recipes: fish, paper")
    assert not out.exists()


def test_list_prints_the_tasks_methods_and_recipes(capsys):
    import envs
    from experiments.run import METHODS
    from fish_jax.recipes import RECIPES
    with pytest.raises(SystemExit) as e:
        main(["--list"])
    assert e.value.code == 0
    lines = capsys.readouterr().out.splitlines()
    assert [l for l in lines if not l.startswith(" ")] == ["tasks:", "methods:", "recipes:"]
    listed = [l.split()[0] for l in lines if l.startswith(" ")]
    assert listed == list(envs.TASKS) + list(METHODS) + list(RECIPES)


def test_help_shows_the_groups(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    headings = [l.split(" (")[0].rstrip(":") for l in out.splitlines() if l and not l.startswith(" ") and l.endswith(":")]
    assert headings == ["options", "the run", "FISH's recipe", "the paper's ablations", "diagnostics",
                        "output and resume", "devices and processes"]
    assert "--set FIELD=VALUE" in out
    assert "(--set bc_steps; fish recipe: 1000)" in " ".join(out.split())


def test_set_and_shortcut_flags_land_in_the_config(peg_env):
    from experiments.pipeline import build_config
    from experiments.run import parse_args
    cfg = build_config(parse_args(["--bc-steps", "7", "--set", "ddpg.std=0.2"]), peg_env)
    assert cfg.bc_steps == 7 and cfg.ddpg.std == 0.2
    assert cfg.encoder == "keypoints" and cfg.ddpg.hidden == 256  # the rest is the fish recipe's
    cfg = build_config(parse_args(["--recipe", "paper"]), peg_env)
    assert cfg.encoder == "dense" and cfg.ddpg.hidden == 1024 and cfg.base == peg_env.task.base_policy
    # --set comes after the shortcuts, so it wins; a later --set wins over an earlier one
    cfg = build_config(parse_args(["--recipe", "paper", "--ddpg-hidden", "64", "--set", "ddpg.hidden=32",
                                   "--set", "frames=400", "--set", "frames=600"]), peg_env)
    assert cfg.ddpg.hidden == 32 and cfg.frames == 600 and cfg.encoder == "dense"
    assert cfg.method == "fish" and build_config(parse_args(["--method", "reward-check"]), peg_env).method == "fish"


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
    _fails(TINY + ["--out", out, "--cache-dir", cache, "--resume"], capsys, "checkpoint")
    after = {os.path.join(r, f): open(os.path.join(r, f), "rb").read() for r, _, fs in os.walk(out) for f in fs}
    assert before == after
    argv = [a if a != "32" else "48" for a in TINY]
    _fails(argv + ["--out", out, "--cache-dir", cache, "--resume"], capsys, "different config")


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
    err = _fails(TINY + ["--out", str(tmp_path / "nan"), "--cache-dir", poisoned], capsys, "non-finite")
    assert "seed 1" in err and "round 0" in err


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


def _interleaved_argv():
    argv = list(TINY)
    argv[argv.index("--parallel-envs") + 1] = "1"
    argv[argv.index("--frames") + 1] = "80"
    return argv + ["--schedule", "interleaved"]


@pytest.mark.slow  # its own compile of the P = 1 program (150 s under two workers)
def test_interleaved_schedule(tmp_path, cache):
    """--parallel-envs 1 --schedule interleaved: updates run inside the episode, same count."""
    out = str(tmp_path / "inter")
    main(_interleaved_argv() + ["--out", out, "--cache-dir", cache, "--no-media"])
    h = _history(out)
    assert len(h) == 4 and [r["updates"][0] for r in h] == [0, 0, 20, 40]
    assert all(np.isfinite(r["critic_loss"][0]) for r in h[2:])


def test_interleaved_schedule_bad_seed_frames(tmp_path, cache, capsys):
    bad_out = tmp_path / "x"
    err = _fails(_interleaved_argv() + ["--seed-frames", "10", "--out", str(bad_out), "--cache-dir", cache], capsys,
                 "seed_frames >= one round's frames")
    assert len(err.strip().splitlines()) == 1 and not bad_out.exists()


@pytest.mark.slow  # its own compile of the state-feature program (170 s under two workers)
def test_state_observation_diagnostic(tmp_path, cache):
    """--observation state: privileged features for z, no phase 1 (nothing cached), no frames."""
    out = str(tmp_path / "state")
    before = sorted(os.listdir(os.path.join(cache, "peg_in_cup"))) if os.path.isdir(os.path.join(cache, "peg_in_cup")) else []
    res = main(TINY + ["--frames", "80", "--observation", "state", "--reward", "oracle", "--out", out,
                       "--cache-dir", cache])
    assert 0 <= res["success_mean"] <= 1 and res["timing_s"]["phase1_bc"] < 1
    with open(os.path.join(out, "config.json")) as f:
        assert json.load(f)["encoder"] == "identity"
    h = _history(out)
    assert h[-1]["updates"][0] == 40 and all(np.isfinite(h[-1]["critic_loss"]))
    assert not os.path.exists(os.path.join(out, "checkpoints", "phase1"))
    assert os.path.exists(os.path.join(out, "learning_curve.png"))
    assert not any(f.startswith("eval_rollouts") for f in os.listdir(out))
    assert [f for f in sorted(os.listdir(os.path.join(cache, "peg_in_cup"))) if f.startswith("bc_")] == \
        [f for f in before if f.startswith("bc_")]


def test_state_observation_bad_input(tmp_path, cache, capsys):
    _fails(TINY + ["--observation", "state", "--method", "reward-check", "--out", str(tmp_path / "x")], capsys,
           "no meaning with --observation state")
    err = _fails(TINY + ["--observation", "state", "--method", "bc", "--out", str(tmp_path / "y"),
                         "--cache-dir", cache], capsys, "vinn or openloop")
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_resume_config_check_tolerates_fields_added_since_at_their_defaults():
    from experiments.pipeline import config_differences
    record = {"frames": 2000, "schedule": "rounds", "ddpg": {"std": 0.3}, "seeds": [0, 1]}
    old = {k: v for k, v in record.items() if k != "schedule"}  # saved before the field existed
    assert config_differences(old, record) == set()
    assert config_differences(old, {**record, "schedule": "interleaved"}) == {"schedule"}
    assert config_differences({**old, "frames": 1000}, record) == {"frames"}
    assert config_differences({**record, "gone": 1}, record) == {"gone"}
    assert config_differences({k: v for k, v in record.items() if k != "seeds"}, record) == {"seeds"}
    # a field removed from TrainConfig: equal at the value that ran what remains, else not
    assert config_differences({**record, "play_episodes": 0}, record) == set()
    assert config_differences({**record, "play_episodes": 4}, record) == {"play_episodes"}
    # DDPG's fields one by one, those the record holds, a missing one at its default
    assert config_differences({**old, "ddpg": {"std": 0.2}}, record) == {"ddpg.std"}
    assert config_differences({**old, "ddpg": {"std": 0.3, "actor_lr": 1e-4}}, {**record, "ddpg": {}}) == set()
    assert config_differences({**old, "ddpg": {}}, {**record, "ddpg": {"actor_lr": 1e-4}}) == set()
    assert config_differences({**old, "ddpg": {}}, {**record, "ddpg": {"actor_lr": 3e-4}}) == {"ddpg.actor_lr"}


def test_demos_are_judged_by_their_source_where_both_records_name_one():
    """The scripted expert's demos come out with other bytes on another CPU: a record naming
    the same source matches whatever its bytes, one made before sources by its bytes alone."""
    from experiments.pipeline import config_differences
    here = {"frames": 2000, "demos": "aaa", "demos_source": "expert s1"}
    assert config_differences({**here, "demos": "bbb"}, here) == set()
    assert config_differences({**here, "demos_source": "expert s2"}, here) == {"demos_source"}
    assert config_differences({**here, "demos_source": "file aaa"}, here) == {"demos_source"}
    before = {"frames": 2000, "demos": "aaa"}  # recorded before demos_source
    assert config_differences(before, here) == set()
    assert config_differences({**before, "demos": "bbb"}, here) == {"demos"}
    from experiments.pipeline import same_demos  # the same rule on the demos alone
    assert same_demos({"frames": 1000, "demos": "bbb", "demos_source": "expert s1"}, here)
    assert not same_demos({**here, "demos_source": "expert s2"}, here) and not same_demos({**before, "demos": "b"}, here)


def test_demos_source_names_the_scene_for_the_expert_and_the_bytes_for_a_file():
    from experiments import common
    env = SimpleNamespace(task=("a task",), image_size=84, frame_stack=1, shadows=False, views=("cam",),
                          full_width_views=False)
    demos = SimpleNamespace(pixels=np.zeros((1, 10, 2, 2, 3), np.uint8), actions=np.zeros((1, 10, 3)))
    assert common.demos_source(env, None, demos) == f"expert {common.scene_digest(env)}"
    assert common.demos_source(env, "d.npz", demos) == f"file {common.demos_digest(demos)}"
    other = SimpleNamespace(**{**vars(env), "task": ("another task",)})
    assert common.scene_digest(other) != common.scene_digest(env)


def test_a_base_records_none_of_ddpgs_settings_and_the_reward_check_its_reach():
    """A base's evaluation reads no DDPG setting, so its cells stay valid when the recipe's
    DDPG changes; the reward check reads the residual's reach alone."""
    from experiments.pipeline import config_record
    import fish_jax.train as train
    env = SimpleNamespace(episode_length=15)
    def record(method):
        cfg = train.TrainConfig(method=method).for_env(env)
        args = SimpleNamespace(task="t", method=method, recipe="fish", seed_list=[0])
        return config_record(args, cfg, SimpleNamespace(pixels=np.zeros((1, 1)), actions=np.zeros(1)), "expert x")
    assert record("openloop")["ddpg"] == {} and record("bc")["ddpg"] == {}
    assert record("reward-check")["ddpg"] == {"offset_scale": 0.2}
    assert record("fish")["ddpg"]["actor_lr"] == train.TrainConfig().ddpg.actor_lr


def test_bc_progress_counts_the_steps_of_seeds_trained_at_the_same_time(capsys, monkeypatch):
    from experiments import pipeline
    clock = iter([0.0, 10.0, 10.0, 20.0, 20.0, 30.0, 30.0])  # start, then two seeds every 10 s
    report = pipeline.bc_progress_printer(2, 300, next(clock), 2)
    monkeypatch.setattr(pipeline.time, "time", lambda: next(clock))
    lines = []
    for step in (100, 100, 200, 200, 300, 300):  # the two seeds' reports, interleaved
        report(step)
        lines.append(capsys.readouterr().err.strip())
    monkeypatch.undo()
    assert lines[0].startswith("phase 1: BC pretraining, 2 seed(s), 2 at a time, 100/600 steps") and "left" not in lines[0]
    # the rate is timed from the report that has every running seed past its compile, and
    # re-estimated when every running seed has reported again: 200 steps per 10 s
    assert "200/600 steps" in lines[1] and "left" not in lines[1]
    assert "300/600 steps" in lines[2] and "left" not in lines[2]
    assert "400/600 steps  [0.3 min, ~0.2 min left]" in lines[3]
    assert "500/600 steps  [0.5 min, ~0.2 min left]" in lines[4]  # the last estimate, kept
    assert "600/600 steps  [0.5 min, ~0.0 min left]" in lines[5]
    clock = iter([0.0, 10.0, 20.0, 30.0])  # one seed at a time: re-estimated at every report
    report = pipeline.bc_progress_printer(1, 300, next(clock), 1)
    monkeypatch.setattr(pipeline.time, "time", lambda: next(clock))
    lines = []
    for step in (100, 200, 300):
        report(step)
        lines.append(capsys.readouterr().err.strip())
    monkeypatch.undo()
    assert "1 seed(s), 1 at a time, 100/300 steps  [0.2 min]" in lines[0]
    assert "200/300 steps  [0.3 min, ~0.2 min left]" in lines[1] and "~0.0 min left" in lines[2]
    with pytest.raises(ValueError, match="at_a_time"):
        pipeline.bc_progress_printer(1, 300, 0.0, 0)
    # 3 seeds on 2 devices: the last group's padding copy reports too, and the count still ends at 900
    clock = iter([0.0] + [float(t) for t in range(1, 13)])
    report = pipeline.bc_progress_printer(3, 300, next(clock), 2, runs=4)
    monkeypatch.setattr(pipeline.time, "time", lambda: next(clock))
    for step in (100, 100, 200, 200, 300, 300) * 2:
        report(step)
    monkeypatch.undo()
    assert capsys.readouterr().err.rstrip().endswith("900/900 steps  [0.2 min, ~0.0 min left]")
    quiet = pipeline.bc_progress_printer(1, 300, 0.0, 1, quiet=True)
    quiet(100)
    assert capsys.readouterr().err == ""


def test_compile_ahead_hands_compiled_its_program_and_retries_a_failed_one():
    import jax
    import jax.numpy as jnp
    from experiments import pipeline
    x = jnp.arange(4.0)
    like = jax.ShapeDtypeStruct(x.shape, x.dtype)
    double = lambda a: 2 * a
    pipeline.compile_ahead([("test-key", "double", double, (like,))])
    exe = pipeline.compiled("test-key", "double", lambda a: 3 * a, x)  # the compiled-ahead program, not this fn
    np.testing.assert_array_equal(np.asarray(exe(x)), [0.0, 2.0, 4.0, 6.0])
    assert pipeline.compiled("test-key", "double", double, x) is exe
    bad = lambda a: a @ jnp.ones((3, 3))  # a shape error: the background compile fails
    pipeline.compile_ahead([("test-key", "bad", bad, (like,))])
    with pytest.raises(TypeError, match="dot_general"):  # raised again in the caller's thread
        pipeline.compiled("test-key", "bad", bad, x)


def test_compare_on_two_tiny_runs(full_run, tmp_path, cache, capsys):
    """experiments.compare on real run folders: the tiny FISH run and open-loop on its encoders."""
    from experiments import compare
    out_fish, res_fish = full_run
    out_base = str(tmp_path / "openloop")
    res_base = main(TINY + ["--method", "openloop", "--out", out_base, "--cache-dir", cache])
    capsys.readouterr()
    png = str(tmp_path / "curves.png")
    assert compare.main([out_fish, out_base, "--plot", png]) == 0
    table = capsys.readouterr().out
    assert os.path.getsize(png) > 0
    for out, method, res in ((out_fish, "fish", res_fish), (out_base, "openloop", res_base)):
        row = [l.split() for l in table.splitlines() if l.split()[:1] == [os.path.basename(out)]
               and method in l.split()]
        assert len(row) == 1 and f"{res['success_mean']:.2f}" in " ".join(row[0]), (table, res["success_mean"])


def test_tables_quick_reads_finished_cells_and_reruns_a_stale_one(full_run, tmp_path, cache, capsys):
    """`experiments.tables --quick` on the methods table (peg-in-cup, the tiny runs' config;
    FISH and open-loop only, whose programs the tests above compiled): each cell's number is
    its run's metrics.json, the rows that do not run say so beside the paper's number, a
    second call runs nothing, a cell made with another config is left out by --no-run and
    run again without it, and with the run folders gone the kept copies make the same table."""
    import csv
    from experiments import tables
    runs, out = str(tmp_path / "runs"), str(tmp_path / "out")
    argv = ["--quick", "--tables", "methods", "--tasks", "peg_in_cup", "--methods", "fish,openloop", "--runs", runs,
            "--out", out, "--cache-dir", cache]
    first = tables.main(argv)
    rows = {r["label"]: r for r in first["methods"]["rows"]}
    for label, method in (("open-loop", "openloop"), ("FISH", "fish")):
        with open(os.path.join(runs, "peg_in_cup", method, "metrics.json")) as f:
            m = json.load(f)
        cell = rows[label]["cells"]["peg_in_cup"]
        assert cell["per_seed"] == m["success_per_seed"] and cell["mean"] == m["success_mean"]
    assert rows["ROT"]["cells"]["peg_in_cup"] is None and rows["BC"]["cells"]["peg_in_cup"] is None
    text = open(os.path.join(out, "TABLES.md")).read()
    assert "## Success by method (the paper's Table I)" in text and "| ROT | not run [0.5] |" in text
    assert "| BC | not run [0.5] |" in text
    assert os.path.getsize(os.path.join(out, "table_methods.png")) > 0
    with open(os.path.join(out, "tables.csv")) as f:
        assert len(list(csv.DictReader(f))) == 6
    capsys.readouterr()
    metrics = os.path.join(runs, "peg_in_cup", "openloop", "metrics.json")
    stamp = os.path.getmtime(metrics)
    tables.main(argv)
    assert "2 run(s) for 6 cell(s): 2 done, 0 to run" in capsys.readouterr().err
    with open(os.path.join(runs, "peg_in_cup", "openloop", "config.json")) as f:
        record = json.load(f)
    record["knn_k"] = 3  # as if made by another config (the run and its kept copy)
    for folder in (runs, os.path.join(out, "cells")):
        with open(os.path.join(folder, "peg_in_cup", "openloop", "config.json"), "w") as f:
            json.dump(record, f)
    summary = tables.main(argv + ["--no-run"])
    assert "1 done, 1 not finished (--no-run" in capsys.readouterr().err and os.path.getmtime(metrics) == stamp
    rows = {r["label"]: r for r in summary["methods"]["rows"]}
    assert rows["open-loop"]["cells"]["peg_in_cup"] is None and rows["FISH"]["cells"]["peg_in_cup"] is not None
    last = tables.main(argv)
    assert "1 done, 1 to run" in capsys.readouterr().err and os.path.getmtime(metrics) > stamp
    numbers = lambda s: [{t: c and (c["per_seed"], c["mean"], c["ci95"]) for t, c in r["cells"].items()}
                         for r in s["methods"]["rows"]]
    assert numbers(last) == numbers(first)  # the cell run again: the same table (deterministic)
    for method in ("fish", "openloop"):  # the kept copies are the runs' own files (open-loop has no history)
        for name in ("config.json", "metrics.json") + (("history.json",) if method == "fish" else ()):
            with open(os.path.join(runs, "peg_in_cup", method, name)) as a, \
                    open(os.path.join(out, "cells", "peg_in_cup", method, name)) as b:
                assert json.load(a) == json.load(b)
    shutil.rmtree(runs)  # a fresh checkout: the kept copies are the finished cells
    again = tables.main(argv + ["--no-run"])
    assert "2 done, 0 not finished" in capsys.readouterr().err
    assert [r["cells"] for r in again["methods"]["rows"]] == [r["cells"] for r in last["methods"]["rows"]]
    # a kept cell whose demos came out with other bytes (another CPU) from the same source
    # stays finished; one from another source does not
    kept_config = os.path.join(out, "cells", "peg_in_cup", "openloop", "config.json")
    with open(kept_config) as f:
        record = json.load(f)
    for changed, expected in (({"demos": "0" * 10}, "2 done"), ({"demos_source": "expert 0"}, "1 done")):
        with open(kept_config, "w") as f:
            json.dump({**record, **changed}, f)
        tables.main(argv + ["--no-run"])
        assert f"{expected}, {2 - int(expected[0])} not finished" in capsys.readouterr().err


def test_tables_interrupted_in_a_cell_go_on_from_it_to_the_uninterrupted_table(full_run, tmp_path, cache, capsys,
                                                                               monkeypatch):
    """The matrix stopped by Ctrl-C inside its second cell (FISH, after its first round's
    checkpoint): it exits 130 keeping the finished cell, and the same command runs only the
    rest, resuming FISH, to FISH's uninterrupted numbers (the tiny run's: the same config)."""
    from experiments import tables
    out_full, res_full = full_run
    runs, out = str(tmp_path / "runs"), str(tmp_path / "out")
    argv = ["--quick", "--tables", "methods", "--tasks", "peg_in_cup", "--methods", "fish,openloop", "--runs", runs,
            "--out", out, "--cache-dir", cache]
    real_save = common.save_tree

    def interrupt_at_the_first_round(path, tree, meta=None):
        real_save(path, tree, meta)
        if os.path.basename(path) == "latest":
            raise KeyboardInterrupt

    monkeypatch.setattr(common, "save_tree", interrupt_at_the_first_round)
    with pytest.raises(SystemExit) as e:
        tables.main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 130 and f"the cell {os.path.join(runs, 'peg_in_cup', 'fish')} was interrupted" in err
    assert os.path.exists(os.path.join(out, "cells", "peg_in_cup", "openloop", "metrics.json"))
    assert not os.path.exists(os.path.join(runs, "peg_in_cup", "fish", "metrics.json"))
    monkeypatch.setattr(common, "save_tree", real_save)
    summary = tables.main(argv)
    err = capsys.readouterr().err
    assert "1 done, 1 to run" in err and "(resumed)" in err
    fish = {r["label"]: r for r in summary["methods"]["rows"]}["FISH"]["cells"]["peg_in_cup"]
    assert fish["per_seed"] == res_full["success_per_seed"]
    assert _history(os.path.join(runs, "peg_in_cup", "fish")) == _history(out_full)


def test_tables_report_a_corrupt_cell_by_path_and_recompute_it_only_when_asked(full_run, tmp_path, cache, capsys):
    """A finished cell's metrics.json cut short: --list and a run name the file, the run
    exits non-zero having run nothing, --no-run leaves the cell out, --recompute runs it."""
    from experiments import tables
    runs, out = str(tmp_path / "runs"), str(tmp_path / "out")
    argv = ["--quick", "--tables", "methods", "--tasks", "peg_in_cup", "--methods", "openloop", "--runs", runs,
            "--out", out, "--cache-dir", cache]
    first = tables.main(argv)
    for folder in (runs, os.path.join(out, "cells")):  # the run and its kept copy
        path = os.path.join(folder, "peg_in_cup", "openloop", "metrics.json")
        text = open(path).read()
        with open(path, "w") as f:
            f.write(text[: len(text) // 2])
    bad = os.path.join(runs, "peg_in_cup", "openloop", "metrics.json")
    capsys.readouterr()
    tables.main(argv + ["--list"])
    assert any(l.split()[-1] != bad and "corrupt" in l and bad in l for l in capsys.readouterr().out.splitlines())
    with pytest.raises(SystemExit) as e:
        tables.main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 1 and f"corrupt cell result: {bad}: not readable as JSON" in err and "--recompute" in err
    assert open(bad).read() == text[: len(text) // 2]  # nothing ran
    summary = tables.main(argv + ["--no-run"])
    assert {r["label"]: r for r in summary["methods"]["rows"]}["open-loop"]["cells"]["peg_in_cup"] is None
    capsys.readouterr()
    again = tables.main(argv + ["--recompute"])
    assert "1 to run" in capsys.readouterr().err and json.load(open(bad))["success_per_seed"]
    cell = lambda s: {r["label"]: r for r in s["methods"]["rows"]}["open-loop"]["cells"]["peg_in_cup"]
    assert cell(again)["per_seed"] == cell(first)["per_seed"]


def test_tables_list_every_cell_and_bad_flags(tmp_path, cache, capsys):
    from experiments import tables
    tables.main(["--list", "--tasks", "peg_in_cup", "--runs", str(tmp_path), "--out", str(tmp_path / "out"),
                 "--cache-dir", cache])  # --out: not the repository's kept cells
    lines = capsys.readouterr().out.splitlines()
    # 6 + 3 + 2 + 4 + 4 + 3 rows; semi-guided is guided on peg-in-cup: the same folder
    assert len(lines) == 22 and sum("cannot run" in l for l in lines) == 3  # the 3 internet encoders' weights
    fish = os.path.join(str(tmp_path), "peg_in_cup", "fish")
    assert [l.split()[0] for l in lines if l.endswith(fish)] == ["methods", "guidance", "guidance", "offset_reg",
                                                                  "base", "pretrained", "encoder"]
    for bad, msg in ((["--tables", "nope"], "--tables: unknown nope; valid: methods"),
                     (["--tasks", "nope"], "--tasks: unknown nope; valid: peg_in_cup"),
                     (["--methods", "nope"], "--methods: unknown nope; valid: openloop")):
        with pytest.raises(SystemExit):
            tables.main(bad + ["--list"])
        assert msg in capsys.readouterr().err


def test_tables_on_a_part_of_the_matrix_share_folders_and_show_every_finished_cell(tmp_path, cache):
    """A part of the matrix (--tables, --tasks) reads a row equal to another table's from
    that row's folder (the base table's open-loop row is FISH), and the tables it writes
    show every finished cell, not only the part's: here a kept FISH cell of another task
    (its config record from the plan, its metrics made up), planned without its demos."""
    from experiments import tables
    runs, out = str(tmp_path / "runs"), str(tmp_path / "out")
    base = tables.plan(["base"], ("peg_in_cup",), "5", runs, cache)
    assert base[("base", "open-loop", "peg_in_cup")].out == os.path.join(runs, "peg_in_cup", "fish")
    other = tables.plan(["methods"], ("key_insertion",), "5", runs, cache, kept_dir=os.path.join(out, "cells"),
                        read_only=("key_insertion",))
    kept = other[("methods", "FISH", "key_insertion")].kept
    os.makedirs(kept)
    with open(os.path.join(kept, "config.json"), "w") as f:
        json.dump(other[("methods", "FISH", "key_insertion")].record, f)
    with open(os.path.join(kept, "metrics.json"), "w") as f:
        json.dump({"success_per_seed": [1.0, 0.5, 1.0, 1.0, 1.0], "success_mean": 0.9, "success_ci95": [0.7, 1.0],
                   "seeds": [0, 1, 2, 3, 4]}, f)
    summary = tables.main(["--no-run", "--tables", "methods", "--tasks", "peg_in_cup", "--methods", "openloop",
                           "--runs", runs, "--out", out, "--cache-dir", cache])
    assert list(summary) == list(tables.TABLES)
    fish = {r["label"]: r for r in summary["methods"]["rows"]}["FISH"]["cells"]
    assert fish["key_insertion"]["mean"] == 0.9 and fish["peg_in_cup"] is None
    line = [l for l in open(os.path.join(out, "TABLES.md")).read().splitlines() if l.startswith("| FISH |")][0]
    assert "0.90" in line and "not run [1.0]" in line


@pytest.mark.slow
@pytest.mark.parametrize("method", ["rot", "rdac", "irl"])
def test_the_baselines_run_end_to_end(tmp_path, cache, method):
    """ROT's agent at the tiny size: the rounds' updates, the final evaluation of its own actor,
    RDAC's reward named in the results, IRL's phase 1 with no BC steps.  Slow (rot alone
    109 s of the default suite at 10ac4cd); the default suite traces the three programs
    (tests/test_rot.py) and runs ROT's update."""
    argv = [a for a in TINY if method != "irl" or a not in ("--bc-steps", "5")]
    out = str(tmp_path / method)
    res = main(argv + ["--method", method, "--set", "rot_batch=8", "--no-media", "--out", out, "--cache-dir", cache])
    h = _history(out)
    assert [r["updates"][0] for r in h] == [0, 40, 80] and all(np.isfinite(h[-1]["critic_loss"]))
    assert len(res["success_per_seed"]) == 2 and 0 <= res["success_mean"] <= 1
    assert res["reward"] == ("discriminator" if method == "rdac" else "ot")
    with open(os.path.join(out, "config.json")) as f:
        assert json.load(f)["bc_steps"] == (0 if method == "irl" else 5)


@pytest.mark.slow
def test_fish_with_the_encoder_fine_tuned_runs_end_to_end(tmp_path, cache):
    """The encoder-fine-tuned ablation at the tiny size: its rounds' updates run and the final
    evaluation acts through the fine-tuned encoder (tests/test_finetune.py checks the pieces)."""
    out = str(tmp_path / "finetune")
    res = main(TINY + ["--set", "finetune_encoder=true", "--set", "finetune_batch=8", "--no-media", "--out", out,
                       "--cache-dir", cache])
    h = _history(out)
    assert [r["updates"][0] for r in h] == [0, 40, 80] and all(np.isfinite(h[-1]["critic_loss"]))
    assert len(res["success_per_seed"]) == 2 and 0 <= res["success_mean"] <= 1
    with open(os.path.join(out, "config.json")) as f:
        assert json.load(f)["finetune_encoder"] is True


def test_a_rows_aggregate_says_when_it_misses_tasks():
    from experiments import tables
    cell = {"per_seed": [1.0, 0.0], "mean": 0.5, "ci95": [0.0, 1.0], "seconds": 1.0, "seeds": [0, 1]}
    cells = {("methods", "FISH", "peg_in_cup"): object(), ("methods", "FISH", "key_insertion"): object()}
    results = {("methods", "FISH", "peg_in_cup"): cell}
    text = tables.markdown(tables.summarize(cells, results), "")
    fish = [line for line in text.splitlines() if line.startswith("| FISH |")][0]
    assert fish.count("1 of 2 tasks") == 2 and "| not run [0.8] |" in fish
    results[("methods", "FISH", "key_insertion")] = cell
    assert "of 2 tasks" not in tables.markdown(tables.summarize(cells, results), "")
