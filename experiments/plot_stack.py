"""Stacking success rate against environment steps and against wall-clock time, for several runs.

    python experiments/plot_stack.py experiments/results/stack_learning/sac_triplet1_h100.csv:"SAC" \
        experiments/results/stack_learning/sac_triplet1_demo52_shared_h100.csv:"SAC + 5% oracle envs" \
        --out docs/stack_success.png

Each run is a metrics.csv (columns env_steps, wall_time, eval_success) with an optional label after a
colon, and optionally another success column after a second colon (`run.csv:TD-MPC prior:eval_success_sampled`,
the exploring policy's evaluations of `--train.eval_sampled true`). The released RGB-Stacking teacher's
success on the same triplet is drawn as a dashed line (`--anchor`, default 77.7 %, triplet 1).
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path


def read_run(path: Path, column: str = "eval_success"):
    """(env_steps, wall_time, success %) of one metrics.csv, evaluations only, success from `column`."""
    with open(path) as f:
        rows = [r for r in csv.DictReader(f) if r.get(column) not in (None, "")]
    if not rows:
        raise SystemExit(f"error: {path} has no {column} rows")
    return ([float(r["env_steps"]) for r in rows], [float(r["wall_time"]) for r in rows],
            [100.0 * float(r[column]) for r in rows])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", metavar="CSV[:LABEL[:COLUMN]]")
    p.add_argument("--anchor", type=float, default=77.7, help="published success %% drawn as a line")
    p.add_argument("--anchor-label", default="RGB-Stacking teacher, triplet 1")
    p.add_argument("--title", default="Stacking, triplet 1: evaluation success (100 episodes)")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (by_steps, by_time) = plt.subplots(1, 2, figsize=(10, 4.6), sharey=True)
    for spec in args.runs:
        path, _, rest = spec.partition(":")
        label, _, column = rest.partition(":")
        steps, wall, success = read_run(Path(path), column or "eval_success")
        label = label or Path(path).stem
        by_steps.plot([s / 1e6 for s in steps], success, marker="o", label=label)
        by_time.plot([w / 60 for w in wall], success, marker="o", label=label)
    for ax, xlabel in ((by_steps, "environment steps (millions)"), (by_time, "wall clock (minutes, compile included)")):
        ax.axhline(args.anchor, ls="--", c="gray", label=args.anchor_label)
        ax.set_xlabel(xlabel)
        ax.set_ylim(-3, 103)
        ax.grid(alpha=0.3)
    by_steps.set_ylabel("success (%)")
    fig.suptitle(args.title, fontsize=10)
    fig.tight_layout()
    # The legend under both panels, where it hides no curve.
    handles, labels = by_steps.get_legend_handles_labels()
    rows = -(-len(labels) // 3)
    fig.subplots_adjust(bottom=0.13 + 0.045 * rows)
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.savefig(args.out, dpi=110)
    print(args.out)


if __name__ == "__main__":
    main()
