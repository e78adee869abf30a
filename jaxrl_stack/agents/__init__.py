"""Agent registry and the Agent contract.

An agent is one module of pure functions that ends with `AGENT = Agent(...)`, the record the loop
reads; `get(name)` returns it. Its fields:

    doc                                      what the agent is, summary line first (`jaxrl-stack list` prints it);
                                             the module's docstring
    Config                                   frozen dataclass, one docstring line per field
    init(key, spec, config)                  -> AgentState  (config and spec kept as static fields)
        raises a one-line ValueError for a spec it cannot use (e.g. pixels for a state agent):
        config.resolve traces init on the env's spec, so the user sees it before anything compiles
    act(state, carry, obs, first, key, explore) -> (action [N, A] in [-1, 1], carry)
        obs: [N, ...] batched observations; first: float32 [N], 1 where env n just reset,
        so its memory must restart; explore: Python bool (training noise vs evaluation)
    update(state, batch, key)                -> (state, metrics: dict of float32 scalars)
        batch: replay sample, fields [L, B, ...] with "mask" (see jaxrl_stack.replay)
    sequence_length(config)                  -> int, the L of the replay samples update needs
    batch_size(config)                       -> int, B

Optional, with the default that an agent without the feature needs:
    init_carry(state, num_envs) -> ActorCarry: per-env memory of the actor.
        Default: no memory, ().
    observe(state, carry, obs, first, action) -> carry: advance the actor memory for an action
        chosen outside the agent (the loop's random warm-up).
        Default None: the loop calls act and keeps its carry (right for an agent without memory).
    pretrain_steps(config) -> int and pretrain_update(state, batch, key) -> (state, metrics):
        run pretrain_update that many times once, right after warm-up (SLAC's model pre-training).
        Default: 0 steps, no pretrain_update; an agent that sets pretrain_steps sets pretrain_update.
    crosses_episodes(config) -> bool: True to get replay sequences that may run on into the next
        episode (replay.sample's cross_episodes; the agent then reads "first" to handle the start).
        Default: False.
    needs_state: bool: the agent reads obs["state"] of a dict observation (a flat observation is the
        state itself), so config.resolve refuses, in one line naming the env option that adds it, a
        pixel env that gives none. Default: False.
    eval_options: tuple of Config field names that only change how the agent acts, not what it learned
        (TD-MPC's eval_plan and planner settings), so `jaxrl-stack eval --agent.NAME VALUE` may change
        them on a trained run.
        Default: none.
    training_only: tuple of Config field names that only training reads (DAgger's teachers), so `eval`
        builds the agent with each at its default and restores the checkpoint without what they add:
        a trained run evaluates without, for example, its teacher's run folder.
        Default: none.
    acting_state(state) -> state: the state with only what act reads (SAC's actor and statistics, the
        rest None), so `eval` restores no more of a checkpoint than that: a checkpoint that holds only
        it (a DAgger labeller's copy, lab/labellers.py) evaluates, and a whole one reads fewer arrays.
        Default: None, the whole state.

A new agent is one module plus one line in `_REGISTRY`.
"""
from __future__ import annotations

import dataclasses
import importlib
from typing import Callable


def no_memory(state, num_envs: int):
    """init_carry of an agent whose actor keeps no per-env memory."""
    return ()


def no_pretraining(config) -> int:
    """pretrain_steps of an agent without a pre-training phase."""
    return 0


def within_episodes(config) -> bool:
    """crosses_episodes of an agent whose replay sequences stay inside one episode."""
    return False


@dataclasses.dataclass(frozen=True)
class Agent:
    """One agent's configuration class and functions (see the module docstring for each field)."""

    doc: str
    Config: type
    init: Callable
    act: Callable
    update: Callable
    sequence_length: Callable
    batch_size: Callable
    init_carry: Callable = no_memory
    observe: Callable | None = None
    pretrain_steps: Callable = no_pretraining
    pretrain_update: Callable | None = None
    crosses_episodes: Callable = within_episodes
    needs_state: bool = False
    eval_options: tuple = ()
    training_only: tuple = ()
    acting_state: Callable | None = None

    def __post_init__(self):
        if self.pretrain_steps is not no_pretraining and self.pretrain_update is None:
            raise TypeError("an Agent with pretrain_steps needs pretrain_update")


_REGISTRY = {
    "sac": "jaxrl_stack.agents.sac",
    "sac_asym": "jaxrl_stack.agents.sac_asym",
    "dagger": "jaxrl_stack.agents.dagger",
    "tdmpc": "jaxrl_stack.agents.tdmpc",
    "slac": "jaxrl_stack.agents.slac",
    "oracle": "jaxrl_stack.agents.oracle",
    "random": "jaxrl_stack.agents.random_agent",
}


def names() -> list[str]:
    return sorted(_REGISTRY)


def get(name: str) -> Agent:
    if name not in _REGISTRY:
        raise ValueError(f"unknown agent {name!r}; valid agents: {', '.join(names())}")
    return importlib.import_module(_REGISTRY[name]).AGENT


def memoryless(agent: Agent) -> bool:
    """Whether the agent's actor keeps no per-env memory, so that its action is a function of one observation."""
    return agent.observe is None and agent.init_carry is no_memory


def ensemble(agent: Agent) -> Agent:
    """`agent` acting with the mean action of several of its trained states.

    Its act takes a tuple of the members' states, each restored with its own config, and averages their
    actions; when exploring, each member draws its own noise from its own split of the key. Everything
    else is `agent`'s, so the loop that evaluates one state evaluates the tuple unchanged. Averaging
    independently trained policies cancels part of each one's own imitation or fitting error. Only
    for an agent without actor memory: a member with memory would need its own carry per env.
    """
    if not memoryless(agent):
        raise ValueError("an ensemble averages the actions of agents without actor memory; valid agents: "
                         + ", ".join(n for n in names() if memoryless(get(n))))

    def act(states, carry, obs, first, key, explore):
        import jax

        keys = jax.random.split(key, len(states))
        actions = [agent.act(state, carry, obs, first, k, explore)[0] for state, k in zip(states, keys)]
        return sum(actions) / len(actions), carry

    return dataclasses.replace(agent, act=act)
