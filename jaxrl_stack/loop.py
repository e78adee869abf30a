"""The fused training program: act -> env step -> replay add -> K updates, as one `lax.scan`.

`build(env, agent, agent_config, train_config)` returns a `Program` of jittable
pure functions over a `Carry` pytree; `agent` is an `agents.Agent` record, whose
fields are all the loop reads of it. The host loop in `jaxrl_stack.train`
calls `chunk` repeatedly and evaluates between chunks; a seed sweep is the same
functions under `jax.vmap` over a leading seed axis of the carry.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from jaxrl_stack import replay as rb
from jaxrl_stack.agents import Agent


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    total_steps: int = 100_000
    """Environment steps to train for (agent steps x action repeat, summed over envs)."""
    num_envs: int = 8
    """Parallel training environments."""
    warmup_steps: int = 5_000
    """Environment steps of uniform random actions before updates start. An agent with a pre-training
    phase (SLAC's model, TD-MPC's seed updates) pre-trains at the end of the chunk in which the warm-up
    ends and updates only after it, so a warm-up of whole chunks (eval_every env steps) loses no steps."""
    updates_per_step: int = 1
    """Gradient updates after each vectorised env step (one step of all envs)."""
    capacity_per_env: int = 0
    """Replay rows per env; 0 sizes the buffer to hold the whole run, up to 1M rows in all."""
    eval_every: int = 10_000
    """Environment steps between evaluations (also the compiled chunk's length)."""
    eval_episodes: int = 10
    """Evaluation episodes, run in parallel envs with the deterministic policy."""
    eval_sampled: bool = False
    """Also evaluate the sampling (exploring) policy, as eval_return_sampled: the published SLAC
    curves are of that policy. Doubles the evaluation time."""
    checkpoint: bool = True
    """Save the agent state with orbax when the run ends, stops or is interrupted."""
    save_state: bool = False
    """Also save the whole training state (agent, replay, envs, keys) to state.npz after every
    save_state_every-th evaluation, and keep it when the run finishes. Without it the state is still
    saved every `--save-every` minutes and when the run stops (SIGINT, SIGTERM, `--time-limit`), so
    that `jaxrl-stack train --resume DIR` continues the run, and deleted when the run finishes."""
    save_state_every: int = 1
    """With save_state: save after every this many evaluations; 0 saves only by the clock and when
    the run stops (a pixel replay takes seconds to write)."""
    sample_together: bool = False
    """Draw the batches of a vectorised step's updates_per_step updates in one replay sample of
    updates_per_step x batch sequences, as Brax's SAC does, instead of one sample per update. The
    same distribution of batches with fewer, larger gathers; the random draws differ, so runs are
    not bit-equal to those without it."""
    demo_envs: int = 0
    """Training envs that act with the env's scripted oracle for the whole run (stack only), so that
    demo_envs / num_envs of the replay's rows are demonstrations; evaluation uses the agent alone."""


@struct.dataclass
class Carry:
    agent: Any
    actor: Any  # per-env actor memory (agent.init_carry)
    env: Any  # batched env State [N, ...]
    replay: rb.ReplayState
    key: jax.Array
    iteration: jax.Array  # int32: vectorised env steps taken
    episode_return: jax.Array  # float32 [N] running return of the current episode
    pretrained: jax.Array  # bool: updates may run (set by the host after pre-training)


@dataclasses.dataclass(frozen=True)
class Program:
    init: Callable  # key -> Carry
    chunk: Callable  # Carry -> (Carry, metrics)
    evaluate: Callable  # (agent_state, key) -> metrics
    eval_names: tuple  # the keys of evaluate's metrics, in column order
    pretrain: Callable | None  # Carry -> (Carry, metrics)
    steps_per_chunk: int
    num_chunks: int
    env_steps_per_iteration: int
    metric_names: tuple
    task_labels: tuple = ()  # "triplet1", ...: eval_{success,return,episodes}{suffix}_{label} per task (envs.core's tasks)

    @property
    def task_names(self) -> tuple:
        """The eval_names of per-task results: success and return are NaN where no evaluation episode drew
        the task."""
        return tuple(n for n in self.eval_names for label in self.task_labels if n.endswith(f"_{label}"))


def capacity_for(cfg: TrainConfig, action_repeat: int) -> int:
    if cfg.capacity_per_env:
        return cfg.capacity_per_env
    iterations = -(-cfg.total_steps // (cfg.num_envs * action_repeat))
    return max(2, min(iterations + 1, 1_000_000 // cfg.num_envs))


def replay_row(obs, action, env_state):
    """One replay row: the obs, the action taken there, and how we arrived at the obs."""
    terminal = env_state.done * (1.0 - env_state.info["truncation"])
    return dict(obs=obs, action=action, reward=env_state.reward, terminal=terminal, first=env_state.info["first"])


def build(env, agent, agent_config, cfg: TrainConfig, spec=None, eval_env=None, demo_act=None,
          shard_batch=None) -> Program:
    """eval_env: the env that evaluation runs on (default `env`), e.g. without a training curriculum.
    demo_act: (obs [N, ...], key) -> actions [N, A], the scripted policy of the first cfg.demo_envs envs.
    shard_batch: (tree, axis) -> tree, constraining every leaf's `axis` (the env or batch axis) to be
    split over devices (sharding.batch_constraint); None leaves placement to the compiler."""
    import envs as envs_pkg

    spec = spec or envs_pkg.spec(env)
    n = cfg.num_envs
    ar = spec.action_repeat
    per_iteration = n * ar
    if not isinstance(agent, Agent):
        raise TypeError(f"loop.build takes an agents.Agent record (as agents.get returns), got {type(agent).__name__}")
    seq_len = agent.sequence_length(agent_config)
    # An agent whose sequences may run on into the next episode says so (replay.sample's cross_episodes).
    cross = bool(agent.crosses_episodes(agent_config))
    batch = agent.batch_size(agent_config)
    warmup_iterations = -(-cfg.warmup_steps // per_iteration)
    # Chunks of equal length (one compile) that cover total_steps with the least overshoot.
    total_iterations = -(-cfg.total_steps // per_iteration)
    num_chunks = max(1, min(total_iterations, round(cfg.total_steps / cfg.eval_every)))
    steps_per_chunk = -(-total_iterations // num_chunks)
    capacity = capacity_for(cfg, ar)
    has_pretrain = agent.pretrain_steps(agent_config) > 0
    reset = jax.vmap(env.reset)
    has_success = "success" in jax.eval_shape(env.reset, jax.random.PRNGKey(0)).metrics
    step_env = envs_pkg.batch_step(env)  # resets computed only when some env needs one
    eval_env = env if eval_env is None else eval_env
    eval_reset, eval_step = jax.vmap(eval_env.reset), envs_pkg.batch_step(eval_env)
    # An env whose episodes each draw one of several tasks names them (envs.core.Env.tasks): success and return
    # are then also reported per task, as means over the evaluation episodes that drew it (NaN where none did),
    # with the number of those episodes.
    task_key, task_ids = getattr(eval_env, "tasks", None) or (None, ())
    task_ids = tuple(task_ids) if has_success and len(task_ids) > 1 else ()
    task_labels = tuple(f"{task_key}{t}" for t in task_ids)
    if cfg.demo_envs and demo_act is None:
        raise ValueError("train.demo_envs > 0 needs a scripted policy (demo_act)")
    is_demo = jnp.arange(n) < cfg.demo_envs  # [N]
    constrain = shard_batch or (lambda tree, axis: tree)

    def draw(replay, key):  # [L, B, ...], split on B over devices
        return constrain(rb.sample(replay, key, batch, seq_len, cross), 1)

    def init(key):
        k_agent, k_env, k_carry = jax.random.split(key, 3)
        agent_state = agent.init(k_agent, spec, agent_config)
        env_state = reset(jax.random.split(k_env, n))
        example = jax.tree.map(lambda x: x[0], replay_row(env_state.obs, jnp.zeros((n, spec.action_size)), env_state))
        return Carry(
            agent=agent_state, actor=agent.init_carry(agent_state, n), env=env_state,
            replay=rb.init(example, capacity, n), key=k_carry, iteration=jnp.zeros((), jnp.int32),
            episode_return=jnp.zeros((n,), jnp.float32), pretrained=jnp.asarray(not has_pretrain),
        )

    def update_into(state_metrics, sample, key):  # one update; its metrics join the step's mean
        state, acc = state_metrics
        state, m = agent.update(state, sample, key)
        return state, jax.tree.map(lambda a, b: a + b / cfg.updates_per_step, acc, m)

    def updates(agent_state, replay, key):
        start = (agent_state, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), metric_shapes))
        u = cfg.updates_per_step
        if not cfg.sample_together:
            def body(i, state_metrics):
                k_sample, k_update = jax.random.split(jax.random.fold_in(key, i))
                return update_into(state_metrics, draw(replay, k_sample), k_update)

            return jax.lax.fori_loop(0, u, body, start)
        k_sample, k_update = jax.random.split(key)
        flat = rb.sample(replay, k_sample, u * batch, seq_len, cross)  # [L, U*B, ...]
        # [U, L, B, ...]: update i takes sequences i*B .. (i+1)*B - 1.
        batches = jax.tree.map(lambda x: jnp.swapaxes(x.reshape(x.shape[0], u, batch, *x.shape[2:]), 0, 1), flat)
        xs = (constrain(batches, 2), jax.random.split(k_update, u))
        return jax.lax.scan(lambda sm, x: (update_into(sm, *x), None), start, xs)[0]

    def one_step(carry: Carry, _):
        key, k_act, k_random, k_update = jax.random.split(carry.key, 4)
        env_state = carry.env
        first = env_state.info["first"]
        warm = carry.iteration < warmup_iterations

        def policy(_):
            return agent.act(carry.agent, carry.actor, env_state.obs, first, k_act, True)

        def random(_):
            a = jax.random.uniform(k_random, (n, spec.action_size), minval=-1.0, maxval=1.0)
            # Keep the actor memory in step with the episodes even while acting randomly.
            if agent.observe is not None:
                return a, agent.observe(carry.agent, carry.actor, env_state.obs, first, a)
            _, actor = agent.act(carry.agent, carry.actor, env_state.obs, first, k_act, True)
            return a, actor

        action, actor = jax.lax.cond(warm, random, policy, None)
        if cfg.demo_envs:
            action = jnp.where(is_demo[:, None], demo_act(env_state.obs, k_random), action)
        replay = rb.add(carry.replay, replay_row(env_state.obs, action, env_state))
        replay = replay.replace(data=constrain(replay.data, 1))  # [capacity_per_env, N, ...]
        env_state, actor = constrain((step_env(env_state, action), actor), 0)
        ep_ret = constrain(carry.episode_return * (1.0 - env_state.info["first"]) + env_state.reward, 0)
        finished = env_state.done

        ready = (~warm) & carry.pretrained & (replay.size >= seq_len)
        agent_state, metrics = jax.lax.cond(
            ready, lambda a: updates(a, replay, k_update),
            lambda a: (a, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), metric_shapes)), carry.agent)
        out = dict(metrics=metrics, ready=ready.astype(jnp.float32),
                   return_sum=jnp.sum(ep_ret * finished), return_count=jnp.sum(finished))
        carry = carry.replace(agent=agent_state, actor=actor, env=env_state, replay=replay, key=key,
                              iteration=carry.iteration + 1, episode_return=ep_ret)
        return carry, out

    def chunk(carry: Carry):
        carry, out = jax.lax.scan(one_step, carry, None, length=steps_per_chunk)
        ready = out["ready"]
        denom = jnp.maximum(ready.sum(), 1.0)
        metrics = {k: jnp.sum(v * ready) / denom for k, v in out["metrics"].items()}
        count = out["return_count"].sum()
        metrics["episode_return"] = jnp.where(count > 0, out["return_sum"].sum() / jnp.maximum(count, 1.0), jnp.nan)
        metrics["episodes"] = count
        metrics["updates"] = ready.sum() * cfg.updates_per_step
        return carry, metrics

    def episodes(agent_state, key, explore: bool):
        """Returns [M], successes [M] and tasks [M] (0 without task_ids) of eval_episodes episodes, from one
        reset of M envs."""
        m = cfg.eval_episodes
        k_env, key = jax.random.split(key)
        state = eval_reset(jax.random.split(k_env, m))
        tasks = state.info[task_key] if task_ids else jnp.zeros(m, jnp.int32)
        actor = agent.init_carry(agent_state, m)

        def body(c, k):
            state, actor, total, alive = c
            action, actor = agent.act(agent_state, actor, state.obs, state.info["first"], k, explore)
            state = eval_step(state, action)
            total = total + alive * state.reward
            out = state.metrics.get("success", jnp.zeros(m)) * alive * state.done
            alive = alive * (1.0 - state.done)
            return (state, actor, total, alive), out

        init_c = (state, actor, jnp.zeros(m), jnp.ones(m))
        (_, _, total, _), success = jax.lax.scan(body, init_c, jax.random.split(key, spec.episode_length))
        return total, success.sum(0), tasks

    policies = {"": False, "_sampled": True} if cfg.eval_sampled else {"": False}  # name suffix -> explore

    def eval_keys(suffix):
        return ((f"eval_return{suffix}", f"eval_return{suffix}_std") + ((f"eval_success{suffix}",) if has_success else ())
                + tuple(f"eval_{what}{suffix}_{label}" for what in ("success", "return", "episodes")
                        for label in task_labels))

    eval_names = tuple(name for suffix in policies for name in eval_keys(suffix))

    def evaluate(agent_state, key):
        out = {}
        for i, (suffix, explore) in enumerate(policies.items()):
            total, success, tasks = episodes(agent_state, jax.random.fold_in(key, i) if i else key, explore)
            drew = [tasks == t for t in task_ids]
            counts = [d.sum().astype(jnp.float32) for d in drew]

            def per_task(x):  # the mean over each task's episodes, NaN for a task none drew
                return [jnp.where(c > 0, jnp.sum(x * d) / jnp.maximum(c, 1.0), jnp.nan) for d, c in zip(drew, counts)]

            out.update(zip(eval_keys(suffix), (total.mean(), total.std(), success.mean(), *per_task(success),
                                               *per_task(total), *counts)))
        return out

    pretrain = None
    if has_pretrain:
        def pretrain(carry: Carry):
            steps = agent.pretrain_steps(agent_config)
            key, k = jax.random.split(carry.key)

            def body(i, c):
                state, acc = c
                k_sample, k_update = jax.random.split(jax.random.fold_in(k, i))
                state, m = agent.pretrain_update(state, draw(carry.replay, k_sample), k_update)
                return state, jax.tree.map(lambda a, b: a + b / steps, acc, m)

            shapes = jax.eval_shape(lambda: agent.pretrain_update(
                carry.agent, rb.sample(carry.replay, k, batch, seq_len, cross), k)[1])
            zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
            state, metrics = jax.lax.fori_loop(0, steps, body, (carry.agent, zeros))
            return carry.replace(agent=state, key=key, pretrained=jnp.asarray(True)), metrics

    # Metric structure of one update, known before any compilation of the loop.
    example = jax.eval_shape(init, jax.random.PRNGKey(0))
    metric_shapes = jax.eval_shape(
        lambda c: agent.update(c.agent, rb.sample(c.replay, c.key, batch, seq_len, cross), c.key)[1], example)
    names = tuple(sorted(metric_shapes))
    return Program(init=init, chunk=chunk, evaluate=evaluate, eval_names=eval_names, pretrain=pretrain,
                   steps_per_chunk=steps_per_chunk, num_chunks=num_chunks, env_steps_per_iteration=per_iteration,
                   metric_names=names, task_labels=task_labels)
