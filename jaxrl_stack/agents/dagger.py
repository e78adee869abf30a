"""DAgger from the scripted oracle or a trained state agent: a policy on the cameras (or on the state) that
imitates a teacher on the stack env's state, at the states it visits itself.

What sees what, for an observation {"pixels": uint8 [H, W, C], "state": float32 [D]} (stack_pixels with
env.include_state=true), or a flat state observation (stack):

    policy (acting, evaluation,   obs["pixels"] only, through networks.ConvEncoder (SLAC's encoder; or
    its training input)           SpatialSoftmaxEncoder, with encoder "spatial_softmax") and an MLP; on
                                  the stack env, the state through the MLP alone
    teacher (training labels)     obs["state"]: with `teacher` "oracle", envs.stack.oracle.policy, the
                                  scripted oracle, a pure function of the state that stacks every triplet;
                                  with `teacher` a run folder, the deterministic action tanh(mean) of the
                                  sac agent saved there (trained on the stack env's state)

A trained teacher is the distillation route of an asymmetric setup: RL on the state, then a policy on the
cameras that regresses onto it. Its labels change smoothly with the state, while the oracle's jump where
it switches phase at a threshold, and a regression blurs each jump. The teacher's parameters are
loaded when the agent is built and travel in its state (and its checkpoint) as constants, so its folder
must still be there to resume a run; `eval` builds the policy alone (`training_only`) and needs it not.
A folder whose checkpoint holds only `sac.acting_state` (the actor and its statistics) labels as well.

Ross, Gordon and Bagnell 2011 ("A Reduction of Imitation Learning and Structured Prediction to No-Regret
Online Learning"): the policy acts, every visited state goes to the replay, and each update regresses the
policy's action tanh(mu(x)) onto the teacher's action at the same states (mean squared error over the
five action dimensions). Both teachers are closed-loop and stateless, so they label any state, including
the learner's mistakes; that is what lets the learner recover from them, where cloning the teacher's own
trajectories alone would not. The loop's `train.demo_envs` lets the first envs act with the oracle, the
mixture (beta) of the original algorithm. In updates, the images are shifted at random by up to `shift`
pixels (DrQ's augmentation), as in sac_asym.

With `lr_decay_updates` > 0 the Adam rate follows a cosine from `lr` down to `lr * lr_final_scale` over
that many updates and stays there, so the regression's step-to-step noise shrinks as the run ends; the
count is of updates, (total_steps - warmup_steps) / num_envs * updates_per_step for a whole run.

With `ema_decay` > 0 the policy that acts (in training and in evaluation) is an exponential moving
average of the trained parameters, updated after every Adam step, which smooths the step-to-step
noise of the regression (Polyak averaging of the iterates).

With `state_loss` > 0 (pixels only) a linear head on the encoder's features also regresses the
standardised state of the same frames, weighted by `state_loss` against the imitation loss: the
simulator's state teaches the encoder where the objects and the gripper are, as the auxiliary targets of
asymmetric actor-critic (Pinto et al. 2017). Acting never reads the head or the state.

With `q_weight` > 0 (a sac teacher only) the policy also climbs the teacher's critic: the loss is the
imitation loss minus q_weight * min(Q1, Q2)(state, policy's action) / mean |Q|, the mean over the batch
and not differentiated, as TD3+BC's actor (Fujimoto and Gu 2021, whose weight is 2.5). The critic reads
the simulator's state, so this is the actor step of an asymmetric actor-critic (Pinto et al. 2017) whose
critic is frozen at the teacher's. Where the images leave the state uncertain, the squared error pulls the
policy to the mean of the teacher's actions over the states they fit; the critic instead says which of
the action's errors cost return there, such as the gripper's timing against a centimetre of reach.

With `triplet_teachers` (five labellers, one per triplet 1-5) a state is labelled by the labeller of the
triplet whose objects it holds, read off the half extents in the state (features 51-59), so agents trained
on one triplet each can label one policy that trains on every triplet (`env.triplet 0`): the route of
RGB-Stacking (Lee et al. 2021) from its per-triplet teachers to one agent.

Exploration (`noise`) adds Gaussian noise to the policy's action while training, which widens the
states the oracle labels. Evaluation acts with the policy alone.

Documented exception to "an agent never imports an env": the teacher is the stack env's oracle, whose
maths lives with that env (envs/stack/oracle.py), as for the `oracle` agent.
"""
from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from envs.stack import layout
from envs.stack.oracle import policy as oracle_policy
from envs.stack.shapes import TRIPLETS
from jaxrl_stack.agents import Agent, sac
from jaxrl_stack.agents.sac_asym import random_shift
from jaxrl_stack.agents.slac import CONV_DTYPES, model_images
from jaxrl_stack.networks import MLP, ConvEncoder, SpatialSoftmaxEncoder

ENCODERS = {"conv": ConvEncoder, "spatial_softmax": SpatialSoftmaxEncoder}
# The red, green and blue half extents of triplets 1-5 [5, 9], as features 51-59 of the state hold them.
TRIPLET_SIZES = np.array([[h for shape in TRIPLETS[k].shapes for h in shape.half_extents] for k in sorted(TRIPLETS)],
                         np.float32)


@dataclasses.dataclass(frozen=True)
class Config:
    lr: float = 3e-4
    """Adam learning rate of the policy."""
    batch_size: int = 256
    """States per update."""
    hidden: tuple = (256, 256)
    """Hidden widths of the policy MLP (after the encoder on pixels)."""
    noise: float = 0.1
    """Std of the Gaussian noise added to the policy's action while training (clipped to [-1, 1]); 0: none."""
    obs_norm: bool = True
    """On a state observation: standardise it by running statistics of the replayed states (as sac)."""
    base_depth: int = 32
    """Channels of the encoder's first conv, doubled at each stride-2 stage (pixels only)."""
    feature_size: int = 256
    """Width of the encoder's output, the MLP's input (pixels only)."""
    encoder: str = "conv"
    """The pixel policy's encoder: "conv", SLAC's convs down to one feature vector; "spatial_softmax", convs
    at half resolution, then the expected image coordinates of feature_size / 2 maps (networks.
    SpatialSoftmaxEncoder), which keep where things are."""
    shift: int = 4
    """Random shift of the images in updates, up to this many pixels each way (DrQ); 0: off."""
    conv_dtype: str = "float32"
    """Compute type of the encoder's convolutions, float32 or bfloat16."""
    lr_decay_updates: int = 0
    """Updates over which the learning rate follows a cosine from lr to lr * lr_final_scale; 0: constant."""
    lr_final_scale: float = 0.1
    """The learning rate at the end of the cosine, as a fraction of lr (with lr_decay_updates > 0)."""
    ema_decay: float = 0.0
    """Act with a moving average of the parameters, avg <- decay * avg + (1 - decay) * new after each
    update; 0: act with the trained parameters themselves."""

    state_loss: float = 0.0
    """Weight of the auxiliary loss on pixels: the squared error of a linear head on the encoder's
    features against the standardised state (its running statistics), summed over the features and
    added to the imitation loss; 0: no head. Pixel envs only."""

    ignore_obs: tuple = ()
    """Indices of the stack state's features that the state policy reads as 0 (after the standardisation);
    () reads all. The teacher still reads every feature, so this measures what a policy that cannot see
    some of them loses, for example the objects' velocities (13-18, 26-31, 39-44), which one camera frame
    does not show. The state policy only: () on stack_pixels."""

    q_weight: float = 0.0
    """With a sac teacher: weight of its critic's value of the policy's action, normalised by the batch's
    mean |Q|, subtracted from the loss (TD3+BC's form; 2.5 there); 0: imitation alone."""

    teacher: str = "oracle"
    """Who labels the states: "oracle" (the scripted stacking oracle), or the folder of a `sac` run on the
    stack env (config.json and checkpoint/; a sweep's seed_N folder works), whose deterministic action is
    the label. The loop's train.demo_envs act with the oracle either way."""

    triplet_teachers: tuple = ()
    """Who labels the states of each triplet, five entries for triplets 1-5 in order, each as `teacher`
    ("oracle" or a sac run folder; one folder may stand for several triplets); a state goes to the entry of
    the triplet whose half extents it holds. (): `teacher` labels every state."""

    def __post_init__(self):
        if not isinstance(self.teacher, str) or not self.teacher:
            raise ValueError(f"agent.teacher={self.teacher!r} is not valid; valid choices: oracle, or the "
                             "folder of a sac run on the stack env")
        if self.encoder not in ENCODERS:
            raise ValueError(f"agent.encoder={self.encoder!r} is not valid; valid choices: {', '.join(ENCODERS)}")
        if self.conv_dtype not in CONV_DTYPES:
            raise ValueError(f"agent.conv_dtype={self.conv_dtype!r} is not valid; valid: {', '.join(CONV_DTYPES)}")
        if isinstance(self.shift, bool) or not isinstance(self.shift, int) or self.shift < 0:
            raise ValueError(f"agent.shift={self.shift!r} is not valid; valid choices: an integer >= 0")
        if not 0 <= self.ema_decay < 1:
            raise ValueError(f"agent.ema_decay={self.ema_decay!r} is not valid; valid choices: a number in [0, 1)")
        if isinstance(self.lr_decay_updates, bool) or not isinstance(self.lr_decay_updates, int) \
                or self.lr_decay_updates < 0:
            raise ValueError(f"agent.lr_decay_updates={self.lr_decay_updates!r} is not valid; "
                             "valid choices: an integer >= 0")
        if not 0 <= self.lr_final_scale <= 1:
            raise ValueError(f"agent.lr_final_scale={self.lr_final_scale!r} is not valid; "
                             "valid choices: a number in [0, 1]")
        ignored = tuple(self.ignore_obs)
        if (any(isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < layout.OBS_SIZE for i in ignored)
                or len(set(ignored)) != len(ignored)):
            raise ValueError(f"agent.ignore_obs={self.ignore_obs!r} is not valid; valid choices: distinct feature "
                             f"indices from 0 to {layout.OBS_SIZE - 1}, for example 13,14,15")
        if isinstance(self.state_loss, bool) or not isinstance(self.state_loss, (int, float)) \
                or not self.state_loss >= 0:
            raise ValueError(f"agent.state_loss={self.state_loss!r} is not valid; valid choices: a number >= 0")
        if isinstance(self.q_weight, bool) or not isinstance(self.q_weight, (int, float)) \
                or not self.q_weight >= 0:
            raise ValueError(f"agent.q_weight={self.q_weight!r} is not valid; valid choices: a number >= 0")
        labellers = self.triplet_teachers
        if not isinstance(labellers, tuple) or (labellers and (
                len(labellers) != len(TRIPLETS) or not all(isinstance(x, str) and x for x in labellers))):
            raise ValueError(f"agent.triplet_teachers={labellers!r} is not valid; valid choices: (), or "
                             f"{len(TRIPLETS)} labellers for triplets 1-{len(TRIPLETS)}, each oracle or the folder "
                             "of a sac run on the stack env, for example oracle,runs/a,runs/a,runs/b,runs/c")
        if labellers and self.teacher != "oracle":
            raise ValueError(f"agent.teacher={self.teacher!r} and agent.triplet_teachers both name labellers; "
                             "valid choices: one of them (agent.teacher oracle, the default, with triplet_teachers)")
        if labellers and self.q_weight > 0:
            raise ValueError(f"agent.q_weight={self.q_weight!r} climbs one teacher's critic; valid choices: 0 with "
                             "agent.triplet_teachers")
        if self.q_weight > 0 and self.teacher == "oracle":
            raise ValueError(f"agent.q_weight={self.q_weight!r} needs a critic, which the oracle has not; valid "
                             "choices: 0, or agent.teacher the folder of a sac run on the stack env")
        if not self.noise >= 0:
            raise ValueError(f"agent.noise={self.noise!r} is not valid; valid choices: a number >= 0")


@struct.dataclass
class AgentState:
    policy: Any
    opt: Any
    step: jax.Array
    obs_stats: Any  # sac's running statistics of the state with obs_norm (or state_loss on pixels), else None
    average: Any  # the moving average of `policy` that acts, with ema_decay > 0, else None
    teacher: Any  # the sac teacher's state with a teacher folder (actor and observation statistics; the critic
    # too with q_weight > 0), else None; with triplet_teachers a tuple of such states (None: the oracle), one per
    # distinct entry (distinct_labellers)
    config: Config = struct.field(pytree_node=False)
    spec: Any = struct.field(pytree_node=False)


class PixelPolicy(nn.Module):
    """Images [..., H, W, C] in [0, 1] -> pre-tanh action: the conv encoder, then the MLP. With state_size
    > 0 and with_state, also the linear state head's prediction from the same features."""

    encoder: ConvEncoder
    head: MLP
    state_size: int = 0

    @nn.compact
    def __call__(self, images, with_state: bool = False):
        features = self.encoder(images)
        action = self.head(features)
        if not with_state:
            return action
        return action, nn.Dense(self.state_size, name="state_head")(features)


def optimizer(config: Config) -> optax.GradientTransformation:
    """Adam at lr, or along the cosine of lr_decay_updates (whose step count lives in the optimiser's state)."""
    if config.lr_decay_updates == 0:
        return optax.adam(config.lr)
    return optax.adam(optax.cosine_decay_schedule(config.lr, config.lr_decay_updates, config.lr_final_scale))


def network(config: Config, spec) -> nn.Module:
    head = MLP(tuple(config.hidden), spec.action_size)
    if not spec.has_pixels:
        return head
    encoder = ENCODERS[config.encoder]
    state_size = layout.OBS_SIZE if config.state_loss > 0 else 0
    return PixelPolicy(encoder(config.base_depth, config.feature_size, dtype=CONV_DTYPES[config.conv_dtype]), head,
                       state_size)


def policy_input(state: AgentState, obs, key=None):
    """What the policy reads of a batched observation: the images (shifted when key is given) on a pixel env,
    else the standardised state, its ignore_obs features 0."""
    if state.spec.has_pixels:
        images = model_images(obs["pixels"], state.spec)
        return images if key is None else random_shift(images, key, state.config.shift)
    return sac.zero_features(sac.normalize(state.obs_stats, sac.state_obs(obs)), state.config.ignore_obs)


def teacher_spec(spec):
    """The spec of a state agent on the stack env that matches this env's state and actions."""
    return dataclasses.replace(spec, obs=spec.obs["state"]) if isinstance(spec.obs, dict) else spec


@functools.lru_cache(maxsize=8)
def _load_teacher(folder: str, spec, critic: bool, option: str):
    from jaxrl_stack import checkpoint
    from jaxrl_stack.config import ConfigError, load_run_config

    invalid = f"{option}={folder!r} is not valid"
    try:
        with jax.ensure_compile_time_eval():  # its env is built concretely, also when init is traced
            run = load_run_config(folder)
    except ConfigError as e:
        reason = str(e).split("; ")[0]  # what is wrong with the folder, without load_run_config's advice
        raise ValueError(f"{invalid}: {reason}; valid choices: oracle, or the folder of a sac run on the stack env") from None
    if run.agent != "sac" or run.env != "stack":
        raise ValueError(f"{invalid}: it holds a {run.agent} run on {run.env}; valid choices: oracle, or the "
                         "folder of a sac run on the stack env")
    path = Path(folder) / "checkpoint"
    if not path.is_dir():
        raise ValueError(f"{invalid}: no checkpoint/ in it (train with train.checkpoint true); valid choices: "
                         "oracle, or the folder of a sac run on the stack env")
    with jax.ensure_compile_time_eval():  # concrete arrays, also when init is traced
        # Labels read the actor and the observation statistics only; q_weight reads the critic as well. Only
        # those are restored, so a checkpoint of sac.acting_state's labels as well.
        template = sac.acting_state(sac.init(jax.random.PRNGKey(0), spec, run.agent_config), critic)
        try:
            restored = checkpoint.restore(path, template)
        except ValueError as e:
            raise ValueError(f"{invalid}: {e}; valid choices: oracle, or the folder of a sac run on the stack env") from None
    return jax.tree.map(np.asarray, restored)


def load_teacher(folder: str, spec, critic: bool = False, option: str = "agent.teacher"):
    """The sac agent state saved in `folder`, for a stack env of `spec`, with its critic when `critic`: a
    one-line ValueError, naming `option`, for a folder that holds no such agent (also one that was loaded
    before and has gone since: it is not served from memory)."""
    load = _load_teacher if (Path(folder) / "checkpoint").is_dir() else _load_teacher.__wrapped__
    return load(str(folder), teacher_spec(spec), bool(critic), option)


def triplet_index(states):
    """The position (0-4, for triplets 1-5) of the triplet whose red, green and blue half extents are nearest
    to those in stack states [B, D] (features 51-59, exact constants of each triplet)."""
    sizes = states[:, layout.HALF_EXTENTS]
    return jnp.argmin(jnp.sum((sizes[:, None, :] - TRIPLET_SIZES[None]) ** 2, -1), -1)


def distinct_labellers(entries: tuple) -> tuple[tuple, tuple]:
    """triplet_teachers' distinct entries in order of first appearance, and each triplet's position among
    them: a folder named for several triplets is loaded, stored and run once."""
    distinct = tuple(dict.fromkeys(entries))
    return distinct, tuple(distinct.index(e) for e in entries)


def teacher_value(teacher, states, actions):
    """min(Q1, Q2) of the sac teacher's critics at stack states [B, D] and actions [B, 5]."""
    critic = sac.critic_network(teacher.config)
    q1, q2 = critic.apply(teacher.critic, sac.features(teacher.config, teacher.obs_stats, states), actions)
    return jnp.minimum(q1, q2)


def _label(teacher, states):
    if teacher is None:
        return jax.vmap(oracle_policy)(states)
    return sac.act(teacher, (), states, None, None, False)[0]


def labels(state: AgentState, states):
    """The teacher's actions at a batch of stack states [B, D]; with triplet_teachers, each state's from the
    labeller of its triplet (each distinct labeller acts on the whole batch, then each row takes its own)."""
    if not state.config.triplet_teachers:
        return _label(state.teacher, states)
    every = jnp.stack([_label(teacher, states) for teacher in state.teacher])  # [distinct, B, 5]
    which = jnp.asarray(distinct_labellers(state.config.triplet_teachers)[1])[triplet_index(states)]  # [B]
    return jnp.take_along_axis(every, which[None, :, None], 0)[0]


def init(key, spec, config: Config) -> AgentState:
    state_spec = spec.obs.get("state") if isinstance(spec.obs, dict) else spec.obs
    size = state_spec.shape[-1] if state_spec is not None else None
    if size != layout.OBS_SIZE or spec.action_size != 5:
        raise ValueError(f"agent dagger learns from the stack oracle, which needs the stack env's state "
                         f"({layout.OBS_SIZE} floats, 5 actions), got state size {size} and {spec.action_size} "
                         "actions; valid envs: stack, stack_pixels with env.include_state=true")
    if not spec.has_pixels and config.state_loss:
        raise ValueError(f"agent.state_loss={config.state_loss!r} is for the policy on pixels; valid choices on "
                         "the stack env: 0 (the state policy reads the state itself)")
    if spec.has_pixels and config.ignore_obs:
        raise ValueError(f"agent.ignore_obs={config.ignore_obs!r} is for the policy on the state; valid choices "
                         "on a pixel env: () (the pixel policy never reads the state)")
    net = network(config, spec)
    if spec.has_pixels:
        example = model_images(jnp.zeros((1,) + spec.obs["pixels"].shape, jnp.uint8), spec)
        stats = sac.init_stats(dataclasses.replace(config, obs_norm=config.state_loss > 0), size)
    else:
        example = jnp.zeros((1, size))
        stats = sac.init_stats(config, size)
    if config.triplet_teachers:
        distinct, _ = distinct_labellers(config.triplet_teachers)
        teacher = tuple(None if folder == "oracle" else load_teacher(
            folder, spec, option=f"agent.triplet_teachers entry {config.triplet_teachers.index(folder) + 1}")
            for folder in distinct)
    else:
        teacher = None if config.teacher == "oracle" else load_teacher(config.teacher, spec, config.q_weight > 0)
    params = net.init(key, example, True) if config.state_loss > 0 else net.init(key, example)
    return AgentState(policy=params, opt=optimizer(config).init(params), step=jnp.zeros((), jnp.int32),
                      obs_stats=stats, average=params if config.ema_decay > 0 else None, teacher=teacher,
                      config=config, spec=spec)


def acting_params(state: AgentState):
    """The parameters that act: the moving average with ema_decay > 0, else the trained ones."""
    return state.policy if state.average is None else state.average


def act(state: AgentState, carry, obs, first, key, explore: bool):
    """tanh of the acting policy's output on what it reads (policy_input); Gaussian noise added when exploring."""
    action = jnp.tanh(network(state.config, state.spec).apply(acting_params(state), policy_input(state, obs)))
    if explore and state.config.noise > 0:
        action = jnp.clip(action + state.config.noise * jax.random.normal(key, action.shape), -1.0, 1.0)
    return action, carry


def loss(params, state: AgentState, inputs, labels, weight, state_targets=None, states=None):
    """Weighted mean over the batch of the squared error between tanh(policy) and the teacher's actions;
    with state_targets (state_loss > 0), plus state_loss times that of the state head against them; with
    states (q_weight > 0), minus q_weight times the teacher's min Q of the action there over the batch's
    mean |Q|. Returns the total and (action, the imitation part, the state part, the mean Q)."""
    net = network(state.config, state.spec)
    total = jnp.maximum(jnp.sum(weight), 1.0)
    if state_targets is None:
        pre, state_err = net.apply(params, inputs), jnp.zeros(())
    else:
        pre, predicted = net.apply(params, inputs, True)
        state_err = jnp.sum(weight * jnp.sum((predicted - state_targets) ** 2, -1)) / total
    action = jnp.tanh(pre)
    imitation = jnp.sum(weight * jnp.sum((action - labels) ** 2, -1)) / total
    value, objective = jnp.zeros(()), imitation + state.config.state_loss * state_err
    if states is not None:
        q = teacher_value(state.teacher, states, action)
        value = jnp.sum(weight * q) / total
        scale = jax.lax.stop_gradient(jnp.maximum(jnp.sum(weight * jnp.abs(q)) / total, 1e-6))
        objective = objective - state.config.q_weight * value / scale
    return objective, (action, imitation, state_err, value)


def update(state: AgentState, batch, key):
    """One Adam step on the imitation loss at a replayed batch of states (rows [0] of length-1 samples)."""
    cfg = state.config
    obs = jax.tree.map(lambda x: x[0], batch["obs"])
    weight = batch["mask"][0]
    states = sac.state_obs(obs)
    targets = labels(state, states)
    state = state.replace(obs_stats=sac.update_stats(state.obs_stats, states, weight))
    inputs = policy_input(state, obs, key if state.spec.has_pixels else None)
    state_targets = sac.normalize(state.obs_stats, states) if cfg.state_loss > 0 else None
    (_, (action, value, state_err, q)), grads = jax.value_and_grad(loss, has_aux=True)(
        state.policy, state, inputs, targets, weight, state_targets, states if cfg.q_weight > 0 else None)
    updates, opt = optimizer(cfg).update(grads, state.opt, state.policy)
    rows = jnp.maximum(jnp.sum(weight), 1.0)
    agree = jnp.sum(weight * (jnp.sign(action[:, 4]) == jnp.sign(targets[:, 4]))) / rows
    policy = optax.apply_updates(state.policy, updates)
    average = None if state.average is None else optax.incremental_update(policy, state.average, 1 - cfg.ema_decay)
    state = state.replace(policy=policy, average=average, opt=opt, step=state.step + 1)
    metrics = dict(imitation_loss=value, gripper_agreement=agree, grad_norm=optax.tree.norm(grads))
    if cfg.state_loss > 0:
        metrics["state_loss"] = state_err
    if cfg.q_weight > 0:  # the critic's value of the policy's action, and how far below the teacher's own it is
        metrics["q_policy"] = q
        metrics["q_gap"] = jnp.sum(weight * teacher_value(state.teacher, states, targets)) / rows - q
    return state, metrics


def sequence_length(config: Config) -> int:
    return 1


def batch_size(config: Config) -> int:
    return config.batch_size


AGENT = Agent(doc=__doc__, Config=Config, init=init, act=act, update=update, sequence_length=sequence_length,
              batch_size=batch_size, needs_state=True, training_only=("teacher", "triplet_teachers", "q_weight"))
