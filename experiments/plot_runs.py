"""Evaluation return against environment steps for several runs, next to published curves.

    python experiments/plot_runs.py runs/a runs/b --out curves.png \
        --reference path/to/tdmpc_v1_dmc/cheetah-run.csv:"TD-MPC (paper)" \
        --reference path/to/slac_dmc/dm_control_cheetah_run_slac.csv:"SLAC (paper)" --where decoder_var=0.1

A run is a run folder (its metrics.csv, or summary.csv for a sweep: mean and std over seeds), a
metrics.csv itself, or the JSON lines of a benchmark (`bench_slac.py`: the lines with `env_steps`
and `eval_return`). A reference is a CSV of returns at environment steps with one row per seed and
step; its columns are recognised by name (step: `step` or `OriginalEnvironmentSteps`; return:
`return`, `reward` or `AverageReturnEvalPolicy`), and it is drawn as the mean over seeds with a
band of one standard deviation. `--where COLUMN=VALUE` keeps only the reference rows that match.
`--sampled` adds, for each run whose metrics.csv has it, the sampling policy's return (runs with
`--train.eval_sampled true`; published SLAC curves are of that policy) as a dotted line. With more
than six curves the figure widens and the legend goes beside the axes.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

STEP_COLUMNS = ("step", "OriginalEnvironmentSteps", "env_steps")
RETURN_COLUMNS = ("return", "reward", "AverageReturnEvalPolicy", "eval_return")


def _column(header, names, path):
    for name in names:
        if name in header:
            return name
    raise SystemExit(f"error: {path} has none of the columns {', '.join(names)}; it has {', '.join(header)}")


def sampled_curve(path: Path):
    """(steps, returns) of one run's sampling-policy evaluations (`--train.eval_sampled true`), or None."""
    path = Path(path)
    path = path / "metrics.csv" if path.is_dir() else path
    if path.suffix != ".csv" or not path.exists():
        return None
    rows = [r for r in csv.DictReader(open(path)) if r.get("eval_return_sampled")]
    if not rows:
        return None
    return np.array([float(r["env_steps"]) for r in rows]), np.array([float(r["eval_return_sampled"]) for r in rows])


def run_curve(path: Path):
    """(steps, mean, std or None) of one run's evaluation return."""
    path = Path(path)
    if path.is_dir():
        path = path / "summary.csv" if (path / "summary.csv").exists() else path / "metrics.csv"
    if not path.exists():
        raise SystemExit(f"error: no metrics.csv or summary.csv at {path.parent}")
    if path.suffix == ".jsonl":
        lines = [json.loads(line) for line in open(path) if line.startswith("{")]
        lines = [r for r in lines if r.get("eval_return") is not None and "env_steps" in r]
        if not lines:
            raise SystemExit(f"error: no JSON line of {path} has env_steps and eval_return")
        return (np.array([float(r["env_steps"]) for r in lines]), np.array([float(r["eval_return"]) for r in lines]), None)
    rows = list(csv.DictReader(open(path)))
    mean_col = "eval_return_mean" if rows and "eval_return_mean" in rows[0] else "eval_return"
    rows = [r for r in rows if r.get(mean_col)]
    steps = np.array([float(r["env_steps"]) for r in rows])
    mean = np.array([float(r[mean_col]) for r in rows])
    std = np.array([float(r["eval_return_std"]) for r in rows]) if mean_col == "eval_return_mean" else None
    return steps, mean, std


def reference_curve(path: Path, where: dict):
    """(steps, mean over seeds, std over seeds, number of seeds) of a published curve."""
    rows = list(csv.DictReader(open(path)))
    if not rows:
        raise SystemExit(f"error: {path} has no rows")
    step_col = _column(rows[0], STEP_COLUMNS, path)
    ret_col = _column(rows[0], RETURN_COLUMNS, path)
    for key, value in where.items():
        if key not in rows[0]:
            continue  # a filter for another kind of file
        rows = [r for r in rows if _same(r[key], value)]
    if not rows:
        raise SystemExit(f"error: no rows of {path} match {where}")
    by_step = defaultdict(list)
    for r in rows:
        by_step[float(r[step_col])].append(float(r[ret_col]))
    steps = np.array(sorted(by_step))
    values = [np.array(by_step[s]) for s in steps]
    return (steps, np.array([v.mean() for v in values]), np.array([v.std() for v in values]),
            max(len(v) for v in values))


def _same(a: str, b: str) -> bool:
    try:
        return float(a) == float(b)
    except ValueError:
        return a == b


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="*", help="run folders or metrics.csv files")
    p.add_argument("--label", action="append", default=[], help="a label per run, in order (default: folder name)")
    p.add_argument("--reference", action="append", default=[], metavar="CSV[:LABEL]")
    p.add_argument("--where", action="append", default=[], metavar="COLUMN=VALUE")
    p.add_argument("--max-steps", type=float, default=None,
                   help="right end of the step axis (default: the longest run's last step)")
    p.add_argument("--sampled", action="store_true",
                   help="also draw each run's sampling-policy return (eval_return_sampled) as a dotted line")
    p.add_argument("--title", default="")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    if not args.runs and not args.reference:
        p.error("give at least one run or --reference")
    where = {}
    for item in args.where:
        key, sep, value = item.partition("=")
        if not sep:
            p.error(f"--where {item!r}: expected COLUMN=VALUE")
        where[key] = value

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    curves = [run_curve(Path(run)) for run in args.runs]
    max_steps = args.max_steps or (max(c[0].max() for c in curves if len(c[0])) if curves else None)
    for item in args.reference:
        path, _, label = item.partition(":")
        steps, mean, std, seeds = reference_curve(Path(path), where)
        if max_steps:
            keep = steps <= max_steps * 1.02
            steps, mean, std = steps[keep], mean[keep], std[keep]
        line, = ax.plot(steps, mean, linestyle="--", label=f"{label or Path(path).stem} ({seeds} seeds)")
        ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.15)
    for i, (run, (steps, mean, std)) in enumerate(zip(args.runs, curves)):
        label = args.label[i] if i < len(args.label) else Path(run).resolve().name
        line, = ax.plot(steps, mean, marker="o", markersize=3, label=label)
        if std is not None:
            ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2)
        sampled = sampled_curve(Path(run)) if args.sampled else None
        if sampled is not None:
            ax.plot(*sampled, linestyle=":", color=line.get_color(), label=f"{label}, sampled actions")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return")
    ax.set_title(args.title)
    ax.grid(alpha=0.3)
    if len(ax.get_lines()) > 6:  # many curves: the legend beside the axes, not over them
        fig.set_size_inches(9.5, 4)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1))
    else:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(args.out, file=sys.stderr)


if __name__ == "__main__":
    main()
