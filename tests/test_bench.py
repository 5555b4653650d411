"""`python -m experiments.benchmarks.bench --quick` runs every benchmark at a small size, so the harness cannot
rot: the default suite runs the sections that compile little (the env section on peg-in-cup alone: the other
scenes' sections run the same code), `make test-all` the other scenes' env and renderer sections and the seeds, devices and
ROT sections (their programs cost minutes to compile cold; docs/test-suite.md)."""
import json

import pytest


def test_bench_quick(tmp_path):
    from experiments.benchmarks.bench import main
    names = ("render", "env", "ot", "encoder", "round")
    res = main(["--quick", "--out", str(tmp_path), "--only", ",".join(names)])
    for name in names:
        assert name in res
    assert (tmp_path / "BENCHMARKS_quick.md").read_text().startswith("# Benchmarks")
    data = json.loads((tmp_path / "benchmarks_quick.json").read_text())
    assert data["ot"]["by_T"]["25"]["jax_ms_per_pair"]["median"] > 0
    assert all(v["median"] > 0 for v in data["render"]["jax_ms_per_frame"].values())
    assert all(v["median"] > 0 for v in data["round"]["ms"].values())
    assert data["ot"]["by_T"]["25"]["ott_solver_ms_per_pair"]["median"] > 0
    roof = data["encoder"]["roofline"]
    assert roof["peak_gflops"]["peak"] > 0 and 0 < roof["jax_fast"]["fwd_bwd"]["of_peak"]
    assert "### Roofline" in (tmp_path / "BENCHMARKS_quick.md").read_text()


@pytest.mark.slow
def test_bench_quick_other_scenes_seeds_devices_and_rot(tmp_path):
    from experiments.benchmarks.bench import ENV_TASKS, RENDER_TASKS, env_key, main, render_key
    scenes = [env_key(t) for t in ENV_TASKS[1:]] + [render_key(t) for t in RENDER_TASKS[1:]]
    main(["--quick", "--out", str(tmp_path), "--only", ",".join(scenes + ["seeds", "devices", "rot"])])
    data = json.loads((tmp_path / "benchmarks_quick.json").read_text())
    assert all(s in data for s in scenes)
    rot = data["rot"]["ms_per_update"]  # ROT, FISH on features, FISH with the encoder fine-tuned
    assert len(rot) == 3 and all(v["median"] > 0 for v in rot.values())
    assert data["seeds"]["by_S"]["2"]["vmapped_s"]["median"] > 0
    assert data["seeds"]["by_S"]["2"]["two_groups_on_threads_s"]["median"] > 0
    assert data["devices"]["phase1"]["two_devices_s"]["median"] > 0 or data["devices"]["cores"] < 2


def test_goal_status_and_kept_notes():
    from experiments.benchmarks.bench import NOTES_MARKER, goal_status, markdown
    res = {"machine": {"cpus": 2}, "ot": {"episodes": 1, "demos": 1, "dim": 2, "by_T": {"25": {
        "jax_ms_per_pair": {"median": 1.0, "min": 1.0, "max": 1.0}, "speedup_vs_pot": 31.0}}},
        "seeds": {"frames_per_seed": 1, "note": "x", "compile_single_s": 1.0, "by_S": {"8": {
            "vmapped_s": {"median": 9.0}, "sequential_s": {"median": 8.0}, "ratio_vmapped_over_sequential": 1.125,
            "two_groups_on_threads_s": {"median": 5.0}, "group_size": 4, "ratio_two_groups_over_sequential": 0.625}}}}
    lines = goal_status(res)
    assert any("OT >= 30x" in l and "**met**: 31.0x" in l for l in lines)
    assert any("8 vmapped" in l and "**not met**: 1.12x (as two vmapped groups of 4 on two threads: 0.62x)" in l
               for l in lines)
    text = markdown(res, "my notes\n")
    assert "| 8 | 9.00 | 8.00 | 1.12 | 5.00 (of 4) | 0.62 |" in text
    assert text.endswith(NOTES_MARKER + "\nmy notes\n")


def test_e2e_refuses_a_cache_dir_that_is_not_empty(tmp_path, capsys):
    import pytest
    from experiments.benchmarks.bench import main
    (tmp_path / "cache").mkdir()
    (tmp_path / "cache" / "x").write_text("warm")
    with pytest.raises(SystemExit) as e:
        main(["--e2e", "--cache-dir", str(tmp_path / "cache"), "--out", str(tmp_path)])
    assert e.value.code != 0 and "not empty" in capsys.readouterr().err
    assert not (tmp_path / "bench_e2e.json").exists()


def test_encoder_flops_agree_with_xlas_own_count():
    """The roofline's FLOPs per image (from the layer shapes) against XLA's cost analysis of
    the compiled encoder, forward and forward + backward (elementwise ops add under 1%)."""
    import jax
    import jax.numpy as jnp
    from experiments.benchmarks.bench_encoder import encoder_flops
    from fish_jax.encoder import Encoder
    enc, obs = Encoder(impl="conv"), jnp.zeros((2, 84, 84, 3), jnp.uint8)
    params = enc.init(jax.random.PRNGKey(0), obs)

    def xla_flops(fn):
        cost = jax.jit(fn).lower(params, obs).compile().cost_analysis()
        return (cost[0] if isinstance(cost, list) else cost)["flops"] / obs.shape[0]

    ours = encoder_flops()
    assert abs(xla_flops(enc.apply) / ours["fwd"] - 1) < 0.02
    assert abs(xla_flops(jax.grad(lambda p, o: enc.apply(p, o).sum())) / ours["fwd_bwd"] - 1) < 0.02
