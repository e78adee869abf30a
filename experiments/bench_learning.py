"""Learning runs under a wall-clock budget through the regular training function (TD-MPC by default).

Each setting (a number of envs) runs `jaxrl_stack.train.train` (gpu preset unless --preset says
otherwise), one after another in this process, each stopping itself at the last evaluation whose
next chunk would pass its budget and saving its state there; the run's metrics.csv is flushed every
evaluation. With --out-dir and --resume, a run continues where the last call stopped (without
--resume, a setting's run folder is replaced). One JSON line per setting:

    env_steps       environment steps reached (agent steps x action repeat, over all envs)
    stopped, finished   stopped at its budget (resumable); reached total_steps
    env_steps_per_s steady training rate (median over evaluation intervals after the first,
                    evaluation time included); first_chunk_s is the first interval (compile included)
    eval_100k, eval_500k   evaluation return at the first evaluation at or after that many env
                    steps (null if not reached), with the env steps it was taken at
    eval_sampled_100k, eval_sampled_500k, last_eval_sampled   the same for the sampling policy,
                    with --train.eval_sampled true
    peak_gpu_bytes  jax.devices()[0].memory_stats()["peak_bytes_in_use"] at the setting's end: the
                    process's peak, so with several settings in one call a later setting's figure
                    includes the earlier ones' (give one --num-envs value per call to read each alone);
                    gpu_bytes_in_use is what the setting held at its last evaluation (null where
                    unavailable)

    python experiments/bench_learning.py --num-envs 1 16 256 --updates-per-step 1 4 64 --budget-s 180 150 180
    python experiments/bench_learning.py --agent slac --env cheetah_run_pixels --num-envs 8 --budget-s 550 \
        --out-dir runs/gpu --resume --train.save_state true

For TD-MPC, updates per vectorised step default to a replay ratio of 1 update per agent step for
one env (the TD-MPC v1 schedule) and 1 per 4 agent steps for 16 and 256 envs; other agents keep
their preset's value. Extra --agent.NAME / --env.NAME / --train.NAME options go to every setting.
"""
from __future__ import annotations

import argparse
import csv
import gc
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402

from jaxrl_stack import train  # noqa: E402
from jaxrl_stack.config import ConfigError, load_run_config, parse_overrides, resolve  # noqa: E402

DEFAULT_UPDATES = {1: 1, 16: 4, 256: 64}
STOP_MARGIN_S = 15.0  # seconds of a setting's budget kept for the final save


def _memory(key):
    try:
        return (jax.devices()[0].memory_stats() or {}).get(key)
    except Exception:
        return None


def _at(rows, steps, column="eval_return"):
    for r in rows:
        if float(r["env_steps"]) >= steps and r.get(column):
            return float(r[column]), int(float(r["env_steps"]))
    return None, None


def summarise(run, num_envs, updates, run_dir, stopped, wall, in_use=None):
    path = Path(run_dir) / "metrics.csv"
    rows = list(csv.DictReader(open(path))) if path.exists() else []
    peak = _memory("peak_bytes_in_use")
    sps = [float(r["sps"]) for r in rows[1:] if r.get("sps")]
    e100, s100 = _at(rows, 100_000)
    e500, s500 = _at(rows, 500_000)
    return dict(
        env=run.env, agent=run.agent, device=jax.devices()[0].device_kind, num_envs=num_envs,
        updates_per_step=run.train.updates_per_step if run else updates,
        batch_size=getattr(run.agent_config, "batch_size", None),
        env_steps=int(float(rows[-1]["env_steps"])) if rows else 0,
        wall_s=round(wall, 1), stopped=stopped, finished=(Path(run_dir) / "final.json").exists(),
        first_chunk_s=float(rows[0]["wall_time"]) if rows else None,
        env_steps_per_s=round(statistics.median(sps), 1) if sps else None,
        eval_100k=e100, eval_100k_at=s100, eval_500k=e500, eval_500k_at=s500,
        last_eval=float(rows[-1]["eval_return"]) if rows and rows[-1].get("eval_return") else None,
        **({} if not rows or "eval_return_sampled" not in rows[0] else dict(
            eval_sampled_100k=_at(rows, 100_000, "eval_return_sampled")[0],
            eval_sampled_500k=_at(rows, 500_000, "eval_return_sampled")[0],
            last_eval_sampled=float(rows[-1]["eval_return_sampled"] or "nan"))),
        peak_gpu_bytes=peak, peak_gpu_gib=round(peak / 2 ** 30, 3) if peak else None, gpu_bytes_in_use=in_use,
        run_dir=str(run_dir))


def run_setting(args, overrides, n, k, run_dir, budget) -> dict:
    """One setting: a new run, or (with --resume) the saved one continued, stopped within `budget` seconds."""
    resume = args.resume and (run_dir / "state.npz").exists()
    if resume:  # the saved run's own configuration
        run = load_run_config(run_dir)
    else:
        o = dict(overrides, **{"train.num_envs": n, "train.total_steps": args.total_steps, "train.checkpoint": False})
        if k:
            o["train.updates_per_step"] = k
        run = resolve(args.env, args.agent, args.seed, o, profile=args.preset)
    in_use = []
    start = time.perf_counter()
    try:
        final = train.train(run, run_dir, [lambda ev: in_use.append(_memory("bytes_in_use"))], progress=False,
                            log=lambda m: print(m, file=sys.stderr, flush=True),
                            resume=resume, overwrite=not resume, stop_at=time.time() + budget - STOP_MARGIN_S)
        error = None
    except (train.TrainingError, ConfigError) as e:
        final, error = {}, str(e)
    row = summarise(run, n, k, run_dir, bool(final.get("stopped")), time.perf_counter() - start,
                    in_use[-1] if in_use else None)
    if error:
        row["error"] = error
    return row


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="cheetah_run")
    p.add_argument("--agent", default="tdmpc")
    p.add_argument("--num-envs", type=int, nargs="+", default=[1, 16, 256])
    p.add_argument("--updates-per-step", type=int, nargs="+", default=None,
                   help="one per --num-envs value (TD-MPC default: 1 for 1 env, 4 for 16, 64 for 256; "
                        "other agents: their preset's value)")
    p.add_argument("--budget-s", type=float, nargs="+", default=[180.0],
                   help="wall-clock seconds per setting (one value, or one per --num-envs value)")
    p.add_argument("--total-steps", type=int, default=500_000, help="environment steps per setting")
    p.add_argument("--preset", default="gpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out-dir", default=None, help="run folders (default: a temporary folder)")
    p.add_argument("--resume", action="store_true",
                   help="continue each setting's run in --out-dir from its state.npz where it has one, so one "
                        "run can span several calls; a run that has finished is reported without running again")
    args, rest = p.parse_known_args()
    overrides = parse_overrides(rest)

    out_dir = Path(args.out_dir or tempfile.mkdtemp(prefix="bench_learning_"))
    budgets = args.budget_s * len(args.num_envs) if len(args.budget_s) == 1 else args.budget_s
    if args.updates_per_step:
        updates = args.updates_per_step
    elif args.agent == "tdmpc":
        updates = [DEFAULT_UPDATES.get(n, max(1, n // 4)) for n in args.num_envs]
    else:
        updates = [None] * len(args.num_envs)  # the preset's value
    if len(budgets) != len(args.num_envs) or len(updates) != len(args.num_envs):
        p.error("--budget-s and --updates-per-step take one value or one per --num-envs value")
    for n, k, budget in zip(args.num_envs, updates, budgets):
        run_dir = out_dir / (f"{args.env}-{args.agent}-n{n}" + (f"-k{k}" if k else ""))
        if args.resume and (run_dir / "final.json").exists():  # finished in an earlier call: report it as it stands
            print(json.dumps(summarise(load_run_config(run_dir), n, k, run_dir, False, 0.0)), flush=True)
            continue
        try:
            row = run_setting(args, overrides, n, k, run_dir, budget)
        except ConfigError as e:
            sys.exit(f"error: {e}")
        print(json.dumps(row), flush=True)
        gc.collect()
        jax.clear_caches()  # the next setting compiles its own programs; free this one's


if __name__ == "__main__":
    main()
