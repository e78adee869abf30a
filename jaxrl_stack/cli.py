"""Command line: `jaxrl-stack train|sweep|eval|list`.

    jaxrl-stack train --env cartpole_swingup --agent sac --seed 0 --total-steps 100000 \
        --num-envs 8 --run-dir runs/x --agent.lr 3e-4 --env.action_repeat 4 --train.updates_per_step 2
    jaxrl-stack sweep --seeds 4 --env cartpole_swingup --agent sac
    jaxrl-stack train --resume runs/x        # continue a run saved with --train.save_state true
    jaxrl-stack train ... --train.save_state true --time-limit 3600   # stop within the hour, resumable
    jaxrl-stack eval --run-dir runs/x [--video]

Any agent, env or training option can be overridden with --agent.NAME,
--env.NAME or --train.NAME; `jaxrl-stack list` shows them all.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from jaxrl_stack.config import ConfigError, PROFILES, from_json, resolve


def _split_overrides(rest: list[str]) -> dict:
    overrides = {}
    i = 0
    while i < len(rest):
        arg = rest[i]
        if not arg.startswith("--") or "." not in arg:
            raise ConfigError(f"unrecognised argument {arg!r}; options are --agent.NAME, --env.NAME, --train.NAME "
                              f"or the flags listed by --help")
        key, eq, value = arg[2:].partition("=")
        if not eq:
            if i + 1 >= len(rest):
                raise ConfigError(f"option --{key} needs a value")
            value = rest[i + 1]
            i += 1
        overrides[key] = value
        i += 1
    return overrides


def _parser():
    p = argparse.ArgumentParser(prog="jaxrl-stack", description="Train RL agents compiled with MJX envs.")
    sub = p.add_subparsers(dest="command", required=True)
    for name in ("train", "sweep"):
        s = sub.add_parser(name, help=f"{name} an agent" + (" over several seeds in one program" if name == "sweep" else ""))
        s.add_argument("--env", default="cartpole_swingup")
        s.add_argument("--agent", default="sac")
        s.add_argument("--seed", type=int, default=0)
        s.add_argument("--total-steps", type=int, default=None, help="environment steps (overrides the preset)")
        s.add_argument("--num-envs", type=int, default=None, help="parallel envs (overrides the preset)")
        s.add_argument("--run-dir", default=None, help="default: runs/ENV-AGENT-sSEED-TIME")
        s.add_argument("--preset", default="cpu", help=f"preset profile: {', '.join(PROFILES)}")
        s.add_argument("--no-progress", action="store_true", help="no progress bar")
        s.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                       help="stop at the last evaluation whose next chunk would end after this many seconds, "
                            "saving state.npz there with --train.save_state true (resume with --resume)")
        if name == "sweep":
            s.add_argument("--seeds", type=int, required=True, help="number of seeds, run as one vmapped program")
        else:
            s.add_argument("--resume", default=None, metavar="RUN_DIR",
                           help="continue a run (or sweep) saved with --train.save_state true; "
                                "its config.json gives every option")
    e = sub.add_parser("eval", help="evaluate a saved run")
    e.add_argument("--run-dir", required=True)
    e.add_argument("--episodes", type=int, default=10)
    e.add_argument("--video", action="store_true", help="write video.mp4 (or .gif) of one episode")
    e.add_argument("--video-size", type=int, default=256)
    lst = sub.add_parser("list", help="list envs, agents and their options")
    lst.add_argument("--env", default=None)
    lst.add_argument("--agent", default=None)
    return p


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    args, rest = parser.parse_known_args(argv)
    try:
        if args.command in ("train", "sweep"):
            return _train(args, rest)
        if rest:
            raise ConfigError(f"unrecognised arguments: {' '.join(rest)}")
        if args.command == "eval":
            return _eval(args)
        return _list(args)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def _saved_config(run_dir: Path, flag: str) -> dict:
    """A run folder's config.json, or a one-line error naming the folder."""
    if not (run_dir / "config.json").exists():
        raise ConfigError(f"no config.json in {run_dir}; {flag} takes the folder of a training run")
    return json.load(open(run_dir / "config.json"))


def _resume(args, rest):
    run_dir = Path(args.resume)
    cfg = _saved_config(run_dir, "--resume")
    given = rest + [f"--{k.replace('_', '-')}" for k in ("total_steps", "num_envs", "run_dir")
                    if getattr(args, k) is not None]
    if given:
        raise ConfigError(f"--resume takes every option from {run_dir / 'config.json'}; drop {' '.join(given)}")
    return from_json(cfg), run_dir, cfg.get("seeds") or 0


def _train(args, rest):
    from jaxrl_stack import train as train_mod

    if args.time_limit is not None and not args.time_limit > 0:
        raise ConfigError(f"--time-limit {args.time_limit:g} must be > 0 seconds")
    if getattr(args, "resume", None):
        run, run_dir, seeds = _resume(args, rest)
        print(f"run folder: {run_dir}", file=sys.stderr)
        return _run(train_mod, run, run_dir, args, seeds, resume=True)
    overrides = _split_overrides(rest)
    if args.total_steps is not None:
        overrides["train.total_steps"] = args.total_steps
    if args.num_envs is not None:
        overrides["train.num_envs"] = args.num_envs
    if args.command == "sweep" and args.seeds < 1:
        raise ConfigError(f"--seeds {args.seeds} must be >= 1")
    run = resolve(args.env, args.agent, args.seed, overrides, profile=args.preset)
    run_dir = Path(args.run_dir or f"runs/{args.env}-{args.agent}-s{args.seed}-{time.strftime('%Y%m%d-%H%M%S')}")
    print(f"run folder: {run_dir}", file=sys.stderr)
    return _run(train_mod, run, run_dir, args, args.seeds if args.command == "sweep" else 0)


def _run(train_mod, run, run_dir, args, seeds, resume=False):
    try:
        stop_at = time.time() + args.time_limit if args.time_limit else None
        final = train_mod.train(run, run_dir, progress=not args.no_progress, seeds=seeds,
                                log=lambda m: print(m, file=sys.stderr), resume=resume, stop_at=stop_at)
    except train_mod.TrainingError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    ev = final.get("eval_return")
    print(json.dumps(dict(run_dir=str(run_dir), env_steps=final.get("env_steps"), eval_return=ev,
                          **({"stopped": True} if final.get("stopped") else {}))))
    return 0


def _eval(args):
    import jax
    import numpy as np

    import envs
    from jaxrl_stack import agents, checkpoint, loop

    run_dir = Path(args.run_dir)
    cfg = _saved_config(run_dir, "--run-dir")
    run = from_json(cfg)
    module, agent_config = agents.get(run.agent), run.agent_config
    env = envs.make(run.env, **run.env_options)
    spec = envs.spec(env)
    state = module.init(jax.random.PRNGKey(0), spec, agent_config)
    ckpt = run_dir / "checkpoint"
    if not ckpt.exists():
        raise ConfigError(f"no checkpoint in {run_dir}")
    state = checkpoint.restore(ckpt, state)
    train_cfg = dataclasses.replace(run.train, eval_episodes=args.episodes, demo_envs=0)  # the agent alone
    program = loop.build(env, module, agent_config, train_cfg, spec=spec)
    out = jax.device_get(jax.jit(program.evaluate)(state, jax.random.PRNGKey(cfg["seed"] + 20_000)))
    result = {k: float(v) for k, v in out.items()}
    if args.video:
        from jaxrl_stack.video import record

        result["video"] = str(record(env, module, state, run_dir, size=args.video_size, seed=cfg["seed"]))
    print(json.dumps(result))
    return 0


def _list(args):
    import envs
    from jaxrl_stack import agents
    from jaxrl_stack.loop import TrainConfig

    env_names = [args.env] if args.env else envs.names()
    agent_names = [args.agent] if args.agent else agents.names()
    for name in agent_names:
        module = agents.get(name)
        print(f"agent {name}:")
        for f in dataclasses.fields(module.Config):
            print(f"  --agent.{f.name} {getattr(module.Config(), f.name)!r}")
    for name in env_names:
        try:
            opts = envs.options(name)
        except Exception as e:  # an env whose module is unavailable still lists
            opts = {"(unavailable)": str(e)}
        print(f"env {name}: " + " ".join(f"--env.{k} {v!r}" for k, v in opts.items()))
    print("training:")
    for f in dataclasses.fields(TrainConfig):
        print(f"  --train.{f.name} {getattr(TrainConfig(), f.name)!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
