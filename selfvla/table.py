"""``selfvla table``: the paper's Table I reproduced in simulation, in one command.

Tasks {cpu, ram} x modes {selfvla, e2e} x policy rates {10 Hz, 30 Hz}, ``--trials`` episodes each on the
same held-out placements (one seed for every column), each column an evaluation of its own
(``selfvla.evaluate``: episode files, videos, ``eval_info.json``) in ``<out>/<task>-<mode>-<rate>/``.
One cell per rate runs both tasks and both modes (the planner process holds the end-to-end checkpoint
too). ``--with-paper8`` adds SELF-VLA with the planner trained on the paper's 8 fixed placements only.

Writes ``table.md`` (stages as rows, a column per rate and mode, as in the paper; the mean time of the
successful episodes), ``table.json``, and ``success.png`` (the success rate of each stage with its
Wilson 95% interval). ``--resume`` finishes an interrupted table without re-running finished episodes.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from selfvla.evaluate import STAGES, EvalDir, EvalInfo, EvalSpec, default_out, evaluate_columns, start_column

TASKS = ("cpu", "ram")
MODES = ("selfvla", "e2e")
RATES = (10, 30)
STAGE_NAMES = {"approaching": "Approaching", "disassembly": "Disassembly", "final_success": "Final success"}
MODE_NAMES = {"selfvla": "SELF-VLA", "e2e": "End-to-end", "paper8": "SELF-VLA, paper8 planner"}
# The paper's Table I, its best configuration per task (successes of 20; mean time of successes, s).
PAPER = {"cpu": {"selfvla": (17, 63.0), "e2e": (2, 136.0)}, "ram": {"selfvla": (12, 45.0), "e2e": (7, 50.0)}}


@dataclass
class Column:
    task: str
    mode: str  # selfvla, e2e or paper8 (SELF-VLA with the paper8 planner)
    hz: int
    spec: EvalSpec | None = None
    out: EvalDir | None = None
    info: EvalInfo | None = None

    @property
    def name(self) -> str:
        return f"{self.task}-{self.mode}-{self.hz}hz"

    @property
    def title(self) -> str:
        return f"{self.task.upper()} {MODE_NAMES[self.mode]} {self.hz} Hz"


def columns(with_paper8: bool, tasks=TASKS, modes=MODES, rates=RATES) -> list[Column]:
    cols = [Column(task, mode, hz) for hz in rates for task in tasks for mode in modes]
    if with_paper8:
        cols += [Column(task, "paper8", 10) for task in tasks]
    return cols


def _cell_args(args, hz: int, paper8: bool) -> argparse.Namespace:
    cell = argparse.Namespace(**vars(args))
    cell.hz, cell.knock_out, cell.stop_offset_mm, cell.planner = hz, False, 0.0, "torch"
    cell.planner_checkpoint = "planner_paper8_10hz" if paper8 else None
    return cell


def cell_groups(cols: list[Column]) -> dict[tuple[int, bool], list[Column]]:
    """The columns by the cell they run on: its rate, and whether its planner is the paper8 one."""
    groups: dict[tuple[int, bool], list[Column]] = {}
    for c in cols:
        groups.setdefault((c.hz, c.mode == "paper8"), []).append(c)
    return groups


def cell_text(info: EvalInfo, stage: str) -> str:
    s = info.aggregated.stages[stage]
    return f"{s.successes}/{s.trials}"


def table_markdown(cols: list[Column], trials: int, seed: int, wall_s: float) -> str:
    lines = [f"# Table I in simulation ({trials} trials per column, `selfvla table --trials {trials} --seed {seed}`)",
             "", "| Stage | " + " | ".join(c.title for c in cols) + " |",
             "|---|" + "---|" * len(cols)]
    for stage in STAGES:
        lines.append(f"| {STAGE_NAMES[stage]} | " + " | ".join(cell_text(c.info, stage) for c in cols) + " |")
    times = [c.info.aggregated.mean_success_time_s for c in cols]
    lines.append("| Mean time of successes (s) | " + " | ".join("-" if t is None else f"{t:.1f}" for t in times) + " |")
    lines += ["", "Wilson 95% intervals of the final success rate: "
              + "; ".join(f"{c.title} {list(c.info.aggregated.stages['final_success'].wilson95)}" for c in cols) + ".",
              "", "Failure categories (`services/supervisor/report.py`):", ""]
    for c in cols:
        cats = c.info.aggregated.categories
        lines.append(f"- {c.title}: " + (", ".join(f"{k} {v}" for k, v in sorted(cats.items())) or "none"))
    paper = "; ".join(f"{MODE_NAMES[m]} " + ", ".join(f"{t.upper()} {PAPER[t][m][0]}/20 in {PAPER[t][m][1]:.0f} s"
                                                  for t in TASKS) for m in MODES)
    lines += ["", f"The paper's Table I (real cell, best configuration per task, 20 trials): {paper}.",
              "", f"Wall time: {wall_s / 60:.1f} min, cells' start-up included (of this run: a resumed run's "
              "earlier episodes not counted).", ""]
    return "\n".join(lines)


def success_figure(cols: list[Column], path: Path) -> None:
    """Per task, the stages' success rates of every column, with Wilson 95% intervals."""
    tasks = [t for t in TASKS if any(c.task == t for c in cols)]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, len(tasks), figsize=(6.0 * len(tasks), 4.0), sharey=True, squeeze=False)
    axes = axes[0]
    for ax, task in zip(axes, tasks, strict=True):
        mine = [c for c in cols if c.task == task]
        width = 0.8 / max(1, len(mine))
        for k, c in enumerate(mine):
            stages = c.info.aggregated.stages
            rates = np.array([stages[s].pc / 100.0 for s in STAGES])
            low = rates - np.array([stages[s].wilson95[0] for s in STAGES])
            high = np.array([stages[s].wilson95[1] for s in STAGES]) - rates
            ax.bar(np.arange(len(STAGES)) + (k - (len(mine) - 1) / 2) * width, rates, width,
                   yerr=[low, high], capsize=3, label=f"{MODE_NAMES[c.mode]} {c.hz} Hz")
        ax.set_xticks(np.arange(len(STAGES)), [STAGE_NAMES[s] for s in STAGES])
        ax.set_title(task.upper())
        ax.set_ylim(0, 1.05)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("success rate (Wilson 95%)")
    axes[-1].legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _supervised_cell(cell_args, index: int):
    from selfvla.demo import running_cell

    return running_cell(cell_args, quiet=True, index=index)


def run_table(args, open_cell=None) -> int:
    """``open_cell(cell_args, index)``: a context manager yielding (session, cell) for a cell run with
    ``cell_args`` (default: the cell under supervisord, as `selfvla eval` runs it)."""
    from selfvla.demo import refuse_if_cells_up

    if open_cell is None:
        refuse_if_cells_up(range(args.cells))  # before the table's directories are made
        open_cell = _supervised_cell
    root = Path(args.out) if args.out else default_out("table")
    cols = columns(args.with_paper8, args.tasks, args.modes, args.rates)
    for c in cols:
        c.spec, c.out = start_column(_cell_args(args, c.hz, c.mode == "paper8"), c.task,
                                     "selfvla" if c.mode == "paper8" else c.mode, root / c.name, args.resume)
    print(f"table in {root}: {len(cols)} columns x {args.trials} trials", flush=True)
    t0 = time.monotonic()
    with tqdm(total=len(cols) * args.trials, desc="table", unit="ep") as bar:
        for (hz, paper8), group in cell_groups(cols).items():
            cell_args = _cell_args(args, hz, paper8)
            rows = evaluate_columns([(c.spec, c.out) for c in group], args.cells,
                                    lambda k, a=cell_args: open_cell(a, k), bar,
                                    film=args.videos >= 0)
            for c in group:
                c.info = c.out.write_summary(rows[c.out])
    wall = time.monotonic() - t0
    (root / "table.md").write_text(table_markdown(cols, args.trials, args.seed, wall), encoding="utf-8")
    (root / "table.json").write_text(json.dumps({c.name: c.info.model_dump(mode="json")["aggregated"] for c in cols},
                                                indent=2) + "\n", encoding="utf-8")
    success_figure(cols, root / "success.png")
    print((root / "table.md").read_text())
    print(f"written: {root / 'table.md'}, {root / 'success.png'}, one directory per column")
    return 0
