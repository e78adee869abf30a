"""Soft Actor-Critic (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications").

Twin Q critics with Polyak-averaged targets, a tanh-squashed Gaussian policy and
automatic temperature tuning toward a target entropy of -|A|. Pure functions of
an `AgentState`; the config and env spec ride along as static fields.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxrl_stack.networks import MLP, sample_tanh_gaussian


@dataclasses.dataclass(frozen=True)
class Config:
    lr: float = 3e-4
    """Adam learning rate for actor, critics and temperature."""
    batch_size: int = 256
    """Transitions per gradient update."""
    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak rate of the target critics."""
    hidden: tuple = (256, 256)
    """Hidden widths of the actor MLP (and of the critics unless critic_hidden is set)."""
    critic_hidden: tuple = ()
    """Hidden widths of each critic MLP; () uses `hidden`. FastTD3 uses wider critics than actors."""
    n_step: int = 1
    """Steps of observed reward before bootstrapping: the target is sum_k gamma^k r_k + gamma^m V(s_m),
    cut at the episode's end (m <= n_step). 1 is the usual one-step SAC target."""
    critic_layer_norm: bool = False
    """LayerNorm before each critic activation."""
    init_alpha: float = 1.0
    """Initial temperature."""
    target_entropy_scale: float = 1.0
    """Target entropy is -scale * |A|."""
    log_std_min: float = -5.0
    """Lower bound of the policy log standard deviation."""
    log_std_max: float = 2.0
    """Upper bound of the policy log standard deviation."""
    actor_update_every: int = 1
    """Update the actor and temperature every this many critic updates."""
    max_grad_norm: float = 0.0
    """Global gradient-norm clip (0: off)."""
    obs_norm: bool = False
    """Standardise observations by the running mean and variance of every batch `update` has seen
    (Brax's and FastSAC's SAC normalise by default); features of near-zero spread are left unscaled."""

    def __post_init__(self):
        if isinstance(self.n_step, bool) or not isinstance(self.n_step, int) or self.n_step < 1:
            raise ValueError(f"agent.n_step={self.n_step!r} is not valid; valid choices: an integer >= 1")


class Critic(nn.Module):
    hidden: tuple
    layer_norm: bool

    @nn.compact
    def __call__(self, obs, action):
        x = jnp.concatenate([obs, action], -1)
        q1 = MLP(self.hidden, 1, layer_norm=self.layer_norm)(x)[..., 0]
        q2 = MLP(self.hidden, 1, layer_norm=self.layer_norm)(x)[..., 0]
        return q1, q2


class Actor(nn.Module):
    hidden: tuple
    action_size: int
    log_std_min: float
    log_std_max: float

    @nn.compact
    def __call__(self, obs):
        out = MLP(self.hidden, 2 * self.action_size)(obs)
        mean, log_std = jnp.split(out, 2, -1)
        # Smoothly squash log_std into [min, max].
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (jnp.tanh(log_std) + 1)
        return mean, log_std


@struct.dataclass
class AgentState:
    actor: Any
    critic: Any
    target_critic: Any
    log_alpha: jax.Array
    actor_opt: Any
    critic_opt: Any
    alpha_opt: Any
    step: jax.Array
    obs_stats: Any  # dict(count, mean, var) with obs_norm, else None
    config: Config = struct.field(pytree_node=False)
    spec: Any = struct.field(pytree_node=False)


def _nets(config: Config, action_size: int):
    actor = Actor(tuple(config.hidden), action_size, config.log_std_min, config.log_std_max)
    critic = Critic(tuple(config.critic_hidden or config.hidden), config.critic_layer_norm)
    return actor, critic


def _optimizer(config: Config):
    tx = optax.adam(config.lr)
    if config.max_grad_norm > 0:
        tx = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), tx)
    return tx


def _flat_obs(obs):
    if isinstance(obs, dict):
        return obs["state"].astype(jnp.float32)
    return obs.astype(jnp.float32)


NORM_EPS = 1e-4  # variance floor: features that barely move (to 1e-2 std) are not blown up


def normalize(stats, obs):
    """obs standardised by the running statistics (identity when they are None)."""
    if stats is None:
        return obs
    return jnp.clip((obs - stats["mean"]) / jnp.sqrt(stats["var"] + NORM_EPS), -10.0, 10.0)


def update_stats(stats, obs, weight):
    """Merges the weighted batch obs [B, D] into the running mean and variance (Chan et al.'s parallel rule)."""
    if stats is None:
        return None
    w = weight[:, None]
    n_b = jnp.maximum(weight.sum(), 1.0)
    mean_b = jnp.sum(w * obs, 0) / n_b
    var_b = jnp.sum(w * (obs - mean_b) ** 2, 0) / n_b
    n = stats["count"] + n_b
    delta = mean_b - stats["mean"]
    mean = stats["mean"] + delta * n_b / n
    var = (stats["var"] * stats["count"] + var_b * n_b + delta**2 * stats["count"] * n_b / n) / n
    return dict(count=n, mean=mean, var=var)


def init(key, spec, config: Config) -> AgentState:
    if spec.has_pixels:
        raise ValueError("sac works on state observations; use a state env (e.g. 'stack', not 'stack_pixels')")
    obs_dim = spec.obs["state"].shape[-1] if isinstance(spec.obs, dict) else spec.obs.shape[-1]
    actor, critic = _nets(config, spec.action_size)
    k1, k2 = jax.random.split(key)
    obs = jnp.zeros((1, obs_dim))
    act = jnp.zeros((1, spec.action_size))
    actor_params = actor.init(k1, obs)
    critic_params = critic.init(k2, obs, act)
    log_alpha = jnp.log(jnp.asarray(config.init_alpha, jnp.float32))
    tx = _optimizer(config)
    stats = None
    if config.obs_norm:  # until the first update: mean 0, variance 1
        stats = dict(count=jnp.zeros((), jnp.float32), mean=jnp.zeros(obs_dim), var=jnp.ones(obs_dim))
    return AgentState(
        actor=actor_params, critic=critic_params, target_critic=critic_params, log_alpha=log_alpha,
        actor_opt=tx.init(actor_params), critic_opt=tx.init(critic_params), alpha_opt=tx.init(log_alpha),
        step=jnp.zeros((), jnp.int32), obs_stats=stats, config=config, spec=spec,
    )


def sequence_length(config: Config) -> int:
    return config.n_step + 1


def batch_size(config: Config) -> int:
    return config.batch_size


def observe(state, carry, obs, first, action):
    return carry


def init_carry(state: AgentState, num_envs: int):
    return ()


def _sample_action(actor, params, obs, key):
    """Reparameterised tanh-Gaussian sample and its log-probability."""
    mean, log_std = actor.apply(params, obs)
    return sample_tanh_gaussian(mean, log_std, key)


def act(state: AgentState, carry, obs, first, key, explore: bool):
    actor, _ = _nets(state.config, state.spec.action_size)
    obs = normalize(state.obs_stats, _flat_obs(obs))
    if explore:
        action, _ = _sample_action(actor, state.actor, obs, key)
    else:
        mean, _ = actor.apply(state.actor, obs)
        action = jnp.tanh(mean)
    return action, carry


def transitions(batch, gamma: float):
    """Replay sequences [n + 1, B] -> n-step transitions.

    Row k holds the reward and terminal flag of arriving at obs[k], and mask[k] = 1 while row k is in
    the episode of row 0 (masks only fall). The target bootstraps from the last row m in the episode:
    reward = sum_{k=1..m} gamma^(k-1) reward[k], discount = gamma^m (1 - terminal[m]).
    """
    obs = batch["obs"]["state"] if isinstance(batch["obs"], dict) else batch["obs"]
    mask = batch["mask"][1:]  # [n, B]
    n = mask.shape[0]
    powers = gamma ** jnp.arange(n, dtype=jnp.float32)[:, None]
    last = jnp.maximum(jnp.sum(mask, 0).astype(jnp.int32), 1)  # m: [B]
    next_obs = jnp.take_along_axis(obs, last[None, :, None], 0)[0]
    terminal = jnp.take_along_axis(batch["terminal"], last[None], 0)[0]
    return dict(
        obs=_flat_obs(obs[0]),
        next_obs=_flat_obs(next_obs),
        action=batch["action"][0],
        reward=jnp.sum(powers * mask * batch["reward"][1:], 0),
        discount=gamma ** last.astype(jnp.float32) * (1.0 - terminal),
        weight=mask[0],
    )


def critic_loss(critic_params, state: AgentState, tr, key):
    cfg = state.config
    actor, critic = _nets(cfg, state.spec.action_size)
    next_action, next_log_prob = _sample_action(actor, state.actor, tr["next_obs"], key)
    tq1, tq2 = critic.apply(state.target_critic, tr["next_obs"], next_action)
    alpha = jnp.exp(state.log_alpha)
    target_v = jnp.minimum(tq1, tq2) - alpha * next_log_prob
    target = jax.lax.stop_gradient(tr["reward"] + tr["discount"] * target_v)
    q1, q2 = critic.apply(critic_params, tr["obs"], tr["action"])
    w = tr["weight"]
    loss = jnp.sum(w * ((q1 - target) ** 2 + (q2 - target) ** 2)) / jnp.maximum(w.sum(), 1.0)
    return loss, dict(critic_loss=loss, q_mean=jnp.sum(w * q1) / jnp.maximum(w.sum(), 1.0))


def actor_loss(actor_params, state: AgentState, tr, key):
    actor, critic = _nets(state.config, state.spec.action_size)
    action, log_prob = _sample_action(actor, actor_params, tr["obs"], key)
    q1, q2 = critic.apply(state.critic, tr["obs"], action)
    alpha = jnp.exp(state.log_alpha)
    w = tr["weight"]
    loss = jnp.sum(w * (alpha * log_prob - jnp.minimum(q1, q2))) / jnp.maximum(w.sum(), 1.0)
    entropy = -jnp.sum(w * log_prob) / jnp.maximum(w.sum(), 1.0)
    return loss, dict(actor_loss=loss, entropy=entropy)


def alpha_loss(log_alpha, state: AgentState, entropy):
    target = -state.config.target_entropy_scale * state.spec.action_size
    # Gradient raises alpha when entropy is below target, lowers it when above.
    return log_alpha * jax.lax.stop_gradient(entropy - target)


def update(state: AgentState, batch, key):
    cfg = state.config
    tx = _optimizer(cfg)
    tr = transitions(batch, cfg.gamma)
    stats = update_stats(state.obs_stats, tr["obs"], tr["weight"])
    tr = dict(tr, obs=normalize(stats, tr["obs"]), next_obs=normalize(stats, tr["next_obs"]))
    state = state.replace(obs_stats=stats)
    k_critic, k_actor = jax.random.split(key)

    grads, metrics = jax.grad(critic_loss, has_aux=True)(state.critic, state, tr, k_critic)
    updates, critic_opt = tx.update(grads, state.critic_opt, state.critic)
    critic = optax.apply_updates(state.critic, updates)
    target = optax.incremental_update(critic, state.target_critic, cfg.tau)
    state = state.replace(critic=critic, critic_opt=critic_opt, target_critic=target)

    def actor_step(state):
        grads, m = jax.grad(actor_loss, has_aux=True)(state.actor, state, tr, k_actor)
        updates, actor_opt = tx.update(grads, state.actor_opt, state.actor)
        actor = optax.apply_updates(state.actor, updates)
        a_grad = jax.grad(alpha_loss)(state.log_alpha, state, m["entropy"])
        a_updates, alpha_opt = tx.update(a_grad, state.alpha_opt, state.log_alpha)
        log_alpha = optax.apply_updates(state.log_alpha, a_updates)
        return state.replace(actor=actor, actor_opt=actor_opt, log_alpha=log_alpha, alpha_opt=alpha_opt), m

    if cfg.actor_update_every == 1:
        state, m = actor_step(state)
    else:
        def skip(state):
            return state, dict(actor_loss=jnp.zeros(()), entropy=jnp.zeros(()))
        state, m = jax.lax.cond(state.step % cfg.actor_update_every == 0, actor_step, skip, state)
    metrics.update(m, alpha=jnp.exp(state.log_alpha))
    return state.replace(step=state.step + 1), metrics
