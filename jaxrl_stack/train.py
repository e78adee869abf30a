"""The host loop: compile the chunk once, run it, evaluate, log, checkpoint.

One run folder holds config.json, metrics.csv, returns.png and checkpoint/.
A seed sweep runs the same program vmapped over seeds and writes one
metrics.csv per seed plus summary.csv (mean and std over seeds).
"""
from __future__ import annotations

import csv
import json
import math
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs
from jaxrl_stack import agents, checkpoint, loop
from jaxrl_stack.config import ConfigError, RunConfig, check_replay


class TrainingError(RuntimeError):
    """Training stopped on a bad value (NaN/inf) in the metrics."""


class MetricsWriter:
    """Appends rows to metrics.csv and flushes each one, so an interrupted run keeps its rows."""

    def __init__(self, path: Path, columns, keep_until: float | None = None):
        """`keep_until` (resuming): keep the file's rows up to that many env steps and append after them."""
        self.columns = list(columns)
        kept = []
        if keep_until is not None and Path(path).exists():
            kept = [r for r in csv.DictReader(open(path)) if float(r["env_steps"]) <= keep_until]
        self.file = open(path, "w", newline="")
        self.writer = csv.DictWriter(self.file, fieldnames=self.columns, extrasaction="ignore")
        self.writer.writeheader()
        for r in kept:
            self.writer.writerow(r)
        self.file.flush()

    def write(self, row: dict):
        self.writer.writerow({k: _fmt(row.get(k, "")) for k in self.columns})
        self.file.flush()

    def close(self):
        self.file.close()


def _fmt(v):
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    return v


def build(run: RunConfig):
    env = envs.make(run.env, **run.env_options)
    module = agents.get(run.agent)
    spec = envs.spec(env)
    check_replay(run.train, module, run.agent_config, spec.action_repeat)
    program = loop.build(env, module, run.agent_config, run.train, spec=spec, demo_act=demo_policy(run, spec))
    return env, module, spec, program


def demo_policy(run: RunConfig, spec):
    """The scripted oracle as (obs, key) -> actions for train.demo_envs, or None when there are none."""
    if not run.train.demo_envs:
        return None
    oracle = agents.get("oracle")
    try:
        state = oracle.init(jax.random.PRNGKey(0), spec, oracle.Config())
    except ValueError as e:
        raise ConfigError(f"train.demo_envs={run.train.demo_envs} needs the env's scripted oracle: {e}") from None
    return lambda obs, key: oracle.act(state, (), obs, None, key, False)[0]


STATE_FILE = "state.npz"


def save_state(path: Path, carry, env_steps: int, wall_time: float):
    """The whole training carry as numbered arrays, written to a temporary file and then renamed."""
    leaves = [np.asarray(x) for x in jax.tree.leaves(jax.device_get(carry))]
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, env_steps=env_steps, wall_time=wall_time, **{f"leaf_{i}": x for i, x in enumerate(leaves)})
    tmp.replace(path)


def load_state(path: Path, template):
    """Restores a carry saved by `save_state` into the structure of `template`; returns (carry, env_steps, wall)."""
    leaves, treedef = jax.tree.flatten(template)
    with np.load(path) as data:
        saved = [data[f"leaf_{i}"] for i in range(sum(k.startswith("leaf_") for k in data.files))]
        env_steps, wall = int(data["env_steps"]), float(data["wall_time"])
    if len(saved) != len(leaves):
        raise ConfigError(f"{path} holds {len(saved)} arrays but this run's state has {len(leaves)}; "
                          f"was it written by a run with another configuration?")
    restored = []
    for i, (x, ref) in enumerate(zip(saved, leaves)):
        if x.shape != ref.shape:
            raise ConfigError(f"{path}: array {i} has shape {x.shape}, this run's state needs {ref.shape}")
        if x.dtype != ref.dtype:
            x = x.view(ref.dtype)  # e.g. bfloat16, stored as raw 2-byte values
        restored.append(jnp.asarray(x))
    return jax.tree.unflatten(treedef, restored), env_steps, wall


def _check_finite(metrics: dict, env_steps: int, seed_label: str = ""):
    """Raises on a non-finite metric; returns (episode_return, every eval_return* column) are not checked:
    they are the env's sums, and episode_return is NaN in a chunk where no episode ended."""
    for name, value in metrics.items():
        if "return" in name:
            continue
        v = np.asarray(value)
        if not np.all(np.isfinite(v)):
            raise TrainingError(f"non-finite {name} ({v.tolist()}) at env step {env_steps}{seed_label}; "
                                f"the run folder keeps everything written before it")


def plot(run_dir: Path):
    """returns.png: training and evaluation return against environment steps."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    path = run_dir / "metrics.csv"
    if not path.exists():
        return
    rows = list(csv.DictReader(open(path)))
    if not rows:
        return
    steps = [float(r["env_steps"]) for r in rows]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for col in ("episode_return", "eval_return", "eval_return_sampled"):
        pts = [(s, float(r[col])) for s, r in zip(steps, rows) if r.get(col)]
        if pts:
            ax.plot(*zip(*pts), label=col, marker="o" if col.startswith("eval") else None)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("return")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(run_dir / "returns.png", dpi=100)
    plt.close(fig)


def eval_keys_like(key, seeds: int):
    """The evaluation key(s) of one chunk: one key, or one per seed for a sweep."""
    return jax.random.split(key, seeds) if seeds > 0 else key


def compile_side_by_side(programs: dict) -> dict:
    """{name: (jitted, args)} -> {name: compiled}; XLA compiles outside the GIL, so the programs
    (the chunk, the evaluation, a pre-training phase) compile at the same time."""
    lowered = {name: fn.lower(*args) for name, (fn, args) in programs.items()}
    with ThreadPoolExecutor(len(lowered)) as pool:
        return dict(zip(lowered, pool.map(lambda lo: lo.compile(), lowered.values())))


def _progress(total, disable):
    from tqdm import tqdm

    return tqdm(total=total, unit="step", unit_scale=True, dynamic_ncols=True, disable=disable, file=sys.stderr,
                bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}{postfix}]")


def train(run: RunConfig, run_dir, progress: bool = True, seeds: int = 0, log=print, resume: bool = False,
          stop_at: float | None = None) -> dict:
    """Runs training; `seeds > 0` runs a vmapped sweep of seeds run.seed .. run.seed + seeds - 1.

    `resume` continues the run saved in `run_dir` (see `TrainConfig.save_state`) from its last
    evaluation, with the same results as a run that was never stopped.
    `stop_at` (a `time.time()` value) ends the run early, at the last evaluation before it whose next
    chunk (timed as the one before) would end after it; the state is saved there when
    `save_state` is on, and the returned metrics get `stopped=True`.
    Returns the final metrics (per seed for a sweep). Raises TrainingError on a NaN.
    """
    run_dir = Path(run_dir)
    _, _, spec, program = build(run)  # raises ConfigError before anything is compiled or written
    chunk_steps = program.steps_per_chunk * program.env_steps_per_iteration
    total = program.num_chunks * chunk_steps
    if resume and not (run_dir / STATE_FILE).exists():
        raise ConfigError(f"no {STATE_FILE} in {run_dir} to resume from; runs save it with --train.save_state true")
    if resume:
        with np.load(run_dir / STATE_FILE) as saved:
            saved_steps = int(saved["env_steps"])
        if saved_steps >= total:
            raise ConfigError(f"the run in {run_dir} already finished ({saved_steps} of {total} env steps)")
    run_dir.mkdir(parents=True, exist_ok=True)
    if not resume:
        with open(run_dir / "config.json", "w") as f:
            json.dump(dict(run.to_json(), seeds=seeds or None, action_repeat=spec.action_repeat,
                           episode_length=spec.episode_length, steps_per_chunk=program.steps_per_chunk,
                           num_chunks=program.num_chunks), f, indent=2)

    sweep = seeds > 0
    if sweep:
        keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(run.seed, run.seed + seeds))
        init = jax.jit(jax.vmap(program.init))
        chunk = jax.jit(jax.vmap(program.chunk), donate_argnums=0)
        evaluate = jax.jit(jax.vmap(program.evaluate))
        pretrain = jax.jit(jax.vmap(program.pretrain), donate_argnums=0) if program.pretrain else None
    else:
        keys = jax.random.PRNGKey(run.seed)
        init = jax.jit(program.init)
        chunk = jax.jit(program.chunk, donate_argnums=0)
        evaluate = jax.jit(program.evaluate)
        pretrain = jax.jit(program.pretrain, donate_argnums=0) if program.pretrain else None

    columns = ["env_steps", "wall_time", "sps", "episode_return", *program.eval_names, "episodes", "updates",
               *program.metric_names]
    seed_dirs = [run_dir / f"seed_{run.seed + i}" for i in range(seeds)] if sweep else [run_dir]
    for d in seed_dirs:
        d.mkdir(parents=True, exist_ok=True)
    carry = init(keys)
    eval_key = jax.random.PRNGKey(run.seed + 10_000)
    env_steps, wall0, first_chunk = 0, 0.0, 0
    if resume:
        carry, env_steps, wall0 = load_state(run_dir / STATE_FILE, carry)
        first_chunk = env_steps // chunk_steps
        for _ in range(first_chunk):  # the evaluation keys the earlier chunks used
            eval_key, _ = jax.random.split(eval_key)
        log(f"resuming {run_dir} at env step {env_steps}")
    keep = env_steps if resume else None
    writers = [MetricsWriter(d / "metrics.csv", columns, keep) for d in seed_dirs]
    summary = None
    if sweep:
        summary = MetricsWriter(run_dir / "summary.csv", ["env_steps", "wall_time", "sps", "eval_return_mean",
                                                          "eval_return_std", "episode_return_mean"], keep)

    bar = _progress(total, not progress)
    bar.update(env_steps)
    start = time.perf_counter() - wall0
    last_time, last_steps = time.perf_counter(), env_steps
    last = {}
    warmup_iterations = -(-run.train.warmup_steps // program.env_steps_per_iteration)
    every = run.train.save_state_every
    stopped = False
    try:
        programs = dict(chunk=(chunk, (carry,)), evaluate=(evaluate, (carry.agent, eval_keys_like(eval_key, seeds))))
        if pretrain is not None and not bool(np.all(carry.pretrained)):
            programs["pretrain"] = (pretrain, (carry,))
        bar.set_description("compiling")
        compiled = compile_side_by_side(programs)
        chunk, evaluate, pretrain = compiled["chunk"], compiled["evaluate"], compiled.get("pretrain", pretrain)
        bar.set_description("")
        for i in range(first_chunk, program.num_chunks):
            chunk_start, pretrain_s = time.time(), 0.0
            carry, metrics = chunk(carry)
            iteration = program.steps_per_chunk * (i + 1)
            env_steps = iteration * program.env_steps_per_iteration
            if pretrain is not None and iteration >= warmup_iterations and not bool(np.all(carry.pretrained)):
                bar.set_description("model pre-training")
                pre_start = time.time()
                carry, pre_metrics = pretrain(carry)
                pre_metrics = jax.device_get(pre_metrics)  # waits for the pre-training program
                pretrain_s = time.time() - pre_start
                _check_finite(pre_metrics, env_steps, " during pre-training")
                log(f"pre-training done at env step {env_steps}: " +
                    ", ".join(f"{k}={float(np.mean(v)):.4g}" for k, v in pre_metrics.items()))
            eval_key, k = jax.random.split(eval_key)
            ev = evaluate(carry.agent, eval_keys_like(k, seeds))
            metrics = jax.device_get(dict(metrics, **ev))
            now = time.perf_counter()
            sps = (env_steps - last_steps) * max(seeds, 1) / (now - last_time)
            last_time, last_steps = now, env_steps
            _check_finite(metrics, env_steps)
            for s, w in enumerate(writers):
                row = {k: float(np.asarray(v)[s] if sweep else v) for k, v in metrics.items()}
                row.update(env_steps=env_steps, wall_time=round(now - start, 2), sps=round(sps, 1))
                w.write(row)
                last = row if not sweep else last
            if sweep:
                er = np.asarray(metrics["eval_return"])
                summary.write(dict(env_steps=env_steps, wall_time=round(now - start, 2), sps=round(sps, 1),
                                   eval_return_mean=float(er.mean()), eval_return_std=float(er.std()),
                                   episode_return_mean=float(np.nanmean(metrics["episode_return"]))
                                   if np.any(np.isfinite(metrics["episode_return"])) else float("nan")))
                last = {k: np.asarray(v).tolist() for k, v in metrics.items()}
                last.update(env_steps=env_steps)
            # Stop here if one more chunk like this one (without its pre-training) would pass stop_at.
            clock = time.time()
            stopped = (stop_at is not None and i + 1 < program.num_chunks
                       and clock + (clock - chunk_start - pretrain_s) > stop_at)
            if run.train.save_state and (stopped or (every and (i + 1) % every == 0)):
                save_state(run_dir / STATE_FILE, carry, env_steps, round(now - start, 2))
            bar.update(env_steps - bar.n)
            ret = np.nanmean(metrics["episode_return"]) if np.any(np.isfinite(metrics["episode_return"])) else float("nan")
            bar.set_description("train")
            bar.set_postfix_str(f"sps={sps:,.0f} return={ret:.1f} eval={np.mean(metrics['eval_return']):.1f}")
            if stopped:
                log(f"stopping at env step {env_steps} of {total}: the next chunk would pass the time limit"
                    + (f"; resume with: jaxrl-stack train --resume {run_dir}" if run.train.save_state else ""))
                break
    except KeyboardInterrupt:
        log(f"interrupted at env step {env_steps}; keeping {run_dir}")
        _finish(run, run_dir, carry, writers, summary, sweep, seeds, bar)
        raise
    except BaseException:
        _finish(run, run_dir, None, writers, summary, sweep, seeds, bar)
        raise
    _finish(run, run_dir, carry, writers, summary, sweep, seeds, bar)
    if stopped:
        return dict(last, stopped=True)
    with open(run_dir / "final.json", "w") as f:
        json.dump(dict(last, wall_time=time.perf_counter() - start), f, indent=2)
    return last


def _finish(run, run_dir, carry, writers, summary, sweep, seeds, bar):
    bar.close()
    for w in writers:
        w.close()
    if summary:
        summary.close()
    if carry is not None and run.train.checkpoint:
        try:
            agent_state = carry.agent
            if sweep:
                for i in range(seeds):
                    checkpoint.save(run_dir / f"seed_{run.seed + i}" / "checkpoint",
                                    jax.tree.map(lambda x: x[i], agent_state))
            else:
                checkpoint.save(run_dir / "checkpoint", agent_state)
        except Exception as e:  # a failed save must not hide the run's own outcome
            print(f"warning: checkpoint not saved: {e}", file=sys.stderr)
    for d in ([run_dir / f"seed_{run.seed + i}" for i in range(seeds)] if sweep else [run_dir]):
        plot(d)
