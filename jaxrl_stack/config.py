"""Resolving a run's configuration: presets, overrides, types and the checks made before compiling."""
from __future__ import annotations

import ast
import dataclasses
import functools
import importlib.resources
import inspect
import json
import re
import textwrap
import tomllib
import typing
from pathlib import Path

import envs
from jaxrl_stack import agents
from jaxrl_stack.loop import TrainConfig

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
            items = [x.strip() for x in text.replace("(", "").replace(")", "").split(",") if x.strip()]
            if default:
                return tuple(type(default[0])(x) for x in items)
            # an empty default says nothing of its items: numbers if they all are (indices), else the words
            return tuple(int(x) for x in items) if all(x.lstrip("-").isdigit() for x in items) else tuple(items)
        return text
    except ValueError:
        choices = " (true or false)" if kind is bool else ""
        raise ConfigError(f"{where}: expected {kind.__name__}{choices}, got {text!r}") from None


def _apply(obj_fields: dict, overrides: dict, group: str, owner: str):
    """Fields with overrides {name: (raw value, where it was set or "")} applied and typed."""
    out = dict(obj_fields)
    for key, (raw, where) in overrides.items():
        at = f"{where}: " if where else ""
        if key not in obj_fields:
            raise ConfigError(f"{at}unknown option {group}.{key} for {owner}; "
                              f"valid options: {', '.join(sorted(obj_fields)) or '(none)'}")
        try:
            out[key] = _parse(raw, obj_fields[key], f"{group}.{key}")
        except ConfigError as e:
            raise ConfigError(f"{at}{e}") from None
    return out


def parse_overrides(argv: list[str]) -> dict:
    """["--agent.lr", "3e-4", "--train.num_envs=4"] -> {"agent.lr": "3e-4", "train.num_envs": "4"}.

    The values stay strings; `resolve` types them. Anything else is a one-line ConfigError.
    """
    overrides = {}
    i = 0
    while i < len(argv):
        arg = argv[i]
        if not arg.startswith("--") or "." not in arg:
            raise ConfigError(f"unrecognised argument {arg!r}; options are --agent.NAME, --env.NAME, --train.NAME "
                              f"or the flags listed by --help")
        key, eq, value = arg[2:].partition("=")
        if not eq:
            if i + 1 >= len(argv):
                raise ConfigError(f"option --{key} needs a value")
            value = argv[i + 1]
            i += 1
        overrides[key] = value
        i += 1
    return overrides


def compile_cache(path) -> Path:
    """Turns on JAX's persistent compilation cache in `path` (created if missing): a later process that
    compiles the same program with the same shapes loads it instead. Every program is kept, however
    fast it compiled or small it is, so CPU runs are cached too. Call it before anything is compiled."""
    import jax

    path = Path(path).expanduser()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"compile cache {path}: {e.strerror or e}") from None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return path


def presets_dir():
    """The folder of preset files shipped inside the package (jaxrl_stack/presets/<agent>.toml)."""
    return importlib.resources.files("jaxrl_stack") / "presets"


def load_preset(agent: str, env: str, profile: str, presets=None) -> dict:
    """Merges `[default.<profile>]` and `[<env>.<profile>]` of the package's presets/<agent>.toml.

    Returns {"train.num_envs": (16, "preset file sac.toml [default.gpu]"), ...}: each value with where
    it was set, so that a bad entry is reported with its file and section. An agent without a preset file has no
    presets. `presets` is another folder of such files (for tests); by default the package's own.
    """
    if profile not in PROFILES:
        raise ConfigError(f"unknown preset {profile!r}; valid presets: {', '.join(PROFILES)}")
    folder = presets_dir() if presets is None else Path(presets)
    if not folder.is_dir():  # an install without its package data would otherwise train without presets
        raise ConfigError(f"no presets folder {folder}; reinstall the package (pip install .) to get it back")
    path = folder / f"{agent}.toml"
    if not path.is_file():
        return {}
    try:
        table = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"preset file {path.name}: {e}") from None
    known = {"default", *envs.names()}
    for section, body in table.items():
        if section not in known or not isinstance(body, dict):
            raise ConfigError(f"preset file {path.name}: unknown section [{section}]; "
                              f"sections are [default.PROFILE] or [ENV.PROFILE] with ENV one of the envs")
        for sub in body:
            if sub not in PROFILES or not isinstance(body[sub], dict):
                raise ConfigError(f"preset file {path.name}: unknown section [{section}.{sub}]; "
                                  f"valid profiles: {', '.join(PROFILES)}")
    merged = {}
    for section in ("default", env):
        for key, value in table.get(section, {}).get(profile, {}).items():
            merged[key] = (value, f"preset file {path.name} [{section}.{profile}]")
    return merged


def field_docs(cls) -> dict:
    """{field: docstring} of a dataclass, read from the string literal under each field in its source
    (how the Config and TrainConfig fields are documented); "" for a field without one."""
    docs = {}
    for klass in reversed(cls.__mro__):  # fields inherited from a base dataclass keep its docs
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))  # dedent: a class defined in a block
        except (OSError, TypeError, SyntaxError):  # a builtin, or no source shipped
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for node, after in zip(body, body[1:]):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(after, ast.Expr)
                    and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str)):
                docs[node.target.id] = " ".join(after.value.value.split())
    return {f.name: docs.get(f.name, "") for f in dataclasses.fields(cls)}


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


def resolve(env: str, agent: str, seed: int = 0, overrides: dict | None = None, profile: str | None = "cpu",
            presets=None) -> RunConfig:
    """Builds the full config from preset + overrides {"agent.lr": "3e-4", "train.num_envs": 4, ...}.

    `profile` picks the preset profile (PROFILES); None applies no preset. Every check that a user
    can fail happens here, before anything is compiled: option names and types, the values that the
    agent's Config and the env's factory refuse, the replay's sizes, and whether the agent can use
    the env's observations (the env is built and the agent's init traced, not compiled).
    """
    if env not in envs.names():
        raise ConfigError(f"unknown env {env!r}; valid envs: {', '.join(envs.names())}")
    if agent not in agents.names():
        raise ConfigError(f"unknown agent {agent!r}; valid agents: {', '.join(agents.names())}")
    merged = load_preset(agent, env, profile, presets) if profile is not None else {}
    merged.update({k: (v, "") for k, v in (overrides or {}).items()})
    groups = {"agent": {}, "env": {}, "train": {}}
    for key, (value, where) in merged.items():
        group, _, name = key.partition(".")
        if group not in groups or not name:
            at = f"{where}: " if where else ""
            raise ConfigError(f"{at}unknown option {key!r}; options are agent.NAME, env.NAME or train.NAME")
        groups[group][name] = (value, where)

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
    spec = check_env(env, env_options, agent, agent_config, train.demo_envs)
    check_replay(train, module, agent_config, spec.action_repeat)
    return RunConfig(env=env, agent=agent, seed=int(seed), env_options=env_options, agent_config=agent_config,
                     train=train)


def env_spec(env: str, **env_options):
    """The EnvSpec of env `env` with these options; a value its factory refuses is a ConfigError.
    Kept per (env, options), since tracing a pixel env's reset takes seconds."""
    try:
        return _env_spec(env, tuple(sorted(env_options.items())))
    except ValueError as e:
        raise ConfigError(f"env {env!r}: {e}") from None


@functools.lru_cache(maxsize=16)
def _env_spec(env: str, options: tuple):
    return envs.spec(envs.make(env, **dict(options)))


def check_env(env: str, env_options: dict, agent: str, agent_config, demo_envs: int = 0):
    """Builds the env (its factory checks its options) and traces the agent's init on the env's spec,
    which is where an agent refuses observations it cannot use; returns the spec. Nothing is compiled."""
    import jax

    spec = env_spec(env, **env_options)
    module = agents.get(agent)
    check_state(module, spec, env, env_options, f"agent {agent!r}")
    try:
        jax.eval_shape(lambda key: module.init(key, spec, agent_config), jax.random.PRNGKey(0))
    except ValueError as e:
        raise ConfigError(f"agent {agent!r} on env {env!r}: {e}") from None
    if demo_envs:  # the demonstration envs act with the scripted oracle, which must know this env
        oracle = agents.get("oracle")
        check_state(oracle, spec, env, env_options, f"train.demo_envs={demo_envs} (the scripted oracle)")
        try:
            jax.eval_shape(lambda key: oracle.init(key, spec, oracle.Config()), jax.random.PRNGKey(0))
        except ValueError as e:
            raise ConfigError(f"train.demo_envs={demo_envs} needs the env's scripted oracle: {e}") from None
    return spec


def check_state(module, spec, env: str, env_options: dict, who: str):
    """A one-line ConfigError when an agent that needs_state gets a dict observation without "state",
    naming env.include_state where the env has that option."""
    if not module.needs_state or not isinstance(spec.obs, dict) or "state" in spec.obs:
        return
    if "include_state" in env_options:
        raise ConfigError(f"{who} needs obs['state'], which env {env!r} gives only with "
                          f"env.include_state=true; set --env.include_state true")
    raise ConfigError(f"{who} needs obs['state'], which env {env!r} does not give; use an env that observes it")


def from_json(cfg: dict) -> RunConfig:
    """The RunConfig that a run folder's config.json was written from, taken as it is (unchecked)."""
    module = agents.get(cfg["agent"])
    agent_config = module.Config(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg["agent_config"].items()})
    return RunConfig(env=cfg["env"], agent=cfg["agent"], seed=int(cfg["seed"]), env_options=dict(cfg["env_options"]),
                     agent_config=agent_config, train=TrainConfig(**cfg["train"]))


RUN_CONFIG = "config.json"


def read_run_json(run_dir) -> dict:
    """A run folder's config.json as saved, or a one-line ConfigError saying what is wrong with the folder."""
    run_dir = Path(run_dir)
    path = run_dir / RUN_CONFIG
    if not run_dir.is_dir():
        raise ConfigError(f"no run folder {run_dir}; give the folder of a training run")
    if not path.is_file():
        raise ConfigError(f"no {RUN_CONFIG} in {run_dir}; give the folder of a training run")
    try:
        cfg = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path} is not valid JSON ({e}); is the folder damaged?") from None
    need = {"env": str, "agent": str, "seed": int, "env_options": dict, "agent_config": dict, "train": dict}
    if not isinstance(cfg, dict):
        raise ConfigError(f"{path} is not a run's configuration (a JSON object with {', '.join(need)})")
    for key, kind in need.items():
        if not isinstance(cfg.get(key), kind) or isinstance(cfg.get(key), bool):
            raise ConfigError(f"{path} is not a run's configuration: {key!r} is "
                              f"{'missing' if key not in cfg else repr(cfg[key])}, expected {kind.__name__}")
    return cfg


def sweep_seed_folder(run_dir) -> tuple[Path, int] | None:
    """(the sweep's folder, the seed) when run_dir is the folder of one seed of a sweep: `seed_<s>`, with
    no config.json of its own, inside a folder that has one; else None."""
    run_dir = Path(run_dir)
    match = re.fullmatch(r"seed_(\d+)", run_dir.name)
    if not match or (run_dir / RUN_CONFIG).exists() or not (run_dir.parent / RUN_CONFIG).is_file():
        return None
    return run_dir.parent, int(match.group(1))


def load_run_config(run_dir, overrides: dict | None = None, acting: bool = False) -> RunConfig:
    """The RunConfig saved in a run folder, checked as `resolve` checks a new run's.

    With `acting`, the agent's training-only options (`Agent.training_only`) are at their defaults
    before anything is checked: the agent that only acts (`eval`), which needs, for example, no teacher's
    run folder.

    A sweep's seed folder (`D/seed_3`) gives the sweep's config with that seed: the run that
    `train --seed 3` with the same options makes. `overrides` ({"env.triplet": "2"}) change options
    of the saved config, checked the same way; everything else stays as saved. A missing, damaged
    or foreign config.json is a one-line ConfigError naming the file.
    """
    seed_folder = sweep_seed_folder(run_dir)
    config_dir = seed_folder[0] if seed_folder else Path(run_dir)
    cfg = read_run_json(config_dir)
    path = config_dir / RUN_CONFIG
    if seed_folder:
        first, count = cfg["seed"], cfg.get("seeds") or 0
        if not first <= seed_folder[1] < first + count:
            raise ConfigError(f"{run_dir} is not a seed of the run in {config_dir}: "
                              + (f"its seeds are {first}..{first + count - 1}" if count else "it is not a sweep"))
        cfg = dict(cfg, seed=seed_folder[1])
    saved = {f"{group}.{name}": value for group, key in (("agent", "agent_config"), ("env", "env_options"),
                                                         ("train", "train"))
             for name, value in cfg[key].items()}
    if acting and cfg["agent"] in agents.names():  # an unknown agent: resolve names it
        module = agents.get(cfg["agent"])
        defaults = {f.name: f.default for f in dataclasses.fields(module.Config)}
        saved.update({f"agent.{k}": defaults[k] for k in module.training_only if k in cfg["agent_config"]})
    try:
        run = resolve(cfg["env"], cfg["agent"], cfg["seed"], saved, profile=None)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
    if overrides:
        run = resolve(cfg["env"], cfg["agent"], cfg["seed"], {**saved, **overrides}, profile=None)
    return run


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
