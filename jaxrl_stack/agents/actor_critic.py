"""The soft actor-critic core that SAC and SLAC share: a tanh-Gaussian actor, twin Q critics with a
Polyak-averaged target, their losses, the temperature and its loss, and the optimiser.

What differs between the two agents stays in their modules: what the actor and the critics see (SAC:
both the observation; SLAC: the actor its window of image features and actions, the critics the
model's latent), how the targets are discounted, and the order of the steps (SAC takes the actor's
gradient after the critic's step, SLAC all of them at the same parameters).

The functions read and replace these fields of the agent's state (a `flax.struct.dataclass`):
actor, critic, target_critic, log_alpha (params), actor_opt, critic_opt, alpha_opt (optimiser
states). They take one transition per row as a dict `tr` of [B, ...] arrays:

    obs, next_obs                what the critics see at the transition's start and end
    policy_obs, next_policy_obs  what the actor sees there (optional: obs and next_obs)
    action, reward, weight       the action taken, the reward of the target, the row's weight
    discount                     what multiplies the next state's value (gamma included; 0 at a terminal)
"""
from __future__ import annotations

from typing import Callable

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from jaxrl_stack.networks import MLP, sample_tanh_gaussian

LOG_STD_BOUNDS = ("tanh", "clip")


class Actor(nn.Module):
    """An MLP to the mean and log standard deviation of a Gaussian over each action, squashed by tanh
    when sampled. log_std is kept in [log_std_min, log_std_max] smoothly (bound "tanh") or by clipping
    ("clip", as the official SLAC actor does)."""

    hidden: tuple
    action_size: int
    log_std_min: float
    log_std_max: float
    log_std_bound: str = "tanh"
    hidden_init: Callable = nn.linear.default_kernel_init

    @nn.compact
    def __call__(self, x):
        out = MLP(self.hidden, 2 * self.action_size, hidden_init=self.hidden_init)(x)
        mean, log_std = jnp.split(out, 2, -1)
        if self.log_std_bound == "clip":
            return mean, jnp.clip(log_std, self.log_std_min, self.log_std_max)
        return mean, self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (jnp.tanh(log_std) + 1)


class TwinCritic(nn.Module):
    """Two independent Q MLPs on concat(obs, action): (q1, q2), each [...]. With `stacked`, the two
    are one MLP vmapped over a leading parameter axis of 2: the same function with one batched
    matmul per layer instead of two matmuls."""

    hidden: tuple
    layer_norm: bool = False
    hidden_init: Callable = nn.linear.default_kernel_init
    stacked: bool = False

    @nn.compact
    def __call__(self, obs, action):
        x = jnp.concatenate([obs, action], -1)
        if self.stacked:
            pair = nn.vmap(MLP, variable_axes={"params": 0}, split_rngs={"params": True}, in_axes=None,
                           out_axes=0, axis_size=2)
            q = pair(self.hidden, 1, layer_norm=self.layer_norm, hidden_init=self.hidden_init)(x)[..., 0]
            return q[0], q[1]
        q1, q2 = (MLP(self.hidden, 1, layer_norm=self.layer_norm, hidden_init=self.hidden_init)(x)[..., 0]
                  for _ in range(2))
        return q1, q2


def adam(lr: float, max_grad_norm: float = 0.0):
    """Adam, after a global gradient-norm clip when max_grad_norm > 0."""
    tx = optax.adam(lr)
    if max_grad_norm > 0:
        tx = optax.chain(optax.clip_by_global_norm(max_grad_norm), tx)
    return tx


def init(k_actor, k_critic, actor: Actor, critic: TwinCritic, policy_obs, obs, action, init_alpha: float,
         actor_tx, critic_tx, alpha_tx) -> dict:
    """The actor-critic fields of a fresh agent state, from example inputs [1, ...]: params (the
    target critic a copy of the critic), log temperature and optimiser states."""
    actor_params = actor.init(k_actor, policy_obs)
    critic_params = critic.init(k_critic, obs, action)
    log_alpha = jnp.log(jnp.asarray(init_alpha, jnp.float32))
    return dict(actor=actor_params, critic=critic_params, target_critic=critic_params, log_alpha=log_alpha,
                actor_opt=actor_tx.init(actor_params), critic_opt=critic_tx.init(critic_params),
                alpha_opt=alpha_tx.init(log_alpha))


def sample_action(actor: Actor, params, x, key):
    """Reparameterised tanh-Gaussian sample and its log-probability."""
    mean, log_std = actor.apply(params, x)
    return sample_tanh_gaussian(mean, log_std, key)


def wmean(x, w):
    """Mean of x weighted by w (0 when every weight is 0)."""
    return jnp.sum(w * x) / jnp.maximum(w.sum(), 1.0)


def critic_loss(critic_params, state, actor: Actor, critic: TwinCritic, tr, key, scale: float = 1.0):
    """scale * the weighted mean of both critics' squared TD errors against the soft target
    reward + discount * (min target-Q(s', a') - alpha log pi(a' | s')), a' drawn from the actor."""
    next_action, next_log_prob = sample_action(actor, state.actor, tr.get("next_policy_obs", tr["next_obs"]), key)
    tq1, tq2 = critic.apply(state.target_critic, tr["next_obs"], next_action)
    target_v = jnp.minimum(tq1, tq2) - jnp.exp(state.log_alpha) * next_log_prob
    target = jax.lax.stop_gradient(tr["reward"] + tr["discount"] * target_v)
    q1, q2 = critic.apply(critic_params, tr["obs"], tr["action"])
    loss = wmean(scale * ((q1 - target) ** 2 + (q2 - target) ** 2), tr["weight"])
    return loss, dict(critic_loss=loss, q_mean=wmean(q1, tr["weight"]))


def actor_loss(actor_params, state, actor: Actor, critic: TwinCritic, tr, key):
    """alpha log pi(a | s) - min Q(s, a) for a reparameterised a, weighted; also the policy's entropy."""
    action, log_prob = sample_action(actor, actor_params, tr.get("policy_obs", tr["obs"]), key)
    q1, q2 = critic.apply(state.critic, tr["obs"], action)
    loss = wmean(jnp.exp(state.log_alpha) * log_prob - jnp.minimum(q1, q2), tr["weight"])
    return loss, dict(actor_loss=loss, entropy=-wmean(log_prob, tr["weight"]))


def alpha_loss(log_alpha, state, entropy):
    """Temperature loss toward the target entropy -target_entropy_scale * |A| (the state's config)."""
    target = -state.config.target_entropy_scale * state.spec.action_size
    # Gradient raises alpha when entropy is below target, lowers it when above.
    return log_alpha * jax.lax.stop_gradient(entropy - target)


def apply_gradients(tx, grads, opt_state, params):
    """One optimiser step: (new params, new optimiser state)."""
    updates, opt_state = tx.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state


def critic_step(state, actor: Actor, critic: TwinCritic, tx, tr, key, tau: float, scale: float = 1.0):
    """One critic step and the Polyak update of its target: (state, metrics critic_loss, q_mean)."""
    grads, metrics = jax.grad(critic_loss, has_aux=True)(state.critic, state, actor, critic, tr, key, scale)
    params, opt_state = apply_gradients(tx, grads, state.critic_opt, state.critic)
    target = optax.incremental_update(params, state.target_critic, tau)
    return state.replace(critic=params, critic_opt=opt_state, target_critic=target), metrics


def actor_step(state, actor: Actor, critic: TwinCritic, actor_tx, alpha_tx, tr, key):
    """One actor step and one temperature step, both from `state`: (state, metrics actor_loss, entropy)."""
    grads, metrics = jax.grad(actor_loss, has_aux=True)(state.actor, state, actor, critic, tr, key)
    alpha_grad = jax.grad(alpha_loss)(state.log_alpha, state, metrics["entropy"])
    params, opt_state = apply_gradients(actor_tx, grads, state.actor_opt, state.actor)
    log_alpha, alpha_opt = apply_gradients(alpha_tx, alpha_grad, state.alpha_opt, state.log_alpha)
    return state.replace(actor=params, actor_opt=opt_state, log_alpha=log_alpha, alpha_opt=alpha_opt), metrics
