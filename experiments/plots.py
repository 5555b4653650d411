"""Figures and media for a run: learning curve, OT reward vs success, placement map, GIF."""
from __future__ import annotations

import os

import numpy as np


METHOD_LABELS = {"fish": "FISH", "rot": "ROT", "rdac": "RDAC", "irl": "IRL from scratch"}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def learning_curve(history, path, method: str = "fish"):
    plt = _plt()
    frames = np.array([h["frames"][0] for h in history])
    succ = np.array([h["eval_success"] for h in history], float)  # [R, S]
    keep = ~np.isnan(succ).all(1)
    fig, ax = plt.subplots(figsize=(5, 3.2))
    f, s = frames[keep], succ[keep]
    for i in range(s.shape[1]):
        ax.plot(f, s[:, i], color="C0", alpha=0.25, lw=1)
    m, sd = s.mean(1), s.std(1)
    ax.plot(f, m, color="C0", lw=2, label=f"mean over {s.shape[1]} seeds")
    ax.fill_between(f, np.clip(m - sd, 0, 1), np.clip(m + sd, 0, 1), color="C0", alpha=0.2,
                    label="±1 std (clipped to [0, 1])")
    ax.set(xlabel="online frames", ylabel="eval success", ylim=(-0.05, 1.05), title=f"{METHOD_LABELS.get(method, method)} learning curve")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def reward_vs_success(history, path):
    plt = _plt()
    frames = np.array([h["frames"][0] for h in history])
    ret = np.array([h["episode_return"] for h in history]).mean(1)
    tr = np.array([h["train_success"] for h in history]).mean(1)
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.plot(frames, ret, color="C1", label="episode reward (unscaled, mean)")
    ax.set(xlabel="online frames", ylabel="reward per episode")
    ax2 = ax.twinx()
    ax2.plot(frames, tr, color="C2", label="training-episode success")
    ax2.set(ylabel="success", ylim=(-0.05, 1.05))
    fig.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def placement_map(placements, success, env, path):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4, 4))
    sc = ax.scatter(placements[:, 0], placements[:, 1], c=success, cmap="RdYlGn", vmin=0, vmax=1, s=90,
                    edgecolors="k", label="eval")
    ax.scatter(env.demo_placements[:, 0], env.demo_placements[:, 1], marker="*", s=160, c="k", label="demos")
    ax.set(xlim=(env.placement_low[0] - 0.01, env.placement_high[0] + 0.01),
           ylim=(env.placement_low[1] - 0.01, env.placement_high[1] + 0.01), aspect="equal",
           xlabel="x (m)", ylabel="y (m)", title="success per placement")
    fig.colorbar(sc, ax=ax, shrink=0.8, label="success (mean over seeds)")
    # Below the axes: inside, it hid the placements in its corner.
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def rollout_gif(frames, success, path, scale=2):
    """frames [E, T+1, H, W, C] of one seed -> a tiled GIF, a green/red border by outcome."""
    import imageio
    e, t1, h, w, _ = frames.shape
    cols = min(e, 5)
    rows = -(-e // cols)
    out = []
    for t in range(t1):
        canvas = np.zeros((rows * (h + 4), cols * (w + 4), 3), np.uint8)
        for i in range(e):
            r, c = divmod(i, cols)
            tile = np.zeros((h + 4, w + 4, 3), np.uint8)
            tile[:] = (40, 200, 40) if success[i] else (200, 40, 40)
            tile[2:-2, 2:-2] = frames[i, t, ..., -3:]
            canvas[r * (h + 4):(r + 1) * (h + 4), c * (w + 4):(c + 1) * (w + 4)] = tile
        out.append(np.repeat(np.repeat(canvas, scale, 0), scale, 1))
    imageio.mimsave(path, out, duration=0.15, loop=0)


def write_all(out, history, placements, ev, env, name="metrics", method="fish"):
    if history:
        learning_curve(history, os.path.join(out, "learning_curve.png"), method)
        reward_vs_success(history, os.path.join(out, "reward_vs_success.png"))
    placement_map(np.asarray(placements), ev["success"].mean(0), env, os.path.join(out, f"placements_{name}.png"))
    if "frames" in ev:  # not with --observation state (nothing is rendered)
        rollout_gif(ev["frames"][0], ev["success"][0], os.path.join(out, f"eval_rollouts_{name}.gif"))
