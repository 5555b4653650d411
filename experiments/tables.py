"""`python -m experiments.tables`: the paper's tables in simulation, with intervals.

    python -m experiments.tables                        # every table, every task that exists, 5 seeds
    python -m experiments.tables --tables methods --tasks peg_in_cup
    python -m experiments.tables --list                 # the cells and their state, nothing run

Each cell is one row (a method, or FISH with an ablation's override) on one task: an
`experiments.run` run over the seeds on the task's fixed evaluation placements, in
`--runs/<task>/<row>`.  The matrix is resumable: a finished cell (its metrics.json made
with the same config) is read, never recomputed; an interrupted one resumes from its
checkpoint; a cell whose config.json or metrics.json cannot be read is reported by path,
and nothing runs unless `--recompute` asks for it to be run again.  A finished cell's
config.json and metrics.json (and its history.json) are also kept beside the tables, in
`--out/cells/<task>/<row>`, so that a checkout without the run folders reads them too.
Cells whose configs are equal are one run (FISH's row in the methods table
is the guided row of the guidance table), and every cell of a recipe shares the phase-1
cache (`--cache-dir`).  Cells skip the reward check and the media (`experiments.run`
gives both).

Writes TABLES.md, tables.csv (one line per cell, with its per-seed success) and one bar
chart per table into `--out`: each cell the mean success over seeds with its 95%
bootstrap interval and the paper's number beside it; per row, the mean and interquartile
mean over tasks x seeds with stratified-bootstrap intervals (experiments.stats).
`--tables`, `--tasks` and `--methods` choose what runs; the tables written show every
finished cell of every table and task all the same (`--quick`: its part alone).
"""
from __future__ import annotations

import argparse
import csv
import datetime
import json
import os
import re
import shutil
import subprocess
import sys
from typing import NamedTuple

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".jax_cache")))
os.environ.setdefault("MUJOCO_GL", "egl")

# The paper's nine tasks, by the names their envs take here (the ones not in envs.TASKS
# do not exist yet; a table covers those that do).
PAPER_TASKS = ("door_open", "drawer_open", "light_switch", "cube_flip", "bottle_cap", "bill_pick", "peg_in_cup",
               "bagel_flip", "key_insertion")
TASK_LABELS = {"door_open": "door", "drawer_open": "drawer", "light_switch": "light switch", "cube_flip": "cube flip",
               "bottle_cap": "bottle cap", "bill_pick": "bill pick", "peg_in_cup": "peg in cup",
               "bagel_flip": "bagel flip", "key_insertion": "key insertion", "peg_in_cup_one_demo": "peg in cup, 1 demo"}


def _paper(*values):
    return dict(zip(PAPER_TASKS, values))


class Row(NamedTuple):
    label: str
    method: str  # an experiments.run --method
    overrides: tuple = ()  # --set FIELD=VALUE strings on the fish recipe
    paper: dict = {}  # task -> the paper's success (10 trials; 5 on the Stretch tasks)
    missing: str = ""  # why the row cannot run here (nothing is run for it)


class Table(NamedTuple):
    key: str
    title: str
    source: str  # where the paper reports it
    paper_tasks: tuple  # the tasks the paper runs it on; peg-in-cup stands in while none exists
    rows: tuple


# No such weights can be downloaded here; a user's run them with --encoder-weights PATH
# (fish_jax.encoder_weights) on the task by experiments.run.
NEEDS_WEIGHTS = "needs your weights"
TABLES = {t.key: t for t in (
    Table("methods", "Success by method", "the paper's Table I", PAPER_TASKS, (
        Row("open-loop", "openloop", paper=_paper(.2, .2, .2, .1, .0, .2, .1, .1, .3)),
        Row("VINN (BC encoder)", "vinn", paper=_paper(.2, .2, .2, .1, .0, .1, .3, .3, .3)),
        Row("BC", "bc", paper=_paper(.2, .0, .0, .0, .0, .0, .5, .3, .3)),
        Row("ROT", "rot", paper=_paper(.0, .0, .6, .0, .0, .0, .5, .5, .6)),
        Row("RDAC", "rdac", paper=_paper(.0, .0, .0, .0, .0, .0, .4, .0, .0)),
        Row("FISH", "fish", paper=_paper(1., 1., 1., 1., 1., .8, .9, .9, .8)))),
    Table("guidance", "Offset guidance", "the paper's guidance figure; its numbers are in a plot only",
          ("bagel_flip", "bill_pick", "cube_flip"), (
        Row("guided", "fish", ("guidance=guided",)),
        Row("semi-guided", "fish", ("guidance=semi",)),
        Row("unguided", "fish", ("guidance=unguided",)))),
    Table("offset_reg", "Offset regularisation by the soft Q-filter", "the paper's Table II",
          ("bagel_flip", "bill_pick"), (
        Row("with (weight 0.03)", "fish", ("ddpg.offset_reg=0.03",), paper={"bagel_flip": .4, "bill_pick": .4}),
        Row("without (FISH)", "fish", (), paper={"bagel_flip": .9, "bill_pick": .8}))),
    Table("base", "FISH's base policy", "the paper's Table III", ("bagel_flip", "bill_pick"), (
        Row("IRL from scratch", "irl", paper={"bagel_flip": .0, "bill_pick": .0}),
        Row("open-loop", "fish", ("base=openloop",), paper={"bagel_flip": .1, "bill_pick": .8}),
        Row("BC", "fish", ("base=bc",), paper={"bagel_flip": .7, "bill_pick": .0}),
        Row("VINN (BC encoder)", "fish", ("base=vinn",), paper={"bagel_flip": .9, "bill_pick": .0}))),
    Table("pretrained", "Encoders pretrained on internet data", "the paper's Table IV", ("bagel_flip", "bill_pick"), (
        Row("ImageNet", "fish", paper={"bagel_flip": .0, "bill_pick": .0}, missing=NEEDS_WEIGHTS),
        Row("R3M", "fish", paper={"bagel_flip": .0, "bill_pick": .1}, missing=NEEDS_WEIGHTS),
        Row("MVP", "fish", paper={"bagel_flip": .3, "bill_pick": .0}, missing=NEEDS_WEIGHTS),
        Row("BC's own (FISH)", "fish", paper={"bagel_flip": .9, "bill_pick": .8}))),
    Table("encoder", "Fixed encoder and base-action conditioning", "the paper's Table V",
          ("bagel_flip", "bill_pick"), (
        Row("fixed, without the base action", "fish", ("ddpg.use_base_action=false",),
            paper={"bagel_flip": .6, "bill_pick": .1}),
        Row("fine-tuned online, with the base action", "fish", ("finetune_encoder=true",),
            paper={"bagel_flip": .9, "bill_pick": .0}),
        Row("fixed, with the base action (FISH)", "fish", (), paper={"bagel_flip": .9, "bill_pick": .8}))),
)}

ROW_METHODS = tuple(dict.fromkeys(r.method for t in TABLES.values() for r in t.rows))

# --quick: the tiny run of the test suite (tests/test_run.py), 2 seeds.
QUICK = ("frames=120", "parallel_envs=2", "bc_steps=5", "bc_batch=8", "seed_frames=40", "ddpg.hidden=32",
         "ddpg.batch_size=16")


def table_tasks(table: Table, available) -> tuple:
    """The tasks a table covers: every paper task that exists for the methods table; for an
    ablation, the paper's tasks for it that exist, else peg-in-cup."""
    have = [t for t in table.paper_tasks if t in available]
    if table.key == "methods":
        return tuple(have) + tuple(t for t in available if t not in PAPER_TASKS)
    return tuple(have) or ("peg_in_cup",)


def _slug(row: Row) -> str:
    parts = [row.method] + [re.sub(r"[^A-Za-z0-9.=_-]", "", o) for o in row.overrides]
    return "__".join(parts)


def _same_guidance_as_guided(overrides, env) -> tuple:
    """`overrides` with a guidance that gives the task's guided mask dropped (peg-in-cup's
    semi-guided mask is its guided one): equal masks, one run."""
    import numpy as np
    from experiments import common
    from fish_jax.train import offset_mask
    fns = common.env_fns(env)
    return tuple(o for o in overrides if not (o.startswith("guidance=") and np.array_equal(
        offset_mask(o.split("=", 1)[1], fns), offset_mask("guided", fns))))


class Cell(NamedTuple):
    table: str
    row: Row
    task: str
    argv: tuple  # experiments.run's flags, without --out and resume flags
    out: str
    record: dict  # the config record its run writes (experiments.pipeline.config_record)
    kept: str | None = None  # where its config.json and metrics.json are kept once finished


def _run_argv(row: Row, task: str, seeds: str, cache_dir: str, quick: bool, devices) -> list:
    argv = ["--task", task, "--method", row.method, "--seeds", seeds, "--cache-dir", cache_dir,
            "--skip-reward-check", "--no-media"] + (["--chunk", "1"] if quick else [])
    for o in (QUICK if quick else ()) + tuple(row.overrides):
        argv += ["--set", o]
    return argv + ([] if devices is None else ["--devices", str(devices)])


def plan(tables, tasks, seeds: str, runs_dir: str, cache_dir: str, quick: bool = False, devices=None,
         methods=None, kept_dir=None, read_only=()):
    """The cells of `tables` (keys of TABLES) on `tasks`, as {(table, row label, task): Cell or
    None for a row that cannot run or whose method is not in `methods` (None: all)}; cells
    with equal configs share one folder, the first one's in the order of every table
    (whichever tables are asked for).  A finished cell's results are kept under `kept_dir`
    (None: not kept) at the same relative path as its run folder.  The cells of the tasks in
    `read_only` are for reading finished runs only: their demos are neither loaded nor made
    (a finished cell is judged by its demos' source, which the scene defines)."""
    import envs
    from experiments import common, run
    from experiments.pipeline import build_config, config_record
    cells, by_record, made = {}, {}, {}
    for key in TABLES:  # every table, so that a cell's folder does not hang on the selection
        table = TABLES[key]
        for task in table_tasks(table, tasks):
            for row in table.rows:
                if row.missing or (methods is not None and row.method not in methods):
                    cells[(key, row.label, task)] = None
                    continue
                if task not in made:  # the env and its demos, once per task
                    env = envs.make(task)
                    made[task] = env, None if task in read_only else common.get_demos(env, None, cache_dir)
                env, demos = made[task]
                row = row._replace(overrides=_same_guidance_as_guided(row.overrides, env))
                argv = _run_argv(row, task, seeds, cache_dir, quick, devices)
                out = os.path.join(runs_dir, task, _slug(row))
                args = run.parse_args(argv + ["--out", out])
                cfg = build_config(args, env).for_env(common.env_fns(env))
                record = config_record(args, cfg, demos, common.demos_source(env, None, demos))
                out = by_record.setdefault(json.dumps(record, sort_keys=True), out)
                kept = None if kept_dir is None else os.path.join(kept_dir, os.path.relpath(out, runs_dir))
                cells[(key, row.label, task)] = Cell(key, row, task, tuple(argv), out, record, kept)
    return {k: c for k, c in cells.items() if k[0] in tables}


KEPT_FILES = ("config.json", "metrics.json")  # what a finished cell is
KEPT_TOO = ("history.json",)  # kept beside them where the run wrote it (its per-round curve)


METRICS_KEYS = ("success_per_seed", "success_mean", "success_ci95", "seeds")  # what a table reads


class CorruptCell(Exception):
    """A cell's config.json or metrics.json that cannot be read as a finished run's."""

    def __init__(self, path: str, why: str):
        super().__init__(f"{path}: {why}")
        self.path = path


def _read_json(path: str, keys=()) -> dict:
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CorruptCell(path, f"not readable as JSON ({e})") from None
    missing = [k for k in keys if not isinstance(data, dict) or k not in data]
    if not isinstance(data, dict) or missing:
        raise CorruptCell(path, f"lacks {', '.join(missing) or 'an object'}")
    return data


def _finished_in(folder, record) -> bool:
    """Whether `folder` holds a run finished with `record`'s config (CorruptCell if its files
    cannot be read)."""
    from experiments.pipeline import config_differences
    if folder is None or not all(os.path.exists(os.path.join(folder, f)) for f in KEPT_FILES):
        return False
    if config_differences(_read_json(os.path.join(folder, "config.json")), record):
        return False
    _read_json(os.path.join(folder, "metrics.json"), METRICS_KEYS)
    return True


def finished_folder(cell: Cell):
    """The folder holding the cell's results made with its config: its run folder, else its
    kept copy (which outlives the run folders: a fresh checkout reads it), else None."""
    return next((d for d in (cell.out, cell.kept) if _finished_in(d, cell.record)), None)


def cell_state(cell: Cell) -> tuple[str, CorruptCell | None]:
    """The cell's state: 'done' (metrics.json with this cell's config, in its run folder or
    kept), 'partial' (a checkpoint to resume), 'stale' (made with another config), 'corrupt'
    (a config.json or metrics.json that cannot be read) or 'todo'; with 'corrupt', the
    CorruptCell naming the file and why (else None)."""
    from experiments.pipeline import config_differences
    try:
        if finished_folder(cell) is not None:
            return "done", None
        config = os.path.join(cell.out, "config.json")
        if not os.path.exists(config):
            return "todo", None
        if config_differences(_read_json(config), cell.record):
            return "stale", None
    except CorruptCell as e:
        return "corrupt", e
    return ("partial" if os.path.exists(os.path.join(cell.out, "checkpoints", "latest")) else "todo"), None


def keep(cell: Cell) -> None:
    """Copy a finished run's config.json, metrics.json and history.json to the cell's kept folder."""
    if cell.kept is None or not _finished_in(cell.out, cell.record):
        return
    os.makedirs(cell.kept, exist_ok=True)
    for name in KEPT_FILES + KEPT_TOO:
        if os.path.exists(os.path.join(cell.out, name)):
            shutil.copyfile(os.path.join(cell.out, name), os.path.join(cell.kept, name))


def run_cell(cell: Cell, state: str) -> None:
    """Run or resume one cell in this process (compiled programs stay for the next, until
    the process holds so many that the kernel's limit on memory maps nears)."""
    from experiments import pipeline, run
    if pipeline.memory_maps_near_limit():
        pipeline.forget_compiled()
    flag = {"partial": ["--resume"], "stale": ["--overwrite"]}.get(state, ["--overwrite"])
    run.main(list(cell.argv) + ["--out", cell.out] + flag)


def read_cell(cell: Cell) -> dict:
    m = _read_json(os.path.join(finished_folder(cell), "metrics.json"), METRICS_KEYS)
    return {"per_seed": m["success_per_seed"], "mean": m["success_mean"], "ci95": m["success_ci95"],
            "seconds": m.get("timing_s", {}).get("total"), "seeds": m["seeds"]}


def _fmt(v: float) -> str:
    return f"{v:.2f}"


def summarize(cells, results) -> dict:
    """{table: {"tasks": [...], "rows": [{label, cells: {task: result | None}, paper, aggregate}]}}."""
    from experiments.stats import AGGREGATES, stratified_bootstrap_ci
    out = {}
    for key, table in TABLES.items():
        tasks = sorted({t for (k, _, t) in cells if k == key}, key=lambda t: (PAPER_TASKS + (t,)).index(t))
        if not tasks:
            continue
        rows = []
        for row in table.rows:
            per_task = {t: results.get((key, row.label, t)) for t in tasks}
            got = [r["per_seed"] for r in per_task.values() if r is not None]
            agg = {name: stratified_bootstrap_ci(got, fn) for name, fn in AGGREGATES.items()} if got else None
            rows.append({"label": row.label, "method": row.method, "overrides": list(row.overrides),
                         "missing": row.missing, "cells": per_task, "paper": {t: row.paper.get(t) for t in tasks},
                         "aggregate": agg, "tasks_covered": len(got)})
        out[key] = {"title": table.title, "source": table.source, "tasks": tasks, "rows": rows}
    return out


def markdown(summary, header: str) -> str:
    lines = ["# The paper's tables in simulation", "", header, ""]
    for key, t in summary.items():
        lines += [f"## {t['title']} ({t['source']})", ""]
        cols = [TASK_LABELS.get(x, x) for x in t["tasks"]] + ["mean over tasks", "IQM over tasks"]
        lines += ["| row | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
        for r in t["rows"]:
            cells = []
            for task in t["tasks"]:
                res, paper = r["cells"][task], r["paper"][task]
                ref = "" if paper is None else f" [{paper:.1f}]"
                if res is None:
                    cells.append((r["missing"] or "not run") + ref)
                else:
                    lo, hi = res["ci95"]
                    cells.append(f"{_fmt(res['mean'])} ({_fmt(lo)}–{_fmt(hi)}){ref}")
            # a row that misses tasks is aggregated over the ones it has, and says so
            part = "" if r["tasks_covered"] == len(t["tasks"]) else f", {r['tasks_covered']} of {len(t['tasks'])} tasks"
            for name in ("mean", "iqm"):
                a = (r["aggregate"] or {}).get(name)
                cells.append("" if a is None else f"{_fmt(a[0])} ({_fmt(a[1])}–{_fmt(a[2])}{part})")
            lines.append(f"| {r['label']} | " + " | ".join(cells) + " |")
        lines += ["", f"![{t['title']}](table_{key}.png)", ""]
    return "\n".join(lines)


def write_csv(summary, path: str) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["table", "row", "method", "overrides", "task", "seeds", "success_mean", "ci95_lo", "ci95_hi",
                    "paper", "success_per_seed", "seconds"])
        for key, t in summary.items():
            for r in t["rows"]:
                for task in t["tasks"]:
                    res, paper = r["cells"][task], r["paper"][task]
                    if res is None:
                        w.writerow([key, r["label"], r["method"], " ".join(r["overrides"]), task, "", "", "", "",
                                    "" if paper is None else paper, r["missing"] or "not run", ""])
                        continue
                    w.writerow([key, r["label"], r["method"], " ".join(r["overrides"]), task,
                                " ".join(map(str, res["seeds"])), f"{res['mean']:.4f}", f"{res['ci95'][0]:.4f}",
                                f"{res['ci95'][1]:.4f}", "" if paper is None else paper,
                                " ".join(f"{s:g}" for s in res["per_seed"]),
                                "" if res["seconds"] is None else f"{res['seconds']:.0f}"])


def bar_chart(table: dict, path: str) -> None:
    """Grouped bars, one group per row and one bar per task with its 95% interval; the
    paper's number as a black tick; rows that did not run are marked."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    rows, tasks = table["rows"], table["tasks"]
    width = 0.8 / len(tasks)
    fig, ax = plt.subplots(figsize=(max(4.5, 1.3 * len(rows) + 1.5), 3.4))
    for j, task in enumerate(tasks):
        xs = np.arange(len(rows)) - 0.4 + width * (j + 0.5)
        label = TASK_LABELS.get(task, task)
        for x, r in zip(xs, rows):
            res, paper = r["cells"][task], r["paper"][task]
            if res is None:
                ax.text(x, 0.02, "n/a", ha="center", va="bottom", fontsize=6, rotation=90)
            else:
                lo, hi = res["ci95"]
                ax.bar(x, res["mean"], width, color=f"C{j}", label=label,
                       yerr=[[res["mean"] - lo], [hi - res["mean"]]], capsize=2, ecolor="0.3")
                label = None  # one legend entry per task
            if paper is not None:
                ax.plot([x - width / 2, x + width / 2], [paper, paper], color="k", lw=1.5)
    ax.plot([], [], color="k", lw=1.5, label="paper")
    ax.set_xticks(np.arange(len(rows)), [r["label"] for r in rows], fontsize=7, rotation=15, ha="right")
    ax.set(ylabel="success (95% CI over seeds)", ylim=(0, 1.08), title=table["title"])
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=os.path.dirname(__file__), timeout=10).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _with_the_rest(cells, keys, tasks, methods, seeds, args, cache_dir) -> dict:
    """`cells` and beside them every other cell of every table and task, for the tables to
    show every finished cell whatever part of the matrix ran (a part does not overwrite the
    rest); the others are read only (no demos made)."""
    import envs
    if list(keys) == list(TABLES) and tasks == tuple(envs.TASKS) and methods is None:
        return cells
    shown = plan(list(TABLES), tuple(envs.TASKS), seeds, args.runs, cache_dir, False, args.devices,
                 kept_dir=os.path.join(args.out, "cells"), read_only=tuple(envs.TASKS))
    for key, c in cells.items():  # the selection's (an ablation on peg-in-cup, where its tasks were left out)
        if c is not None or key not in shown:
            shown[key] = c
    return shown


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(prog="python -m experiments.tables", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tables", default=",".join(TABLES), help="comma list of: %(default)s")
    p.add_argument("--tasks", default=None, help="comma list of tasks (default: every task that exists)")
    p.add_argument("--methods", default=None, help=f"comma list of the rows' methods to run (default: all; "
                                                   f"of {', '.join(ROW_METHODS)})")
    p.add_argument("--seeds", default="5", help="as experiments.run's --seeds (default: %(default)s)")
    p.add_argument("--out", default=os.path.join("results", "tables"), help="TABLES.md, tables.csv and the charts "
                                                                           "(default: %(default)s)")
    p.add_argument("--runs", default=os.path.join("runs", "tables"), help="the cells' run folders (default: %(default)s)")
    p.add_argument("--cache-dir", default=None, help="demos and phase-1 encoders, shared by the cells (default: ./cache)")
    p.add_argument("--devices", type=int, default=None, help="as experiments.run's --devices")
    p.add_argument("--quick", action="store_true", help="the test suite's tiny runs: 2 seeds, a few frames "
                                                       "(numbers meaningless; the harness only)")
    p.add_argument("--list", action="store_true", help="print the cells and their state, run nothing")
    p.add_argument("--no-run", action="store_true", help="write the tables from the finished cells only; "
                                                        "the others show as not run")
    p.add_argument("--recompute", action="store_true", help="run again the cells whose config.json or "
                                                           "metrics.json cannot be read (otherwise reported, "
                                                           "and nothing runs)")
    args = p.parse_args(argv)
    from experiments.devices import DeviceError, configure
    try:  # before anything starts JAX's backend (a task's MJX model does)
        configure(args.devices)
    except DeviceError as e:
        p.error(str(e))
    import envs
    from experiments import common
    keys = [k for k in args.tables.split(",") if k]
    bad = [k for k in keys if k not in TABLES]
    if bad or not keys:
        p.error(f"--tables: unknown {', '.join(bad) or '(none given)'}; valid: {', '.join(TABLES)}")
    tasks = tuple(envs.TASKS) if args.tasks is None else tuple(t for t in args.tasks.split(",") if t)
    bad = [t for t in tasks if t not in envs.TASKS]
    if bad or not tasks:
        p.error(f"--tasks: unknown {', '.join(bad) or '(none given)'}; valid: {', '.join(envs.TASKS)}")
    methods = None if args.methods is None else tuple(m for m in args.methods.split(",") if m)
    bad = [m for m in methods or () if m not in ROW_METHODS]
    if bad or methods == ():
        p.error(f"--methods: unknown {', '.join(bad) or '(none given)'}; valid: {', '.join(ROW_METHODS)}")
    seeds = "2" if args.quick and args.seeds == "5" else args.seeds
    cache_dir = args.cache_dir or common.DEFAULT_CACHE
    try:
        cells = plan(keys, tasks, seeds, args.runs, cache_dir, args.quick, args.devices, methods,
                     kept_dir=os.path.join(args.out, "cells"))
    except SystemExit as e:  # experiments.run refused a cell's flags (its message is printed)
        sys.exit(e.code)
    todo, problems = {}, {}  # by run folder: (cell, state); a corrupt cell's CorruptCell
    for c in {c.out: c for c in cells.values() if c is not None}.values():
        state, problems[c.out] = cell_state(c)
        todo[c.out] = (c, state)
    if args.list:
        for (key, label, task), c in cells.items():
            missing = next(r.missing for r in TABLES[key].rows if r.label == label)
            state = (f"cannot run: {missing}" if missing else "not run (--methods)") if c is None \
                else f"corrupt  {problems[c.out]}" if todo[c.out][1] == "corrupt" \
                else f"{todo[c.out][1]:8s} {finished_folder(c) or c.out}"
            print(f"{key:11s} {label:40s} {task:20s} {state}")
        return {}
    corrupt = [c for c, s in todo.values() if s == "corrupt"]
    for c in corrupt:
        print(f"[tables] corrupt cell result: {problems[c.out]}", file=sys.stderr)
    if corrupt and not (args.recompute or args.no_run):
        print(f"[tables] nothing was run: pass --recompute to run the {len(corrupt)} corrupt cell(s) again",
              file=sys.stderr)
        sys.exit(1)
    unfinished = [(c, s) for c, s in todo.values() if s != "done"]
    runs = [] if args.no_run else unfinished
    print(f"[tables] {len(todo)} run(s) for {len(cells)} cell(s): {len(todo) - len(unfinished)} done, "
          f"{len(unfinished)} {'not finished (--no-run: shown as not run)' if args.no_run else 'to run'}",
          file=sys.stderr, flush=True)
    for i, (c, state) in enumerate(runs):
        extra = " ".join(c.row.overrides)
        print(f"[tables] {i + 1}/{len(runs)}: {c.row.method} on {c.task}{' (' + extra + ')' if extra else ''}"
              f"{' (resumed)' if state == 'partial' else ''} -> {c.out}", file=sys.stderr, flush=True)
        try:
            run_cell(c, state)
        except SystemExit as e:
            if e.code:
                what = "was interrupted" if e.code == 130 else "failed (above)"
                print(f"[tables] the cell {c.out} {what}; finished cells are kept: the same command continues",
                      file=sys.stderr)
                sys.exit(e.code)
        keep(c)
    for c, state in todo.values():  # cells finished by an earlier call (those run above are kept)
        if state == "done":
            keep(c)
    shown = cells if args.quick else _with_the_rest(cells, keys, tasks, methods, seeds, args, cache_dir)
    done = {c.out for c in shown.values() if c is not None and cell_state(c)[0] == "done"}  # the others: not run
    results = {k: read_cell(c) for k, c in shown.items() if c is not None and c.out in done}
    summary = summarize(shown, results)
    os.makedirs(args.out, exist_ok=True)
    n_seeds = len(next(iter(results.values()))["per_seed"]) if results else 0
    cell_seconds = {shown[k].out: r["seconds"] or 0 for k, r in results.items()}  # a shared run once
    command = " ".join(["python -m experiments.tables"] + list(argv if argv is not None else sys.argv[1:]))
    header = (f"Made by `{command}`"
              f" on {datetime.date.today().isoformat()}, commit {_commit()}, {common.machine().get('cpu', '')}."
              f"{' **--quick: tiny runs, the numbers mean nothing.**' if args.quick else ''}\n\n"
              f"Each cell: the mean success over {n_seeds} seeds (each seed's success over the task's "
              f"fixed evaluation placements) with its 95% bootstrap interval, and in brackets the paper's number "
              f"(10 trials on the robot, 5 on the Stretch). Per row, over tasks x seeds: the mean and the "
              f"interquartile mean (IQM) with stratified-bootstrap 95% intervals. Cells with equal configs are one "
              f"run, read from its folder, or from its copy in cells/ here (its config.json and metrics.json say how it was made). The runs' wall time, phase 1 included where it was not cached: "
              f"{sum(cell_seconds.values()) / 60:.1f} min over {len(cell_seconds)} run(s).")
    with open(os.path.join(args.out, "TABLES.md"), "w") as f:
        f.write(markdown(summary, header) + "\n")
    write_csv(summary, os.path.join(args.out, "tables.csv"))
    for key, t in summary.items():
        bar_chart(t, os.path.join(args.out, f"table_{key}.png"))
    print(f"tables: {os.path.join(args.out, 'TABLES.md')}, tables.csv and {len(summary)} chart(s)")
    return summary


if __name__ == "__main__":
    main()
