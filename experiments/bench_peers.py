"""Brax's SAC and ours on the same Playground task, with matched settings, in one process.

Both train on MuJoCo Playground's `CheetahRun` (dm_control_suite, MJX impl "jax", action repeat 1,
1000-step episodes): Brax through `brax.training.agents.sac.train` on Playground's own Brax wrapper,
ours through `jaxrl_stack` on `cheetah_run`. For each --num-envs value Brax runs first, then ours.
Matched: the envs, batch 512, 8 gradient updates per vectorised step, Adam lr 1e-3, three
256-wide hidden layers (ours: --agent.hidden 256,256,256), discount 0.99, tau 0.005, reward scale 1,
initial temperature 1, target entropy -|A|/2 (Brax's), a replay that holds the whole run, the
same steps before updates start, the same evaluation schedule (--num-evals), a deterministic
evaluation policy over the same number of episodes, and observation normalisation and critic
LayerNorm off in both, or on in both with --normalize-observations and --critic-layer-norm
(Playground's tuned Brax settings turn both on). What cannot be matched is printed with the
results (DIFFERENCES below).

On a GPU (the defaults: both frameworks at 128 and 1024 envs, 300k and 1M env steps):

    python experiments/bench_peers.py --out experiments/results/peers/cheetah_run_h100.md

The step counts are chosen so that the whole command, every compile included, fits in 10 minutes
on one H100; steps are cheap at 1024 envs, so that setting runs further. The machine needs
mujoco, mujoco-mjx, playground and brax (which comes with playground). On a CPU, where each MJX
compile takes minutes, `--smoke` runs tiny sizes (16 envs, 1536 steps, 100-step episodes).

One JSON line per (framework, num_envs):

    train_sps            training env-steps/s, the median over evaluation intervals after the first
                         (compile, warm-up and evaluation excluded; Brax's own `training/sps`)
    eval_return, eval_at evaluation return at the first evaluation at or after --compare-at env
                         steps (default: the run's length), and the env steps it was taken at
    threshold            the common return: --threshold, or --threshold-frac of the lower of the
                         two frameworks' best evaluation returns
    wall_to_threshold_s  seconds from the start of the framework's training call (compiles and
                         evaluations included) to its first evaluation at or above the threshold;
                         steps_to_threshold the env steps there
    sps_ratio            ours' train_sps over Brax's; time_ratio Brax's wall_to_threshold_s over ours'

then a table and the list of differences (--out writes both as markdown, and the JSON lines beside them).
"""
from __future__ import annotations

import argparse
import functools
import json
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import jax
import jax.numpy as jnp
import numpy as np

from envs import locomotion

OUR_ENV = "cheetah_run"
PLAYGROUND_TASK = locomotion.TASKS[OUR_ENV][0]  # "CheetahRun"
FRAMEWORKS = ("brax", "ours")

# The settings both frameworks get, in each one's own terms below.
BATCH_SIZE = 512
UPDATES_PER_STEP = 8
LEARNING_RATE = 1e-3
HIDDEN = (256, 256, 256)
DISCOUNT = 0.99
TAU = 0.005
TARGET_ENTROPY_SCALE = 0.5  # Brax's SAC targets an entropy of -0.5 * |A| and has no option for it

DIFFERENCES = (
    "temperature: Brax's Adam rate for it is fixed at 3e-4 (ours uses lr, 1e-3) and its loss is "
    "alpha * (-log p - target) (ours: log alpha * (entropy - target))",
    "policy scale: Brax softplus(x) + 0.001 (std); ours log std squashed into [-5, 2] by tanh",
    "initialisers: Brax lecun-uniform on every layer; ours Flax's lecun-normal, output layers "
    "variance-scaling (fan avg, uniform)",
    "critic loss: Brax 0.5 * mean over both critics; ours the sum of both critics' squared errors "
    "(a constant factor, which Adam removes)",
    "before updates start: Brax fills the replay with its initial policy's actions; ours with "
    "uniform random actions",
    "replay sampling: both draw the vectorised step's 8 x 512 at once (ours: --train.sample_together); "
    "Brax draws transitions, ours two-step sequences from one env's consecutive rows",
    "time limits: Brax drops the transition into a truncation from the critic loss; ours "
    "bootstraps it from the true last observation, spending one env step per episode on the reset",
    "resets: Playground's Brax wrapper restarts each env from a state cached at its first reset; "
    "ours draws a fresh random initial state",
    "evaluation: Brax also evaluates at step 0 (inside its wall clock), and it compiled its evaluation "
    "roll-out (jit(generate_eval_unroll)) again at each of its 3 evaluations of a --smoke run (JAX_LOG_COMPILES=1, "
    "11.2-11.8 s each on a 2-core CPU); ours compiles its evaluation once. Wall clock to the threshold includes "
    "those compiles; train env-steps/s does not",
    "critic LayerNorm (--critic-layer-norm, off by default): Brax puts it after each activation, ours before",
    "observation normalisation (--normalize-observations, off by default): Brax's statistics are of "
    "every observation collected, ours of the batches sampled for updates",
)


def restore_device_put_replicated() -> bool:
    """Puts `jax.device_put_replicated` back where JAX no longer has it; True if it was missing.

    brax 0.14.2's training code replicates its state with it (one copy per device, stacked on a
    leading axis for `jax.pmap`), and JAX 0.10 removed it. The same result is the stacked copies
    placed one per device by a sharding over those devices.
    """
    if hasattr(jax, "device_put_replicated"):
        return False

    def device_put_replicated(x, devices):
        devices = list(devices)
        mesh = jax.sharding.Mesh(np.array(devices), ("devices",))
        sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("devices"))
        return jax.tree.map(
            lambda a: jax.device_put(jnp.broadcast_to(jnp.asarray(a), (len(devices),) + jnp.shape(a)), sharding), x)

    jax.device_put_replicated = device_put_replicated
    return True


def brax_env():
    """The Playground task Brax trains on, as Playground's registry builds it (its XMLs ship with it)."""
    from mujoco_playground import registry

    return registry.load(PLAYGROUND_TASK, config_overrides={"impl": "jax"})


def our_env_options(episode_length: int) -> dict:
    """OUR_ENV's options: no action repeat, `episode_length` steps per episode."""
    return {"env.action_repeat": 1, "env.episode_steps": episode_length}


def our_overrides(args, num_envs: int) -> dict:
    """The matched settings as jaxrl_stack options (what `jaxrl-stack train` takes as --group.name)."""
    return {
        **our_env_options(args.episode_length),
        "agent.hidden": ",".join(map(str, HIDDEN)),
        "agent.lr": LEARNING_RATE,
        "agent.batch_size": BATCH_SIZE,
        "agent.gamma": DISCOUNT,
        "agent.tau": TAU,
        "agent.init_alpha": 1.0,
        "agent.target_entropy_scale": TARGET_ENTROPY_SCALE,
        "agent.critic_layer_norm": args.critic_layer_norm,
        "agent.obs_norm": args.normalize_observations,
        "train.num_envs": num_envs,
        "train.total_steps": args.steps[num_envs],
        "train.warmup_steps": args.warmup_steps,
        "train.updates_per_step": UPDATES_PER_STEP,
        "train.sample_together": True,  # one draw of the step's 8 x 512, as Brax
        "train.capacity_per_env": -(-args.steps[num_envs] // num_envs) + 1,  # the whole run, as Brax's default
        "train.eval_every": args.steps[num_envs] // args.num_evals,
        "train.eval_episodes": args.eval_episodes,
        "train.checkpoint": False,
    }


def brax_settings(args, num_envs: int) -> dict:
    """The matched settings as keyword arguments of brax's `sac.train`."""
    return dict(
        num_timesteps=args.steps[num_envs], episode_length=args.episode_length, action_repeat=1, num_envs=num_envs,
        num_eval_envs=args.eval_episodes, learning_rate=LEARNING_RATE, discounting=DISCOUNT, seed=args.seed,
        batch_size=BATCH_SIZE, num_evals=args.num_evals + 1,  # Brax counts its evaluation at step 0
        normalize_observations=args.normalize_observations, reward_scaling=1.0, tau=TAU,
        min_replay_size=args.warmup_steps, max_replay_size=args.steps[num_envs], grad_updates_per_step=UPDATES_PER_STEP,
        deterministic_eval=True)


def log_row(framework: str, num_envs: int, row: dict, sps=None):
    """Progress on stderr: one line per evaluation, with the training rate of the interval before it."""
    rate = f", {sps:,.0f} training env-steps/s" if sps is not None else ""
    print(f"{framework} {num_envs} envs: {row['env_steps']:,} env steps, {row['wall_s']:.1f} s, "
          f"eval return {row['eval_return']:.1f}{rate}", file=sys.stderr, flush=True)


def run_ours(run) -> dict:
    """Trains `run` (a resolved RunConfig) and returns its evaluation rows and timing.

    The one place that drives our trainer, through the public `train.Runner`: built and compiled,
    then run with a callback that reads each row's chunk time apart from its evaluation, as Brax
    times its epochs apart from its evaluations.
    """
    from jaxrl_stack import train

    start = time.perf_counter()
    runner = train.Runner(run)
    carry = runner.init()
    runner.compile(carry)
    compile_s = time.perf_counter() - start
    rows, chunk_sps = [], []

    def record(ev):
        chunk_sps.append(runner.env_steps_per_chunk / ev.chunk_s)
        rows.append(dict(env_steps=ev.env_steps, wall_s=time.perf_counter() - start,
                         eval_return=float(ev.metrics["eval_return"])))
        log_row("ours", run.train.num_envs, rows[-1], chunk_sps[-1])

    runner.run(carry, [record], log=lambda m: print(m, file=sys.stderr, flush=True))
    return dict(rows=rows, interval_sps=chunk_sps, compile_s=compile_s)


def run_brax(env, settings: dict, critic_layer_norm: bool) -> dict:
    """Trains Brax's SAC on a Playground env through Playground's Brax wrapper (as Playground's own
    training does); rows from its progress_fn, the training rate from its own `training/sps`."""
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac
    from mujoco_playground import wrapper

    rows, interval_sps = [], []

    def progress(step, metrics):
        now = time.perf_counter()
        sps = float(metrics["training/sps"]) if "training/sps" in metrics else None
        if sps is not None:
            interval_sps.append(sps)
        rows.append(dict(env_steps=int(step), wall_s=now - start, eval_return=float(metrics["eval/episode_reward"])))
        log_row("brax", settings["num_envs"], rows[-1], sps)

    network = functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=HIDDEN,
                                q_network_layer_norm=critic_layer_norm)
    start = time.perf_counter()
    sac.train(environment=env, wrap_env_fn=wrapper.wrap_for_brax_training, network_factory=network,
              progress_fn=progress, **settings)
    return dict(rows=[r for r in rows if r["env_steps"] > 0], interval_sps=interval_sps)


def steady_sps(interval_sps):
    """Median rate over the intervals after the first (which holds Brax's compile and our warm-up)."""
    later = interval_sps[1:] or interval_sps
    return statistics.median(later) if later else float("nan")


def first_at(rows, steps):
    """The first row at or after `steps` env steps, else the last row."""
    return next((r for r in rows if r["env_steps"] >= steps), rows[-1])


def first_reaching(rows, threshold):
    return next((r for r in rows if r["eval_return"] >= threshold), None)


def summarise(results: dict, num_envs: int, args, device: str, shim: bool) -> list[dict]:
    """One line per framework of this num_envs, with the ratios filled in where both ran."""
    best = {f: max(r["eval_return"] for r in res["rows"]) for f, res in results.items()}
    lower = min(best.values())  # both reach `lower - (1 - frac) * |lower|`, whatever its sign
    threshold = args.threshold if args.threshold is not None else lower - (1 - args.threshold_frac) * abs(lower)
    compare_at = args.compare_at or args.steps[num_envs]
    lines = []
    for framework, res in results.items():
        at = first_at(res["rows"], compare_at)
        hit = first_reaching(res["rows"], threshold)
        lines.append(dict(
            framework=framework, num_envs=num_envs, device=device, env_steps=res["rows"][-1]["env_steps"],
            train_sps=round(steady_sps(res["interval_sps"]), 1), eval_return=round(at["eval_return"], 2),
            eval_at=at["env_steps"], best_eval_return=round(best[framework], 2), threshold=round(threshold, 2),
            wall_to_threshold_s=round(hit["wall_s"], 2) if hit else None,
            steps_to_threshold=hit["env_steps"] if hit else None, wall_s=round(res["rows"][-1]["wall_s"], 2),
            **({"compile_s": round(res["compile_s"], 2)} if "compile_s" in res else {}),
            settings=res["settings"], **({"device_put_replicated_shim": shim} if framework == "brax" else {})))
    by = {line["framework"]: line for line in lines}
    if len(by) == 2:
        sps_ratio = by["ours"]["train_sps"] / by["brax"]["train_sps"]
        times = by["brax"]["wall_to_threshold_s"], by["ours"]["wall_to_threshold_s"]
        time_ratio = times[0] / times[1] if None not in times else None
        for line in lines:
            line.update(sps_ratio=round(sps_ratio, 3), time_ratio=round(time_ratio, 3) if time_ratio else None)
    return lines


def table(lines: list[dict]) -> str:
    """The lines as a markdown table; the ratios sit on our rows."""
    def fmt(v, spec=",.0f"):
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)

    out = ["| envs | framework | train env-steps/s | eval return (at env steps) | threshold | wall s to threshold "
           "(at env steps) | env-steps/s, ours / Brax | time to threshold, Brax / ours |",
           "|---:|---|---:|---:|---:|---:|---:|---:|"]
    for x in lines:
        ours = x["framework"] == "ours"
        out.append(f"| {x['num_envs']} | {x['framework']} | {fmt(x['train_sps'])} | {x['eval_return']:.1f} "
                   f"({x['eval_at']:,}) | {x['threshold']:.1f} | {fmt(x['wall_to_threshold_s'], '.1f')} "
                   f"({fmt(x['steps_to_threshold'], ',')}) | {fmt(x.get('sps_ratio'), '.2f') if ours else ''} "
                   f"| {fmt(x.get('time_ratio'), '.2f') if ours else ''} |")
    return "\n".join(out)


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--num-envs", type=int, nargs="+", default=[128, 1024])
    p.add_argument("--total-steps", type=int, nargs="+", default=[300_000, 1_000_000],
                   help="env steps per run: one value, or one per --num-envs value")
    p.add_argument("--warmup-steps", type=int, default=8192,
                   help="env steps before updates start (Brax: min_replay_size; Playground's value)")
    p.add_argument("--num-evals", type=int, default=10, help="evaluations after step 0, evenly spaced")
    p.add_argument("--eval-episodes", type=int, default=16, help="evaluation episodes (Brax: num_eval_envs)")
    p.add_argument("--episode-length", type=int, default=1000, help="steps per episode (DM-Control: 1000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frameworks", nargs="+", choices=FRAMEWORKS, default=list(FRAMEWORKS))
    p.add_argument("--compare-at", type=int, default=None, help="env steps of the return comparison (default: the end)")
    p.add_argument("--threshold", type=float, default=None, help="the common return (default: see --threshold-frac)")
    p.add_argument("--threshold-frac", type=float, default=0.8,
                   help="without --threshold: this fraction of the lower of the two best evaluation returns")
    p.add_argument("--normalize-observations", action="store_true",
                   help="both standardise observations by running statistics (Playground's tuned setting for "
                        "Brax; ours: --agent.obs_norm)")
    p.add_argument("--critic-layer-norm", action="store_true",
                   help="LayerNorm in both critics (Playground's tuned setting for Brax)")
    p.add_argument("--smoke", action="store_true",
                   help="tiny sizes for a CPU check: 16 envs, 1536 steps, 100-step episodes, 2 evaluations of 2 episodes")
    p.add_argument("--out", default=None,
                   help="also write the table and the differences as markdown here, and the JSON lines beside it "
                        "(the same name ending in .jsonl)")
    args = p.parse_args(argv)
    if args.smoke:
        args.num_envs, args.total_steps, args.warmup_steps = [16], [1536], 512
        args.num_evals, args.eval_episodes, args.episode_length = 2, 2, 100
    checks = [(min(args.num_envs) >= 1, f"--num-envs {min(args.num_envs)} must be >= 1"),
              (args.num_evals >= 1, f"--num-evals {args.num_evals} must be >= 1"),
              (args.eval_episodes >= 1, f"--eval-episodes {args.eval_episodes} must be >= 1"),
              (args.episode_length >= 1, f"--episode-length {args.episode_length} must be >= 1"),
              (len(args.total_steps) in (1, len(args.num_envs)),
               f"--total-steps takes one value or one per --num-envs value ({len(args.num_envs)}), "
               f"got {len(args.total_steps)}"),
              (len(set(args.num_envs)) == len(args.num_envs), f"--num-envs {args.num_envs} repeats a value"),
              (0 <= args.warmup_steps < min(args.total_steps),
               f"--warmup-steps {args.warmup_steps} must be >= 0 and below --total-steps {min(args.total_steps)}"),
              (min(args.total_steps) // args.num_evals >= 1,
               f"--num-evals {args.num_evals} must be at most --total-steps {min(args.total_steps)}"),
              (0 < args.threshold_frac <= 1, f"--threshold-frac {args.threshold_frac} must be in (0, 1]")]
    for ok, message in checks:
        if not ok:
            p.error(message)
    args.steps = dict(zip(args.num_envs, args.total_steps * len(args.num_envs) if len(args.total_steps) == 1
                          else args.total_steps))  # num_envs -> env steps
    return args


def not_matched() -> str:
    """What differs between the two and cannot be matched, as a markdown list."""
    return "\n".join(f"- {d}" for d in DIFFERENCES)


def write_out(out: Path, lines: list[dict], args, device: str):
    """The lines so far as OUT's .jsonl beside OUT, a markdown page with the table and what is not matched."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    done = sorted({line["num_envs"] for line in lines})
    out.write_text(
        f"{PLAYGROUND_TASK} (MJX impl jax), SAC, {device}, seed {args.seed}, "
        f"{', '.join(f'{args.steps[n]:,} env steps at {n} envs' for n in done)}, "
        f"{args.num_evals} evaluations of {args.eval_episodes} episodes\n\n{table(lines)}\n\n"
        f"Not matched:\n\n{not_matched()}\n")


def main(argv=None):
    args = parse_args(argv)
    from jaxrl_stack import agents
    from jaxrl_stack.config import ConfigError, check_replay, resolve

    try:  # every option is checked before anything compiles
        ours = {n: resolve(OUR_ENV, "sac", args.seed, our_overrides(args, n)) for n in args.num_envs}
        for run in ours.values():
            check_replay(run.train, agents.get("sac"), run.agent_config, action_repeat=1)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    shim = restore_device_put_replicated()
    device = jax.devices()[0].device_kind
    lines = []
    for n in args.num_envs:
        results = {}
        if "brax" in args.frameworks:
            settings = brax_settings(args, n)
            results["brax"] = dict(run_brax(brax_env(), settings, args.critic_layer_norm),
                                   settings=dict(settings, hidden_layer_sizes=HIDDEN,
                                                 q_network_layer_norm=args.critic_layer_norm))
            if args.out:  # Brax's line alone, in case ours is cut short
                write_out(Path(args.out), lines + summarise(results, n, args, device, shim), args, device)
        if "ours" in args.frameworks:
            results["ours"] = dict(run_ours(ours[n]), settings=ours[n].to_json())
        for line in summarise(results, n, args, device, shim):
            print(json.dumps(line), flush=True)
            lines.append(line)
        if args.out:  # after each framework, so that a run cut short keeps what it measured
            write_out(Path(args.out), lines, args, device)
    print(f"\n{table(lines)}\n\nNot matched:\n{not_matched()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
