"""Environment registry: `envs.make(name, **overrides)`, `envs.names()`.

A new env is one module plus one line in `_REGISTRY`: "module:attribute" of a
factory whose keyword arguments (with defaults) are the env's options. Modules
are imported lazily so that `names()` and argument checking stay cheap.

Some options only shape training, such as a curriculum over initial states
(stack's `pregrasp`, `held`, `above`, `fallen`) or over triplets (its `triplet_weights`).
`eval_options(name, env_options)` returns the options with those set back to
their defaults, so an evaluation built from a
run's saved options measures the true task; `training_only(name)` lists them.
"""
from __future__ import annotations

import importlib
import inspect

from envs.core import EnvSpec, State, batch_step, spec  # noqa: F401

_REGISTRY = {
    "cartpole_swingup": "envs.locomotion:FACTORIES.cartpole_swingup",
    "cartpole_balance": "envs.locomotion:FACTORIES.cartpole_balance",
    "cheetah_run": "envs.locomotion:FACTORIES.cheetah_run",
    "walker_walk": "envs.locomotion:FACTORIES.walker_walk",
    "walker_run": "envs.locomotion:FACTORIES.walker_run",
    "hopper_hop": "envs.locomotion:FACTORIES.hopper_hop",
    "humanoid_run": "envs.locomotion:FACTORIES.humanoid_run",
    "finger_spin": "envs.locomotion:FACTORIES.finger_spin",
    "reacher_easy": "envs.locomotion:FACTORIES.reacher_easy",
    "toy_point": "envs.toy:make",
    "toy_point_pixels": "envs.toy:make_pixels",
    "stack": "envs.stack:make",
    "stack_pixels": "envs.pixels:FACTORIES.stack_pixels",
    "cartpole_swingup_pixels": "envs.pixels:FACTORIES.cartpole_swingup_pixels",
    "cheetah_run_pixels": "envs.pixels:FACTORIES.cheetah_run_pixels",
    "walker_walk_pixels": "envs.pixels:FACTORIES.walker_walk_pixels",
}

# Training-only options per env ("module:attribute" of a tuple of option names); absent: none.
_TRAINING_ONLY = {
    "stack": "envs.stack:TRAINING_ONLY",
    "stack_pixels": "envs.stack:TRAINING_ONLY",
}


def names() -> list[str]:
    return sorted(_REGISTRY)


def factory(name: str):
    """The factory for `name`; raises a one-line ValueError naming the valid choices."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown env {name!r}; valid envs: {', '.join(names())}")
    module, attr = _REGISTRY[name].split(":")
    obj = importlib.import_module(module)
    for part in attr.split("."):
        obj = obj[part] if isinstance(obj, dict) else getattr(obj, part)
    return obj


def options(name: str) -> dict:
    """The env's options and their defaults, read from its factory's signature."""
    sig = inspect.signature(factory(name))
    return {p.name: p.default for p in sig.parameters.values() if p.default is not inspect.Parameter.empty}


def option_docs(name: str) -> dict:
    """{option: one-line description} for the env's options: the factory's `option_docs`, else the
    OPTION_DOCS mapping beside it in its module ("" for an option without one)."""
    fac = factory(name)
    docs = getattr(fac, "option_docs", None)
    if docs is None:
        docs = getattr(inspect.getmodule(fac), "OPTION_DOCS", {})
    return {k: docs.get(k, "") for k in options(name)}


def make(name: str, **overrides):
    valid = options(name)
    for key in overrides:
        if key not in valid:
            raise ValueError(f"unknown option env.{key} for env {name!r}; valid options: {', '.join(sorted(valid)) or '(none)'}")
    return factory(name)(**overrides)


def training_only(name: str) -> tuple:
    """The env's options that only shape training (curricula); evaluation runs them at their defaults."""
    factory(name)  # unknown names fail here, with the usual message
    if name not in _TRAINING_ONLY:
        return ()
    module, attr = _TRAINING_ONLY[name].split(":")
    return tuple(getattr(importlib.import_module(module), attr))


def eval_options(name: str, env_options: dict) -> dict:
    """`env_options` with every training-only option that it sets put back to its default.

    The trainer and `eval` build their evaluation env from this, so that an agent
    trained with a curriculum is measured on the task itself.
    """
    defaults = options(name)
    return {k: defaults[k] if k in training_only(name) else v for k, v in env_options.items()}
