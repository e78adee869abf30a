"""Learning runs under a wall-clock budget through the regular training function (TD-MPC by default).

Each setting (a number of envs) runs `jaxrl_stack.train.train` (gpu preset unless --preset says
otherwise) in its own process under a wall-clock budget; the run's metrics.csv is flushed every
evaluation, so a run stopped at its budget still reports what it reached. With --out-dir, --resume
and --train.save_state true, a run continues where the last call stopped: it stops itself at the
last evaluation whose next chunk would pass the budget, and saves its state there (with
--train.save_state_every 0, only there). One JSON line per setting:

    env_steps       environment steps reached (agent steps x action repeat, over all envs)
    timed_out, finished   killed at the budget (the fallback when the run does not stop itself);
                    reached total_steps
    env_steps_per_s steady training rate (median over evaluation intervals after the first,
                    evaluation time included); first_chunk_s is the first interval (compile included)
    eval_100k, eval_500k   evaluation return at the first evaluation at or after that many env
                    steps (null if not reached), with the env steps it was taken at
    eval_sampled_100k, eval_sampled_500k, last_eval_sampled   the same for the sampling policy,
                    with --train.eval_sampled true
    peak_gpu_bytes  jax.devices()[0].memory_stats()["peak_bytes_in_use"] (null where unavailable)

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
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

DEFAULT_UPDATES = {1: 1, 16: 4, 256: 64}
STOP_MARGIN_S = 15.0  # seconds of a setting's budget kept for the final save and the process's exit


def _peak_bytes():
    import jax

    try:
        stats = jax.devices()[0].memory_stats() or {}
    except Exception:
        return None
    return stats.get("peak_bytes_in_use")


def worker(args, rest):
    """Runs one training setting; prints `{"peak_gpu_bytes": ...}` lines while it runs and at the end."""
    import jax

    from jaxrl_stack import train
    from jaxrl_stack.config import load_run_config, parse_overrides, resolve

    resume = args.resume and (Path(args.run_dir) / train.STATE_FILE).exists()
    if resume:  # the saved run's own configuration
        run = load_run_config(args.run_dir)
    else:
        overrides = parse_overrides(rest)
        overrides.update({"train.num_envs": args.num_envs[0], "train.total_steps": args.total_steps,
                          "train.checkpoint": False})
        if args.updates_per_step:
            overrides["train.updates_per_step"] = args.updates_per_step[0]
        run = resolve(args.env, args.agent, args.seed, overrides, profile=args.preset)
    print(json.dumps(dict(device=jax.devices()[0].device_kind, config=run.to_json())), flush=True)

    def report_memory():
        while True:
            print(json.dumps(dict(peak_gpu_bytes=_peak_bytes())), flush=True)
            time.sleep(5)

    threading.Thread(target=report_memory, daemon=True).start()
    train.train(run, args.run_dir, progress=False, log=lambda m: print(json.dumps(dict(log=m)), flush=True),
                resume=resume, stop_at=args.stop_at)
    print(json.dumps(dict(peak_gpu_bytes=_peak_bytes(), done=True)), flush=True)


def _at(rows, steps, column="eval_return"):
    for r in rows:
        if float(r["env_steps"]) >= steps and r.get(column):
            return float(r[column]), int(float(r["env_steps"]))
    return None, None


def summarise(env, agent, num_envs, updates, run_dir, lines, timed_out, wall):
    path = Path(run_dir) / "metrics.csv"
    rows = list(csv.DictReader(open(path))) if path.exists() else []
    info = {}
    peak = None
    for line in lines:
        try:
            msg = json.loads(line)
        except ValueError:
            continue
        if "device" in msg:
            info = msg
        if msg.get("peak_gpu_bytes") is not None:
            peak = max(peak or 0, msg["peak_gpu_bytes"])
    sps = [float(r["sps"]) for r in rows[1:] if r.get("sps")]
    e100, s100 = _at(rows, 100_000)
    e500, s500 = _at(rows, 500_000)
    train_cfg = info.get("config", {}).get("train", {})
    return dict(
        env=env, agent=agent, device=info.get("device"), num_envs=num_envs,
        updates_per_step=train_cfg.get("updates_per_step", updates), batch_size=info.get("config", {}).get(
            "agent_config", {}).get("batch_size"),
        env_steps=int(float(rows[-1]["env_steps"])) if rows else 0,
        wall_s=round(wall, 1), timed_out=timed_out, finished=(Path(run_dir) / "final.json").exists(),
        first_chunk_s=float(rows[0]["wall_time"]) if rows else None,
        env_steps_per_s=round(statistics.median(sps), 1) if sps else None,
        eval_100k=e100, eval_100k_at=s100, eval_500k=e500, eval_500k_at=s500,
        last_eval=float(rows[-1]["eval_return"]) if rows and rows[-1].get("eval_return") else None,
        **({} if not rows or "eval_return_sampled" not in rows[0] else dict(
            eval_sampled_100k=_at(rows, 100_000, "eval_return_sampled")[0],
            eval_sampled_500k=_at(rows, 500_000, "eval_return_sampled")[0],
            last_eval_sampled=float(rows[-1]["eval_return_sampled"] or "nan"))),
        peak_gpu_bytes=peak, peak_gpu_gib=round(peak / 2 ** 30, 3) if peak else None, run_dir=str(run_dir))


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
                   help="continue each setting's run in --out-dir from its state.npz where it has one "
                        "(runs save it with --train.save_state true), so one run can span several calls; "
                        "a run that has finished is reported without running again")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--run-dir", default=None, help=argparse.SUPPRESS)
    p.add_argument("--stop-at", type=float, default=None, help=argparse.SUPPRESS)
    args, rest = p.parse_known_args()
    if args.worker:
        return worker(args, rest)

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
        cmd = [sys.executable, __file__, "--worker", "--env", args.env, "--agent", args.agent, "--num-envs", str(n),
               "--total-steps", str(args.total_steps), "--preset", args.preset, "--seed", str(args.seed),
               "--run-dir", str(run_dir)] + (["--updates-per-step", str(k)] if k else []) + \
              (["--resume"] if args.resume else []) + rest
        if args.resume and (run_dir / "final.json").exists():  # finished in an earlier call: report it as it stands
            print(json.dumps(summarise(args.env, args.agent, n, k, run_dir, [], False, 0.0)))
            continue
        # The run stops itself (saving its state) at the last evaluation that leaves its next chunk
        # inside the budget; the kill at the budget is the fallback.
        cmd += ["--stop-at", str(time.time() + budget - STOP_MARGIN_S)]
        start = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
                                env=dict(os.environ, PYTHONUNBUFFERED="1"))
        lines = []
        reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)
        reader.start()
        try:
            proc.wait(timeout=budget)
            timed_out = False
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            timed_out = True
        reader.join(timeout=5)
        row = summarise(args.env, args.agent, n, k, run_dir, lines, timed_out, time.perf_counter() - start)
        if proc.returncode not in (0, None) and not timed_out:
            row["error"] = "".join(lines[-20:])[-2000:]
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
