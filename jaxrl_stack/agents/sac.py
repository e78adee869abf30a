"""Soft Actor-Critic (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications").

Twin Q critics with Polyak-averaged targets, a tanh-squashed Gaussian policy and
automatic temperature tuning toward a target entropy of -|A|. Pure functions of
an `AgentState`; the config and env spec ride along as static fields. The actor,
critics, losses, temperature and optimiser are `actor_critic`'s (shared with SLAC);
this module adds the n-step transitions, the observation statistics and the
order of the steps.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxrl_stack.agents import Agent
from jaxrl_stack.agents import actor_critic as ac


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
    critic_stacked: bool = False
    """Compute the twin critics as one MLP vmapped over stacked parameters (one batched matmul per
    layer) rather than two MLPs: the same function, fewer and larger kernels; its checkpoints hold
    the critics' parameters stacked, so they load only with this option on."""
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
    ignore_obs: tuple = ()
    """Indices of observation features that actor and critics never see (0 in their input, after the
    standardisation); () sees all. For a policy that should not depend on features that are constant in
    training, such as the stack's object sizes (51-59) when it trains on one triplet and is evaluated on
    others."""
    constant_obs_std: float = 0.0
    """Features whose running standard deviation (in the observation's own units) is below this read as 0,
    their training mean, in actor and critics; 0: off. Needs obs_norm. A feature that did not vary in
    training has weights nothing trained, so at evaluation a change in it (another triplet's object
    heights, a base that is pushed for once) moves the policy in no learned direction: held at its mean,
    the policy sees what it trained on. Unlike ignore_obs it needs no indices. S is in raw units, so it
    should stay below the spread of every feature that matters: trained on one stack triplet, 0.01 (the
    standardisation's floor) holds the base's and the distractor's heights and velocities and the sizes;
    on the mixture, where heights and sizes spread by millimetres, it would hold those as well."""

    def __post_init__(self):
        if isinstance(self.n_step, bool) or not isinstance(self.n_step, int) or self.n_step < 1:
            raise ValueError(f"agent.n_step={self.n_step!r} is not valid; valid choices: an integer >= 1")
        for name in ("hidden", "critic_hidden"):
            widths = getattr(self, name)
            if any(isinstance(w, bool) or not isinstance(w, int) or w < 1 for w in widths):
                raise ValueError(f"agent.{name}={widths!r} is not valid; valid choices: widths >= 1, for example "
                                 "256,256")
        ignored = tuple(self.ignore_obs)
        if (any(isinstance(i, bool) or not isinstance(i, int) or i < 0 for i in ignored)
                or len(set(ignored)) != len(ignored)):
            raise ValueError(f"agent.ignore_obs={self.ignore_obs!r} is not valid; valid choices: distinct feature "
                             "indices >= 0, for example 51,52,53")
        std = self.constant_obs_std
        if isinstance(std, bool) or not isinstance(std, (int, float)) or not std >= 0:
            raise ValueError(f"agent.constant_obs_std={std!r} is not valid; valid choices: a number >= 0 (0: off)")
        if std > 0 and not self.obs_norm:
            raise ValueError(f"agent.constant_obs_std={std!r} needs agent.obs_norm=true (its running statistics); "
                             "valid choices: 0 with obs_norm off")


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


def networks(config: Config, action_size: int):
    """(actor, critic) modules: the MLP actor on the state, and the twin critics (critic_hidden,
    critic_layer_norm) on concat(state, action)."""
    return actor_network(config, action_size), critic_network(config)


def actor_network(config: Config, action_size: int) -> ac.Actor:
    """The actor's tanh-Gaussian MLP head (hidden widths, log-std bounds)."""
    return ac.Actor(tuple(config.hidden), action_size, config.log_std_min, config.log_std_max)


def critic_network(config: Config) -> ac.TwinCritic:
    """The twin critics of this config; an agent whose critics see the state reuses them."""
    return ac.TwinCritic(tuple(config.critic_hidden or config.hidden), config.critic_layer_norm,
                         stacked=config.critic_stacked)


def optimizer(config: Config):
    """The one optimiser (Adam at lr, optional norm clip) of the actor, the critics and the temperature."""
    return ac.adam(config.lr, config.max_grad_norm)


def state_obs(obs):
    """The float32 state vector of an observation: obs itself, or obs["state"] of a dict observation."""
    if isinstance(obs, dict):
        return obs["state"].astype(jnp.float32)
    return obs.astype(jnp.float32)


def init_stats(config: Config, obs_dim: int):
    """Running statistics of a fresh agent: mean 0, variance 1 with obs_norm (until the first update), else None."""
    if not config.obs_norm:
        return None
    return dict(count=jnp.zeros((), jnp.float32), mean=jnp.zeros(obs_dim), var=jnp.ones(obs_dim))


NORM_EPS = 1e-4  # variance floor: features that barely move (to 1e-2 std) are not blown up


def normalize(stats, obs):
    """obs standardised by the running statistics (identity when they are None)."""
    if stats is None:
        return obs
    return jnp.clip((obs - stats["mean"]) / jnp.sqrt(stats["var"] + NORM_EPS), -10.0, 10.0)


def held(stats, constant_obs_std: float):
    """The features constant_obs_std holds at their mean: those whose running variance is below its square."""
    return stats["var"] < constant_obs_std ** 2


def features(config: Config, stats, obs):
    """What actor and critics see: obs standardised (with obs_norm), the config's ignore_obs features and
    those of standard deviation below constant_obs_std 0."""
    x = normalize(stats, obs)
    if config.constant_obs_std > 0:  # Config makes sure the statistics exist
        x = jnp.where(held(stats, config.constant_obs_std), 0.0, x)
    return zero_features(x, config.ignore_obs)


def zero_features(x, indices):
    """x [..., D] with the features at `indices` set to 0 (none when empty)."""
    return x.at[..., jnp.asarray(indices)].set(0.0) if indices else x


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
    if config.ignore_obs and max(config.ignore_obs) >= obs_dim:
        raise ValueError(f"agent.ignore_obs={config.ignore_obs!r} is not valid for this env; valid choices: "
                         f"indices below its {obs_dim} observation features")
    actor, critic = networks(config, spec.action_size)
    k_actor, k_critic = jax.random.split(key)
    obs = jnp.zeros((1, obs_dim))
    tx = optimizer(config)
    fields = ac.init(k_actor, k_critic, actor, critic, obs, obs, jnp.zeros((1, spec.action_size)), config.init_alpha,
                     tx, tx, tx)
    return AgentState(**fields, step=jnp.zeros((), jnp.int32), obs_stats=init_stats(config, obs_dim), config=config,
                      spec=spec)


def sequence_length(config: Config) -> int:
    return config.n_step + 1


def batch_size(config: Config) -> int:
    return config.batch_size


def acting_state(state: AgentState, critic: bool = False) -> AgentState:
    """The state without what only its updates read (the target critic, the optimisers' states) and,
    unless `critic`, without the critics: what labelling states with `act` needs (dagger's teachers),
    in a checkpoint a fraction of the whole state's size."""
    return state.replace(critic=state.critic if critic else None, target_critic=None, actor_opt=None,
                         critic_opt=None, alpha_opt=None)


def act(state: AgentState, carry, obs, first, key, explore: bool):
    actor = actor_network(state.config, state.spec.action_size)
    obs = features(state.config, state.obs_stats, state_obs(obs))
    if explore:
        action, _ = ac.sample_action(actor, state.actor, obs, key)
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
    last = bootstrap_row(batch["mask"])  # m: [B]
    return dict(
        obs=state_obs(obs[0]),
        next_obs=state_obs(at_row(obs, last)),
        action=batch["action"][0],
        reward=jnp.sum(powers * mask * batch["reward"][1:], 0),
        discount=gamma ** last.astype(jnp.float32) * (1.0 - at_row(batch["terminal"], last)),
        weight=mask[0],
    )


def bootstrap_row(mask):
    """The row m [B] that an n-step target bootstraps from: the last row of sequences mask [n + 1, B]
    still in the episode of row 0 (at least 1)."""
    return jnp.maximum(jnp.sum(mask[1:], 0).astype(jnp.int32), 1)


def at_row(x, rows):
    """x [L, B, ...] at row rows[b] of each column b: [B, ...]."""
    return x[rows, jnp.arange(x.shape[1])]


def critic_loss(critic_params, state: AgentState, tr, key):
    """The twin critics' TD loss on n-step transitions (`transitions`), as `update` takes it."""
    return ac.critic_loss(critic_params, state, *networks(state.config, state.spec.action_size), tr, key)


def update(state: AgentState, batch, key):
    """One critic step, then (every actor_update_every updates) one actor and temperature step on the
    critics just updated."""
    actor, critic = networks(state.config, state.spec.action_size)
    return update_on(state, transitions(batch, state.config.gamma), key, actor, critic)


def update_on(state: AgentState, tr, key, actor, critic):
    """`update` on transitions tr (`transitions`' fields) with these networks. tr may add policy_obs and
    next_policy_obs, what an actor that does not see the state sees (actor_critic's fields); the
    observation statistics and the critics see tr["obs"] and tr["next_obs"]."""
    cfg = state.config
    tx = optimizer(cfg)
    stats = update_stats(state.obs_stats, tr["obs"], tr["weight"])
    tr = dict(tr, obs=features(cfg, stats, tr["obs"]), next_obs=features(cfg, stats, tr["next_obs"]))
    state = state.replace(obs_stats=stats)
    k_critic, k_actor = jax.random.split(key)
    state, metrics = ac.critic_step(state, actor, critic, tx, tr, k_critic, cfg.tau)

    def actor_step(state):
        return ac.actor_step(state, actor, critic, tx, tx, tr, k_actor)

    if cfg.actor_update_every == 1:
        state, m = actor_step(state)
    else:
        def skip(state):
            return state, dict(actor_loss=jnp.zeros(()), entropy=jnp.zeros(()))
        state, m = jax.lax.cond(state.step % cfg.actor_update_every == 0, actor_step, skip, state)
    metrics.update(m, alpha=jnp.exp(state.log_alpha))
    return state.replace(step=state.step + 1), metrics


AGENT = Agent(doc=__doc__, Config=Config, init=init, act=act, update=update, sequence_length=sequence_length,
              batch_size=batch_size, acting_state=acting_state)
