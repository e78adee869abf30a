"""Command line: `jaxrl-stack train|sweep|eval|list`.

    jaxrl-stack train --env cartpole_swingup --agent sac --seed 0 --total-steps 100000 \
        --num-envs 8 --run-dir runs/x --agent.lr 3e-4 --env.action_repeat 4 --train.updates_per_step 2
    jaxrl-stack sweep --seeds 4 --env cartpole_swingup --agent sac
    jaxrl-stack train --resume runs/x        # continue a stopped, killed or interrupted run
    jaxrl-stack train ... --time-limit 3600  # stop within the hour, resumable
    jaxrl-stack train ... --log tensorboard  # also TensorBoard event files (or wandb)
    jaxrl-stack train ... --devices all      # split the envs and batches over every local device
    jaxrl-stack eval --run-dir runs/x [--episodes 50] [--env.triplet 3] [--json] [--video]
    jaxrl-stack eval --run-dir runs/sweep/seed_2    # one seed of a sweep
    jaxrl-stack eval --run-dir runs/sweep --json    # every seed of a sweep, one vmapped program, a line each
    jaxrl-stack eval --run-dir runs/x --sampled     # the exploring policy too, beside the deterministic one
    jaxrl-stack eval --run-dir runs/sweep --ensemble        # one policy: the mean action of the sweep's seeds
    jaxrl-stack eval --run-dir runs/x --ensemble runs/y    # the same of two runs' policies
    jaxrl-stack eval --run-dir runs/x --episode-seed 7     # another set of evaluation episodes
    jaxrl-stack list --agent sac             # every option with its default and what it does

Any agent, env or training option can be overridden with --agent.NAME,
--env.NAME or --train.NAME; `jaxrl-stack list` shows them all. Every bad value
stops with one line, `error: ...`, before anything is compiled.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import sys
import textwrap
import time
from pathlib import Path

from jaxrl_stack.config import (ConfigError, PROFILES, compile_cache, env_spec, field_docs, load_run_config,
                                parse_overrides, read_run_json, resolve, sweep_seed_folder)

COMPILE_CACHE_ENV = "JAXRL_COMPILE_CACHE"
SAVE_EVERY_MINUTES = 10.0  # train.SAVE_EVERY_MINUTES, without importing JAX for --help
OPTIONS_HELP = ("options: any --agent.NAME VALUE, --env.NAME VALUE or --train.NAME VALUE; "
                "`jaxrl-stack list --agent AGENT`, `list --env ENV` and `list --train` show each one "
                "with its default and what it does.")


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors as one line like every other bad input."""

    def error(self, message):
        self.exit(2, f"error: {message} (see {self.prog} --help)\n")


def _add_compile_cache(s):
    s.add_argument("--compile-cache", default=None, metavar="DIR",
                   help=f"keep compiled programs in DIR, so that the next start with the same shapes skips "
                        f"compiling (default: ${COMPILE_CACHE_ENV} if set, else off)")


def _parser():
    p = _Parser(prog="jaxrl-stack", description="Train RL agents compiled with MJX envs.")
    sub = p.add_subparsers(dest="command", required=True)
    for name in ("train", "sweep"):
        what = " over several seeds in one program" if name == "sweep" else ""
        s = sub.add_parser(name, help=f"{name} an agent{what}", epilog=OPTIONS_HELP)
        s.add_argument("--env", default="cartpole_swingup")
        s.add_argument("--agent", default="sac")
        s.add_argument("--seed", type=int, default=0)
        s.add_argument("--total-steps", type=int, default=None, help="environment steps (overrides the preset)")
        s.add_argument("--num-envs", type=int, default=None, help="parallel envs (overrides the preset)")
        s.add_argument("--run-dir", default=None, help="default: runs/ENV-AGENT-sSEED-TIME")
        s.add_argument("--preset", default="cpu",
                       help=f"preset profile: {', '.join(PROFILES)} (jaxrl_stack/presets/AGENT.toml)")
        s.add_argument("--no-progress", action="store_true", help="no progress bar")
        s.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                       help="stop at the last evaluation whose next chunk would end after this many seconds, "
                            "saving state.npz there (resume with --resume)")
        s.add_argument("--save-every", type=float, default=SAVE_EVERY_MINUTES, metavar="MINUTES",
                       help=f"save the full state (state.npz) at the first evaluation after every this many "
                            f"minutes (default {SAVE_EVERY_MINUTES:g}; 0: off). SIGINT, SIGTERM and --time-limit "
                            f"always save it; --train.save_state true also saves after evaluations")
        s.add_argument("--log", default="csv", metavar="LOGGERS",
                       help="where metrics go besides metrics.csv: tensorboard, wandb (comma-separated)")
        split = "its seeds" if name == "sweep" else "the env batch, the replay and the update batch"
        s.add_argument("--devices", default="1", metavar="N",
                       help=f"local devices to split {split} over: a count or 'all' (default 1); with "
                            f"JAXRL_COORDINATOR, JAXRL_NUM_PROCESSES and JAXRL_PROCESS_ID set, N on each host "
                            f"(see jaxrl_stack/sharding.py)")
        _add_compile_cache(s)
        if name == "sweep":
            s.add_argument("--seeds", type=int, required=True, help="number of seeds, run as one vmapped program")
        else:
            s.add_argument("--resume", default=None, metavar="RUN_DIR",
                           help="continue a run (or sweep) from its state.npz; its config.json gives every option")
        s.add_argument("--overwrite", action="store_true", help="replace the run that --run-dir already holds")
    e = sub.add_parser("eval", help="evaluate a saved run, on its own env or with env options changed",
                       epilog="--env.NAME VALUE changes that env option of the run's saved config (e.g. "
                              "--env.triplet 3); everything else stays as trained. `jaxrl-stack list --env ENV` "
                              "shows the options.")
    e.add_argument("--run-dir", required=True, help="a training run's folder, or one seed's of a sweep (D/seed_N)")
    e.add_argument("--episodes", type=int, default=10, help="evaluation episodes, run in parallel envs")
    e.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    e.add_argument("--sampled", action="store_true",
                   help="also evaluate the exploring policy (sac's sampled actions, dagger's noise), on as many episodes")
    e.add_argument("--episode-seed", type=int, default=None, metavar="S",
                   help="draw the evaluation episodes' starts from seed S (a sweep's seed N from S + N - its first "
                        "seed), for a further independent set; default: the run's seed, the same episodes each time")
    e.add_argument("--ensemble", nargs="*", default=None, metavar="RUN_DIR",
                   help="act with the mean action of the run's policy (every seed's, for a sweep) and these runs' "
                        "(the same agent, env and env options): alone, a sweep's seeds")
    e.add_argument("--video", action="store_true", help="write video.mp4 (or .gif) of one episode; a pixel agent's "
                   "own input follows the cameras on the right")
    e.add_argument("--video-size", type=int, default=256)
    e.add_argument("--video-seed", type=int, default=None,
                   help="the episode --video records: its start is drawn from this seed (default: the run's seed)")
    _add_compile_cache(e)
    lst = sub.add_parser("list", help="list envs and agents, or one's options with defaults and docs")
    lst.add_argument("--env", default=None, help="the options of this env")
    lst.add_argument("--agent", default=None, help="the options of this agent")
    lst.add_argument("--train", action="store_true", help="the training loop's options")
    return p


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    args, rest = parser.parse_known_args(argv)
    try:
        if args.command in ("train", "sweep", "eval"):
            _use_compile_cache(args.compile_cache)
        if args.command in ("train", "sweep"):
            return _train(args, rest)
        if args.command == "eval":
            return _eval(args, rest)
        if rest:
            raise ConfigError(f"unrecognised arguments: {' '.join(rest)}")
        return _list(args)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `jaxrl-stack list | head`: the reader left; nothing is wrong
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def _use_compile_cache(path):
    """--compile-cache DIR, else $JAXRL_COMPILE_CACHE; set before anything is compiled."""
    path = path or os.environ.get(COMPILE_CACHE_ENV) or None
    if path:
        compile_cache(path)


def _resume(args, rest):
    run_dir = Path(args.resume)
    if sweep_seed_folder(run_dir):  # a sweep resumes as a whole, with every seed's state
        raise ConfigError(f"{run_dir} is one seed of the sweep in {run_dir.parent}; resume the sweep: "
                          f"--resume {run_dir.parent}")
    cfg = read_run_json(run_dir)
    given = rest + [f"--{k.replace('_', '-')}" for k in ("total_steps", "num_envs", "run_dir")
                    if getattr(args, k) is not None] + (["--overwrite"] if args.overwrite else [])
    if given:
        raise ConfigError(f"--resume takes every option from {run_dir / 'config.json'}; drop {' '.join(given)}")
    return load_run_config(run_dir), run_dir, cfg.get("seeds") or 0


def _train(args, rest):
    from jaxrl_stack import loggers, sharding
    from jaxrl_stack import train as train_mod

    if args.time_limit is not None and not args.time_limit > 0:
        raise ConfigError(f"--time-limit {args.time_limit:g} must be > 0 seconds")
    if not args.save_every >= 0:
        raise ConfigError(f"--save-every {args.save_every:g} must be >= 0 minutes (0: off)")
    loggers.parse(args.log)  # a missing package is a one-line error before anything is built
    sharding.parse_devices(args.devices)
    sharding.initialize()  # joins the other hosts, before anything touches a device
    sharding.local_count(args.devices)
    if getattr(args, "resume", None):
        run, run_dir, seeds = _resume(args, rest)
        print(f"run folder: {run_dir}", file=sys.stderr)
        return _run(train_mod, run, run_dir, args, seeds, resume=True)
    overrides = parse_overrides(rest)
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
                                log=lambda m: print(m, file=sys.stderr), resume=resume, stop_at=stop_at,
                                overwrite=args.overwrite, save_every_minutes=args.save_every, log_to=args.log,
                                devices=args.devices)
    except train_mod.TrainingError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    ev = final.get("eval_return")
    print(json.dumps(dict(run_dir=str(run_dir), env_steps=final.get("env_steps"), eval_return=ev,
                          **({"stopped": True} if final.get("stopped") else {}))))
    reason = final.get("stop_reason", "")
    return 128 + signal.Signals[reason].value if reason in ("SIGINT", "SIGTERM") else 0


def restore_checkpoints(run, folders) -> list:
    """The agent state saved in each folder's checkpoint/ by a run of configuration `run`, restored before any
    program is built, as far as acting reads it (`Agent.acting_state`); a missing or unusable checkpoint is a
    one-line ConfigError."""
    for folder in folders:
        if not (Path(folder) / "checkpoint").is_dir():
            raise ConfigError(f"no checkpoint in {folder}; runs save it at the end unless --train.checkpoint false")
    import jax

    from jaxrl_stack import agents, checkpoint

    module = agents.get(run.agent)
    spec = env_spec(run.env, **run.env_options)  # traced once already, by the checks of load_run_config
    template = module.init(jax.random.PRNGKey(0), spec, run.agent_config)
    if module.acting_state is not None:
        template = module.acting_state(template)
    states = []
    for folder in folders:
        try:
            states.append(checkpoint.restore(Path(folder) / "checkpoint", template))
        except Exception as e:  # orbax's own errors are long; what matters is that this checkpoint is unusable
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ConfigError(f"the checkpoint in {folder} cannot be restored for its config.json: damaged, or "
                              f"written by another run ({first[:200]})") from None
    return states


def _eval(args, rest):
    """The run's checkpoint on its saved config, with only the given --env.NAME options changed. A sweep's
    folder evaluates every seed's checkpoint in one vmapped program, each seed as `--run-dir D/seed_N` does."""
    overrides = parse_overrides(rest)
    if args.episodes < 1:
        raise ConfigError(f"--episodes {args.episodes} must be >= 1")
    if args.video_size < 8:
        raise ConfigError(f"--video-size {args.video_size} must be >= 8")
    if args.episode_seed is not None and args.episode_seed < 0:
        raise ConfigError(f"--episode-seed {args.episode_seed} must be >= 0")
    if args.video_seed is not None and (args.video_seed < 0 or not args.video):
        raise ConfigError(f"--video-seed {args.video_seed} must be >= 0" if args.video_seed < 0
                          else "--video-seed picks the episode of --video; give --video too")
    run_dir = Path(args.run_dir)
    run, seeds = eval_config(run_dir, overrides, args.episodes)
    changed = {key[len("env."):]: run.env_options[key[len("env."):]] for key in overrides if key.startswith("env.")}
    if args.ensemble is not None:
        return _eval_ensemble(args, run_dir, run, overrides, changed)
    if seeds and args.video:
        raise ConfigError(f"--video records one run; {run_dir} is a sweep: give one seed, --run-dir {run_dir / 'seed_N'}")
    from jaxrl_stack import loggers

    seed_list = list(range(run.seed, run.seed + seeds)) or [run.seed]
    folders = loggers.seed_folders(run_dir, seed_list if seeds else None)  # [run_dir] for one run
    states = restore_checkpoints(run, folders)

    import jax
    import numpy as np

    runner = _eval_runner(run, seeds=seeds, sampled=args.sampled)
    first = episode_seed(args, run)
    if seeds:  # each seed's key is the one its own folder's evaluation uses
        state = jax.tree.map(lambda *x: np.stack(x), *states)
        key = jax.vmap(jax.random.PRNGKey)(np.asarray(seed_list) - run.seed + first + EPISODE_KEY_OFFSET)
    else:
        state, key = states[0], jax.random.PRNGKey(first + EPISODE_KEY_OFFSET)
    out = jax.device_get(runner.evaluate(state, key))
    outs = [jax.tree.map(lambda x: x[i], out) for i in range(len(folders))] if seeds else [out]
    tasks = runner.program.task_labels
    results = [eval_result(o, args.episodes, tasks=tasks) for o in outs]
    if args.sampled:
        for o, result in zip(outs, results):
            result["sampled"] = eval_result(o, args.episodes, "_sampled", tasks)
    if args.video:  # from the task's own starts, as the evaluation: not from a training curriculum's
        _record_video(args, run, runner.agent, state, run_dir, results[0])
    if args.json:
        for folder, seed, result in zip(folders, seed_list, results):
            config = dict(run.to_json(), seed=seed)
            print(json.dumps(dict(result, run_dir=str(folder), env=run.env, changed_env_options=changed,
                                  episode_seed=seed - run.seed + first, config=config)))
        return 0
    print(f"{run.agent} on {run.env}" + "".join(f" --env.{k} {v}" for k, v in changed.items())
          + f" ({run_dir}), {args.episodes} episodes" + (f" per seed, seeds {seed_list[0]}..{seed_list[-1]}:"
                                                         if seeds else ":"))
    for seed, result in zip(seed_list, results):
        if seeds:
            print(f"  seed {seed}")
        print_result(result)
    if seeds:  # the spread over seeds of each seed's mean
        print(f"  over the {seeds} seeds (mean ± std of their means)")
        for name, label, scale in (("success_rate", "success ", 100.0), ("return_mean", "return  ", 1.0)):
            if name in results[0]:
                v = np.array([r[name] for r in results]) * scale
                print(f"  {label} {v.mean():.2f}{' %' if scale > 1 else ''} ± {v.std():.2f}")
    if args.video:
        _print_video(results[0])
    return 0


EPISODE_KEY_OFFSET = 20_000  # eval's episodes come from PRNGKey(episode seed + this)


def episode_seed(args, run) -> int:
    """The seed that eval draws its episodes' starts from: --episode-seed, else the run's own (its first, for a
    sweep)."""
    return run.seed if args.episode_seed is None else args.episode_seed


def _eval_runner(run, seeds: int = 0, sampled: bool = False, agent=None):
    """The Runner that eval evaluates with: the agent alone, the scripted demonstration envs of training
    playing no part; with `sampled`, the exploring policy's episodes too."""
    from jaxrl_stack.train import Runner

    train = dataclasses.replace(run.train, demo_envs=0, eval_sampled=sampled)
    return Runner(dataclasses.replace(run, train=train), seeds=seeds, agent=agent)


def print_result(result: dict):
    """eval's printout of one result (`eval_result`): success, return and, for an env of several tasks, each task's."""
    for r, policy in ((result, ""), (result.get("sampled"), " (sampled)")):
        if r is None:
            continue
        if "success_rate" in r:
            print(f"  success{policy}  {100 * r['success_rate']:.1f} % ± {100 * r['success_std']:.1f}")
        print(f"  return{policy}   {r['return_mean']:.2f} ± {r['return_std']:.2f}")
        for task, p in (r.get("success_by_task") or {}).items():
            n, ret = r["episodes_by_task"][task], r["return_by_task"][task]
            print(f"    {task}{policy}  " + ("no episode" if p is None else
                                             f"success {100 * p:.1f} %, return {ret:.2f}, {n} episodes"))


def _print_video(r: dict):
    print(f"  video    {r['video']} (seed {r['video_seed']}: return {r['video_return']:.2f}"
          + (f", {'success' if r['video_success'] else 'no success'}" if "video_success" in r else "") + ")")


def _record_video(args, run, module, state, run_dir, result: dict):
    """eval --video: one episode from the task's own starts, as the evaluation's, into run_dir."""
    from jaxrl_stack.train import evaluation_env
    from jaxrl_stack.video import record

    seed = run.seed if args.video_seed is None else args.video_seed
    path, score = record(evaluation_env(run), module, state, run_dir, size=args.video_size, seed=seed)
    result.update(video=str(path), video_seed=seed, video_return=score["return"])
    if "success" in score:
        result["video_success"] = score["success"]


def ensemble_members(run_dir: Path, extra, run, overrides: dict, episodes: int) -> list:
    """The policies of `eval --run-dir run_dir --ensemble *extra`, as (RunConfig, its policy folders) per folder
    given: each seed's folder of a sweep, a run's own otherwise. A member trained with another agent, env or env
    options than run_dir's (once the same overrides apply) is a one-line ConfigError."""
    from jaxrl_stack import loggers

    members = []
    for folder in [run_dir, *map(Path, extra)]:
        member, seeds = eval_config(folder, overrides, episodes)
        for name, theirs, ours in (("agent", member.agent, run.agent), ("env", member.env, run.env),
                                   ("env options", member.env_options, run.env_options)):
            if theirs != ours:
                if name == "env options":
                    differ = sorted(k for k in ours if theirs.get(k) != ours[k])
                    theirs, ours = ({k: o[k] for k in differ} for o in (theirs, ours))
                raise ConfigError(f"--ensemble {folder}: its {name} {theirs}, against {ours} in {run_dir}; valid "
                                  f"members: runs of the same agent on the same env with the same env options")
        seed_list = list(range(member.seed, member.seed + seeds)) if seeds else None
        members.append((member, loggers.seed_folders(folder, seed_list)))
    if sum(len(folders) for _, folders in members) < 2:
        raise ConfigError(f"--ensemble needs at least two policies and {run_dir} holds one; valid choices: a sweep's "
                          "folder, or more run folders after --ensemble")
    return members


def _eval_ensemble(args, run_dir: Path, run, overrides: dict, changed: dict) -> int:
    """eval --ensemble: the mean action of every member's policy, on the evaluation episodes of run_dir's
    run (of its first seed, for a sweep)."""
    from jaxrl_stack import agents

    if args.sampled:
        raise ConfigError("--sampled evaluates one policy's exploration; valid choices: --sampled or --ensemble, "
                          "not both")
    try:
        module = agents.ensemble(agents.get(run.agent))
    except ValueError as e:
        raise ConfigError(f"--ensemble with agent {run.agent}: {e}") from None
    members = ensemble_members(run_dir, args.ensemble, run, overrides, args.episodes)
    state = tuple(s for member, folders in members for s in restore_checkpoints(member, folders))
    folders = [str(f) for _, group in members for f in group]

    import jax

    runner = _eval_runner(run, agent=module)
    first = episode_seed(args, run)
    out = jax.device_get(runner.evaluate(state, jax.random.PRNGKey(first + EPISODE_KEY_OFFSET)))
    result = eval_result(out, args.episodes, tasks=runner.program.task_labels)
    if args.video:
        _record_video(args, run, runner.agent, state, run_dir, result)
    if args.json:
        print(json.dumps(dict(result, run_dir=str(run_dir), ensemble=folders, env=run.env,
                              changed_env_options=changed, episode_seed=first,
                              config=run.to_json())))
        return 0
    print(f"{run.agent} on {run.env}" + "".join(f" --env.{k} {v}" for k, v in changed.items())
          + f", the mean action of {len(folders)} policies ({', '.join(folders)}), {args.episodes} episodes:")
    print_result(result)
    if args.video:
        _print_video(result)
    return 0


def eval_config(run_dir: Path, overrides: dict, episodes: int):
    """(the RunConfig that `eval` runs, its sweep's seed count or 0): the saved config with its training-only
    env options (a curriculum, triplet weights) and agent options (`Agent.training_only`) at their defaults,
    as training's own evaluations run the task,
    then `overrides` ({"env.triplet": "3"}) applied, so that another triplet is valid for a run trained with
    triplet weights. Besides env options, `overrides` may change only the agent's acting options
    (`Agent.eval_options`); any other is a one-line ConfigError."""
    import envs
    from jaxrl_stack import agents

    seed_folder = sweep_seed_folder(run_dir)
    saved = read_run_json(seed_folder[0] if seed_folder else run_dir)
    known = saved["agent"] in agents.names()  # an unknown agent: load_run_config names it
    acting = [f"agent.{k}" for k in agents.get(saved["agent"]).eval_options] if known else []
    for key in overrides:
        if not key.startswith("env.") and key not in acting:
            also = "".join(f", --{k} VALUE" for k in acting)
            raise ConfigError(f"eval changes env options (--env.NAME VALUE{also}); --{key} is fixed by the trained "
                              f"run in {run_dir}")
    try:
        task = envs.eval_options(saved["env"], saved["env_options"])
    except ValueError:  # an unknown env or option: load_run_config names it
        task = saved["env_options"]
    reset = {f"env.{k}": v for k, v in task.items() if v != saved["env_options"][k]}
    run = load_run_config(run_dir, {**reset, **overrides, "train.eval_episodes": episodes}, acting=True)
    return run, 0 if seed_folder else int(saved.get("seeds") or 0)


def eval_result(out, episodes: int, suffix: str = "", tasks: tuple = ()) -> dict:
    """One run's evaluation outputs as eval's result: return and, where the env has it, success; of the
    deterministic policy, or with suffix "_sampled" of the exploring one."""
    result = dict(episodes=episodes, return_mean=float(out[f"eval_return{suffix}"]),
                  return_std=float(out[f"eval_return{suffix}_std"]))
    if f"eval_success{suffix}" in out:
        p = float(out[f"eval_success{suffix}"])
        # Success is 0 or 1 per episode, so its spread over the episodes is sqrt(p (1 - p)).
        result.update(success_rate=p, success_std=math.sqrt(max(p * (1.0 - p), 0.0)))
    if tasks:  # an env of several tasks (Program.task_labels): each one's success and return, None where no
        # episode drew it, and its number of episodes
        for what, key in (("success", "success_by_task"), ("return", "return_by_task")):
            by_task = {label: float(out[f"eval_{what}{suffix}_{label}"]) for label in tasks}
            result[key] = {k: None if math.isnan(v) else v for k, v in by_task.items()}
        result["episodes_by_task"] = {label: int(out[f"eval_episodes{suffix}_{label}"]) for label in tasks}
    return result


def _wrap(text: str, indent: str = "      ") -> str:
    return textwrap.fill(text, width=100, initial_indent=indent, subsequent_indent=indent)


def _print_options(title: str, prefix: str, defaults: dict, docs: dict):
    print(title)
    for name, default in defaults.items():
        print(f"  --{prefix}.{name} {default!r}")
        if docs.get(name):
            print(_wrap(docs[name]))


def _first_line(doc) -> str:
    return (doc or "").strip().splitlines()[0] if (doc or "").strip() else ""


def _list(args):
    import envs
    from jaxrl_stack import agents
    from jaxrl_stack.loop import TrainConfig

    if args.agent is not None and args.agent not in agents.names():
        raise ConfigError(f"unknown agent {args.agent!r}; valid agents: {', '.join(agents.names())}")
    if args.env is not None and args.env not in envs.names():
        raise ConfigError(f"unknown env {args.env!r}; valid envs: {', '.join(envs.names())}")
    if args.agent is None and args.env is None and not args.train:
        print("agents:")
        for name in agents.names():
            print(f"  {name:24s} {_first_line(agents.get(name).doc)}")
        print("envs:")
        for name in envs.names():
            try:
                doc = _first_line(envs.factory(name).__doc__)
            except Exception as e:  # an env whose module cannot load here still lists
                doc = f"(unavailable: {_first_line(str(e))})"
            print(f"  {name:24s} {doc}")
        print("each one's options, with defaults and docs: jaxrl-stack list --agent NAME | --env NAME | --train")
        return 0
    if args.agent is not None:
        module = agents.get(args.agent)
        _print_options(f"agent {args.agent} (--agent.NAME VALUE): {_first_line(module.doc)}", "agent",
                       {f.name: getattr(module.Config(), f.name) for f in dataclasses.fields(module.Config)},
                       field_docs(module.Config))
    if args.env is not None:
        try:
            defaults, docs = envs.options(args.env), envs.option_docs(args.env)
        except ImportError as e:
            raise ConfigError(f"env {args.env!r} cannot load here: {e}") from None
        _print_options(f"env {args.env} (--env.NAME VALUE): {_first_line(envs.factory(args.env).__doc__)}", "env",
                       defaults, docs)
    if args.train:
        _print_options("training (--train.NAME VALUE; step counts are env steps, summed over envs):", "train",
                       dataclasses.asdict(TrainConfig()), field_docs(TrainConfig))
    return 0


if __name__ == "__main__":
    sys.exit(main())
