"""experiments.compare: run folders side by side and their learning curves on one plot."""
import json
import math
import os

from experiments import compare


def _run(path, task, method, per_seed, curve, recipe="fish"):
    os.makedirs(path)
    with open(os.path.join(path, "config.json"), "w") as f:
        json.dump({"task": task, "method": method, "recipe": recipe}, f)
    mean = sum(per_seed) / len(per_seed)
    with open(os.path.join(path, "metrics.json"), "w") as f:
        json.dump({"task": task, "method": method, "eval_placements": "fixed", "success_per_seed": per_seed,
                   "success_mean": mean, "success_ci95": [min(per_seed), max(per_seed)],
                   "reward_check": {"pairwise_accuracy_mean": 0.9}}, f)
    with open(os.path.join(path, "metrics_fresh20.json"), "w") as f:
        json.dump({"task": task, "method": method, "success_per_seed": per_seed, "success_mean": mean,
                   "success_ci95": [min(per_seed), max(per_seed)], "reward_check": {}}, f)
    with open(os.path.join(path, "history.json"), "w") as f:
        json.dump([{"frames": [200 * (r + 1)] * 2, "eval_success": s} for r, s in enumerate(curve)], f)


def test_compare_prints_each_run_and_plots_the_curves(tmp_path, capsys):
    a, b = str(tmp_path / "fish"), str(tmp_path / "paper")
    _run(a, "peg_in_cup", "fish", [1.0, 0.9], [[0.0, 0.1], [math.nan, math.nan], [0.9, 1.0]])
    _run(b, "peg_in_cup", "fish", [0.1, 0.0], [[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]], recipe="paper")
    out_png = str(tmp_path / "curves.png")
    assert compare.main([a, b, "--plot", out_png]) == 0
    text = capsys.readouterr().out.splitlines()
    assert text[0].split()[:4] == ["run", "task", "method", "recipe"] and "fresh20" in text[0]
    assert text[1].startswith("fish") and "0.95 (0.90..1.00) n=2" in text[1] and "0.900" in text[1]
    assert text[2].startswith("paper") and " paper " in text[2] and "0.05 (0.00..0.10)" in text[2]
    assert os.path.getsize(out_png) > 1000
    rows = [compare.summarize(a)]
    assert rows[0]["curve"] == ([200, 600], [0.05, 0.95])  # the round without an evaluation is skipped


def test_compare_refuses_a_folder_without_metrics(tmp_path, capsys):
    assert compare.main([str(tmp_path)]) == 2
    assert "holds no metrics" in capsys.readouterr().err
