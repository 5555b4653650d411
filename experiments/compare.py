"""Compare run folders side by side: success with its 95% interval, and learning curves.

    python -m experiments.compare runs/peg_in_cup-fish runs/peg_in_cup_one_demo-fish
    python -m experiments.compare runs/* --plot compare.png

For each folder: its task, method and recipe (from config.json), the success on every
evaluation set it was evaluated on (metrics.json, metrics_<name>.json) as mean and
bootstrap 95% interval over seeds, and the reward check's pairwise accuracy.  With
history.json present, the mean eval success per round goes on one plot (`--plot`,
default compare.png in the current directory).
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import sys


def _load(path):
    with open(path) as f:
        return json.load(f)


def summarize(run_dir: str) -> dict:
    """One run folder -> {name, task, method, recipe, success: {set: (mean, lo, hi, seeds)},
    reward_check, curve: (frames, mean success) or None}.  Raises ValueError if it holds no metrics."""
    metrics = sorted(glob.glob(os.path.join(run_dir, "metrics*.json")))
    if not metrics:
        raise ValueError(f"{run_dir!r} holds no metrics*.json (not a finished run folder?)")
    cfg = _load(os.path.join(run_dir, "config.json")) if os.path.exists(os.path.join(run_dir, "config.json")) else {}
    success, reward_check = {}, None
    for path in metrics:
        m = _load(path)
        name = os.path.basename(path)[len("metrics"):-len(".json")].lstrip("_") or m.get("eval_placements", "fixed")
        lo, hi = m["success_ci95"]
        success[name] = (m["success_mean"], lo, hi, len(m["success_per_seed"]))
        rc = m.get("reward_check") or {}
        reward_check = reward_check if rc.get("pairwise_accuracy_mean") is None else rc["pairwise_accuracy_mean"]
    curve = None
    hist_path = os.path.join(run_dir, "history.json")
    if os.path.exists(hist_path):
        history = _load(hist_path)
        rows = [(h["frames"][0], sum(h["eval_success"]) / len(h["eval_success"])) for h in history
                if all(v == v for v in h["eval_success"])]  # rounds without an evaluation hold NaN
        curve = ([f for f, _ in rows], [s for _, s in rows]) if rows else None
    first = _load(metrics[0])
    return {"name": os.path.basename(os.path.normpath(run_dir)), "task": cfg.get("task", first.get("task")),
            "method": cfg.get("method", first.get("method")), "recipe": cfg.get("recipe", "fish"),
            "success": success, "reward_check": reward_check, "curve": curve}


def table(rows) -> str:
    """Plain-text table: one line per run, one column per evaluation set."""
    sets = sorted({s for r in rows for s in r["success"]}, key=lambda s: (s != "fixed", s))
    head = ["run", "task", "method", "recipe"] + sets + ["reward check"]
    lines = [head]
    for r in rows:
        cells = [r["name"], str(r["task"]), str(r["method"]), str(r["recipe"])]
        for s in sets:
            v = r["success"].get(s)
            cells.append("" if v is None else f"{v[0]:.2f} ({v[1]:.2f}..{v[2]:.2f}) n={v[3]}")
        cells.append("" if r["reward_check"] is None else f"{r['reward_check']:.3f}")
        lines.append(cells)
    widths = [max(len(line[i]) for line in lines) for i in range(len(head))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(line, widths)).rstrip() for line in lines)


def plot(rows, path: str) -> bool:
    """Mean eval success per round of every run with a history, on one figure; False if none has one."""
    curves = [(r["name"], r["curve"]) for r in rows if r["curve"]]
    if not curves:
        return False
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    for name, (frames, success) in curves:
        ax.plot(frames, success, marker="o", ms=3, label=name)
    ax.set(xlabel="online frames", ylabel="eval success (mean over seeds)", ylim=(-0.05, 1.05))
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.compare", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run folders (the --out of experiments.run)")
    p.add_argument("--plot", default="compare.png", help="learning curves on one figure (default: %(default)s)")
    args = p.parse_args(argv)
    try:
        rows = [summarize(d) for d in args.runs]
    except (ValueError, OSError, KeyError, json.JSONDecodeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(table(rows))
    if plot(rows, args.plot):
        print(f"learning curves: {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
