"""How much the scripted oracle's action changes when the positions it reads are off by a few millimetres.

A pixel policy trained by DAgger regresses onto the oracle's action at each replayed state, but sees the
state only through 64x64 images, where one pixel spans several millimetres of the workspace. The oracle is a
high-gain controller (it commands GAIN of the position error per control step, clipped to [-1, 1]), so
positions known only to within a pixel leave part of its labels unpredictable from the images. This script
puts a number on that part: it plays the oracle with DAgger's exploration noise on the stack task, and at
the states visited it compares the oracle's labels with those at the same states with every position read
(the TCP and the three objects, and the differences the observation derives from them) displaced by
Gaussian noise of each --sigmas-mm value. The squared error is summed over the five action dimensions, as
the DAgger agent's `imitation_loss` is, so the two read on one scale.

    python experiments/oracle_label_noise.py                      # triplet 1, 64 envs x 400 steps
    python experiments/oracle_label_noise.py --sigmas-mm 1 2 4 --envs 16
    python experiments/oracle_label_noise.py --play --axes x --sigmas-mm 4 8 16   # along the image columns

One JSON line per sigma: the mean summed squared error over the visited states, its part on the gripper
(action 4) alone, and the fraction of states whose gripper command changes sign.

--play also plays, for each sigma, the oracle acting on displaced positions (fresh noise at every step)
and the mean of its actions over --draws displacements, which approximates the best a regression onto the
labels can do from positions known to within sigma (the mean label given what is seen), and prints their
success rates from the task's own starts (a JSON line per sigma with "play").
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import jax
import jax.numpy as jnp

import envs
from envs.stack import layout as L
from envs.stack.oracle import policy


def episodes(triplet: int, num_envs: int, steps: int, act, seed: int):
    """Plays num_envs episodes of `steps` steps, each action act(obs [N, OBS_SIZE], key) -> [N, 5]; returns the
    observations acted on [steps * num_envs, OBS_SIZE] and the success rate on the last step."""
    env = envs.make("stack", triplet=triplet, episode_steps=steps)

    @jax.jit
    def run(key):
        k_reset, k_run = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k_reset, num_envs))

        def body(s, k):
            return envs.batch_step(env)(s, act(s.obs, k)), s.obs

        last, obs = jax.lax.scan(body, state, jax.random.split(k_run, steps))
        return obs.reshape(-1, obs.shape[-1]), last.metrics["success"].mean()

    return run(jax.random.PRNGKey(seed))


def visited_states(triplet: int, num_envs: int, steps: int, noise: float, seed: int):
    """Observations [steps * num_envs, OBS_SIZE] of the oracle acting with Gaussian action noise, and its success."""
    def act(obs, key):
        action = jax.vmap(policy)(obs)
        return jnp.clip(action + noise * jax.random.normal(key, action.shape), -1.0, 1.0)

    return episodes(triplet, num_envs, steps, act, seed)


def displaced(obs, sigma: float, key, axes: str = "xyz"):
    """obs with the TCP's and each object's position moved by N(0, sigma^2) along each of `axes` (world x,
    y, z), and the observation's derived differences (red - TCP, blue - red) recomputed from the moved
    positions."""
    along = jnp.array([a in axes for a in "xyz"], jnp.float32)
    parts = {"tcp": L.TCP, "red": slice(L.RED, L.RED + 3), "green": slice(L.GREEN, L.GREEN + 3),
             "blue": slice(L.BLUE, L.BLUE + 3)}
    keys = jax.random.split(key, len(parts))
    for k, where in zip(keys, parts.values()):
        obs = obs.at[:, where].add(sigma * along * jax.random.normal(k, (obs.shape[0], 3)))
    tcp, red, blue = obs[:, L.TCP], obs[:, parts["red"]], obs[:, parts["blue"]]
    return obs.at[:, L.RED_FROM_TCP].set(red - tcp).at[:, L.BLUE_FROM_RED].set(blue - red)


def play(triplet: int, num_envs: int, steps: int, sigma: float, draws: int, seed: int, axes: str = "xyz"):
    """Success on the last step of episodes in which the oracle acts on positions displaced by sigma,
    once (draws=1) or as the mean action over `draws` displacements."""
    def act(obs, key):
        return jnp.mean(jnp.stack([jax.vmap(policy)(displaced(obs, sigma, k, axes))
                                   for k in jax.random.split(key, draws)]), 0)

    return float(episodes(triplet, num_envs, steps, act, seed)[1])


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--triplet", type=int, default=1)
    p.add_argument("--envs", type=int, default=64, help="parallel episodes")
    p.add_argument("--steps", type=int, default=400, help="steps per episode (the task's 400)")
    p.add_argument("--noise", type=float, default=0.1, help="std of the action noise (the DAgger agent's default)")
    p.add_argument("--sigmas-mm", type=float, nargs="+", default=[0.5, 1.0, 2.0, 4.0, 8.0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--play", action="store_true", help="also play the oracle on displaced positions (see above)")
    p.add_argument("--draws", type=int, default=16, help="displacements averaged per action with --play")
    p.add_argument("--axes", default="xyz", help="the world axes displaced: any of x, y, z (the cameras look along +y, "
                   "so an image's columns run along x)")
    args = p.parse_args()
    if min(args.sigmas_mm) < 0 or args.envs < 1 or args.steps < 1 or args.draws < 1:
        raise SystemExit("error: --sigmas-mm must be >= 0, --envs, --steps and --draws >= 1")
    if not args.axes or set(args.axes) - set("xyz"):
        raise SystemExit(f"error: --axes {args.axes!r} is not valid; valid choices: one or more of x, y, z")
    t0 = time.perf_counter()
    obs, success = visited_states(args.triplet, args.envs, args.steps, args.noise, args.seed)
    labels = jax.vmap(policy)(obs)
    label_fn = jax.jit(lambda o: jax.vmap(policy)(o))
    for i, sigma in enumerate(args.sigmas_mm):
        moved = label_fn(displaced(obs, sigma / 1000.0, jax.random.PRNGKey(1000 + i), args.axes))
        err = jnp.sum((moved - labels) ** 2, -1)
        print(json.dumps(dict(
            triplet=args.triplet, states=int(obs.shape[0]), action_noise=args.noise, sigma_mm=sigma, axes=args.axes,
            label_sq_error=float(err.mean()), gripper_sq_error=float(jnp.mean((moved[:, 4] - labels[:, 4]) ** 2)),
            gripper_sign_flips=float(jnp.mean(jnp.sign(moved[:, 4]) != jnp.sign(labels[:, 4]))),
            oracle_success_with_noise=float(success), seconds=round(time.perf_counter() - t0, 1),
            device=jax.devices()[0].device_kind)), flush=True)
    for sigma in args.sigmas_mm if args.play else []:
        once = play(args.triplet, args.envs, args.steps, sigma / 1000.0, 1, args.seed, args.axes)
        mean = play(args.triplet, args.envs, args.steps, sigma / 1000.0, args.draws, args.seed, args.axes)
        print(json.dumps(dict(play=True, triplet=args.triplet, episodes=args.envs, sigma_mm=sigma, axes=args.axes,
                              success_one_draw=once, success_mean_of_draws=mean, draws=args.draws,
                              seconds=round(time.perf_counter() - t0, 1), device=jax.devices()[0].device_kind)),
              flush=True)


if __name__ == "__main__":
    main()
