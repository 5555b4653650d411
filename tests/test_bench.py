"""`python -m experiments.bench --quick` runs every benchmark at a small size, so the harness cannot rot."""
import json


def test_bench_quick(tmp_path):
    from experiments.bench import main
    res = main(["--quick", "--out", str(tmp_path)])
    for name in ("render", "env", "ot", "encoder", "seeds", "round"):
        assert name in res
    assert (tmp_path / "BENCHMARKS_quick.md").read_text().startswith("# Benchmarks")
    data = json.loads((tmp_path / "benchmarks_quick.json").read_text())
    assert data["ot"]["by_T"]["25"]["jax_ms_per_pair"]["median"] > 0
    assert all(v["median"] > 0 for v in data["render"]["jax_ms_per_frame"].values())
    assert data["seeds"]["by_S"]["2"]["vmapped_s"]["median"] > 0
    assert all(v["median"] > 0 for v in data["round"]["ms"].values())
    assert data["ot"]["by_T"]["25"]["ott_solver_ms_per_pair"]["median"] > 0
