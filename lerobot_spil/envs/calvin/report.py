"""``lerobot-spil-report``: the paper's Table I row from ``lerobot-eval`` output.

With ``--env.type=calvin_*`` (protocol ``lh_mtlc``) every ``lerobot-eval`` episode is one chain and its
``sum_reward`` is the number of instructions completed in a row (0–5). The row gives, for k = 1…5, the share
of chains with at least k instructions done, and the average length (mean of ``sum_reward``, CALVIN's
``avg_seq_len``). Given several eval directories (e.g. three training seeds), each cell is
"mean% (std)" over them, as in the paper.

    lerobot-spil-report outputs/eval/spil_d [more dirs ...] [--method SPIL] [--split "D -> D"]
    lerobot-spil-report --row "SPIL=eval/spil_s0,eval/spil_s1" --row "HULC=eval/hulc_s0" --split "D -> D"
    lerobot-spil-report outputs/eval/open_drawer outputs/eval/stack_block --single-task

``--row METHOD=DIR[,DIR...]`` (repeatable) gives a Table I block with one row per method, each over its own runs.

``--curve METHOD=STEPS:DIR[,STEPS:DIR...]`` (repeatable) gives the learning curve instead: average length and
1-instruction success against training steps, one line per method, as ``calvin_curve.{json,md,png}``. Error bars
are the standard error of the mean chain length (the std over runs where a step has several)::

    lerobot-spil-report --curve "SPIL=8000:eval/s8k,16000:eval/s16k" --curve "HULC=8000:eval/h8k" --out curves

Below the table, as CALVIN's evaluation prints it, the success rate of each task over the times a chain asked
for it (a chain asks for its subtasks in order until the first failure). Episode ``k`` of an ``lh_mtlc`` eval
plays chain ``k % num_chains`` of :func:`chains.sample_chains` (``--num-chains``/``--chain-seed``, default the
official 1000; ``--chain-tasks`` when the eval drew its chains from a task subset), which is how the report knows
each episode's tasks.

Writes ``calvin_report.json`` and ``calvin_report.md`` into the (first) eval directory, or ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from lerobot_spil.envs.calvin.chains import CHAIN_LENGTH, NUM_CALVIN_CHAINS, Chain, sample_chains
from lerobot_spil.envs.calvin.tasks import split_task_list

LH_MTLC = "lh_mtlc"  # lerobot-eval's task group of chain evaluations (CalvinEnvConfig.task)

EVAL_INFO = "eval_info.json"


@dataclass
class ChainResults:
    """Table I numbers of one evaluation run."""

    source: str  # the eval_info.json they come from
    n_chains: int
    success_rates: list[float]  # k = 1..5: fraction of chains with >= k instructions done in a row
    avg_len: float  # mean chain length (0..5)


def read_eval_info(path: str | Path) -> tuple[Path, dict[str, list[float]]]:
    """The ``eval_info.json`` (path or its directory) and its per-episode ``sum_reward`` lists by task group."""
    path = Path(path)
    if path.is_dir():
        path = path / EVAL_INFO
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} does not exist: expected the {EVAL_INFO} that lerobot-eval writes into its output dir"
        )
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from e
    per_task = info.get("per_task") if isinstance(info, dict) else None
    if not isinstance(per_task, list) or not per_task:
        raise ValueError(f"{path}: expected a non-empty 'per_task' list (lerobot-eval's eval_info.json layout)")
    groups: dict[str, list[float]] = {}
    for i, entry in enumerate(per_task):
        rewards = entry.get("metrics", {}).get("sum_rewards") if isinstance(entry, dict) else None
        if not isinstance(rewards, list):
            raise ValueError(f"{path}: per_task[{i}] has no 'metrics.sum_rewards' list")
        groups.setdefault(str(entry.get("task_group", LH_MTLC)), []).extend(rewards)
    return path, groups


def chain_lengths_from_eval_info(path: str | Path) -> np.ndarray:
    """Per-episode chain lengths (``sum_reward``) of an LH-MTLC ``eval_info.json`` or of the directory holding it."""
    path, groups = read_eval_info(path)
    singles = sorted(set(groups) - {LH_MTLC})
    if singles:
        raise ValueError(
            f"{path}: task group(s) {singles} are single-task evaluations, not LH-MTLC chains "
            "(use --single-task for their success rates)"
        )
    arr = np.asarray(groups[LH_MTLC], dtype=float)
    if arr.size == 0:
        raise ValueError(f"{path}: no episodes in 'metrics.sum_rewards'")
    bad = [x for x in arr.tolist() if not (math.isfinite(x) and 0 <= x <= CHAIN_LENGTH and float(x).is_integer())]
    if bad:
        raise ValueError(
            f"{path}: sum_reward values {bad[:5]} are not chain lengths 0..{CHAIN_LENGTH}; "
            "was this an lh_mtlc evaluation of a calvin env?"
        )
    return arr.astype(int)


def chain_results(lengths: np.ndarray, source: str = "") -> ChainResults:
    """Success rate of 1..5 instructions in a row and average length of a set of chain lengths."""
    lengths = np.asarray(lengths)
    rates = [float(np.mean(lengths >= k)) for k in range(1, CHAIN_LENGTH + 1)]
    return ChainResults(source=source, n_chains=int(lengths.size), success_rates=rates, avg_len=float(lengths.mean()))


def subtask_success(lengths: np.ndarray, chains: list[Chain]) -> dict[str, tuple[int, int]]:
    """Per task: (times done, times asked) over chains whose episode ``k`` played ``chains[k % len(chains)]``.

    A chain of length ``L`` did its first ``L`` tasks and failed task ``L + 1`` (if ``L`` < 5); later tasks
    were never asked for, so they count neither way (CALVIN's per-task success rates).
    """
    counts: dict[str, list[int]] = {}
    for k, length in enumerate(np.asarray(lengths, dtype=int).tolist()):
        tasks = chains[k % len(chains)].tasks
        for i, task in enumerate(tasks[: min(length + 1, len(tasks))]):
            done_tried = counts.setdefault(task, [0, 0])
            done_tried[0] += int(i < length)
            done_tried[1] += 1
    return {t: (d, n) for t, (d, n) in sorted(counts.items())}


def subtask_table(rows: list[tuple[str, list[np.ndarray]]], chains: list[Chain]) -> dict:
    """Per-task success (done / asked, pooled over each method's runs) with one column per method."""
    per_method = {}
    for method, runs in rows:
        pooled: dict[str, list[int]] = {}
        for lengths in runs:
            for task, (d, n) in subtask_success(lengths, chains).items():
                acc = pooled.setdefault(task, [0, 0])
                acc[0] += d
                acc[1] += n
        per_method[method] = {t: {"done": d, "asked": n} for t, (d, n) in pooled.items()}
    tasks = sorted({t for m in per_method.values() for t in m})
    lines = ["| Task | " + " | ".join(per_method) + " |", "|---|" + "---|" * len(per_method)]
    for t in tasks:
        cells = []
        for m in per_method.values():
            c = m.get(t)
            cells.append(f"{100 * c['done'] / c['asked']:.0f}% ({c['done']}/{c['asked']})" if c else "–")
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    return {"per_task": per_method, "markdown": "\n".join(lines) + "\n"}


def _cell(values: list[float], percent: bool) -> str:
    scale, unit, digits = (100.0, "%", 1) if percent else (1.0, "", 2)
    mean = float(np.mean(values)) * scale
    text = f"{mean:.{digits}f}{unit}"
    if len(values) > 1:
        text += f" ({float(np.std(values)) * scale:.{digits}f})"
    return text


TABLE_HEADER = "| Method | Train → Test | " + " | ".join(str(k) for k in range(1, CHAIN_LENGTH + 1)) + " | Avg. Len. |"
TABLE_SEP = "|" + "---|" * (CHAIN_LENGTH + 3)


def table_row(runs: list[ChainResults], method: str, split: str) -> dict:
    """The Table I row (mean and std over runs) as a dict and as a markdown table."""
    rates = np.array([r.success_rates for r in runs])  # (runs, 5)
    lens = [r.avg_len for r in runs]
    cells = [_cell(rates[:, k].tolist(), percent=True) for k in range(CHAIN_LENGTH)] + [_cell(lens, percent=False)]
    line = f"| {method} | {split} | " + " | ".join(cells) + " |"
    markdown = f"{TABLE_HEADER}\n{TABLE_SEP}\n{line}\n"
    return {
        "method": method,
        "split": split,
        "n_runs": len(runs),
        "n_chains": [r.n_chains for r in runs],
        "success_rate_mean": rates.mean(axis=0).tolist(),
        "success_rate_std": rates.std(axis=0).tolist(),
        "avg_len_mean": float(np.mean(lens)),
        "avg_len_std": float(np.std(lens)),
        "cells": cells,
        "runs": [asdict(r) for r in runs],
        "line": line,
        "markdown": markdown,
    }


def parse_row_spec(spec: str) -> tuple[str, list[str]]:
    """``METHOD=DIR[,DIR...]`` → (method, dirs); a clear error for anything else."""
    method, sep, dirs = spec.partition("=")
    paths = [d for d in dirs.split(",") if d]
    if not sep or not method.strip() or not paths:
        raise ValueError(f"--row {spec!r}: expected METHOD=DIR[,DIR...], e.g. --row 'SPIL=eval/s0,eval/s1'")
    return method.strip(), paths


def table_block(rows: list[tuple[str, list[ChainResults]]], split: str) -> dict:
    """Table I with one row per (method, its runs): each row's cells are mean (std) over its own runs."""
    built = [table_row(runs, method, split) for method, runs in rows]
    markdown = "\n".join([TABLE_HEADER, TABLE_SEP] + [r["line"] for r in built]) + "\n"
    return {"split": split, "rows": built, "n_chains": [n for r in built for n in r["n_chains"]], "markdown": markdown}


def single_task_table(eval_dirs: list[str]) -> dict:
    """Success rate per task of single-task evaluations (``--env.task=<task>``), over all given runs."""
    per_task: dict[str, list[float]] = {}
    for d in eval_dirs:
        path, groups = read_eval_info(d)
        if LH_MTLC in groups:
            raise ValueError(f"{path}: an LH-MTLC evaluation; leave out --single-task for its Table I row")
        for task, rewards in groups.items():
            bad = [x for x in rewards if x not in (0, 1)]
            if bad:
                raise ValueError(f"{path}: task {task!r} has sum_reward values {bad[:5]}, expected 0 or 1")
            per_task.setdefault(task, []).extend(rewards)
    rows = {t: {"n_episodes": len(r), "success_rate": float(np.mean(r))} for t, r in sorted(per_task.items())}
    lines = ["| Task | Episodes | Success |", "|---|---|---|"]
    lines += [f"| {t} | {v['n_episodes']} | {100 * v['success_rate']:.1f}% |" for t, v in rows.items()]
    return {"tasks": rows, "markdown": "\n".join(lines) + "\n"}


def _write_atomic(path: Path, text: str | bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    if isinstance(text, bytes):
        tmp.write_bytes(text)
    else:
        tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _write_outputs(out: Path, files: dict[str, str | bytes], what: str) -> str | None:
    """Writes each file into ``out`` atomically; the error message (naming ``what``) when that fails, else None."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        for name, content in files.items():
            _write_atomic(out / name, content)
    except OSError as e:
        return f"cannot write the {what} into {out} ({e})"
    return None


def parse_curve_spec(spec: str) -> tuple[str, list[tuple[int, str]]]:
    """``METHOD=STEPS:DIR[,STEPS:DIR...]`` → (method, [(steps, dir)]); a clear error for anything else."""
    method, sep, points = spec.partition("=")
    parsed = [p.partition(":") for p in points.split(",") if p]
    if (
        not sep
        or not method.strip()
        or not parsed
        or any(not c or not d or not s.strip().isdigit() for s, c, d in parsed)
    ):
        raise ValueError(
            f"--curve {spec!r}: expected METHOD=STEPS:DIR[,STEPS:DIR...] with integer training steps, "
            "e.g. --curve 'SPIL=8000:eval/s8k,16000:eval/s16k'"
        )
    return method.strip(), [(int(s), d) for s, _, d in parsed]


def learning_curve(curves: list[tuple[str, list[tuple[int, np.ndarray]]]]) -> dict:
    """Average length and 1-instruction success per training step and method (mean over a step's runs).

    The error of a point is the standard error of its mean chain length for one run, the std over runs for several.
    """
    methods = {}
    for method, points in curves:
        by_step: dict[int, list[np.ndarray]] = {}
        for steps, lengths in points:
            by_step.setdefault(steps, []).append(np.asarray(lengths))
        rows = []
        for steps, runs in sorted(by_step.items()):
            lens = [float(r.mean()) for r in runs]
            err = float(np.std(lens)) if len(runs) > 1 else float(runs[0].std(ddof=1) / math.sqrt(runs[0].size))
            rows.append(
                {
                    "steps": steps,
                    "n_runs": len(runs),
                    "n_chains": [int(r.size) for r in runs],
                    "avg_len": float(np.mean(lens)),
                    "avg_len_err": err if math.isfinite(err) else 0.0,
                    "first_success": float(np.mean([np.mean(r >= 1) for r in runs])),
                }
            )
        methods[method] = rows
    lines = ["| Method | Steps | Chains | 1 | Avg. Len. |", "|---|---:|---:|---:|---|"]
    for method, rows in methods.items():
        for r in rows:
            chains = "+".join(str(n) for n in r["n_chains"])
            lines.append(
                f"| {method} | {r['steps']} | {chains} | {100 * r['first_success']:.1f}% "
                f"| {r['avg_len']:.2f} ± {r['avg_len_err']:.2f} |"
            )
    return {"methods": methods, "markdown": "\n".join(lines) + "\n"}


def plot_learning_curve(curve: dict) -> bytes:
    """The learning curve as PNG bytes: average length (left) and 1-instruction success (right) against steps."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    fig, (ax_len, ax_first) = plt.subplots(1, 2, figsize=(9.6, 3.8))
    all_steps = sorted({r["steps"] for rows in curve["methods"].values() for r in rows})
    for method, rows in curve["methods"].items():
        steps = [r["steps"] for r in rows]
        ax_len.errorbar(
            steps,
            [r["avg_len"] for r in rows],
            yerr=[r["avg_len_err"] for r in rows],
            marker="o",
            capsize=3,
            label=method,
        )
        ax_first.plot(steps, [100 * r["first_success"] for r in rows], marker="o", label=method)
    ax_len.set(xlabel="training steps", ylabel="Avg. Len. (instructions in a row)", title="LH-MTLC average length")
    ax_first.set(xlabel="training steps", ylabel="chains with >= 1 instruction done (%)", title="first instruction")
    for ax in (ax_len, ax_first):
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0)
        if len(all_steps) <= 8:  # ticks at the evaluated checkpoints
            ax.set_xticks(all_steps)
        else:
            ax.xaxis.set_major_locator(MaxNLocator(8, integer=True))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1000:g}k" if x >= 1000 else f"{x:g}"))
        ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="lerobot-spil-report", description=__doc__.split("\n\n")[0])
    parser.add_argument("eval_dirs", nargs="*", help="lerobot-eval output dir(s) (or their eval_info.json)")
    parser.add_argument(
        "--row",
        action="append",
        default=[],
        metavar="METHOD=DIR[,DIR...]",
        help="one Table I row per method over its eval dirs (repeatable); replaces the positional dirs",
    )
    parser.add_argument(
        "--curve",
        action="append",
        default=[],
        metavar="METHOD=STEPS:DIR[,STEPS:DIR...]",
        help="learning curve of a method over its checkpoints' eval dirs (repeatable); writes calvin_curve.*",
    )
    parser.add_argument("--method", default="policy", help="row label (default: policy)")
    parser.add_argument("--split", default="D → D", help="Train → Test column (default: D → D)")
    parser.add_argument("--out", default=None, help="directory for calvin_report.{json,md} (default: first eval dir)")
    parser.add_argument("--num-chains", type=int, default=NUM_CALVIN_CHAINS, help="the eval's --env.num_chains")
    parser.add_argument("--chain-seed", type=int, default=0, help="the eval's --env.chain_seed")
    parser.add_argument(
        "--chain-tasks", default=None, help="the eval's --env.chain_tasks (comma-separated), if it had one"
    )
    parser.add_argument(
        "--single-task", action="store_true", help="success rate per task of single-task evals (--env.task=<task>)"
    )
    args = parser.parse_args(argv)
    if args.curve:
        if args.row or args.eval_dirs or args.single_task:
            parser.error("--curve takes its eval dirs in its own specs; leave out --row, --single-task and eval dirs")
        return _curve_main(args)
    if bool(args.row) == bool(args.eval_dirs):
        parser.error("give either eval dirs (one row, --method) or one or more --row METHOD=DIR[,DIR...]")
    if args.row and args.single_task:
        parser.error("--row builds LH-MTLC rows; --single-task takes eval dirs")
    try:
        if args.single_task:
            row = single_task_table(args.eval_dirs)
        else:
            specs = [parse_row_spec(r) for r in args.row] if args.row else [(args.method, args.eval_dirs)]
            lengths = {d: chain_lengths_from_eval_info(d) for _, dirs in specs for d in dirs}
            runs = [(m, [chain_results(lengths[d], source=str(d)) for d in dirs]) for m, dirs in specs]
            row = table_block(runs, args.split) if args.row else table_row(runs[0][1], args.method, args.split)
            chain_tasks = None if args.chain_tasks is None else split_task_list(args.chain_tasks)
            chains = sample_chains(args.num_chains, args.chain_seed, progress=False, tasks=chain_tasks)
            tasks = subtask_table([(m, [lengths[d] for d in dirs]) for m, dirs in specs], chains)
            row["subtasks"] = tasks["per_task"]
            row["markdown"] += "\nSuccess per task (done / asked in the chains):\n\n" + tasks["markdown"]
    except (FileNotFoundError, ValueError) as e:
        print(f"lerobot-spil-report: error: {e}", file=sys.stderr)
        return 2
    first = Path(args.eval_dirs[0] if args.eval_dirs else parse_row_spec(args.row[0])[1][0])
    out = Path(args.out) if args.out else (first if first.is_dir() else first.parent)
    error = _write_outputs(out, {"calvin_report.json": json.dumps(row, indent=2) + "\n",
                                 "calvin_report.md": row["markdown"]}, "report")  # fmt: skip
    if error:
        print(f"lerobot-spil-report: error: {error}", file=sys.stderr)
        return 2
    if args.single_task:
        print("Single-task evaluation, success per task:")
    else:
        n = ", ".join(str(c) for c in row["n_chains"])
        print(f"LH-MTLC, no. instructions in a row ({n} chains{' per run' if len(row['n_chains']) > 1 else ''}):")
    print(row["markdown"], end="")
    print(f"written: {out / 'calvin_report.json'}, {out / 'calvin_report.md'}")
    return 0


def _curve_main(args: argparse.Namespace) -> int:
    try:
        specs = [parse_curve_spec(c) for c in args.curve]
        curve = learning_curve([(m, [(s, chain_lengths_from_eval_info(d)) for s, d in pts]) for m, pts in specs])
    except (FileNotFoundError, ValueError) as e:
        print(f"lerobot-spil-report: error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path(specs[0][1][0][1]).parent
    files = {"calvin_curve.json": json.dumps(curve, indent=2) + "\n", "calvin_curve.md": curve["markdown"],
             "calvin_curve.png": plot_learning_curve(curve)}  # fmt: skip
    error = _write_outputs(out, files, "curve")
    if error:
        print(f"lerobot-spil-report: error: {error}", file=sys.stderr)
        return 2
    print("LH-MTLC learning curve:")
    print(curve["markdown"], end="")
    print(f"written: {out / 'calvin_curve.json'}, {out / 'calvin_curve.md'}, {out / 'calvin_curve.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
