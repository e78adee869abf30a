"""SLAC: Stochastic Latent Actor-Critic (Lee, Nagabandi, Abbeel, Levine 2019), from pixels.

A sequential latent variable model is trained on replay sequences of 8+1 frames
by maximising its evidence lower bound (image reconstruction log-likelihood
minus the KL between posterior and prior) plus the reward log-likelihood. The
latent has two levels, z1 (32) and z2 (256):

    p(z1_0) = N(0, I)                       q(z1_0 | x_0)
    p(z2_0 | z1_0)                          q(z2_0 | z1_0) = p(z2_0 | z1_0)
    p(z1_t | z2_{t-1}, a_{t-1})             q(z1_t | x_t, z2_{t-1}, a_{t-1})
    p(z2_t | z1_t, z2_{t-1}, a_{t-1})       q(z2_t | ...) = p(z2_t | ...)
    p(x_t | z_t) = N(decoder(z_t), 0.1)     p(r_{t+1} | z_t, a_t, z_{t+1})

so the KL acts on z1 only. Twin critics learn Q(z_t, a_t) on posterior samples
(no gradient into the model); the actor sees the encoder features of the last 8
frames and the 7 previous actions (no gradient into the encoder), so acting
needs no filtering, only a per-env window of frames and actions (ActorCarry).

Phases (the loop runs them): uniform random actions during warm-up, then
`pretrain_steps(config)` model-only updates (`pretrain_update`), then each
`update` does one model step on the first `model_batch_size` sequences of the
batch and one actor-critic step on all `batch_size` of them.

Replay layout (jaxrl_stack.replay): row t holds obs[t], the action taken there,
and the reward received on arriving at obs[t], so the transition
(x_t, a_t) -> x_{t+1} earns reward[t + 1]. Images are uint8 and scaled to [0, 1].
The paper's 100k-step buffer of 64x64x3 frames takes 100_000 * 12_288 B = 1.23 GB.

Right after a reset the actor's window holds copies of the first frame and zero
actions (as in the paper's policy). Replay sequences stay inside one episode, so
those padded windows are seen only when acting. With `cross_episodes=True`
sequences may instead run on into the next episode, as in the official replay:
the filter restarts at the episode's first frame (prior N(0, I) there), no reward
is fitted for the step into it, and the actor-critic's windows are padded there
as when acting, so training sees the windows of an episode's first steps too;
only sequences whose last step starts an episode are not sampled.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from jaxrl_stack.agents import Agent
from jaxrl_stack.agents import actor_critic as ac
from jaxrl_stack.networks import UPSAMPLES, ConvDecoder, ConvEncoder


CONV_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


@dataclasses.dataclass(frozen=True)
class Config:
    history_length: int = 8
    """Frames the actor sees (and replay sequences are this + 1 long); the actor also sees this - 1 actions."""
    feature_size: int = 256
    """Width of the image features produced by the conv encoder."""
    base_depth: int = 32
    """Conv width unit: the encoder uses base, 2base, 4base, 8base channels, the decoder the reverse."""
    latent1_size: int = 32
    """Size of z1, the latent level that carries the KL term."""
    latent2_size: int = 256
    """Size of z2, the deterministic-looking level shared by prior and posterior."""
    model_hidden: int = 256
    """Width of the two hidden layers of every latent and reward Gaussian."""
    decoder_std: float = math.sqrt(0.1)
    """Fixed standard deviation of the Gaussian image decoder (pixels in [0, 1])."""
    model_lr: float = 1e-4
    """Adam learning rate of the latent variable model (encoder included)."""
    model_batch_size: int = 32
    """Sequences per model update (the first ones of each replay batch)."""
    pretrain_steps: int = 100_000
    """Model-only updates run once right after warm-up."""
    batch_size: int = 256
    """Sequences per replay batch, all used by the actor-critic update."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 3e-4
    """Adam learning rate of the twin critics."""
    alpha_lr: float = 3e-4
    """Adam learning rate of the log temperature."""
    hidden: tuple = (256, 256)
    """Hidden widths of the actor and critic MLPs."""
    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak rate of the target critics."""
    init_alpha: float = 1.0
    """Initial temperature."""
    target_entropy_scale: float = 1.0
    """Target entropy is -scale * |A|."""
    reward_scale: float = 1.0
    """Multiplies rewards in the critic target."""
    log_std_min: float = -20.0
    """Lower clip of the policy log standard deviation."""
    log_std_max: float = 2.0
    """Upper clip of the policy log standard deviation."""
    max_grad_norm: float = 0.0
    """Global gradient-norm clip of every optimiser (0: off, as in the paper)."""
    conv_dtype: str = "float32"
    """Compute type of the conv encoder and decoder, float32 or bfloat16; parameters, optimisers and
    everything after the convolutions stay float32 (speeds: docs/results/slac.md, "Update speed")."""

    cross_episodes: bool = False
    """Let replay sequences run on into the next episode, as the official replay does (see the
    module docstring). False (the default) keeps each inside one episode, so the first
    history_length - 1 steps of an episode are never an actor-critic transition."""
    n_step: int = 1
    """Rewards summed in the critics' TD target (1, the paper's, to history_length): the critics learn
    Q(z_{H-n}, a_{H-n}) against sum_k gamma^k r + gamma^n V(z_H) along the sequence's last n steps; a
    sequence with an episode start inside those steps is left out of the critics' loss, and of the
    actor's, which is trained on the last step as with 1."""
    critic_model_weight: float = 0.0
    """Weight of the critics' TD loss in the latent model's update. With > 0 that loss, on the model's batch
    (the first model_batch_size sequences), also trains the encoder and the posterior through the latent
    the critics read, so the model learns what the values need as well as what the images hold, as the
    critic's loss trains the encoder in SAC-AE and DrQ; the critics' own step is unchanged. 0, the
    paper's: the model learns from the images and rewards alone, and may leave out of its latent what
    acting needs but the pixels barely show (experiments/slac_probe.py measures what it holds). The ELBO
    sums its log-likelihood over every pixel of a sequence, so the critics' loss needs a weight in the
    hundreds or more to count."""
    decoder_upsample: str = "subpixel"
    """How the decoder's stride-2 layers are computed: "subpixel" (networks.SubpixelConvTranspose)
    or "transpose" (flax's ConvTranspose, on a zero-dilated input). Same parameters and function;
    speeds in docs/results/slac.md, "Update speed"."""

    def __post_init__(self):
        if self.conv_dtype not in CONV_DTYPES:
            raise ValueError(f"agent.conv_dtype={self.conv_dtype!r} is not valid; valid: {', '.join(CONV_DTYPES)}")
        if isinstance(self.n_step, bool) or not isinstance(self.n_step, int) \
                or not 1 <= self.n_step <= self.history_length:
            raise ValueError(f"agent.n_step={self.n_step!r} is not valid; valid choices: an integer from 1 to "
                             f"agent.history_length ({self.history_length})")
        if not self.critic_model_weight >= 0:
            raise ValueError(f"agent.critic_model_weight={self.critic_model_weight!r} is not valid; valid choices: "
                             "a number >= 0")
        if self.decoder_upsample not in UPSAMPLES:
            raise ValueError(f"agent.decoder_upsample={self.decoder_upsample!r} is not valid; "
                             f"valid: {', '.join(UPSAMPLES)}")


# ----------------------------------------------------------------------------- networks


# Every SLAC layer starts glorot-uniform (zero biases), as the official model's Keras layers and its
# actor and critic networks do.
_GLOROT = nn.initializers.glorot_uniform()


def _leaky(x):
    return nn.leaky_relu(x, 0.2)


class Gaussian(nn.Module):
    """Diagonal Gaussian whose mean and std are two leaky-ReLU layers of the concatenated inputs."""

    size: int
    hidden: int

    @nn.compact
    def __call__(self, *inputs):
        x = jnp.concatenate(inputs, -1)
        x = _leaky(nn.Dense(self.hidden, kernel_init=_GLOROT)(x))
        x = _leaky(nn.Dense(self.hidden, kernel_init=_GLOROT)(x))
        mean, raw_std = jnp.split(nn.Dense(2 * self.size, kernel_init=_GLOROT)(x), 2, -1)
        return mean, jax.nn.softplus(raw_std) + 1e-5


class LatentModel(nn.Module):
    config: Config
    image_shape: tuple  # (H, W, C)

    def setup(self):
        c = self.config
        dtype = CONV_DTYPES[c.conv_dtype]
        self.encoder = ConvEncoder(c.base_depth, c.feature_size, dtype=dtype)
        self.decoder = ConvDecoder(self.image_shape, c.base_depth, dtype=dtype, upsample=c.decoder_upsample)
        self.z1_first_posterior = Gaussian(c.latent1_size, c.model_hidden)  # q(z1_0 | x_0)
        self.z1_posterior = Gaussian(c.latent1_size, c.model_hidden)  # q(z1_t | x_t, z2_{t-1}, a_{t-1})
        self.z1_prior = Gaussian(c.latent1_size, c.model_hidden)  # p(z1_t | z2_{t-1}, a_{t-1})
        self.z2_first = Gaussian(c.latent2_size, c.model_hidden)  # p(z2_0 | z1_0), also the posterior
        self.z2_next = Gaussian(c.latent2_size, c.model_hidden)  # p(z2_t | z1_t, z2_{t-1}, a_{t-1}), also posterior
        self.reward = Gaussian(1, c.model_hidden)  # p(r_{t+1} | z_t, a_t, z_{t+1})

    def __call__(self, images, actions):
        """Touches every submodule once (for init): images [B, H, W, C], actions [B, A]."""
        f = self.encoder(images)
        z1, _ = self.z1_first_posterior(f)
        z2, _ = self.z2_first(z1)
        z1, _ = self.z1_posterior(f, z2, actions)
        self.z1_prior(z2, actions)
        z2, _ = self.z2_next(z1, z2, actions)
        z = jnp.concatenate([z1, z2], -1)
        self.reward(z, actions, z)
        return self.decoder(z)

    def encode(self, images):
        return self.encoder(images)

    def decode(self, z):
        return self.decoder(z)

    def first_posterior(self, feature, key):
        """z1_0, z2_0 and q(z1_0)'s mean and std from the first frame's features [B, F]."""
        k1, k2 = jax.random.split(key)
        m1, s1 = self.z1_first_posterior(feature)
        z1 = m1 + s1 * jax.random.normal(k1, m1.shape)
        m2, s2 = self.z2_first(z1)
        z2 = m2 + s2 * jax.random.normal(k2, m2.shape)
        return z1, z2, m1, s1

    def next_posterior(self, feature, z2_prev, action_prev, key):
        k1, k2 = jax.random.split(key)
        m1, s1 = self.z1_posterior(feature, z2_prev, action_prev)
        z1 = m1 + s1 * jax.random.normal(k1, m1.shape)
        m2, s2 = self.z2_next(z1, z2_prev, action_prev)
        z2 = m2 + s2 * jax.random.normal(k2, m2.shape)
        return z1, z2, m1, s1

    def prior1(self, z2_prev, action_prev):
        return self.z1_prior(z2_prev, action_prev)

    def reward_dist(self, z, action, z_next):
        mean, std = self.reward(z, action, z_next)
        return mean[..., 0], std[..., 0]


def build_networks(config: Config, spec):
    """The (latent model, actor, critic) Flax modules of a config and env spec."""
    model = LatentModel(config, _image_shape(spec))
    actor = ac.Actor(tuple(config.hidden), spec.action_size, config.log_std_min, config.log_std_max,
                     log_std_bound="clip", hidden_init=_GLOROT)  # on the window of features and actions
    critic = ac.TwinCritic(tuple(config.hidden), hidden_init=_GLOROT)  # on the latent
    return model, actor, critic


def _image_shape(spec) -> tuple:
    """(H, W, C) of the model's images; several cameras [K, H, W, 3] are stacked along channels."""
    shape = tuple(spec.obs["pixels"].shape)
    if len(shape) == 4:
        return (shape[1], shape[2], shape[0] * shape[3])
    return shape


def model_images(pixels, spec):
    """uint8 pixels [..., *obs shape] -> float32 [..., H, W, C] in [0, 1]."""
    if len(spec.obs["pixels"].shape) == 4:
        pixels = jnp.moveaxis(pixels, -4, -2)
        pixels = pixels.reshape(pixels.shape[:-2] + (-1,))
    return pixels.astype(jnp.float32) / 255.0


# ----------------------------------------------------------------------------- state


@struct.dataclass
class AgentState:
    model: Any  # latent variable model params (encoder, latent Gaussians, decoder, reward)
    actor: Any
    critic: Any
    target_critic: Any
    log_alpha: jax.Array
    model_opt: Any
    actor_opt: Any
    critic_opt: Any
    alpha_opt: Any
    step: jax.Array  # int32 actor-critic updates done
    model_step: jax.Array  # int32 model updates done (pre-training included)
    config: Config = struct.field(pytree_node=False)
    spec: Any = struct.field(pytree_node=False)


@struct.dataclass
class ActorCarry:
    frames: jax.Array  # uint8 [N, history_length, *pixels shape], oldest first, newest last
    actions: jax.Array  # float32 [N, history_length - 1, A], the actions taken at frames[:, :-1]


def optimizer(config: Config, lr: float):
    """Adam at `lr`, after clipping the global gradient norm when config.max_grad_norm > 0."""
    return ac.adam(lr, config.max_grad_norm)


def init(key, spec, config: Config) -> AgentState:
    if not spec.has_pixels:
        raise ValueError("slac learns from pixels; use a pixel env (e.g. 'stack_pixels', 'cheetah_run_pixels')")
    if config.history_length < 1:
        raise ValueError(f"history_length={config.history_length} must be >= 1")
    if not 1 <= config.model_batch_size <= config.batch_size:
        raise ValueError(f"model_batch_size={config.model_batch_size} must be in [1, batch_size={config.batch_size}]")
    model, actor, critic = build_networks(config, spec)
    k_model, k_actor, k_critic = jax.random.split(key, 3)
    a = jnp.zeros((1, spec.action_size))
    model_params = model.init(k_model, jnp.zeros((1,) + _image_shape(spec)), a)
    actor_in = config.history_length * config.feature_size + (config.history_length - 1) * spec.action_size
    fields = ac.init(k_actor, k_critic, actor, critic, jnp.zeros((1, actor_in)),
                     jnp.zeros((1, config.latent1_size + config.latent2_size)), a, config.init_alpha,
                     *_ac_optimizers(config))
    return AgentState(model=model_params, model_opt=optimizer(config, config.model_lr).init(model_params), **fields,
                      step=jnp.zeros((), jnp.int32), model_step=jnp.zeros((), jnp.int32), config=config, spec=spec)


def _ac_optimizers(config: Config):
    """The actor's, critics' and temperature's optimisers."""
    return tuple(optimizer(config, lr) for lr in (config.actor_lr, config.critic_lr, config.alpha_lr))


def sequence_length(config: Config) -> int:
    return config.history_length + 1


def batch_size(config: Config) -> int:
    return config.batch_size


def pretrain_steps(config: Config) -> int:
    return config.pretrain_steps


def crosses_episodes(config: Config) -> bool:
    return config.cross_episodes


# ----------------------------------------------------------------------------- acting


def init_carry(state: AgentState, num_envs: int) -> ActorCarry:
    h, spec = state.config.history_length, state.spec
    pixels = spec.obs["pixels"]
    return ActorCarry(frames=jnp.zeros((num_envs, h) + tuple(pixels.shape), pixels.dtype),
                      actions=jnp.zeros((num_envs, h - 1, spec.action_size), jnp.float32))


def actor_input(features, actions):
    """The actor's input from a window: features [B, H, F] and actions [B, H - 1, A] -> [B, H * F + (H - 1) * A]."""
    return jnp.concatenate([features.reshape(features.shape[0], -1), actions.reshape(actions.shape[0], -1)], -1)


def slide_window(carry: ActorCarry, obs, first):
    """(frames, actions) of the window with the new frame appended, before the next action is chosen;
    an env that just reset is filled with its frame and zero actions (the window `act` sees)."""
    pixels = obs["pixels"]  # [N, *pixels shape] uint8
    reset = first > 0
    expand = lambda m, x: m.reshape(m.shape + (1,) * (x.ndim - 1))
    shifted = jnp.concatenate([carry.frames[:, 1:], pixels[:, None]], 1)
    filled = jnp.broadcast_to(pixels[:, None], carry.frames.shape)
    frames = jnp.where(expand(reset, carry.frames), filled, shifted)
    actions = jnp.where(expand(reset, carry.actions), 0.0, carry.actions)
    return frames, actions


def observe(state: AgentState, carry: ActorCarry, obs, first, action):
    """Records a frame and an action chosen elsewhere (random warm-up), so the window holds what was executed."""
    frames, actions = slide_window(carry, obs, first)
    return ActorCarry(frames=frames, actions=jnp.concatenate([actions, action[:, None]], 1)[:, 1:])


def act(state: AgentState, carry: ActorCarry, obs, first, key, explore: bool):
    """Slides each env's window by the new frame; an env that just reset fills it with that frame, zero actions."""
    model, actor, _ = build_networks(state.config, state.spec)
    frames, actions = slide_window(carry, obs, first)
    features = model.apply(state.model, model_images(frames, state.spec), method=LatentModel.encode)
    x = actor_input(features, actions)
    if explore:
        action, _ = ac.sample_action(actor, state.actor, x, key)
    else:
        action = jnp.tanh(actor.apply(state.actor, x)[0])
    actions = jnp.concatenate([actions, action[:, None]], 1)[:, 1:]
    return action, ActorCarry(frames=frames, actions=actions)


# ----------------------------------------------------------------------------- model


def posterior(model, params, features, actions, key, first=None):
    """Filters latents along a sequence: features [L, B, F], actions [L, B, A] -> z1, z2, q(z1) mean, std [L, B, .].

    `first` [L, B] (optional): where it is 1 after step 0 an episode starts, and the filter restarts
    there from q(z1_0 | x) as at step 0, ignoring the latents and action before it.
    """
    k0, k_rest = jax.random.split(key)
    start = model.apply(params, features[0], k0, method=LatentModel.first_posterior)

    keys = jax.random.split(k_rest, features.shape[0] - 1)
    if first is None:
        restarts = None
    else:  # the restarted latents of every step at once, outside the sequential part
        fresh = jax.vmap(lambda f, k: model.apply(params, f, k, method=LatentModel.first_posterior))(features[1:], keys)
        restarts = (first[1:], fresh)

    def step(z2_prev, inputs):
        feature, action_prev, k, restart = inputs
        out = model.apply(params, feature, z2_prev, action_prev, k, method=LatentModel.next_posterior)
        if restart is not None:
            flag, fresh = restart
            out = tuple(jnp.where(flag[:, None] > 0, a, b) for a, b in zip(fresh, out))
        return out[1], out

    # Unrolled: the sequence is short (8 steps), and each while-loop iteration is a round trip to
    # the host on a GPU, three loops per update (this filter, its gradient, the actor-critic pass).
    _, rest = jax.lax.scan(step, start[1], (features[1:], actions[:-1], keys, restarts), unroll=True)
    return tuple(jnp.concatenate([a[None], b], 0) for a, b in zip(start, rest))


def filter_starts(config: Config, first):
    """The `first` flags the filter restarts at: a batch's own with cross_episodes, else none (every
    sequence then lies in one episode, so skipping the restart saves its computation)."""
    return first if config.cross_episodes else None


def _gaussian_log_prob(x, mean, std):
    return -0.5 * ((x - mean) / std) ** 2 - jnp.log(std) - 0.5 * jnp.log(2 * jnp.pi)


def _kl(m_q, s_q, m_p, s_p):
    """KL(N(m_q, s_q) || N(m_p, s_p)) summed over the last axis."""
    return jnp.sum(jnp.log(s_p / s_q) + (s_q ** 2 + (m_q - m_p) ** 2) / (2 * s_p ** 2) - 0.5, -1)


def model_loss(params, state: AgentState, batch, key):
    """Negative ELBO plus negative reward log-likelihood, summed over time, averaged over sequences."""
    cfg, spec = state.config, state.spec
    model, _, _ = build_networks(cfg, spec)
    images = model_images(batch["obs"]["pixels"], spec)  # [L, B, H, W, C]
    actions, mask, first = batch["action"], batch["mask"], batch["first"]  # [L, B, A], [L, B], [L, B]
    features = model.apply(params, images, method=LatentModel.encode)
    z1, z2, m_q, s_q = posterior(model, params, features, actions, key, filter_starts(cfg, first))
    # Prior of z1: N(0, I) at the first step and at an episode start, p(z1_t | z2_{t-1}, a_{t-1}) after.
    m_p, s_p = model.apply(params, z2[:-1], actions[:-1], method=LatentModel.prior1)
    restart = first[1:, :, None] > 0
    m_p = jnp.concatenate([jnp.zeros_like(m_p[:1]), jnp.where(restart, 0.0, m_p)], 0)
    s_p = jnp.concatenate([jnp.ones_like(s_p[:1]), jnp.where(restart, 1.0, s_p)], 0)
    kl = _kl(m_q, s_q, m_p, s_p)  # [L, B]
    z = jnp.concatenate([z1, z2], -1)
    recon = model.apply(params, z, method=LatentModel.decode)
    log_lik = jnp.sum(_gaussian_log_prob(images, recon, cfg.decoder_std), (-3, -2, -1))  # [L, B]
    r_mean, r_std = model.apply(params, z[:-1], actions[:-1], z[1:], method=LatentModel.reward_dist)
    reward = batch["reward"][1:]
    r_log_lik = _gaussian_log_prob(reward, r_mean, r_std)  # [L - 1, B]
    r_mask = mask[1:] * (1.0 - first[1:])  # no transition into an episode's first step
    elbo = jnp.sum(mask * (log_lik - kl), 0) + jnp.sum(r_mask * r_log_lik, 0)
    loss = -jnp.mean(elbo)
    frames = jnp.maximum(mask.sum(), 1.0)
    pixels_per_frame = math.prod(images.shape[-3:])
    metrics = dict(
        model_loss=loss,
        kl=jnp.sum(mask * kl) / frames,
        image_log_lik=jnp.sum(mask * log_lik) / frames,
        image_mse=jnp.sum(mask[..., None, None, None] * (images - recon) ** 2) / (frames * pixels_per_frame),
        reward_mse=jnp.sum(r_mask * (reward - r_mean) ** 2) / jnp.maximum(r_mask.sum(), 1.0),
    )
    return loss, metrics


def critic_model_loss(params, state: AgentState, batch, key):
    """The critics' TD loss (as in actor_critic_update) as a function of the latent model's parameters:
    its gradient reaches the model through the latent the critics read, z_{H-n}; critic_loss holds the
    bootstrap target fixed."""
    cfg = state.config
    _, actor, critic = build_networks(cfg, state.spec)
    k_latent, k_critic = jax.random.split(key)
    inputs = actor_critic_inputs(state.replace(model=params), batch, k_latent, critic_grad=True)
    tr = dict(obs=inputs["critic_z"], next_obs=inputs["next_z"], next_policy_obs=inputs["next_x"],
              action=inputs["action"], reward=inputs["reward"], discount=inputs["discount"], weight=inputs["weight"])
    return ac.critic_loss(state.critic, state, actor, critic, tr, k_critic, scale=0.5)[0]


def _model_step(state: AgentState, batch, key, with_critic: bool = True):
    """One model update on the first model_batch_size sequences: the ELBO's gradient, plus the critics'
    (critic_model_weight) when with_critic, which pre-training, before the critics learn, leaves out."""
    cfg = state.config
    sub = jax.tree.map(lambda x: x[:, :cfg.model_batch_size], batch)

    def loss(params):  # one backward pass through the encoder for both terms
        elbo_loss, metrics = model_loss(params, state, sub, key)
        if with_critic and cfg.critic_model_weight > 0:
            elbo_loss = elbo_loss + cfg.critic_model_weight * critic_model_loss(params, state, sub,
                                                                                jax.random.fold_in(key, 1))
        return elbo_loss, metrics

    grads, metrics = jax.grad(loss, has_aux=True)(state.model)
    model, model_opt = ac.apply_gradients(optimizer(cfg, cfg.model_lr), grads, state.model_opt, state.model)
    state = state.replace(model=model, model_opt=model_opt, model_step=state.model_step + 1)
    return state, metrics


def pretrain_update(state: AgentState, batch, key):
    """One model-only update (the phase between warm-up and acting with the learned policy), on the ELBO alone."""
    return _model_step(state, batch, key, with_critic=False)


# ----------------------------------------------------------------------------- actor-critic


def actor_critic_inputs(state: AgentState, batch, key, critic_grad: bool = False):
    """Posterior latents and actor inputs for the last transition of each sequence, and the critics'
    n-step transition that ends there (no gradient into the model, but into critic_z with critic_grad)."""
    cfg, spec = state.config, state.spec
    model, _, _ = build_networks(cfg, spec)
    h = cfg.history_length
    images = model_images(batch["obs"]["pixels"], spec)
    features = model.apply(state.model, images, method=LatentModel.encode)  # [L, B, F]
    first = batch["first"]
    z1, z2, _, _ = posterior(model, state.model, features, batch["action"], key, filter_starts(cfg, first))
    z_model = jnp.concatenate([z1, z2], -1)
    z = jax.lax.stop_gradient(z_model)
    features = jax.lax.stop_gradient(jnp.moveaxis(features, 0, 1))  # [B, L, F]
    actions = jnp.moveaxis(batch["action"], 0, 1)  # [B, L, A]
    first = jnp.moveaxis(first, 0, 1)  # [B, L]
    n, s = cfg.n_step, h - cfg.n_step  # the critics' transition runs from row s to row h
    powers = cfg.gamma ** jnp.arange(n, dtype=jnp.float32)[:, None]
    return dict(
        z=z[h - 1], next_z=z[h],
        x=actor_input(*_window(features[:, :h], actions[:, :h - 1], first[:, :h])),
        next_x=actor_input(*_window(features[:, 1:], actions[:, 1:h], first[:, 1:])),
        critic_z=z_model[s] if critic_grad else z[s],
        action=batch["action"][s],
        reward=jnp.sum(powers * batch["reward"][s + 1:h + 1], 0) * cfg.reward_scale,
        discount=cfg.gamma ** n * (1.0 - batch["terminal"][h]),
        # 1 when the sequence is valid (see replay.sample) and rows s..h stay in one episode
        weight=batch["mask"][h] * jnp.prod(1.0 - batch["first"][s + 1:h + 1], 0),
    )


def _window(features, actions, first):
    """The actor's window as acting sees it: features [B, H, F], the actions [B, H - 1, A] taken at
    the first H - 1 of those frames, first [B, H]. Where an episode starts inside the window (the
    latest such start, after position 0), frames before it are replaced by its frame and actions
    before it by zeros, as ActorCarry is filled on a reset."""
    pos = jnp.arange(features.shape[1])
    start = jnp.max(jnp.where((first > 0) & (pos > 0), pos, 0), axis=1)  # [B]
    frame = jnp.maximum(pos[None], start[:, None])  # [B, H]
    features = jnp.take_along_axis(features, frame[..., None], 1)
    actions = jnp.where((pos[None, :-1] < start[:, None])[..., None], 0.0, actions)
    return features, actions


def actor_critic_update(state: AgentState, batch, key):
    """The actor-critic half of `update`: one step of critics, actor and temperature on all sequences,
    the latents and windows from the model as it is in `state`."""
    cfg = state.config
    _, actor, critic = build_networks(cfg, state.spec)
    actor_tx, critic_tx, alpha_tx = _ac_optimizers(cfg)
    k_latent, k_critic, k_actor = jax.random.split(key, 3)
    inputs = actor_critic_inputs(state, batch, k_latent)
    tr = dict(obs=inputs["critic_z"], next_obs=inputs["next_z"], next_policy_obs=inputs["next_x"],
              action=inputs["action"], reward=inputs["reward"], discount=inputs["discount"], weight=inputs["weight"])
    # All three gradients at the pre-update parameters, as in the paper's implementation; the actor
    # at the last step (the critics' step too with n_step 1).
    critic_stepped, metrics = ac.critic_step(state, actor, critic, critic_tx, tr, k_critic, cfg.tau, scale=0.5)
    state, a_metrics = ac.actor_step(state, actor, critic, actor_tx, alpha_tx,
                                     dict(tr, obs=inputs["z"], policy_obs=inputs["x"]), k_actor)
    state = state.replace(critic=critic_stepped.critic, critic_opt=critic_stepped.critic_opt,
                          target_critic=critic_stepped.target_critic, step=state.step + 1)
    metrics.update(a_metrics, alpha=jnp.exp(state.log_alpha))
    return state, metrics


def update(state: AgentState, batch, key):
    """One model update (first model_batch_size sequences) and one actor-critic update (all sequences),
    both from the same starting state: as in the official agent, every gradient of the step is taken
    before any is applied, so the actor-critic's latents and features come from the model as it was."""
    k_model, k_ac = jax.random.split(key)
    modelled, metrics = _model_step(state, batch, k_model)
    state, ac_metrics = actor_critic_update(state, batch, k_ac)
    state = state.replace(model=modelled.model, model_opt=modelled.model_opt, model_step=modelled.model_step)
    metrics.update(ac_metrics)
    return state, metrics


AGENT = Agent(doc=__doc__, Config=Config, init=init, act=act, update=update, sequence_length=sequence_length,
              batch_size=batch_size, init_carry=init_carry, observe=observe, pretrain_steps=pretrain_steps,
              pretrain_update=pretrain_update, crosses_episodes=crosses_episodes)
