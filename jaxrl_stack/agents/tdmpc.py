"""TD-MPC (Hansen, Wang, Su 2022, "Temporal Difference Learning for Model Predictive Control").

A task-oriented latent dynamics model (TOLD) is learned from replayed
sub-trajectories of horizon H: an encoder h(obs) -> z, latent dynamics
d(z, a) -> z', a reward head R(z, a), twin (or more) Q heads with an EMA
target copy, and a deterministic policy pi(z). The loss is rho^t-weighted over
the horizon: latent consistency against the target encoder of the next
observation, reward regression and TD value regression toward
r + gamma * min target-Q(z', pi(z')) (or its n-step form, `n_step`). The policy
maximises Q on detached latents.

Acting plans with MPPI in latent space: Gaussian action sequences plus a few
policy roll-outs are scored by discounted predicted rewards plus gamma^H Q at
the end; the elites' score-weighted mean and std are refined for a few
iterations. The mean is warm-started from the previous step's plan, shifted by
one, per env, in the ActorCarry; it restarts where `first` is 1.

TD-MPC2 (Hansen, Su, Wang 2024) improvements are switches on the same code
path: LayerNorm + Mish everywhere, a SimNorm latent and more Q heads.
Defaults follow the TD-MPC v1 code (cfgs/default.yaml). Shapes are fixed (no
horizon schedule), so nothing recompiles. Action repeat is the env's business.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxrl_stack.agents import Agent, sac
from jaxrl_stack.networks import MLP, SimNorm, ensemble


@dataclasses.dataclass(frozen=True)
class Config:
    # Planning (MPPI).
    horizon: int = 5
    """Planning horizon H, also the length of the model-learning sub-trajectories."""
    iterations: int = 6
    """MPPI refinement iterations per action."""
    num_samples: int = 512
    """Gaussian action sequences sampled per iteration and env."""
    num_elites: int = 64
    """Best sequences kept to refit the sampling distribution."""
    mixture_coef: float = 0.05
    """Policy roll-outs added to the samples, as a fraction of num_samples."""
    temperature: float = 0.5
    """Elite weights are exp(temperature * (value - max value))."""
    momentum: float = 0.1
    """Weight of the previous mean when refitting the sampling mean."""
    min_std: float = 0.05
    """Final lower bound of the planner std; also the policy's noise std in targets and roll-outs."""
    max_std: float = 2.0
    """Upper bound of the planner std."""
    init_std: float = 2.0
    """Std of each plan's first samples (TD-MPC: max_std). Small with plan_from_prior, so that the search
    stays near the prior's actions."""
    plan_from_prior: bool = False
    """Each plan's sampling mean starts at the policy prior's roll-out through the model (its mean
    actions) instead of at the previous plan shifted by one step (TD-MPC's warm start)."""
    std_start: float = 0.5
    """Lower bound of the planner std before any update; decays linearly to min_std."""
    std_decay_steps: int = 25_000
    """Gradient updates over which the planner's std bound decays from std_start to min_std."""
    policy_noise_clip: float = 0.3
    """Clip of the Gaussian noise added to policy actions in targets and roll-outs."""
    plan_explore: bool = True
    """Training actions come from the planner (True, as in TD-MPC), or from the policy prior plus
    Gaussian noise of the planner's std floor (False), which skips MPPI in the training step; evaluation
    plans unless eval_plan is off. Off, training at many envs costs an encoder and a policy pass per env step."""
    eval_plan: bool = True
    """Evaluation acts with the planner's mean (True, as in TD-MPC) or with the policy prior's mean (False),
    which skips MPPI. An acting option: `jaxrl-stack eval --agent.eval_plan false` changes it on a trained run."""
    # Learning.
    batch_size: int = 512
    """Sub-trajectories per gradient update."""
    lr: float = 1e-3
    """Adam learning rate of the model and of the policy."""
    discount: float = 0.99
    """Discount factor gamma."""
    n_step: int = 1
    """Steps of observed reward in each horizon step's TD target before bootstrapping, as sac's n_step:
    Q(z_t, a_t) regresses onto sum_k gamma^k r_(t+k) + gamma^m min target-Q(z_(t+m), pi(z_(t+m))),
    cut at the episode's end (m <= n_step). The replayed sequences grow to horizon + n_step rows.
    1 is TD-MPC's one-step target."""
    rho: float = 0.5
    """Per-step weight decay rho^t of the losses along the horizon."""
    consistency_coef: float = 2.0
    """Weight of the latent consistency loss."""
    reward_coef: float = 0.5
    """Weight of the reward loss."""
    value_coef: float = 0.1
    """Weight of the TD value loss."""
    grad_clip_norm: float = 10.0
    """Global gradient-norm clip of the model and of the policy."""
    tau: float = 0.01
    """EMA rate of the target model."""
    target_update_every: int = 2
    """Update the EMA target every this many gradient updates."""
    seed_updates: int = 0
    """Updates run once when warm-up ends (v1 runs one per seed step, e.g. 5000); 0: none."""
    # Architecture.
    latent_dim: int = 50
    """Size of the latent state z."""
    enc_dim: int = 256
    """Hidden width of the state encoder."""
    mlp_dim: int = 512
    """Hidden width of dynamics, reward, Q and policy MLPs (two hidden layers each)."""
    # TD-MPC2 switches.
    layer_norm_mish: bool = False
    """TD-MPC2 layers: LayerNorm + Mish after every hidden layer (v1: ELU; Q: LayerNorm + tanh, then ELU)."""
    simnorm_dim: int = 0
    """TD-MPC2 SimNorm latent: softmax over groups of this size (0: off; TD-MPC2 uses 8)."""
    num_q: int = 2
    """Q heads; targets and values use the min of two heads, drawn at random when there are more (TD-MPC2: 5)."""
    obs_norm: bool = False
    """Standardise observations before the encoder by the running mean and variance of every replayed batch
    (SAC's `obs_norm`): for state vectors whose entries differ in scale, such as the stacking task's
    centimetre offsets in metres next to its quaternions. Off, as in TD-MPC."""


# ----------------------------------------------------------------------------- networks


class QHead(nn.Module):
    """One Q head on concat(z, a): v1 is Dense-LayerNorm-tanh, Dense-ELU, Dense; v2 is LayerNorm + Mish throughout."""

    width: int
    layer_norm_mish: bool

    @nn.compact
    def __call__(self, x):
        if self.layer_norm_mish:
            return MLP((self.width, self.width), 1, "mish", True, out_init_scale=0.0)(x)[..., 0]
        x = jnp.tanh(nn.LayerNorm()(nn.Dense(self.width)(x)))
        x = nn.elu(nn.Dense(self.width)(x))
        return nn.Dense(1, kernel_init=nn.initializers.zeros)(x)[..., 0]


class World(nn.Module):
    """Encoder, latent dynamics, reward and Q heads: the part of TOLD with an EMA target."""

    config: Config

    def setup(self):
        c = self.config
        act = "mish" if c.layer_norm_mish else "elu"
        self.encoder = MLP((c.enc_dim,), c.latent_dim, act, c.layer_norm_mish)
        self.dynamics = MLP((c.mlp_dim, c.mlp_dim), c.latent_dim, act, c.layer_norm_mish)
        self.reward_head = MLP((c.mlp_dim, c.mlp_dim), 1, act, c.layer_norm_mish, out_init_scale=0.0)
        self.q_heads = ensemble(QHead, c.num_q)(width=c.mlp_dim, layer_norm_mish=c.layer_norm_mish)
        self.latent_norm = SimNorm(c.simnorm_dim) if c.simnorm_dim else None

    def _latent(self, z):
        return self.latent_norm(z) if self.latent_norm is not None else z

    def encode(self, obs):
        return self._latent(self.encoder(obs))

    def next(self, z, a):
        x = jnp.concatenate([z, a], -1)
        return self._latent(self.dynamics(x)), self.reward_head(x)[..., 0]

    def q(self, z, a):
        return self.q_heads(jnp.concatenate([z, a], -1))  # [num_q, ...]

    def __call__(self, obs, a):
        z = self.encode(obs)
        return self.next(z, a), self.q(z, a)


class Policy(nn.Module):
    """Deterministic policy tanh(MLP(z))."""

    config: Config
    action_size: int

    @nn.compact
    def __call__(self, z):
        c = self.config
        act = "mish" if c.layer_norm_mish else "elu"
        return jnp.tanh(MLP((c.mlp_dim, c.mlp_dim), self.action_size, act, c.layer_norm_mish)(z))


# ----------------------------------------------------------------------------- state


@struct.dataclass
class AgentState:
    world: Any  # params of World (encoder, dynamics, reward, Q)
    policy: Any  # params of Policy
    target: Any  # EMA copy of `world`
    world_opt: Any
    policy_opt: Any
    step: jax.Array  # int32 [] gradient updates done
    obs_stats: Any  # dict(count, mean, var) of the observations with obs_norm, else None
    config: Config = struct.field(pytree_node=False)
    spec: Any = struct.field(pytree_node=False)


@struct.dataclass
class ActorCarry:
    mean: jax.Array  # float32 [N, H, A] last plan's sampling mean, warm start of the next one


def build_networks(config: Config, spec):
    """The (world model, policy) Flax modules of a config and env spec."""
    return World(config), Policy(config, spec.action_size)


def _optimizer(config: Config):
    return optax.chain(optax.clip_by_global_norm(config.grad_clip_norm), optax.adam(config.lr))


def _flat_obs(obs):
    """Flat float32 state observations; a dict observation contributes its "state" entry."""
    return (obs["state"] if isinstance(obs, dict) else obs).astype(jnp.float32)


def init(key, spec, config: Config) -> AgentState:
    if isinstance(spec.obs, dict) and ("pixels" in spec.obs or "state" not in spec.obs):
        raise ValueError(f"tdmpc works on state observations; got a dict observation with keys {sorted(spec.obs)} "
                         f"(use a state env, e.g. 'stack', not 'stack_pixels')")
    if config.simnorm_dim and config.latent_dim % config.simnorm_dim:
        raise ValueError(f"agent.latent_dim={config.latent_dim} must be a multiple of agent.simnorm_dim="
                         f"{config.simnorm_dim} (e.g. latent_dim 512 with simnorm_dim 8)")
    if config.num_q < 2:
        raise ValueError(f"agent.num_q={config.num_q} must be >= 2")
    if not 1 <= config.num_elites <= config.num_samples + _num_pi_trajs(config):
        raise ValueError(f"agent.num_elites={config.num_elites} must be in [1, num_samples + policy roll-outs = "
                         f"{config.num_samples + _num_pi_trajs(config)}]")
    if not 0.0 < config.init_std <= config.max_std:
        raise ValueError(f"agent.init_std={config.init_std} must be in (0, agent.max_std={config.max_std}]")
    if config.horizon < 1 or config.iterations < 1:
        raise ValueError(f"agent.horizon={config.horizon} and agent.iterations={config.iterations} must be >= 1")
    if isinstance(config.n_step, bool) or not isinstance(config.n_step, int) or config.n_step < 1:
        raise ValueError(f"agent.n_step={config.n_step!r} is not valid; valid choices: an integer >= 1")
    world, policy = build_networks(config, spec)
    k_world, k_policy = jax.random.split(key)
    obs_shape = spec.obs["state"].shape if isinstance(spec.obs, dict) else spec.obs.shape
    obs = jnp.zeros((1,) + tuple(obs_shape), jnp.float32)
    action = jnp.zeros((1, spec.action_size), jnp.float32)
    world_params = world.init(k_world, obs, action)
    policy_params = policy.init(k_policy, jnp.zeros((1, config.latent_dim)))
    tx = _optimizer(config)
    return AgentState(world=world_params, policy=policy_params, target=world_params,
                      world_opt=tx.init(world_params), policy_opt=tx.init(policy_params),
                      step=jnp.zeros((), jnp.int32), obs_stats=sac.init_stats(config, obs_shape[-1]),
                      config=config, spec=spec)


def sequence_length(config: Config) -> int:
    return config.horizon + config.n_step


def batch_size(config: Config) -> int:
    return config.batch_size


def pretrain_steps(config: Config) -> int:
    """The loop runs `update` this many times once, when warm-up ends (v1's seed-phase burst)."""
    return config.seed_updates


def init_carry(state: AgentState, num_envs: int) -> ActorCarry:
    return ActorCarry(mean=jnp.zeros((num_envs, state.config.horizon, state.spec.action_size), jnp.float32))


# ----------------------------------------------------------------------------- shared pieces


def _noisy(action, std, clip, key):
    """Policy action plus clipped Gaussian noise, kept inside (-1, 1)."""
    noise = jnp.clip(std * jax.random.normal(key, action.shape), -clip, clip)
    return jnp.clip(action + noise, -1.0 + 1e-6, 1.0 - 1e-6)


def _min_two(qs, key):
    """Min over two Q heads (qs: [num_q, ...]); two drawn at random when there are more."""
    if qs.shape[0] > 2:
        qs = qs[jax.random.choice(key, qs.shape[0], (2,), replace=False)]
    return jnp.minimum(qs[0], qs[1])


def _num_pi_trajs(config: Config) -> int:
    return int(config.mixture_coef * config.num_samples)


def _std_floor(config: Config, step):
    frac = jnp.clip(step.astype(jnp.float32) / max(config.std_decay_steps, 1), 0.0, 1.0)
    return config.std_start + frac * (config.min_std - config.std_start)


# ----------------------------------------------------------------------------- planning


def plan(config: Config, z, init_mean, std_floor, key, dynamics, terminal_value, policy):
    """MPPI in latent space for all envs at once.

    z: [N, Z] latents; init_mean: [N, H, A] warm start. Model pieces are callables on [..., Z]:
    dynamics(z, a) -> (z', reward), terminal_value(z, key) -> V(z), policy(z, key) -> a.
    Returns (mean [N, H, A] after the last iteration, std [N, H, A], elite actions [N, E, H, A],
    elite scores [N, E]).
    """
    c = config
    n, horizon, action_size = init_mean.shape
    num_pi = _num_pi_trajs(c)
    k_pi, k_iter = jax.random.split(key)

    def rollout_value(actions, key):  # actions [H, N, K, A] -> value [N, K]
        z0 = jnp.broadcast_to(z[:, None], (n, actions.shape[2], z.shape[-1]))

        def body(carry, a):
            zt, ret, disc = carry
            zt, r = dynamics(zt, a)
            return (zt, ret + disc * r, disc * c.discount), None

        (z_end, ret, disc), _ = jax.lax.scan(body, (z0, jnp.zeros(z0.shape[:-1]), jnp.ones(())), actions)
        return jnp.nan_to_num(ret + disc * terminal_value(z_end, key))

    # Policy roll-outs, drawn once per plan and mixed into every iteration's samples.
    if num_pi > 0:
        def pi_body(zt, k):
            a = policy(zt, k)
            return dynamics(zt, a)[0], a

        zp = jnp.broadcast_to(z[:, None], (n, num_pi, z.shape[-1]))
        _, pi_actions = jax.lax.scan(pi_body, zp, jax.random.split(k_pi, horizon))  # [H, N, P, A]

    def iteration(carry, key):
        mean, std, _, _ = carry  # [H, N, A]
        k_eps, k_value = jax.random.split(key)
        eps = jax.random.normal(k_eps, (horizon, n, c.num_samples, action_size))
        actions = jnp.clip(mean[:, :, None] + std[:, :, None] * eps, -1.0, 1.0)
        if num_pi > 0:
            actions = jnp.concatenate([actions, pi_actions], axis=2)  # [H, N, K, A]
        value = rollout_value(actions, k_value)  # [N, K]
        elite_value, idx = jax.lax.top_k(value, c.num_elites)  # [N, E]
        elites = jnp.take_along_axis(actions, idx[None, :, :, None], axis=2)  # [H, N, E, A]
        score = jnp.exp(c.temperature * (elite_value - elite_value.max(-1, keepdims=True)))
        score = score / score.sum(-1, keepdims=True)
        w = score[None, :, :, None]
        new_mean = jnp.sum(w * elites, axis=2)
        new_std = jnp.sqrt(jnp.sum(w * (elites - new_mean[:, :, None]) ** 2, axis=2))
        new_std = jnp.clip(new_std, std_floor, c.max_std)
        mean = c.momentum * mean + (1.0 - c.momentum) * new_mean
        return (mean, new_std, elites, score), None

    mean0 = jnp.swapaxes(init_mean, 0, 1)  # [H, N, A]
    std0 = jnp.full_like(mean0, c.init_std)
    elites0 = jnp.zeros((horizon, n, c.num_elites, action_size), mean0.dtype)
    score0 = jnp.full((n, c.num_elites), 1.0 / c.num_elites, mean0.dtype)
    (mean, std, elites, score), _ = jax.lax.scan(iteration, (mean0, std0, elites0, score0),
                                                 jax.random.split(k_iter, c.iterations))
    return jnp.swapaxes(mean, 0, 1), jnp.swapaxes(std, 0, 1), jnp.transpose(elites, (1, 2, 0, 3)), score


def prior_rollout(z, policy, dynamics, horizon: int):
    """The policy's mean actions [N, H, A] along its own roll-out through the model from latents z [N, Z]."""
    def body(zt, _):
        a = jnp.clip(policy(zt), -1.0, 1.0)
        return dynamics(zt, a)[0], a

    return jnp.swapaxes(jax.lax.scan(body, z, None, length=horizon)[1], 0, 1)


def _warm_start(carry: ActorCarry, first):
    """The previous plan shifted by one step; zero where a fresh episode starts."""
    shifted = jnp.concatenate([carry.mean[:, 1:], jnp.zeros_like(carry.mean[:, :1])], axis=1)
    return shifted * (1.0 - first.astype(jnp.float32))[:, None, None]


def act(state: AgentState, carry: ActorCarry, obs, first, key, explore: bool):
    """Plans for all envs; explore: an elite drawn by score plus std noise (or the noisy policy prior, with
    plan_explore off); otherwise the planner's mean (or the policy prior's, with eval_plan off)."""
    c = state.config
    world, policy = build_networks(state.config, state.spec)
    wp, pp = state.world, state.policy

    def dynamics(z, a):
        return world.apply(wp, z, a, method=World.next)

    def policy_action(z, k):
        return _noisy(policy.apply(pp, z), c.min_std, c.policy_noise_clip, k)

    def terminal_value(z, k):
        k_a, k_q = jax.random.split(k)
        return _min_two(world.apply(wp, z, policy_action(z, k_a), method=World.q), k_q)

    z = world.apply(wp, sac.normalize(state.obs_stats, _flat_obs(obs)), method=World.encode)
    init_mean = _warm_start(carry, first)
    if explore and not c.plan_explore:
        prior = policy.apply(pp, z)
        action = prior + _std_floor(c, state.step) * jax.random.normal(key, prior.shape)
        return jnp.clip(action, -1.0, 1.0), ActorCarry(mean=init_mean)
    if not explore and not c.eval_plan:
        return jnp.clip(policy.apply(pp, z), -1.0, 1.0), ActorCarry(mean=init_mean)
    if c.plan_from_prior:
        init_mean = prior_rollout(z, lambda zt: policy.apply(pp, zt), dynamics, c.horizon)
    k_plan, k_pick, k_noise = jax.random.split(key, 3)
    mean, std, elites, score = plan(c, z, init_mean, _std_floor(c, state.step), k_plan, dynamics, terminal_value,
                                    policy_action)
    if explore:
        pick = jax.random.categorical(k_pick, jnp.log(score + 1e-12))  # [N]
        chosen = jnp.take_along_axis(elites[:, :, 0], pick[:, None, None], axis=1)[:, 0]  # [N, A]
        action = chosen + std[:, 0] * jax.random.normal(k_noise, chosen.shape)
    else:
        action = mean[:, 0]
    return jnp.clip(action, -1.0, 1.0), ActorCarry(mean=mean)


def observe(state: AgentState, carry: ActorCarry, obs, first, action):
    """Keeps the warm start in step with episodes when the action came from elsewhere (random warm-up)."""
    return ActorCarry(mean=_warm_start(carry, first))


# ----------------------------------------------------------------------------- learning


def sequences(batch, config: Config):
    """Replay [H+n, B, ...] -> the H transitions obs[t], action[t] -> reward[t+1], obs[t+1] of the model's
    losses, and each one's n-step target terms, sac.transitions on rows t..t+n: `target_reward` and
    `target_discount` [H, B], and `target_row` [H, B], the row of `all_next_obs` (obs[1:]) its bootstrap
    reads."""
    obs = _flat_obs(batch["obs"])  # [H+n, B, D]
    horizon, n = config.horizon, config.n_step
    rho = config.rho ** jnp.arange(horizon, dtype=jnp.float32)
    rows = dict(batch, obs=obs)
    windows = [jax.tree.map(lambda x: x[t:t + n + 1], rows) for t in range(horizon)]
    targets = [sac.transitions(w, config.discount) for w in windows]
    return dict(obs=obs[0], next_obs=obs[1:horizon + 1], all_next_obs=obs[1:], action=batch["action"][:horizon],
                reward=batch["reward"][1:horizon + 1], weight=rho[:, None] * batch["mask"][1:horizon + 1],  # [H, B]
                target_reward=jnp.stack([tr["reward"] for tr in targets]),
                target_discount=jnp.stack([tr["discount"] for tr in targets]),
                target_row=jnp.stack([t + sac.bootstrap_row(w["mask"]) - 1 for t, w in enumerate(windows)]))


def world_loss(world_params, state: AgentState, seq, key):
    c = state.config
    world, policy = build_networks(state.config, state.spec)
    k_a, k_q = jax.random.split(key)
    # Targets: online encoder + policy at the bootstrap's observation, target Q; target encoder for consistency.
    next_z = world.apply(state.world, seq["all_next_obs"], method=World.encode)
    next_a = _noisy(policy.apply(state.policy, next_z), c.min_std, c.policy_noise_clip, k_a)
    next_q = _min_two(world.apply(state.target, next_z, next_a, method=World.q), k_q)  # [H+n-1, B]
    boot_q = jnp.take_along_axis(next_q, seq["target_row"], 0)  # [H, B]
    td_target = jax.lax.stop_gradient(seq["target_reward"] + seq["target_discount"] * boot_q)
    z_target = jax.lax.stop_gradient(world.apply(state.target, seq["next_obs"], method=World.encode))

    def body(z, a):
        qs = world.apply(world_params, z, a, method=World.q)  # [num_q, B]
        z_next, r = world.apply(world_params, z, a, method=World.next)
        return z_next, (z_next, r, qs)

    z0 = world.apply(world_params, seq["obs"], method=World.encode)
    _, (z_pred, r_pred, qs) = jax.lax.scan(body, z0, seq["action"])  # [H, B, Z], [H, B], [H, num_q, B]
    w = seq["weight"]
    consistency = jnp.minimum(jnp.sum(w * jnp.mean((z_pred - z_target) ** 2, -1), 0), 1e4)  # [B]
    reward = jnp.minimum(jnp.sum(w * (r_pred - seq["reward"]) ** 2, 0), 1e4)
    value = jnp.minimum(jnp.sum(w * jnp.sum((qs - td_target[:, None]) ** 2, 1), 0), 1e4)
    total = c.consistency_coef * consistency + c.reward_coef * reward + c.value_coef * value
    # Gradients averaged over the horizon, as in the reference implementation.
    loss = jnp.mean(total) / c.horizon
    zs = jax.lax.stop_gradient(jnp.concatenate([z0[None], z_pred], 0))  # [H+1, B, Z]
    metrics = dict(consistency_loss=consistency.mean(), reward_loss=reward.mean(), value_loss=value.mean(),
                   total_loss=total.mean(), q_mean=jnp.sum(w * qs.mean(1)) / jnp.maximum(w.sum(), 1.0))
    return loss, (metrics, zs)


def policy_loss(policy_params, state: AgentState, zs, weight, key):
    """-rho^t-weighted min-Q of the policy's action on detached latents zs [H+1, B, Z]."""
    world, policy = build_networks(state.config, state.spec)
    a = policy.apply(policy_params, zs)
    q = _min_two(world.apply(state.world, zs, a, method=World.q), key)  # [H+1, B]
    return -jnp.sum(weight * q) / zs.shape[1]


def update(state: AgentState, batch, key):
    c = state.config
    tx = _optimizer(c)
    obs = _flat_obs(batch["obs"])  # [H+n, B, D]; with obs_norm its rows in the episode update the statistics
    stats = sac.update_stats(state.obs_stats, obs.reshape(-1, obs.shape[-1]), batch["mask"].reshape(-1))
    state = state.replace(obs_stats=stats)
    seq = sequences(dict(batch, obs=sac.normalize(stats, obs)), c)
    k_world, k_policy = jax.random.split(key)

    (_, (metrics, zs)), grads = jax.value_and_grad(world_loss, has_aux=True)(state.world, state, seq, k_world)
    updates, world_opt = tx.update(grads, state.world_opt, state.world)
    world_params = optax.apply_updates(state.world, updates)
    metrics["grad_norm"] = jnp.sqrt(sum(jnp.sum(g ** 2) for g in jax.tree.leaves(grads)))

    # Policy on the new model; latent z_t counts while the sequence is still inside its episode.
    state = state.replace(world=world_params, world_opt=world_opt)
    rho = c.rho ** jnp.arange(c.horizon + 1, dtype=jnp.float32)
    weight = rho[:, None] * batch["mask"][:c.horizon + 1]
    pi_loss, pi_grads = jax.value_and_grad(policy_loss)(state.policy, state, zs, weight, k_policy)
    pi_updates, policy_opt = tx.update(pi_grads, state.policy_opt, state.policy)
    policy_params = optax.apply_updates(state.policy, pi_updates)

    do_ema = (state.step % c.target_update_every) == 0
    target = jax.tree.map(lambda t, p: jnp.where(do_ema, t + c.tau * (p - t), t), state.target, world_params)
    metrics.update(pi_loss=pi_loss, std_floor=_std_floor(c, state.step))
    return state.replace(policy=policy_params, policy_opt=policy_opt, target=target, step=state.step + 1), metrics


AGENT = Agent(doc=__doc__, Config=Config, init=init, act=act, update=update, sequence_length=sequence_length,
              batch_size=batch_size, init_carry=init_carry, observe=observe, pretrain_steps=pretrain_steps,
              pretrain_update=update,  # seed updates are ordinary updates
              eval_options=("eval_plan", "plan_from_prior", "init_std", "temperature"))
