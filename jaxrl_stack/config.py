"""Resolving a run's configuration: presets, overrides, types and the checks made before compiling."""
from __future__ import annotations

import dataclasses
import tomllib
import typing
from pathlib import Path

import envs
from jaxrl_stack import agents
from jaxrl_stack.loop import TrainConfig

PRESETS_DIR = Path(__file__).resolve().parent.parent / "experiments" / "presets"
PROFILES = ("cpu", "gpu")


class ConfigError(ValueError):
    """A user error in the run's configuration; the message is one line."""


def _parse(text, default, where: str):
    """Converts a string (or TOML value) to the type of `default`."""
    kind = type(default)
    if not isinstance(text, str):
        value = text
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if kind is tuple and isinstance(value, list):
            value = tuple(value)
        if not isinstance(value, kind):
            raise ConfigError(f"{where}: expected {kind.__name__}, got {value!r}")
        return value
    try:
        if kind is bool:
            low = text.lower()
            if low not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError
            return low in ("true", "1", "yes")
        if kind is int:
            return int(float(text)) if float(text).is_integer() else int(text)
        if kind is float:
            return float(text)
        if kind is tuple:
            inner = type(default[0]) if default else int
            return tuple(inner(x) for x in text.replace("(", "").replace(")", "").split(",") if x.strip())
        return text
    except ValueError:
        raise ConfigError(f"{where}: expected {kind.__name__}, got {text!r}") from None


def _apply(obj_fields: dict, overrides: dict, group: str, owner: str):
    out = dict(obj_fields)
    for key, raw in overrides.items():
        if key not in obj_fields:
            raise ConfigError(f"unknown option {group}.{key} for {owner}; valid options: {', '.join(sorted(obj_fields))}")
        out[key] = _parse(raw, obj_fields[key], f"{group}.{key}")
    return out


def load_preset(agent: str, env: str, profile: str, presets_dir: Path = PRESETS_DIR) -> dict:
    """Merges `[default.<profile>]` and `[<env>.<profile>]` of experiments/presets/<agent>.toml."""
    if profile not in PROFILES:
        raise ConfigError(f"unknown preset {profile!r}; valid presets: {', '.join(PROFILES)}")
    path = Path(presets_dir) / f"{agent}.toml"
    if not path.exists():
        return {}
    with open(path, "rb") as f:
        table = tomllib.load(f)
    merged = {}
    for section in ("default", env):
        merged.update(table.get(section, {}).get(profile, {}))
    return merged


@dataclasses.dataclass
class RunConfig:
    env: str
    agent: str
    seed: int
    env_options: dict
    agent_config: typing.Any
    train: TrainConfig

    def to_json(self) -> dict:
        return dict(env=self.env, agent=self.agent, seed=self.seed, env_options=self.env_options,
                    agent_config=dataclasses.asdict(self.agent_config), train=dataclasses.asdict(self.train))


def resolve(env: str, agent: str, seed: int = 0, overrides: dict | None = None, profile: str = "cpu",
            presets_dir: Path = PRESETS_DIR) -> RunConfig:
    """Builds the full config from preset + overrides {"agent.lr": "3e-4", "train.num_envs": 4, ...}.

    Every check that a user can fail happens here, before anything is compiled.
    """
    if env not in envs.names():
        raise ConfigError(f"unknown env {env!r}; valid envs: {', '.join(envs.names())}")
    if agent not in agents.names():
        raise ConfigError(f"unknown agent {agent!r}; valid agents: {', '.join(agents.names())}")
    merged = load_preset(agent, env, profile, presets_dir)
    merged.update(overrides or {})
    groups = {"agent": {}, "env": {}, "train": {}}
    for key, value in merged.items():
        group, _, name = key.partition(".")
        if group not in groups or not name:
            raise ConfigError(f"unknown option {key!r}; options are agent.NAME, env.NAME or train.NAME")
        groups[group][name] = value

    module = agents.get(agent)
    agent_defaults = {f.name: getattr(module.Config(), f.name) for f in dataclasses.fields(module.Config)}
    try:
        agent_config = module.Config(**_apply(agent_defaults, groups["agent"], "agent", f"agent {agent!r}"))
    except ConfigError:
        raise
    except ValueError as e:  # a value the agent's Config refuses
        raise ConfigError(str(e)) from None
    try:
        env_defaults = envs.options(env)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    env_options = _apply(env_defaults, groups["env"], "env", f"env {env!r}")
    train_defaults = dataclasses.asdict(TrainConfig())
    train = TrainConfig(**_apply(train_defaults, groups["train"], "train", "training"))
    check_sizes(train, module, agent_config)
    return RunConfig(env=env, agent=agent, seed=int(seed), env_options=env_options, agent_config=agent_config,
                     train=train)


def from_json(cfg: dict) -> RunConfig:
    """The RunConfig that a run folder's config.json was written from."""
    module = agents.get(cfg["agent"])
    agent_config = module.Config(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg["agent_config"].items()})
    return RunConfig(env=cfg["env"], agent=cfg["agent"], seed=int(cfg["seed"]), env_options=dict(cfg["env_options"]),
                     agent_config=agent_config, train=TrainConfig(**cfg["train"]))


def check_sizes(train: TrainConfig, module, agent_config, action_repeat: int = 1):
    minimum = dict(num_envs=1, total_steps=1, warmup_steps=0, updates_per_step=1, eval_episodes=1, eval_every=1,
                   capacity_per_env=0, save_state_every=0)
    for name, low in minimum.items():
        value = getattr(train, name)
        if value < low:
            hint = " (0 = automatic)" if name == "capacity_per_env" else ""
            raise ConfigError(f"train.{name}={value} must be >= {low}{hint}")
    batch = module.batch_size(agent_config)
    if batch < 1:
        raise ConfigError(f"batch size {batch} must be >= 1")
    if not 0 <= train.demo_envs < train.num_envs:
        raise ConfigError(f"train.demo_envs={train.demo_envs} is not valid; valid choices: 0 to train.num_envs - 1 "
                          f"({train.num_envs - 1}), so that at least one env runs the agent")


def check_replay(train: TrainConfig, module, agent_config, action_repeat: int):
    """The buffer must hold a full batch of sequences when warm-up ends."""
    from jaxrl_stack.loop import capacity_for

    batch = module.batch_size(agent_config)
    seq = module.sequence_length(agent_config)
    capacity = capacity_for(train, action_repeat)
    warm_rows = -(-train.warmup_steps // (train.num_envs * action_repeat))
    rows = min(capacity, max(warm_rows, 1))
    if capacity < seq:
        raise ConfigError(f"train.capacity_per_env={capacity} cannot hold one sequence of length {seq}")
    if rows < seq or rows * train.num_envs < batch:
        raise ConfigError(
            f"the replay holds {rows} rows x {train.num_envs} envs when warm-up ends, too few for a batch of {batch} "
            f"sequences of length {seq}; raise train.warmup_steps (now {train.warmup_steps}) or train.num_envs")
