"""Agent registry and the Agent contract.

Every agent is one module exposing, as module-level pure functions:

    Config                                   frozen dataclass, one docstring line per field
    init(key, spec, config)                  -> AgentState  (config and spec kept as static fields)
        raises a one-line ValueError for a spec it cannot use (e.g. pixels for a state agent):
        config.resolve traces init on the env's spec, so the user sees it before anything compiles
    init_carry(state, num_envs)              -> ActorCarry  (per-env memory; () when none)
    act(state, carry, obs, first, key, explore) -> (action [N, A] in [-1, 1], carry)
        obs: [N, ...] batched observations; first: float32 [N], 1 where env n just reset,
        so its memory must restart; explore: Python bool (training noise vs evaluation)
    update(state, batch, key)                -> (state, metrics: dict of float32 scalars)
        batch: replay sample, fields [L, B, ...] with "mask" (see jaxrl_stack.replay)
    sequence_length(config)                  -> int, the L of the replay samples update needs
    batch_size(config)                       -> int, B

Optional:
    observe(state, carry, obs, first, action) -> carry: advance the actor memory for an action
        chosen outside the agent (the loop's random warm-up); without it the loop calls act.
    pretrain_steps(config) -> int and pretrain_update(state, batch, key) -> (state, metrics):
        run that many times once, right after warm-up (SLAC's model pre-training).
    crosses_episodes(config) -> bool: True to get replay sequences that may run on into the next
        episode (replay.sample's cross_episodes; the agent then reads "first" to handle the start).

A new agent is one module plus one line in `_REGISTRY`.
"""
from __future__ import annotations

import importlib

_REGISTRY = {
    "sac": "jaxrl_stack.agents.sac",
    "tdmpc": "jaxrl_stack.agents.tdmpc",
    "slac": "jaxrl_stack.agents.slac",
    "oracle": "jaxrl_stack.agents.oracle",
    "random": "jaxrl_stack.agents.random_agent",
}


def names() -> list[str]:
    return sorted(_REGISTRY)


def get(name: str):
    if name not in _REGISTRY:
        raise ValueError(f"unknown agent {name!r}; valid agents: {', '.join(names())}")
    return importlib.import_module(_REGISTRY[name])
