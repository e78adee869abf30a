"""The stacking generalisation table: trained agents evaluated on triplets 1-5, next to the anchors.

    python experiments/stack_table.py --trained-on-1 runs/a runs/b runs/c --trained-on-all runs/d ... \
        --demos runs/e --episodes 50 --oracle --out docs/stack_results.md

Each run folder is evaluated with `jaxrl-stack eval --run-dir D --env.triplet K --json` (its saved config
with only the triplet changed), or its results are read from `--evals FILE [FILE ...]`: JSON lines of
that command's output, one per folder and triplet (each carries its `run_dir` and
`changed_env_options`), for folders evaluated on another machine, perhaps in several calls. A cell is
the mean ± std over the group's seeds (run folders) of each seed's success rate and mean return over
`--episodes` episodes. The first table holds the plain runs (`--trained-on-1`, `--trained-on-all`) beside
every anchor: RGB-Stacking's released state teachers' success and the SLAC report's returns of agents
trained on triplet 1 (means of 5 seeds). A second table holds, as their own labelled columns, the variants
(`--column LABEL RUN_DIR ...`) and the runs trained with demonstration envs (`--demos` on triplet 1,
`--demos-on-all` on every triplet), beside the teacher and SLAC. A third holds the policies that act on the
cameras (`--pixels` under `--pixels-label`, and `--pixel-column LABEL RUN_DIR ...`), beside the teacher and
the report's two agents from vision, SLAC and MPO. A sweep's folder (`jaxrl-stack sweep --seeds K`) stands
for its K seed folders.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
from pathlib import Path

import numpy as np

TRIPLETS = (1, 2, 3, 4, 5)
TEACHER_SUCCESS = (77.7, 47.4, 83.5, 79.9, 89.5)  # RGB-Stacking's released MPO state teachers, % of episodes
SLAC_REPORT = {  # eval return on triplets 1-5 of agents trained on triplet 1
    "SLAC (vision)": (199.6, 24.4, 60.2, 98.9, 73.2),
    "MPO (state)": (215.3, 30.2, 27.5, 87.5, 54.0),
    "MPO (vision)": (180.0, 20.5, 17.2, 53.0, 31.9),
}


def evaluate(run_dir, triplet: int, episodes: int, compile_cache=None) -> dict:
    """One run folder on one triplet, through the public `jaxrl-stack eval` command."""
    from jaxrl_stack import cli

    argv = ["eval", "--run-dir", str(run_dir), "--env.triplet", str(triplet), "--episodes", str(episodes), "--json"]
    if compile_cache:
        argv += ["--compile-cache", str(compile_cache)]
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = cli.main(argv)
    if code:
        raise SystemExit(f"error: eval of {run_dir} on triplet {triplet} failed")
    return json.loads(out.getvalue().strip().splitlines()[-1])


def read_evals(*paths) -> dict:
    """{(run_dir, triplet): result} from files of JSON lines of `jaxrl-stack eval --json` (optionally
    wrapped as {"result": ...}); a later line for the same folder and triplet, in the same file or a
    later one, replaces an earlier one. A line of `--env.triplet 0` with each triplet's success and return
    (`success_by_task`, `return_by_task`) stands for one result a triplet, over the episodes that drew it
    (`episodes_drawn`), and counts as a fifth of its episodes a triplet: 250 episodes for `--episodes 50`."""
    out = {}
    for line in (x for path in paths for x in Path(path).read_text().splitlines()):
        if line.strip():
            r = json.loads(line)
            r = r.get("result", r)
            run_dir, k = str(r["run_dir"]), int(r["changed_env_options"]["triplet"])
            if k == 0 and r.get("return_by_task"):
                for label, success in r["success_by_task"].items():
                    if success is not None:
                        out[(run_dir, int(label.removeprefix("triplet")))] = dict(
                            r, episodes=r["episodes"] // len(TRIPLETS), episodes_drawn=r["episodes_by_task"][label],
                            success_rate=success, return_mean=r["return_by_task"][label])
            else:
                out[(run_dir, k)] = r
    return out


def seed_folders(run_dir, evals: dict | None = None) -> list[str]:
    """The folders of one seed each that run_dir stands for: a sweep's seed_N folders (from its config.json,
    or from the evaluations of them in `evals` when the folder is on another machine), else run_dir."""
    from jaxrl_stack import loggers

    cfg = Path(run_dir) / "config.json"
    if cfg.is_file():
        saved = json.loads(cfg.read_text())
        seeds = range(saved["seed"], saved["seed"] + saved["seeds"]) if saved.get("seeds") else None
        return [str(d) for d in loggers.seed_folders(run_dir, seeds)]
    found = {d for d, _ in evals or {} if Path(d).parent == Path(run_dir) and Path(d).name.startswith("seed_")}
    return sorted(found, key=lambda d: int(Path(d).name[len("seed_"):])) or [str(run_dir)]


def from_evals(evals: dict):
    """An `evaluate` that looks results up instead of running them."""
    def look_up(run_dir, triplet, episodes, compile_cache=None):
        r = evals.get((str(run_dir), int(triplet)))
        if r is None:
            raise SystemExit(f"error: no evaluation of {run_dir} on triplet {triplet} in --evals")
        if r["episodes"] != episodes:
            raise SystemExit(f"error: {run_dir} on triplet {triplet} has {r['episodes']} episodes in --evals, "
                             f"not --episodes {episodes}")
        return r
    return look_up


def oracle(triplet: int, episodes: int, seed: int = 0) -> dict:
    """The scripted oracle on one triplet, evaluated by the same program as the agents."""
    import jax

    from jaxrl_stack import config, train
    from jaxrl_stack.cli import EPISODE_KEY_OFFSET

    run = config.resolve("stack", "oracle", seed, {"env.triplet": str(triplet), "train.eval_episodes": str(episodes)},
                         profile=None)
    _, module, spec, program = train.build(run)
    state = module.init(jax.random.PRNGKey(seed), spec, run.agent_config)
    out = jax.device_get(jax.jit(program.evaluate)(state, jax.random.PRNGKey(seed + EPISODE_KEY_OFFSET)))
    return dict(success_rate=float(out["eval_success"]), return_mean=float(out["eval_return"]))


def cell(values, scale=1.0, digits=1) -> str:
    """mean ± std over seeds (population std), with the seed count when there are fewer than 3."""
    v = np.asarray(values, float) * scale
    text = f"{v.mean():.{digits}f} ± {v.std():.{digits}f}" if len(v) > 1 else f"{v[0]:.{digits}f}"
    return text + (f" ({len(v)} seed{'s' if len(v) > 1 else ''})" if len(v) < 3 else "")


def table(groups: dict, episodes: int, with_oracle: bool, compile_cache=None, evaluate_fn=None,
          anchors=tuple(SLAC_REPORT)) -> str:
    """One markdown table: a success and a return column per group, then the teacher's success and the
    SLAC report's returns named in `anchors`, then (with_oracle) the scripted oracle's."""
    evaluate_fn = evaluate_fn or evaluate
    results = {name: {k: [evaluate_fn(d, k, episodes, compile_cache) for d in dirs] for k in TRIPLETS}
               for name, dirs in groups.items() if dirs}
    head = ["triplet"]
    for name in results:
        head += [f"{name}: success %", f"{name}: return"]
    head += ["teacher success %"] + [f"{k} return" for k in anchors]
    if with_oracle:
        head += ["oracle success %", "oracle return"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, k in enumerate(TRIPLETS):
        row = [str(k)]
        for name, per_triplet in results.items():
            rs = per_triplet[k]
            row += [cell([r["success_rate"] for r in rs], 100.0), cell([r["return_mean"] for r in rs])]
        row += [f"{TEACHER_SUCCESS[i]}"] + [f"{SLAC_REPORT[a][i]}" for a in anchors]
        if with_oracle:
            o = oracle(k, episodes)
            row += [f"{100 * o['success_rate']:.0f}", f"{o['return_mean']:.1f}"]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trained-on-1", nargs="*", default=[], metavar="RUN_DIR", help="runs trained on triplet 1")
    p.add_argument("--trained-on-all", nargs="*", default=[], metavar="RUN_DIR", help="runs trained on triplet 0")
    p.add_argument("--demos", nargs="*", default=[], metavar="RUN_DIR",
                   help="runs trained on triplet 1 with demonstration envs (their own column)")
    p.add_argument("--demos-on-all", nargs="*", default=[], metavar="RUN_DIR",
                   help="runs trained on triplet 0 with demonstration envs (their own column)")
    p.add_argument("--pixels", nargs="*", default=[], metavar="RUN_DIR",
                   help="pixel policies trained on triplet 1 (their own column, labelled by --pixels-label)")
    p.add_argument("--pixels-label", default="pixels, trained on 1",
                   help="the pixel column's name, which should say what saw the state in training")
    p.add_argument("--column", nargs="+", action="append", default=[], metavar="LABEL_THEN_RUN_DIRS",
                   help="one more column of runs: its label, then its run folders (repeatable), for a variant "
                   "such as other widths, labelled by what it changed")
    p.add_argument("--pixel-column", nargs="+", action="append", default=[], metavar="LABEL_THEN_RUN_DIRS",
                   help="one more column of policies on the cameras, in the camera table: its label, which should "
                   "say what saw the state in training, then its run folders (repeatable)")
    p.add_argument("--evals", nargs="+", default=None, metavar="FILE",
                   help="read the folders' results from files of JSON lines of `jaxrl-stack eval --json` instead "
                   "of running")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--oracle", action="store_true", help="also evaluate the scripted oracle")
    p.add_argument("--compile-cache", default=None)
    p.add_argument("--machine", default="", help="where the evaluations ran, for the page's header")
    p.add_argument("--note", default="", help="a sentence about the runs (their checkpoints, what each column "
                   "trained with), printed under the page's header")
    p.add_argument("--out", default="docs/stack_results.md")
    args = p.parse_args(argv)
    fixed = {"trained on 1": args.trained_on_1, "trained on all": args.trained_on_all}
    demos = {"trained on 1 + demos": args.demos, "trained on all + demos": args.demos_on_all}
    taken = [*fixed, *demos]
    if args.pixels_label in taken:
        raise SystemExit(f"error: --pixels-label {args.pixels_label!r} is another column's name; any name but "
                         f"{', '.join(map(repr, taken))}")
    taken.append(args.pixels_label)
    variants, pixel_variants = {}, {}  # after the plain columns, before those with demonstrations; cameras
    for flag, columns, into in (("--column", args.column, variants), ("--pixel-column", args.pixel_column,
                                                                      pixel_variants)):
        for label, *dirs in columns:
            if label in taken:
                raise SystemExit(f"error: {flag} {label!r} is another column's name; any name but "
                                 f"{', '.join(map(repr, taken))}")
            if not dirs:
                raise SystemExit(f"error: {flag} {label!r} has no run folders; give its label, then its folders")
            taken.append(label)
            into[label] = dirs
    cameras = [args.pixels_label, *pixel_variants]
    groups = {**fixed, **variants, **demos, args.pixels_label: args.pixels, **pixel_variants}
    if not any(groups.values()):
        raise SystemExit("error: give at least one run folder (--trained-on-1, --trained-on-all, --demos, "
                         "--demos-on-all, --pixels, --column or --pixel-column)")
    if args.episodes < 1:
        raise SystemExit(f"error: --episodes {args.episodes} must be >= 1")
    for path in args.evals or ():
        if not Path(path).is_file():
            raise SystemExit(f"error: --evals {path} is not a file")
    evals = read_evals(*args.evals) if args.evals else None
    groups = {name: [s for d in dirs for s in seed_folders(d, evals)] for name, dirs in groups.items()}
    look_up = from_evals(evals) if evals else None
    # Three tables, so that each fits a screen: the plain agents against every anchor; the variants and
    # the runs that had help in training (demonstrations), beside the two anchors they are read against; the
    # policies on the cameras, beside the report's agents from vision.
    plain = {name: groups[name] for name in fixed if groups[name]}
    others = {name: dirs for name, dirs in groups.items() if name not in fixed and name not in cameras and dirs}
    pixels = {name: groups[name] for name in cameras if groups[name]}
    tables = []
    oracle_left = args.oracle  # the oracle's columns go in the first table only
    for title, part, anchors in (("", plain, tuple(SLAC_REPORT)),
                                 ("Variants and runs with help in training:", others, ("SLAC (vision)",)),
                                 ("From the cameras:", pixels, ("SLAC (vision)", "MPO (vision)"))):
        if part:
            tables.append((f"{title}\n\n" if title and tables else "")
                          + table(part, args.episodes, oracle_left, args.compile_cache, look_up, anchors=anchors))
            oracle_left = False
    body = "\n\n".join(tables)
    runs = {name: [str(d) for d in dirs] for name, dirs in groups.items() if dirs}
    no_plain = ("" if plain or variants else
                " Every run here had help in training: no run without it is in the tables.")
    text = (f"# Stacking: trained agents on triplets 1-5\n\n"
            f"Written by `python experiments/stack_table.py` ({args.episodes} episodes per seed and triplet"
            f"{', ' + args.machine if args.machine else ''}). Cells are mean ± std over seeds of each seed's success rate "
            f"and mean return. The teacher column is RGB-Stacking's released state teachers; the SLAC report's columns "
            f"are agents trained on triplet 1 (means of 5 seeds). Runs with demonstration envs or oracle labels are in the "
            f"later tables and are not the ones compared with the anchors; the policies on the cameras are in the "
            f"last.{no_plain}\n\n"
            + (f"{args.note.strip()}\n\n" if args.note.strip() else "") + f"{body}\n\nRun folders: "
            + "; ".join(f"{name}: {', '.join(dirs)}" for name, dirs in runs.items())
            + (f"; their evaluations: {', '.join(f'`{e}`' for e in args.evals)}" if args.evals else "") + "\n")
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    sys.exit(main())
