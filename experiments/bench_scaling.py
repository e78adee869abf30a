"""Scaling of the training program over devices: env-steps/s of the training chunk (act -> step ->
replay add -> K updates, updates on every step) for each device count, at a fixed env batch and update
batch per device (weak scaling) and at a fixed total (strong scaling), written as a markdown table.

Efficiency is rate(D) / (D x rate(1)) within each mode: 1.0 is perfect scaling. Each setting is a
first chunk (compile and warm-up), then the best of --repeats chunks.

    python experiments/bench_scaling.py --env cheetah_run --agent sac --preset gpu --devices 1 2 4 8 \
        --envs-per-device 1024 --total-envs 4096 --out experiments/results/scaling/cheetah_run-sac.md
    python experiments/bench_scaling.py --env stack --agent sac --preset gpu --devices 1 2 4 8 ...

On a CPU, several host devices stand in for GPUs (tiny sizes):

    XLA_FLAGS=--xla_force_host_platform_device_count=2 python experiments/bench_scaling.py --env toy_point \
        --devices 1 2 --envs-per-device 2 --total-envs 4 --batch-per-device 8 --steps 4 --repeats 1 \
        --agent.hidden 16,16
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import jax

from jaxrl_stack import agents
from jaxrl_stack.config import ConfigError, env_spec, parse_overrides, resolve
from jaxrl_stack.train import Runner
from timing import training_chunks


def settings(devices, envs_per_device, total_envs, batch_per_device, total_batch):
    """(mode, devices, num_envs, batch_size) of every measurement: weak scaling grows the envs and the
    update batch with the devices, strong scaling splits fixed totals over them."""
    for d in devices:
        yield "weak", d, envs_per_device * d, batch_per_device * d
    for d in devices:
        yield "strong", d, total_envs, total_batch


def chunk_rate(env, agent, overrides, preset, action_repeat, devices, num_envs, batch, steps, repeats):
    """(env-steps/s, seconds of the first chunk) of a training chunk of `steps` vectorised steps, with
    updates running on every step."""
    per_iteration = num_envs * action_repeat
    chunk = steps * per_iteration
    # Warm-up of exactly one chunk, so that the timed chunks run updates on every step.
    run = resolve(env, agent, 0, dict(overrides, **{
        "train.num_envs": num_envs, "agent.batch_size": batch, "train.eval_every": chunk,
        "train.warmup_steps": chunk, "train.total_steps": (repeats + 2) * chunk}), profile=preset)
    runner = Runner(run, devices=devices)
    _, metrics, best, first_s = training_chunks(runner, repeats)  # the first: compile and the warm-up chunk
    if float(metrics["updates"]) != steps * run.train.updates_per_step:
        raise RuntimeError(f"the timed chunk ran {float(metrics['updates'])} updates, not one batch per step")
    return chunk / best, first_s


def table(rows, header: str) -> str:
    """The markdown page: a header line, then one row per measurement with speed-up and efficiency
    against the one-device row of its mode."""
    base = {r["mode"]: r["env_sps"] for r in rows if r["devices"] == 1}
    lines = [header, "", "| mode | devices | envs | batch | env-steps/s | speed-up | efficiency |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        one = base.get(r["mode"])
        speed = f"{r['env_sps'] / one:.2f}" if one else "-"
        eff = f"{r['env_sps'] / (one * r['devices']):.2f}" if one else "-"
        lines.append(f"| {r['mode']} | {r['devices']} | {r['num_envs']} | {r['batch_size']} | "
                     f"{r['env_sps']:,.0f} | {speed} | {eff} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="cheetah_run")
    p.add_argument("--agent", default="sac")
    p.add_argument("--preset", default="cpu")
    p.add_argument("--devices", type=int, nargs="+", default=None, help="device counts (default: 1, 2, 4, ... all)")
    p.add_argument("--envs-per-device", type=int, default=256, help="weak scaling: envs on each device")
    p.add_argument("--total-envs", type=int, default=1024, help="strong scaling: envs over all devices")
    p.add_argument("--batch-per-device", type=int, default=None,
                   help="weak scaling: update batch on each device (default: the preset's batch)")
    p.add_argument("--total-batch", type=int, default=None,
                   help="strong scaling: update batch over all devices (default: the preset's batch)")
    p.add_argument("--steps", type=int, default=50, help="vectorised steps per timed chunk")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default=None, help="write the markdown table here (it is always printed)")
    args, rest = p.parse_known_args(argv)
    overrides = parse_overrides(rest)
    available = jax.local_device_count()
    devices = args.devices or [d for d in (1, 2, 4, 8, 16, 32) if d <= available]
    if max(devices) > available or min(devices) < 1:
        raise SystemExit(f"error: --devices {' '.join(map(str, devices))}: valid choices are 1 to the "
                         f"{available} local devices")
    try:
        run = resolve(args.env, args.agent, 0, overrides, profile=args.preset)
    except ConfigError as e:
        raise SystemExit(f"error: {e}") from None
    action_repeat = env_spec(run.env, **run.env_options).action_repeat
    preset_batch = agents.get(args.agent).batch_size(run.agent_config)
    rows, measured = [], {}
    for mode, d, num_envs, batch in settings(devices, args.envs_per_device, args.total_envs,
                                             args.batch_per_device or preset_batch, args.total_batch or preset_batch):
        if (d, num_envs, batch) not in measured:  # weak and strong share a setting where their sizes agree
            try:
                measured[d, num_envs, batch] = chunk_rate(args.env, args.agent, overrides, args.preset, action_repeat,
                                                          d, num_envs, batch, args.steps, args.repeats)
            except ConfigError as e:
                raise SystemExit(f"error: {mode} scaling on {d} devices: {e}") from None
        sps, first_s = measured[d, num_envs, batch]
        rows.append(dict(mode=mode, devices=d, num_envs=num_envs, batch_size=batch, env_sps=sps, first_chunk_s=first_s))
        print(json.dumps(rows[-1]), flush=True)
    header = (f"{args.agent} on {args.env}, {jax.devices()[0].device_kind} x {max(devices)} "
              f"({jax.default_backend()}), preset {args.preset}, {run.train.updates_per_step} update(s) per "
              f"vectorised step, {args.steps} steps per chunk, best of {args.repeats}")
    text = table(rows, header)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    return rows


if __name__ == "__main__":
    main()
