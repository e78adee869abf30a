"""A trained SAC run on one triplet, acting as trained and with features that never varied held at their mean.

    python experiments/constant_features.py --run-dir runs/stack/sac_no_sizes-s0x3/seed_0 --triplet 4 \
        --stds 0 0.003 0.01 --episodes 16

A diagnostic for a run's features and episodes: it restores the checkpoint, sets
`agent.constant_obs_std` on the restored agent for each value of `--stds` (the run's own value: the
agent as trained; 0: nothing held), and plays `--episodes` deterministic episodes of the task's own
starts on `--triplet`. Each line names the features the value holds (those whose running standard
deviation in training is below it), the mean return and the success rate (on the last step), and where
the episodes went: the share that stacked at any step (`success_ever`) and that grasped red at any step
(`grasped_ever`), that had red fall over, its own vertical axis more than 45 degrees from the world's
while not grasped, at any step (`red_fallen_ever`: triplet 5's pillar on its side; a cube on another face
counts too; `failed_fallen`: those that also fail; `fallen_after_stage_counts`: of those, how many had
reached each highest stage before the first fall), and how many episodes reached each highest reward
stage (`max_stage_counts`, stages 0-4 of docs/stack.md). `--fallen P` starts that share of episodes with
red on its side instead (`env.fallen`): whether the agent recovers a knocked-over red. For runs trained
before the option existed, the option's real measure is a run trained with it.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path


def evaluate(run_dir: Path, run, stds, episodes: int, key_offset: int = 20_000):
    """One JSON-ready dict per value of stds, for the run's checkpoint on the triplet of `run`, the RunConfig
    that `jaxrl-stack eval` would play (`cli.eval_config`)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import envs
    from jaxrl_stack import agents, checkpoint
    from jaxrl_stack.agents import sac
    from jaxrl_stack.config import env_spec
    from envs.stack import layout

    module = agents.get(run.agent)
    template = module.init(jax.random.PRNGKey(0), env_spec(run.env, **run.env_options), run.agent_config)
    trained = checkpoint.restore(run_dir / "checkpoint", template)
    env = envs.make(run.env, **run.env_options)
    start = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(key_offset + run.seed), episodes))
    steps = run.env_options["episode_steps"]  # one whole episode: the success is that of its last step
    out = []
    for std in stds:
        agent = trained.replace(config=dataclasses.replace(trained.config, constant_obs_std=float(std)))

        @jax.jit
        def play(state):
            def step(state, key):
                action, _ = module.act(agent, None, state.obs, jnp.zeros(state.obs.shape[:1], bool), key, False)
                state = jax.vmap(env.step)(state, action)
                m = state.metrics
                q = state.obs[:, layout.RED + 3:layout.RED + 7]  # red's quaternion (w, x, y, z)
                upright = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)  # world z of red's own z axis
                fallen = (upright < np.cos(np.pi / 4)) & (m["grasped"] < 0.5)
                return state, (state.reward, m["success"], m["grasped"], m["stage"], fallen)
            return jax.lax.scan(step, state, jax.random.split(jax.random.PRNGKey(1), steps))[1]

        reward, success, grasped, stage, fallen = map(np.asarray, play(start))
        held = np.flatnonzero(np.asarray(sac.held(trained.obs_stats, float(std)))).tolist()
        out.append(dict(run_dir=str(run_dir), triplet=run.env_options["triplet"], fallen=run.env_options["fallen"],
                        constant_obs_std=float(std),
                        episodes=episodes, held=held, return_mean=float(reward.sum(0).mean()),
                        success_rate=float(success[-1].mean()), success_ever=float(success.max(0).mean()),
                        grasped_ever=float(grasped.max(0).mean()), red_fallen_ever=float(fallen.max(0).mean()),
                        failed_fallen=float(((success[-1] < 0.5) & fallen.max(0)).mean()),
                        fallen_after_stage_counts=stage_before_fall(stage, fallen),
                        max_stage_counts=np.bincount(stage.max(0).astype(int), minlength=5).tolist()))
    return out


def stage_before_fall(stage, fallen) -> list:
    """Of the episodes in which red fell (`fallen` [steps, episodes] true at some step), how many had
    reached each highest stage 0-4 before its first fall: 0, knocked over before it was lifted; 4, fell
    off a stack."""
    import numpy as np

    stage, fallen = np.asarray(stage), np.asarray(fallen, bool)
    fell = fallen.any(0)
    first = fallen.argmax(0)  # the first step red is down (0 where it never is; those are dropped below)
    steps = np.arange(stage.shape[0])[:, None]
    reached = np.where(steps < first, stage, 0).max(0)  # 0 where it fell on the first step
    return np.bincount(reached[fell].astype(int), minlength=5).tolist()


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run-dir", required=True, nargs="+", help="run folders of SAC with obs_norm (a sweep's seed_N)")
    p.add_argument("--triplet", type=int, required=True, help="the triplet to play, 1-5")
    p.add_argument("--stds", type=float, nargs="+", default=[0.0, 0.01], help="values of agent.constant_obs_std")
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--fallen", type=float, default=0.0,
                   help="probability that an episode starts with red on its side (env.fallen), to see whether the "
                        "agent recovers a knocked-over red; 0: the task's own starts")
    args = p.parse_args(argv)
    if args.triplet not in (1, 2, 3, 4, 5):
        raise SystemExit(f"error: --triplet {args.triplet} is not valid; valid choices: 1, 2, 3, 4, 5")
    if args.episodes < 1:
        raise SystemExit(f"error: --episodes {args.episodes} must be >= 1")
    if not 0.0 <= args.fallen <= 1.0:
        raise SystemExit(f"error: --fallen {args.fallen} is not valid; valid choices: a probability in [0, 1]")
    if any(s < 0 for s in args.stds):
        raise SystemExit(f"error: --stds {args.stds} is not valid; valid choices: numbers >= 0")
    from jaxrl_stack import cli
    from jaxrl_stack.config import ConfigError

    runs = []
    for d in map(Path, args.run_dir):  # every folder checked before anything compiles
        try:
            run, seeds = cli.eval_config(d, {"env.triplet": str(args.triplet)}, args.episodes)
        except ConfigError as e:
            raise SystemExit(f"error: {e}") from None
        if seeds or not (d / "checkpoint").is_dir():
            raise SystemExit(f"error: {d} has no checkpoint; give a run folder, or a sweep's seed_N")
        if run.agent != "sac" or not run.agent_config.obs_norm:
            raise SystemExit(f"error: {d} is not a SAC run with agent.obs_norm true; valid choices: such runs")
        runs.append((d, dataclasses.replace(run, env_options={**run.env_options, "fallen": args.fallen})))
    for d, run in runs:
        for line in evaluate(d, run, args.stds, args.episodes):
            print(json.dumps(line), flush=True)


if __name__ == "__main__":
    sys.exit(main())
