"""Config: presets shipped in the package, the public helpers, option docs and the compile cache."""
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import envs
from jaxrl_stack import agents, config
from jaxrl_stack.config import ConfigError, load_preset, load_run_config, parse_overrides, resolve
from jaxrl_stack.loop import TrainConfig

ROOT = Path(__file__).resolve().parent.parent
PRESET_CASES = [("sac", "cheetah_run", "gpu"), ("sac", "cheetah_run", "cpu"), ("slac", "stack_pixels", "cpu"),
                ("tdmpc", "cartpole_swingup", "gpu")]


def _plain(merged):
    return {k: list(v) if isinstance(v, tuple) else v for k, (v, _) in merged.items()}


def test_presets_are_found_through_the_installed_package(tmp_path):
    """What `pip install .` puts in site-packages (setuptools' build_py of the project), imported from a folder
    with no checkout around it, resolves the same presets as the checkout."""
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for name in ("jaxrl_stack", "envs"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    lib = tmp_path / "site"
    subprocess.run([sys.executable, "-c", "from setuptools import setup; setup()", "-q", "build_py",
                    "--build-lib", str(lib)], cwd=src, check=True, capture_output=True)
    code = ("import json, jaxrl_stack, jaxrl_stack.config as c\n"
            f"cases = {PRESET_CASES!r}\n"
            "plain = lambda m: {k: list(v) if isinstance(v, tuple) else v for k, (v, _) in m.items()}\n"
            "print(json.dumps(dict(file=jaxrl_stack.__file__, presets=[plain(c.load_preset(*x)) for x in cases],\n"
            "    run=c.resolve('toy_point', 'sac', profile='gpu').to_json())))\n")
    env = dict(os.environ, PYTHONPATH=str(lib), JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, check=True, capture_output=True,
                         text=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert Path(got["file"]).resolve().is_relative_to(lib.resolve())  # the package, not this checkout
    assert got["presets"] == [_plain(load_preset(*case)) for case in PRESET_CASES]
    assert all(got["presets"])  # every case has a preset, so an empty one would show
    assert got["run"] == json.loads(json.dumps(resolve("toy_point", "sac", profile="gpu").to_json()))
    assert got["run"]["train"]["num_envs"] == 16  # the gpu preset, not the built-in default of 8


def test_shipped_presets_name_only_real_options():
    """Every entry of every shipped preset is an option of its agent, env or the loop."""
    train = {f.name for f in dataclasses.fields(TrainConfig)}
    files = sorted(p for p in config.presets_dir().iterdir() if p.name.endswith(".toml"))
    assert [p.name for p in files] == ["dagger.toml", "sac.toml", "sac_asym.toml", "slac.toml", "tdmpc.toml"]
    for path in files:
        agent = path.name[:-len(".toml")]
        fields = {f.name for f in dataclasses.fields(agents.get(agent).Config)}
        for section in tomllib.loads(path.read_text()):
            env = section if section != "default" else "toy_point"  # [default] alone: any env will do
            for profile in config.PROFILES:
                for key, (_, where) in load_preset(agent, env, profile).items():
                    group, name = key.split(".", 1)
                    valid = dict(agent=fields, train=train, env=None)[group] or set(envs.options(env))
                    assert name in valid, f"{where}: {key}"


@pytest.mark.parametrize("agent, env, saved", [
    ("sac", "stack", "stack_learning/sac_const_gpu_preset_s0x3_config.json"),
    ("dagger", "stack_pixels", "stack_learning/dagger_pixels_gpu_preset_s0_config.json"),
    ("slac", "stack_pixels", "slac_stack_pixels/n128_u8_s0_config.json"),
])
def test_stacking_gpu_presets_are_the_measured_configurations(agent, env, saved, tmp_path):
    """`make train ENV=... AGENT=... PRESET=gpu` resolves to the configuration of the GPU runs that
    docs/results/stacking.md reports for it (their saved config.json, seed apart), so a preset cannot
    change without its runs being measured again. The saved file is read as a run folder's is: an
    option added since then has its default there, which must also be the preset's."""
    text = (ROOT / "experiments/results" / saved).read_text()
    (tmp_path / "config.json").write_text(text)
    run = json.loads(text)
    measured = json.loads(json.dumps(config.load_run_config(tmp_path).to_json()))
    for group in ("env_options", "agent_config", "train"):  # nothing measured is missing or renamed now
        assert set(run[group]) <= set(measured[group]), group
    now = json.loads(json.dumps(resolve(env, agent, seed=run["seed"], profile="gpu").to_json()))
    assert now == {key: measured[key] for key in now}


@pytest.mark.parametrize("text, pattern", [
    ('[default.cpu]\n"agent.lrr" = 1\n', r"preset file sac.toml \[default.cpu\]: unknown option agent.lrr"),
    ('[toy_point.cpu]\n"train.num_envs" = "many"\n', r"preset file sac.toml \[toy_point.cpu\]: train.num_envs: "
                                                     r"expected int"),
    ('[default.cpu]\n"lr" = 1\n', r"preset file sac.toml \[default.cpu\]: unknown option 'lr'"),
    ('[toy_pont.cpu]\n"agent.lr" = 1\n', r"preset file sac.toml: unknown section \[toy_pont\]"),
    ('[default.gpuu]\n"agent.lr" = 1\n', r"preset file sac.toml: unknown section \[default.gpuu\]; valid profiles"),
    ('[default.cpu\n', r"preset file sac.toml: "),
])
def test_a_bad_preset_names_its_file_and_section(tmp_path, text, pattern):
    (tmp_path / "sac.toml").write_text(text)
    with pytest.raises(ConfigError, match=pattern) as e:
        resolve("toy_point", "sac", profile="cpu", presets=tmp_path)
    assert "\n" not in str(e.value)


def test_parse_overrides():
    assert parse_overrides(["--agent.lr", "3e-4", "--train.num_envs=4", "--env.x", "--y"]) == {
        "agent.lr": "3e-4", "train.num_envs": "4", "env.x": "--y"}
    with pytest.raises(ConfigError, match="unrecognised argument 'lr'"):
        parse_overrides(["lr", "1"])
    with pytest.raises(ConfigError, match="option --agent.lr needs a value"):
        parse_overrides(["--agent.lr"])


def test_load_run_config_round_trip_and_overrides(tmp_path):
    run = resolve("toy_point", "sac", seed=3, overrides={"agent.hidden": "16,8", "env.episode_length": "12"})
    (tmp_path / "config.json").write_text(json.dumps(dict(run.to_json(), seeds=None, num_chunks=10)))
    assert load_run_config(tmp_path) == run
    changed = load_run_config(tmp_path, {"env.action_repeat": "2"})
    assert changed == dataclasses.replace(run, env_options=dict(run.env_options, action_repeat=2))
    with pytest.raises(ConfigError, match=r"env 'toy_point': episode_length=0 must be >= 1"):
        load_run_config(tmp_path, {"env.episode_length": "0"})
    saved = json.loads((tmp_path / "config.json").read_text())
    saved["train"]["num_envs"] = "eight"
    (tmp_path / "config.json").write_text(json.dumps(saved))
    with pytest.raises(ConfigError, match=r"config.json: train.num_envs: expected int, got 'eight'"):
        load_run_config(tmp_path)


def test_every_option_has_a_docstring():
    """`jaxrl-stack list` prints them; an option added without one shows here."""
    missing = [f"agent.{name}: {field}" for name in agents.names()
               for field, doc in config.field_docs(agents.get(name).Config).items() if not doc]
    missing += [f"train: {field}" for field, doc in config.field_docs(TrainConfig).items() if not doc]
    missing += [f"env.{name}: {opt}" for name in envs.names() for opt, doc in envs.option_docs(name).items() if not doc]
    assert not missing


def test_field_docs_reads_the_string_under_each_field():
    @dataclasses.dataclass
    class Base:
        a: int = 1
        """First.
        Two lines."""

    @dataclasses.dataclass
    class Child(Base):
        b: float = 2.0
        c: str = "x"
        """Third."""

    assert config.field_docs(Child) == {"a": "First. Two lines.", "b": "", "c": "Third."}


def test_compile_cache_keeps_small_cpu_programs(tmp_path):
    cache = tmp_path / "cache"
    code = ("import jax, jaxrl_stack.config as c\n"
            f"c.compile_cache({str(cache)!r})\n"
            "print(float(jax.jit(lambda x: x * 2 + 1)(1.0)))\n")
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True)
    assert out.stdout.strip() == "3.0"
    assert any(p.is_file() for p in cache.rglob("*"))  # kept although it compiled in far under a second
