"""Where a trained DAgger policy departs from its teacher: the error per action dimension and reward stage.

    python experiments/dagger_errors.py --run-dir runs/stack/dagger_pixels_sac-s0 --episodes 8

A diagnostic for a DAgger run folder (state or pixel policy): it restores the checkpoint, plays
`--episodes` deterministic episodes of the policy from the task's own starts on the run's env and
triplet, and at every step compares the policy's action with its teacher's label at the same state
(the oracle, or the SAC agent of `agent.teacher`, whose folder must be where the run's config names
it). It prints one JSON line per reward stage reached at that step (stages 0-4 of docs/stack.md, and
"all"): the share of steps, the squared error on each action dimension (TCP velocity x, y, z, wrist
rate, gripper) and their sum, the share of steps where the gripper command has the teacher's sign,
and the success rate on the last step. The training's imitation loss is that sum on replayed states;
here the states are the policy's own, without exploration noise.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

DIMS = ("x", "y", "z", "yaw", "gripper")


def play(run_dir: Path, episodes: int, key_offset: int = 30_000):
    """Actions, labels [T, N, 5], stages [T, N] and the last step's success [N] of `episodes` episodes."""
    import jax
    import numpy as np

    import envs
    from jaxrl_stack import agents
    from jaxrl_stack.agents import dagger, sac
    from jaxrl_stack.cli import restore_checkpoints
    from jaxrl_stack.config import load_run_config

    run = load_run_config(run_dir)
    if run.agent != "dagger":
        raise ValueError(f"--run-dir {run_dir} holds a {run.agent} run; valid choices: a dagger run folder")
    module = agents.get("dagger")
    agent, = restore_checkpoints(run, [run_dir])
    env = envs.make(run.env, **run.env_options)
    step = envs.batch_step(env)
    start = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(key_offset + run.seed), episodes))

    @jax.jit
    def rollout(state):
        def body(state, key):
            action, _ = module.act(agent, (), state.obs, state.info["first"], key, False)
            label = dagger.labels(agent, sac.state_obs(state.obs))
            out = (action, label, state.metrics["stage"], state.metrics["success"])
            return step(state, action), out
        return jax.lax.scan(body, state, jax.random.split(jax.random.PRNGKey(1), run.env_options["episode_steps"]))[1]

    action, label, stage, success = map(np.asarray, rollout(start))
    return action, label, stage, success[-1]


def summarise(action, label, stage, success) -> list[dict]:
    """One dict per stage present (by the integer stage of each step), then one over every step."""
    import numpy as np

    err = (action - label) ** 2  # [T, N, 5]
    agree = np.sign(action[..., 4]) == np.sign(label[..., 4])
    stage = np.floor(stage).astype(int)
    rows = []
    for name, mask in [(int(k), stage == k) for k in np.unique(stage)] + [("all", np.ones_like(stage, bool))]:
        e = err[mask]
        rows.append(dict(stage=name, share=float(mask.mean()), **{f"err_{d}": float(e[:, i].mean())
                                                                    for i, d in enumerate(DIMS)},
                         err_sum=float(e.sum(-1).mean()), gripper_agreement=float(agree[mask].mean())))
    rows[-1]["success"] = float(success.mean())
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run-dir", required=True, type=Path)
    p.add_argument("--episodes", type=int, default=8)
    args = p.parse_args(argv)
    if args.episodes < 1:
        print(f"error: --episodes {args.episodes} is not valid; valid choices: an integer >= 1", file=sys.stderr)
        return 2
    from jaxrl_stack.config import ConfigError

    try:
        rows = summarise(*play(args.run_dir, args.episodes))
    except (ConfigError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for row in rows:
        print(json.dumps({"run_dir": str(args.run_dir), "episodes": args.episodes, **row}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
