"""Asymmetric SAC: critics on the simulator's state, a policy on the cameras' pixels.

What sees what, for an observation {"pixels": uint8 [H, W, C], "state": float32 [D]}:

    twin critics, their targets   obs["state"] (and the action), with sac's networks, n-step targets and
    and obs_norm's statistics     options: critic_hidden, critic_layer_norm, n_step, obs_norm
    actor (acting, evaluation     obs["pixels"] only: networks.ConvEncoder (SLAC's encoder), then sac's
    and its training loss)        actor MLP on the features; one frame, no frame stacking
    temperature                   the entropy of the pixel policy, toward -target_entropy_scale * |A|

So a trained policy needs only the cameras, while learning uses the state a simulator has (Pinto et
al. 2017, "Asymmetric Actor Critic for Image-Based Robot Learning"). The actor, encoder included, is
trained by SAC's loss alpha log pi(a | pixels) - min Q(state, a) against the state critics; the
critics' targets draw a' from the policy on the next step's pixels. In updates, the actor's images
are shifted at random by up to `shift` pixels (DrQ's augmentation: edges repeated, then cropped
back), the current and next image independently; acting uses the image as rendered.

The replay stores the dict observation as it comes, once per step: the uint8 image and the state
vector. The env must give both (stack_pixels with env.include_state=true): the agent declares
`needs_state`, and config.resolve refuses an env without a state observation in one line.

Everything but the actor network and what it reads is `sac`'s: the state, the transitions, the
update order, the optimiser.
"""
from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxrl_stack.agents import Agent, sac
from jaxrl_stack.agents import actor_critic as ac
from jaxrl_stack.agents.slac import CONV_DTYPES, model_images
from jaxrl_stack.networks import ConvEncoder


@dataclasses.dataclass(frozen=True)
class Config(sac.Config):
    base_depth: int = 32
    """Channels of the encoder's first conv, doubled at each stride-2 stage (up to 8x)."""
    feature_size: int = 256
    """Width of the encoder's output, the actor MLP's input."""
    shift: int = 4
    """Random shift of the actor's images in updates, up to this many pixels each way (DrQ); 0: off."""
    conv_dtype: str = "float32"
    """Compute type of the encoder's convolutions, float32 or bfloat16; parameters and everything after
    the convolutions stay float32."""

    def __post_init__(self):
        super().__post_init__()
        if self.conv_dtype not in CONV_DTYPES:
            raise ValueError(f"agent.conv_dtype={self.conv_dtype!r} is not valid; valid: {', '.join(CONV_DTYPES)}")
        if isinstance(self.shift, bool) or not isinstance(self.shift, int) or self.shift < 0:
            raise ValueError(f"agent.shift={self.shift!r} is not valid; valid choices: an integer >= 0")


AgentState = sac.AgentState  # actor: the pixel actor's params; critic, target_critic, obs_stats: on the state


class PixelActor(nn.Module):
    """Images [..., H, W, C] in [0, 1] -> (mean, log_std) of the policy: the conv encoder, then the MLP head."""

    encoder: ConvEncoder
    head: ac.Actor

    def __call__(self, images):
        return self.head(self.encoder(images))


def actor_network(config: Config, action_size: int) -> PixelActor:
    dtype = CONV_DTYPES[config.conv_dtype]
    return PixelActor(ConvEncoder(config.base_depth, config.feature_size, dtype=dtype),
                      sac.actor_network(config, action_size))


def random_shift(images, key, pad: int):
    """images [B, H, W, C], each moved by its own integer offset in [-pad, pad]^2, edges repeated (DrQ)."""
    if pad == 0:
        return images
    b, h, w, c = images.shape
    padded = jnp.pad(images, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    corner = jax.random.randint(key, (b, 2), 0, 2 * pad + 1)
    return jax.vmap(lambda im, o: jax.lax.dynamic_slice(im, (o[0], o[1], 0), (h, w, c)))(padded, corner)


def init(key, spec, config: Config) -> AgentState:
    if not (spec.has_pixels and "state" in spec.obs):
        raise ValueError("sac_asym needs obs['pixels'] for its actor and obs['state'] for its critics; "
                         "use a pixel env with its state (e.g. stack_pixels with env.include_state=true)")
    if config.ignore_obs:  # its actor sees only pixels; hiding state features from the critics alone is not offered
        raise ValueError(f"agent.ignore_obs={config.ignore_obs!r} is not valid for sac_asym; valid choices: () "
                         "(its actor sees only the pixels)")
    if config.constant_obs_std:
        raise ValueError(f"agent.constant_obs_std={config.constant_obs_std!r} is not valid for sac_asym; valid "
                         "choices: 0 (its actor sees only the pixels)")
    state_dim = spec.obs["state"].shape[-1]
    actor, critic = actor_network(config, spec.action_size), sac.critic_network(config)
    k_actor, k_critic = jax.random.split(key)
    images = model_images(jnp.zeros((1,) + spec.obs["pixels"].shape, jnp.uint8), spec)
    tx = sac.optimizer(config)
    fields = ac.init(k_actor, k_critic, actor, critic, images, jnp.zeros((1, state_dim)),
                     jnp.zeros((1, spec.action_size)), config.init_alpha, tx, tx, tx)
    return AgentState(**fields, step=jnp.zeros((), jnp.int32), obs_stats=sac.init_stats(config, state_dim),
                      config=config, spec=spec)


def act(state: AgentState, carry, obs, first, key, explore: bool):
    """Acts on obs["pixels"] alone (`act_on_pixels`); the rest of the observation is not read."""
    return act_on_pixels(state, obs["pixels"], key, explore), carry


def act_on_pixels(state: AgentState, pixels, key, explore: bool):
    """Actions [N, A] from uint8 pixels [N, ...]: sampled when exploring, the mean's tanh otherwise."""
    actor = actor_network(state.config, state.spec.action_size)
    images = model_images(pixels, state.spec)
    if explore:
        return ac.sample_action(actor, state.actor, images, key)[0]
    mean, _ = actor.apply(state.actor, images)
    return jnp.tanh(mean)


def update(state: AgentState, batch, key):
    """sac's update on the state transitions, the actor's images (shifted) added as policy_obs and
    next_policy_obs: the image at the transition's start and at the row the target bootstraps from."""
    cfg = state.config
    k_now, k_next, k_update = jax.random.split(key, 3)
    pixels = batch["obs"]["pixels"]  # uint8 [n + 1, B, ...]; only two rows are scaled to floats
    now = model_images(pixels[0], state.spec)
    after = model_images(sac.at_row(pixels, sac.bootstrap_row(batch["mask"])), state.spec)
    tr = dict(sac.transitions(batch, cfg.gamma), policy_obs=random_shift(now, k_now, cfg.shift),
              next_policy_obs=random_shift(after, k_next, cfg.shift))
    return sac.update_on(state, tr, k_update, actor_network(cfg, state.spec.action_size), sac.critic_network(cfg))


AGENT = Agent(doc=__doc__, Config=Config, init=init, act=act, update=update, sequence_length=sac.sequence_length,
              batch_size=sac.batch_size, needs_state=True)
