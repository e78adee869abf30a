"""Which pixel policy copies its teacher best from the same frames: offline cloning, held-out error per stage.

    python experiments/pixel_probe.py --teacher runs/stack/sac_no_ln-s0 --envs 16 --updates 300 \
        --variant agent.state_loss=1 --variant agent.encoder=spatial_softmax

A cheap screen of the DAgger pixel policy's options before a GPU run. The teacher (`--teacher`, a sac run
folder on the stack env, or `oracle`) plays `--envs` episodes of stack_pixels (triplet 1, 64x64, both
cameras) with Gaussian noise of `--noise` on its actions, so the frames cover its mistakes as DAgger's
replay does. The last `--test-envs` episodes are held out. Each variant (`--variant KEY=VALUE[,...]`,
dagger options; the first row has none) is a dagger agent built with the gpu preset's agent options and
the same seed, trained by `dagger.update` for `--updates` updates of `--batch-size` frames drawn from the
training episodes, then scored on every held-out frame: the squared error of its deterministic action
against the teacher's label, per reward stage (dagger_errors.summarise, without success). Every variant
sees the same frames in the same order of batches. One JSON line per variant and stage.

It measures how well an encoder learns where things are from a fixed set of frames, not what DAgger reaches:
no variant acts here, so none meets its own mistakes.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from dagger_errors import summarise  # noqa: E402


def collect(teacher: str, num_envs: int, steps: int, noise: float, size: int, seed: int = 0, triplet: int = 1):
    """Pixels [T, N, H, W, C] uint8, states [T, N, D], stages [T, N] and the actions taken [T, N, A] of the
    teacher's noisy episodes."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import envs
    from jaxrl_stack.agents import dagger

    env = envs.make("stack_pixels", include_state=True, triplet=triplet, size=size, episode_steps=steps)
    labeller = dagger.init(jax.random.PRNGKey(0), envs.spec(env),
                           dagger.Config(teacher=teacher, base_depth=4, feature_size=8, hidden=(8,)))
    step = envs.batch_step(env)
    start = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(seed), num_envs))

    @jax.jit
    def rollout(state):
        def body(state, key):
            label = dagger.labels(labeller, state.obs["state"])
            action = jnp.clip(label + noise * jax.random.normal(key, label.shape), -1.0, 1.0)
            out = (state.obs["pixels"], state.obs["state"], state.metrics["stage"], action)
            return step(state, action), out
        return jax.lax.scan(body, state, jax.random.split(jax.random.PRNGKey(seed + 1), steps))[1]

    return tuple(map(np.asarray, rollout(start)))


def variant_config(variant: dict, teacher: str, size: int, batch_size: int, seed: int = 0):
    """The dagger run config of one variant: the stack_pixels gpu preset with the probe's teacher, image size
    and batch, then the variant's options (a ConfigError names a bad one)."""
    from jaxrl_stack.config import resolve

    return resolve("stack_pixels", "dagger", seed, {"agent.teacher": teacher, "agent.batch_size": batch_size,
                                                    "env.size": size, **variant}, profile="gpu")


def probe(run, data, test_envs: int, updates: int, seed: int = 0):
    """Rows of summarise() for the dagger agent of `run` trained on the first envs' frames, scored on the last
    test_envs', its training's last metrics and the seconds its updates took."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import envs
    from jaxrl_stack.agents import dagger

    pixels, states, stages, _ = data
    batch_size = run.agent_config.batch_size
    spec = envs.spec(envs.make(run.env, **run.env_options))
    agent = dagger.init(jax.random.PRNGKey(seed), spec, run.agent_config)
    train = slice(0, pixels.shape[1] - test_envs)
    flat = lambda x: jnp.asarray(x[:, train].reshape((-1,) + x.shape[2:]))  # noqa: E731
    train_pixels, train_states = flat(pixels), flat(states)
    draws = jax.random.randint(jax.random.PRNGKey(seed + 7), (updates, batch_size), 0, train_pixels.shape[0])

    @jax.jit
    def fit(agent, train_pixels, train_states, index, key):  # the frames as arguments, not as constants
        obs = {"pixels": train_pixels[index][None], "state": train_states[index][None]}
        batch = dict(obs=obs, action=jnp.zeros((1, batch_size, 5)), mask=jnp.ones((1, batch_size)))
        return dagger.update(agent, batch, key)

    keys = jax.random.split(jax.random.PRNGKey(seed + 8), updates)
    agent, metrics = jax.block_until_ready(fit(agent, train_pixels, train_states, draws[0], keys[0]))
    t0 = time.perf_counter()
    for index, key in zip(draws[1:], keys[1:]):
        agent, metrics = fit(agent, train_pixels, train_states, index, key)
    jax.block_until_ready(agent)
    fit_s = time.perf_counter() - t0  # the updates after the first, which compiles

    @jax.jit
    def score(agent, p, s):
        action, _ = dagger.act(agent, (), {"pixels": p}, None, None, False)
        return action, dagger.labels(agent, s)

    test = slice(pixels.shape[1] - test_envs, None)
    action, label = map(np.asarray, jax.vmap(score, (None, 0, 0))(agent, jnp.asarray(pixels[:, test]),
                                                                  jnp.asarray(states[:, test])))
    rows = summarise(action, label, stages[:, test], np.zeros(test_envs))
    del rows[-1]["success"]
    return rows, {k: float(v) for k, v in metrics.items()}, fit_s


def counts_valid(checks, test_envs: int, envs: int) -> bool:
    """Whether each (flag, value, lowest) count is at least its lowest and test_envs < envs; else the first
    that is not is printed as one line on stderr."""
    for name, value, low in checks:
        if value < low:
            print(f"error: {name} {value} is not valid; valid choices: an integer >= {low}", file=sys.stderr)
            return False
    if test_envs >= envs:
        print(f"error: --test-envs {test_envs} is not valid; valid choices: 1 to --envs - 1 ({envs - 1})",
              file=sys.stderr)
        return False
    return True


def parse_variant(text: str) -> dict:
    pairs = [p.partition("=") for p in text.split(",") if p]
    if not pairs or any(not k or not sep for k, sep, _ in pairs):
        raise ValueError(f"--variant {text!r} is not valid; valid choices: KEY=VALUE[,KEY=VALUE], "
                         "for example agent.state_loss=1")
    return {k: v for k, _, v in pairs}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--teacher", default="oracle", help="a sac run folder on the stack env, or oracle")
    p.add_argument("--envs", type=int, default=16, help="teacher episodes played")
    p.add_argument("--test-envs", type=int, default=4, help="of those, the last ones held out")
    p.add_argument("--steps", type=int, default=400, help="steps per episode")
    p.add_argument("--noise", type=float, default=0.3, help="std of the noise on the teacher's actions")
    p.add_argument("--size", type=int, default=64, help="image size")
    p.add_argument("--updates", type=int, default=300)
    p.add_argument("--batch-size", type=int, default=128)
    p.add_argument("--variant", action="append", default=[], help="dagger options KEY=VALUE[,KEY=VALUE]")
    args = p.parse_args(argv)
    checks = [("--envs", args.envs, 2), ("--steps", args.steps, 1), ("--updates", args.updates, 1),
              ("--batch-size", args.batch_size, 1), ("--test-envs", args.test_envs, 1)]
    if not counts_valid(checks, args.test_envs, args.envs):
        return 2
    from jaxrl_stack.config import ConfigError

    try:
        variants = [{}] + [parse_variant(v) for v in args.variant]
        runs = [variant_config(v, args.teacher, args.size, args.batch_size) for v in variants]  # before any work
        t0 = time.perf_counter()
        data = collect(args.teacher, args.envs, args.steps, args.noise, args.size)
        print(f"{data[0].shape[0] * data[0].shape[1]} frames of the teacher in {time.perf_counter() - t0:.0f} s",
              file=sys.stderr, flush=True)
        for variant, run in zip(variants, runs):
            rows, metrics, fit_s = probe(run, data, args.test_envs, args.updates)
            for row in rows:
                print(json.dumps({"variant": variant, "updates": args.updates, "fit_s": round(fit_s, 1),
                                  **{f"train_{k}": round(v, 4) for k, v in metrics.items()}, **row}), flush=True)
    except (ConfigError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
