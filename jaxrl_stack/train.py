"""The host loop: the `Runner` (build, compile, chunk, pre-train, evaluate, run with callbacks) and
`train`, which runs one into a run folder.

    runner = Runner(run)                    # builds the program; a bad config raises ConfigError here
    carry = runner.init()
    runner.compile(carry)                   # optional: `run` compiles what is not compiled yet
    outcome = runner.run(carry, callbacks=[my_fn, loggers.TensorBoardLogger(d)])

A seed sweep is `Runner(run, seeds=S)`: the same steps vmapped over a leading seed axis of the carry.
`Runner(run, devices=D)` runs on D local devices (of every process, see jaxrl_stack.sharding): the env
batch, the replay and the update batch split over them, or for a sweep its seeds.
`train(run, run_dir)` adds the run folder: config.json, metrics.csv (per seed plus summary.csv for a
sweep), returns.png, checkpoint/ (orbax), state.npz (the full state, for `--resume`), final.json.
"""
from __future__ import annotations

import json
import shutil
import signal
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs
from jaxrl_stack import agents, checkpoint, loggers, loop, sharding
from jaxrl_stack.config import ConfigError, RunConfig, check_replay, env_spec
from jaxrl_stack.loggers import Callback, Evaluation, Outcome

SAVE_EVERY_MINUTES = 10.0
"""Default period of the full-state saves (state.npz) of `train`, in minutes of wall clock; 0 turns them off."""


class TrainingError(RuntimeError):
    """Training stopped on a bad value (NaN/inf) in the metrics."""


def build(run: RunConfig, shard_batch=None, module: agents.Agent | None = None):
    """(env, agent module, env spec, loop.Program) of a run; raises ConfigError before compiling anything.
    shard_batch: loop.build's hook that splits the env and update batches over devices; module: the
    Agent to build with instead of run.agent's (e.g. agents.ensemble of it)."""
    env = envs.make(run.env, **run.env_options)
    module = module or agents.get(run.agent)
    spec = env_spec(run.env, **run.env_options)  # traced once per (env, options), shared with resolve's checks
    check_replay(run.train, module, run.agent_config, spec.action_repeat)
    eval_env = None if envs.eval_options(run.env, run.env_options) == run.env_options else evaluation_env(run)
    program = loop.build(env, module, run.agent_config, run.train, spec=spec, eval_env=eval_env,
                         demo_act=demo_policy(run, spec), shard_batch=shard_batch)
    return env, module, spec, program


def evaluation_env(run: RunConfig):
    """The env that evaluation and its videos run on: the true task, with training-only options (a
    curriculum of starts) back at their defaults."""
    return envs.make(run.env, **envs.eval_options(run.env, run.env_options))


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


def check_finite(metrics: dict, env_steps: int, where: str = "", unchecked: tuple = ()):
    """Raises TrainingError on a non-finite metric. Returns (episode_return, every eval_return* column)
    are not checked: they are the env's sums, and episode_return is NaN in a chunk where no episode ended;
    nor are `unchecked` (per-task results, NaN for a task that no evaluation episode drew)."""
    for name, value in metrics.items():
        if "return" in name or name in unchecked:
            continue
        v = np.asarray(value)
        if not np.all(np.isfinite(v)):
            raise TrainingError(f"non-finite {name} ({v.tolist()}) at env step {env_steps}{where}; "
                                f"the run folder keeps everything written before it")


def compile_side_by_side(programs: dict) -> dict:
    """{name: (jitted, args)} -> {name: compiled}; XLA compiles outside the GIL, so the programs
    (the chunk, the evaluation, a pre-training phase) compile at the same time."""
    lowered = {name: fn.lower(*args) for name, (fn, args) in programs.items()}
    with ThreadPoolExecutor(len(lowered)) as pool:
        return dict(zip(lowered, pool.map(lambda lo: lo.compile(), lowered.values())))


class StopSignals:
    """While active (in the main thread), SIGINT and SIGTERM ask the run to stop at its next evaluation,
    where it saves; a second signal raises KeyboardInterrupt at once."""

    def __init__(self, log):
        self.log, self.received, self.next_env_steps, self._old = log, None, None, {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}

    def _handle(self, signum, frame):
        name = signal.Signals(signum).name
        if self.received is not None:
            raise KeyboardInterrupt
        self.received = name
        at = f", at env step {self.next_env_steps}" if self.next_env_steps is not None else ""
        self.log(f"{name}: stopping at the next evaluation{at}, to save the run there; {name} again stops at once")


def _usable(carry) -> bool:
    return carry is not None and not any(getattr(x, "is_deleted", lambda: False)() for x in jax.tree.leaves(carry))


class Runner:
    """One run's compiled program and its schedule, as public steps.

    `init` makes the carry, `compile` compiles the chunk, the evaluation and the pre-training side by
    side, `chunk` runs one chunk, `pretrain_due` / `pretrain` are the warm-up and pre-training
    schedule, `evaluate` runs the evaluation episodes, `advance` does all of that for one evaluation
    row, and `run` loops over the rows with callbacks. `seeds > 0` is a vmapped sweep of seeds
    run.seed .. run.seed + seeds - 1, every step on a leading seed axis. `devices` ("all" or a count)
    local devices of every process share the run: its env batch, replay and update batch, or for a
    sweep its seeds, are split over them (`mesh`; None on one device of one process). `agent` replaces
    run.agent's Agent in the program, as `eval --ensemble` does with agents.ensemble of it.
    """

    def __init__(self, run: RunConfig, seeds: int = 0, devices: int | str = 1, agent: agents.Agent | None = None):
        self.config, self.seeds = run, seeds
        module = agent or agents.get(run.agent)
        # A device count that does not fit is a ConfigError, as a bad config is in build: before anything compiles.
        self.mesh = sharding.mesh_for(devices, run.train.num_envs, module.batch_size(run.agent_config), seeds)
        constraint = sharding.batch_constraint(self.mesh) if self.mesh is not None and not seeds else None
        self.env, self.agent, self.spec, self.program = build(run, constraint, module)
        p = self.program
        self.seed_list = [run.seed + i for i in range(seeds)] if seeds > 0 else None
        self.num_chunks = p.num_chunks
        self.env_steps_per_chunk = p.steps_per_chunk * p.env_steps_per_iteration
        self.total_steps = p.num_chunks * self.env_steps_per_chunk  # per seed
        self.warmup_iterations = -(-run.train.warmup_steps // p.env_steps_per_iteration)
        self.columns = ["env_steps", "wall_time", "sps", "episode_return", *p.eval_names, "episodes", "updates",
                        *p.metric_names]
        over_seeds = jax.vmap if self.seed_list else (lambda f: f)
        self.shardings = None  # the carry's leaves' shardings, on a mesh
        made, stepped, evaluated = {}, {}, {}  # jit's placement options of init, chunk/pretrain, evaluate
        if self.mesh is not None:
            abstract = jax.eval_shape(over_seeds(p.init), self.keys())
            by_leaf = sharding.seed_shardings if seeds else sharding.carry_shardings
            self.shardings, whole = by_leaf(abstract, self.mesh), sharding.replicated(self.mesh)
            made, evaluated = dict(out_shardings=self.shardings), dict(out_shardings=whole)
            stepped = dict(in_shardings=(self.shardings,), out_shardings=(self.shardings, whole))
        self._init = jax.jit(over_seeds(p.init), **made)
        self._chunk = jax.jit(over_seeds(p.chunk), donate_argnums=0, **stepped)
        self._evaluate = jax.jit(over_seeds(p.evaluate), **evaluated)
        self._pretrain = jax.jit(over_seeds(p.pretrain), donate_argnums=0, **stepped) if p.pretrain else None
        self.compiled = False
        self.outcome = None  # how the last `run` ended

    # ------------------------------------------------------------ the steps

    def keys(self):
        """The init key, or one per seed."""
        if self.seed_list:
            return jax.vmap(jax.random.PRNGKey)(jnp.asarray(self.seed_list))
        return jax.random.PRNGKey(self.config.seed)

    def init(self):
        """The carry at env step 0."""
        return self._init(self.keys())

    def abstract_carry(self):
        """The carry's shapes and dtypes (jax.ShapeDtypeStruct), without computing or compiling it."""
        return jax.eval_shape(self._init, self.keys())

    def place(self, carry):
        """A carry of host arrays (a restored state) on this runner's devices, each leaf sharded as `init`'s."""
        if self.shardings is None:
            return jax.tree.map(jnp.asarray, carry)
        return sharding.place(carry, self.shardings)

    def eval_keys(self, start_chunk: int = 0):
        """The evaluation key(s) of chunk start_chunk + 1, start_chunk + 2, ...: one key, or one per seed."""
        key = jax.random.PRNGKey(self.config.seed + 10_000)
        for _ in range(start_chunk):
            key, _ = jax.random.split(key)
        while True:
            key, k = jax.random.split(key)
            yield jax.random.split(k, self.seeds) if self.seed_list else k

    def compile(self, carry) -> float:
        """Compiles the chunk, the evaluation and (when still due) the pre-training side by side for
        this carry's shapes; returns the seconds it took (0 when already compiled)."""
        if self.compiled:
            return 0.0
        start = time.perf_counter()
        programs = dict(chunk=(self._chunk, (carry,)), evaluate=(self._evaluate, (carry.agent, next(self.eval_keys()))))
        if self._pretrain is not None and not bool(np.all(carry.pretrained)):
            programs["pretrain"] = (self._pretrain, (carry,))
        out = compile_side_by_side(programs)
        self._chunk, self._evaluate = out["chunk"], out["evaluate"]
        self._pretrain = out.get("pretrain", self._pretrain)
        self.compiled = True
        return time.perf_counter() - start

    def compiled_text(self) -> str:
        """The compiled chunk's optimised HLO (after `compile`): where to see the collectives that XLA
        inserted for the shardings."""
        if not self.compiled:
            raise RuntimeError("compiled_text needs the chunk compiled first (Runner.compile)")
        return self._chunk.as_text()

    def chunk(self, carry):
        """One compiled chunk (steps_per_chunk vectorised env steps with their updates): (carry, metrics).
        The carry passed in is donated: use the one returned."""
        return self._chunk(carry)

    def pretrain_chunk(self) -> int | None:
        """After how many chunks the pre-training runs: the first chunk that ends no earlier than the
        warm-up. None for an agent without pre-training, or when the warm-up outlasts the run. The
        single place that schedules it; until then the agent acts, but makes no update, so a warm-up
        that ends on a chunk boundary loses no steps."""
        if self._pretrain is None:
            return None
        chunks = max(1, -(-self.warmup_iterations // self.program.steps_per_chunk))
        return chunks if chunks <= self.num_chunks else None

    def pretrain_env_step(self) -> int | None:
        """The env step (per seed) after which the pre-training runs (see `pretrain_chunk`), or None."""
        chunk = self.pretrain_chunk()
        return None if chunk is None else chunk * self.env_steps_per_chunk

    def pretrain_due(self, carry, chunks_done: int) -> bool:
        """Whether the model pre-training runs after `chunks_done` chunks: its chunk has come, and it
        has not run yet."""
        chunk = self.pretrain_chunk()
        return chunk is not None and chunks_done >= chunk and not bool(np.all(carry.pretrained))

    def pretrain(self, carry):
        """The agent's model pre-training on the replay collected so far: (carry, metrics)."""
        return self._pretrain(carry)

    def evaluate(self, agent_state, key):
        """Evaluation episodes of the agent state: {eval_return, eval_return_std, ...} (device values)."""
        return self._evaluate(agent_state, key)

    def advance(self, carry, chunk_index: int, eval_key, on_pretrain=None):
        """Chunk `chunk_index` (0-based), the pre-training when it is due after it, and the evaluation:
        (carry, Evaluation without its timing since the last row). Raises TrainingError on a NaN."""
        t0 = time.perf_counter()
        carry, metrics = self.chunk(carry)
        jax.block_until_ready(metrics)
        chunk_s = time.perf_counter() - t0
        env_steps = (chunk_index + 1) * self.env_steps_per_chunk
        pretrain_s = 0.0
        if self.pretrain_due(carry, chunk_index + 1):
            if on_pretrain:
                on_pretrain(None, env_steps)
            t = time.perf_counter()
            carry, pre = self.pretrain(carry)
            pre = jax.device_get(pre)  # waits for the pre-training program
            pretrain_s = time.perf_counter() - t
            check_finite(pre, env_steps, " during pre-training")
            if on_pretrain:
                on_pretrain(pre, env_steps)
        t = time.perf_counter()
        ev = self.evaluate(carry.agent, eval_key)
        metrics = jax.device_get(dict(metrics, **ev))
        eval_s = time.perf_counter() - t
        check_finite(metrics, env_steps, unchecked=self.program.task_names)
        return carry, Evaluation(chunk=chunk_index + 1, env_steps=env_steps, wall_time=0.0, sps=0.0, metrics=metrics,
                                 seeds=self.seed_list, chunk_s=chunk_s, pretrain_s=pretrain_s, eval_s=eval_s,
                                 carry=carry)

    def agent_state(self, carry, seed_index: int | None = None):
        """The carry's agent state (of one seed of a sweep, with seed_index)."""
        if seed_index is None:
            return carry.agent
        return jax.tree.map(lambda x: x[seed_index], carry.agent)

    def restore_agent(self, path):
        """An agent state restored from an orbax checkpoint written by a run of this configuration."""
        template = self.agent.init(jax.random.PRNGKey(0), self.spec, self.config.agent_config)
        return checkpoint.restore(path, template)

    # ------------------------------------------------------------ the loop

    def run(self, carry, callbacks=(), start_chunk: int = 0, wall_time: float = 0.0, stop_at: float | None = None,
            log=print) -> Outcome:
        """Runs chunks start_chunk .. num_chunks - 1 from `carry`, one evaluation row after each.

        Each callback (a `loggers.Callback`, or a function of one `Evaluation`) sees every row, in the
        order given; one that returns True stops the run after that row. SIGINT and SIGTERM stop it
        after the current chunk's row (a second one at once, as KeyboardInterrupt). `stop_at` (a
        `time.time()` value) stops it at the last row whose next chunk, timed as the one before
        without its pre-training, would end after it. `wall_time` is the seconds that earlier parts of
        a resumed run took. Returns the Outcome that every callback's on_end got; re-raises an error
        (TrainingError on a NaN, KeyboardInterrupt) after the callbacks' on_end.
        """
        callbacks = [loggers.as_callback(c) for c in callbacks]
        env_steps = start_chunk * self.env_steps_per_chunk
        start = time.perf_counter() - wall_time
        last_time, last_steps = time.perf_counter(), env_steps
        last, outcome = None, None

        def each(hook, *args):
            return [getattr(cb, hook)(self, *args) for cb in callbacks]

        def on_pretrain(metrics, steps):
            if metrics is None:
                each("on_phase", "pre-training")
            else:
                log(f"pre-training done at env step {steps}: " +
                    ", ".join(f"{k}={float(np.mean(v)):.4g}" for k, v in metrics.items()))
                each("on_pretrain", steps, metrics)

        stops = StopSignals(log)
        try:
            with stops:
                each("on_start", env_steps)
                each("on_phase", "compiling")
                stops.next_env_steps = env_steps + self.env_steps_per_chunk
                self.compile(carry)
                each("on_phase", "training")
                reason = None if start_chunk < self.num_chunks else "nothing left to run"
                if stops.received:
                    reason = stops.received
                keys = self.eval_keys(start_chunk)
                for i in range(start_chunk, self.num_chunks):
                    if reason:
                        break
                    stops.next_env_steps = (i + 1) * self.env_steps_per_chunk
                    chunk_start = time.time()
                    carry, ev = self.advance(carry, i, next(keys), on_pretrain)
                    env_steps = ev.env_steps
                    now = time.perf_counter()
                    ev.wall_time = now - start
                    ev.sps = (env_steps - last_steps) * max(self.seeds, 1) / (now - last_time)
                    last_time, last_steps, last = now, env_steps, ev
                    asked = any(bool(r) for r in each("on_evaluation", ev))
                    if ev.pretrain_s:
                        each("on_phase", "training")
                    clock = time.time()
                    if i + 1 >= self.num_chunks:
                        break
                    if stops.received:
                        reason = stops.received
                    elif asked:
                        reason = "a callback asked to stop"
                    elif stop_at is not None and clock + (clock - chunk_start - ev.pretrain_s) > stop_at:
                        reason = "the next chunk would pass the time limit"
            status = "stopped" if reason and env_steps < self.total_steps else "finished"
            outcome = Outcome(status=status, reason=reason or "", env_steps=env_steps, carry=carry, last=last)
        except KeyboardInterrupt:
            outcome = Outcome("interrupted", "KeyboardInterrupt", env_steps, carry if _usable(carry) else None, last)
            self._end(callbacks, outcome, log)
            raise
        except BaseException as e:
            outcome = Outcome("failed", str(e) or type(e).__name__, env_steps, None, last)
            self._end(callbacks, outcome, log)
            raise
        self._end(callbacks, outcome, log)
        return outcome

    def _end(self, callbacks, outcome, log):
        self.outcome = outcome
        for cb in callbacks:
            try:
                cb.on_end(self, outcome)
            except Exception as e:  # one callback's failure must not hide the run's outcome or the others
                if outcome.status in ("finished", "stopped"):
                    raise
                log(f"warning: {type(cb).__name__} at the end of the run: {e}")


# ---------------------------------------------------------------- the run folder

class StateSaver(Callback):
    """Saves the full training state to state.npz: every `every_s` seconds of wall clock (at the first
    evaluation after; 0: never), after every `every_evaluations`-th evaluation (0: never), and when the
    run stops early (a signal, the time limit or a callback). A finished run keeps its state.npz when
    `keep` (train.save_state) and otherwise removes it: the run is done, and a pixel replay is large.
    Every process gathers the state from the devices; only a `write`r (process 0) writes it."""

    def __init__(self, path: Path, config_hash: str, every_s: float, every_evaluations: int, keep: bool,
                 write: bool = True):
        self.path, self.hash, self.every_s, self.every_evaluations, self.keep, self.write = (
            Path(path), config_hash, every_s, every_evaluations, keep, write)
        self.saved_at, self.last = None, time.monotonic()

    def save(self, carry, env_steps, wall_time):
        host = sharding.to_host(carry)
        if self.write:
            checkpoint.save_state(self.path, host, env_steps, round(wall_time, 2), self.hash)
        self.saved_at, self.last = env_steps, time.monotonic()

    def on_start(self, runner, env_steps):
        self.saved_at, self.last = (env_steps if env_steps else None), time.monotonic()

    def on_evaluation(self, runner, ev):
        by_count = self.every_evaluations and ev.chunk % self.every_evaluations == 0
        by_clock = self.every_s and time.monotonic() - self.last >= self.every_s
        if by_count or by_clock:
            self.save(ev.carry, ev.env_steps, ev.wall_time)

    def on_end(self, runner, outcome):
        if outcome.status == "stopped" and outcome.carry is not None and self.saved_at != outcome.env_steps:
            self.save(outcome.carry, outcome.env_steps, outcome.last.wall_time if outcome.last else 0.0)
        if outcome.status == "finished" and not self.keep and self.write:
            self.path.unlink(missing_ok=True)


class Checkpointer(Callback):
    """The orbax checkpoint of the agent state (each seed's, for a sweep) when the run ends with a usable
    state. Every process gathers the state from the devices; only a `write`r (process 0) writes it."""

    def __init__(self, run_dir: Path, log=print, write: bool = True):
        self.run_dir, self.log, self.write = Path(run_dir), log, write

    def on_end(self, runner, outcome):
        if outcome.carry is None:
            return
        try:
            agent = sharding.to_host(outcome.carry.agent)
            if not self.write:
                return
            if runner.seed_list:
                for i, d in enumerate(loggers.seed_folders(self.run_dir, runner.seed_list)):
                    checkpoint.save(d / "checkpoint", jax.tree.map(lambda x: x[i], agent))
            else:
                checkpoint.save(self.run_dir / "checkpoint", agent)
        except Exception as e:  # a failed save must not hide the run's own outcome
            print(f"warning: checkpoint not saved: {e}", file=sys.stderr)


RUN_FILES = ("config.json", "metrics.csv", "summary.csv", "final.json", "returns.png", checkpoint.STATE_FILE,
             checkpoint.STATE_FILE + ".tmp", loggers.WandbLogger.ID_FILE)


def holds_run(run_dir: Path) -> bool:
    """Whether a folder already holds a training run (its config.json or metrics.csv)."""
    return (Path(run_dir) / "config.json").exists() or (Path(run_dir) / "metrics.csv").exists()


def clear_run(run_dir: Path):
    """Removes what a run wrote into a folder (and nothing else): for `--overwrite`."""
    run_dir = Path(run_dir)
    for name in RUN_FILES:
        (run_dir / name).unlink(missing_ok=True)
    for path in list(run_dir.glob("events.out.tfevents.*")):
        path.unlink()
    for path in [run_dir / "checkpoint", run_dir / "wandb", *run_dir.glob("seed_*")]:
        if path.is_dir() and (path.name != path.name.rstrip("0123456789") or path.name in ("checkpoint", "wandb")):
            shutil.rmtree(path)


def _resume_hint(run_dir) -> str:
    return f"resume with: jaxrl-stack train --resume {run_dir}"


def train(run: RunConfig, run_dir, callbacks=(), *, seeds: int = 0, progress: bool = True, log=print,
          resume: bool = False, overwrite: bool = False, stop_at: float | None = None,
          save_every_minutes: float = SAVE_EVERY_MINUTES, log_to=("csv",), devices: int | str = 1) -> dict:
    """Runs training into `run_dir`; `seeds > 0` runs a vmapped sweep of seeds run.seed .. run.seed + seeds - 1,
    on `devices` local devices of every process (see `Runner`); only process 0 writes into `run_dir`.

    `callbacks` run after the run folder's own (metrics.csv and the loggers named in `log_to`: "tensorboard",
    "wandb"; the state saves; the orbax checkpoint; the progress bar), at each evaluation row and at
    the end (see `Runner.run`). A folder that already holds a run is refused unless `resume` (continue
    it from its state.npz, with the rows an unbroken run writes) or `overwrite` (replace it).

    The full state (state.npz) is saved every `save_every_minutes` of wall clock (0: not by the clock),
    after every train.save_state_every-th evaluation with train.save_state, and whenever the run stops
    early: SIGINT, SIGTERM, `stop_at` (a `time.time()` value; see `Runner.run`) or a callback. A stop
    logs "resume with: jaxrl-stack train --resume DIR" and returns the metrics with stopped=True.
    Returns the final metrics (per seed for a sweep). Raises TrainingError on a NaN, ConfigError
    (one line) on a bad configuration or run folder, before anything is compiled or written.
    """
    run_dir = Path(run_dir)
    if save_every_minutes < 0:
        raise ConfigError(f"save every {save_every_minutes:g} minutes must be >= 0 (0: not by the clock)")
    folder_loggers = loggers.make(log_to, run_dir)  # a missing package is a one-line error, first
    main = sharding.is_main()  # the one process that writes the run folder
    if resume and overwrite:
        raise ConfigError("--resume continues a run and --overwrite replaces it; give one of them")
    if not resume and not overwrite and holds_run(run_dir):
        raise ConfigError(f"{run_dir} already holds a run; continue it with --resume {run_dir}, replace it "
                          f"with --overwrite, or give another --run-dir")
    runner = Runner(run, seeds, devices)
    state_path = run_dir / checkpoint.STATE_FILE
    cfg = dict(run.to_json(), seeds=seeds or None, action_repeat=runner.spec.action_repeat,
               episode_length=runner.spec.episode_length, steps_per_chunk=runner.program.steps_per_chunk,
               num_chunks=runner.num_chunks)
    env_steps, wall = 0, 0.0
    if resume:
        if not (run_dir / "config.json").exists():
            raise ConfigError(f"no config.json in {run_dir}; --resume takes the folder of a training run")
        saved_cfg = json.load(open(run_dir / "config.json"))
        _check_same_run(cfg, saved_cfg, run_dir)
        cfg = saved_cfg
        if (run_dir / "final.json").exists():
            done = json.load(open(run_dir / "final.json")).get("env_steps", runner.total_steps)
            raise ConfigError(f"the run in {run_dir} already finished ({done} of {runner.total_steps} env steps)")
        if not state_path.exists():
            raise ConfigError(f"no {checkpoint.STATE_FILE} in {run_dir} to resume from: the run stopped before "
                              f"its first save (every {SAVE_EVERY_MINUTES:g} minutes, on SIGINT or SIGTERM, at "
                              f"--time-limit, or after evaluations with --train.save_state true); start it "
                              f"again with --overwrite")
        env_steps, wall = checkpoint.state_info(state_path, checkpoint.config_hash(cfg))
        if env_steps >= runner.total_steps:
            raise ConfigError(f"the run in {run_dir} already finished ({env_steps} of {runner.total_steps} env steps)")
    elif holds_run(run_dir) and main:  # with overwrite, and once the new run's configuration has passed its checks
        clear_run(run_dir)
    config_hash = checkpoint.config_hash(cfg)
    if main:
        run_dir.mkdir(parents=True, exist_ok=True)
    if main and not resume:
        with open(run_dir / "config.json", "w") as f:
            json.dump(cfg, f, indent=2)

    if resume:
        host, env_steps, wall = checkpoint.load_state(state_path, runner.abstract_carry(), config_hash, warn=log)
        carry = runner.place(host)
        log(f"resuming {run_dir} at env step {env_steps}")
    else:
        carry = runner.init()
    pretrain_at = runner.pretrain_env_step()
    # A note when the wait is more than a twentieth of the warm-up (chunks of whole iterations round a little).
    if not resume and pretrain_at is not None and pretrain_at - run.train.warmup_steps > max(
            runner.program.env_steps_per_iteration, run.train.warmup_steps // 20):
        log(f"note: the pre-training runs at the end of a chunk, at env step {pretrain_at:,}, not at train.warmup_steps "
            f"{run.train.warmup_steps:,}; until then the agent acts without updates. A warm-up of a whole number of "
            f"chunks ({runner.env_steps_per_chunk:,} env steps each, from train.eval_every) loses no steps")
    if runner.mesh is not None:
        split = "seeds" if seeds else "envs and update batch"
        log(f"{split} split over {runner.mesh.size} {jax.default_backend()} devices "
            f"({jax.process_count()} process(es)), mesh axis {sharding.AXIS!r}")
    saver = StateSaver(state_path, config_hash, 60 * save_every_minutes, run.train.save_state_every
                       if run.train.save_state else 0, keep=run.train.save_state, write=main)
    own = [*(folder_loggers if main else []), saver]
    if run.train.checkpoint:
        own.append(Checkpointer(run_dir, log, write=main))
    if progress and main:
        own.append(loggers.ProgressBar())
    start = time.perf_counter() - wall
    try:
        outcome = runner.run(carry, [*own, *callbacks], start_chunk=env_steps // runner.env_steps_per_chunk,
                             wall_time=wall, stop_at=stop_at, log=log)
    except KeyboardInterrupt:
        msg = f"interrupted at env step {runner.outcome.env_steps if runner.outcome else env_steps}; keeping {run_dir}"
        if state_path.exists():
            msg += f"; {_resume_hint(run_dir)} (from its last save)"
        log(msg)
        raise
    last = outcome.last.final() if outcome.last else {}
    if outcome.status == "stopped":
        log(f"stopping at env step {outcome.env_steps} of {runner.total_steps}: {outcome.reason}; "
            f"{_resume_hint(run_dir)}")
        return dict(last, env_steps=outcome.env_steps, stopped=True, stop_reason=outcome.reason)
    if main:
        with open(run_dir / "final.json", "w") as f:
            json.dump(dict(last, wall_time=time.perf_counter() - start), f, indent=2)
    return last


def _check_same_run(cfg: dict, saved: dict, run_dir: Path):
    """A resumed run must be the one its folder's config.json describes (options added since keep their defaults)."""
    now = json.loads(json.dumps(cfg))
    for group in ("env", "agent", "seed", "seeds", "env_options", "agent_config", "train"):
        a, b = now.get(group), saved.get(group)
        if isinstance(a, dict) and isinstance(b, dict):
            diff = sorted(k for k in b if k in a and a[k] != b[k])
        else:
            diff = [] if a == b else [group]
        if diff:
            raise ConfigError(f"{run_dir / 'config.json'} describes another run ({group}: {', '.join(diff)} differ); "
                              f"resume it with the configuration saved there")
