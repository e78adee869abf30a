"""Video of one evaluation episode of a trained agent, rendered by the project's ray-cast camera."""
from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np


def episode_states(env, module, agent_state, seed: int = 0, explore: bool = False):
    """Runs one episode with the deterministic policy; returns the env states [T, ...] up to its end."""
    spec_len = getattr(env, "episode_length", 1000)
    reset = jax.vmap(env.reset)
    import envs

    step = envs.batch_step(env)

    @jax.jit
    def run(key):
        k_env, key = jax.random.split(key)
        state = reset(k_env[None])
        carry = module.init_carry(agent_state, 1)

        def body(c, k):
            state, carry = c
            action, carry = module.act(agent_state, carry, state.obs, state.info["first"], k, explore)
            nxt = step(state, action)
            return (nxt, carry), state

        (last, _), states = jax.lax.scan(body, (state, carry), jax.random.split(key, spec_len))
        return jax.tree.map(lambda x: x[:, 0], states), jax.tree.map(lambda x: x[0], last)

    states, last = run(jax.random.PRNGKey(seed))
    done = np.asarray(states.done)
    end = int(np.argmax(done)) + 1 if done.any() else len(done)
    # The state after the last action shows the final frame of the episode.
    states = jax.tree.map(lambda xs, x: jnp.concatenate([xs[:end], x[None]]), states, last)
    return states


def record(env, module, agent_state, run_dir, size: int = 256, seed: int = 0) -> tuple[Path, dict]:
    """Writes run_dir/video.mp4 of the episode that starts from `seed`; returns its path and what the
    episode scored: {"return": ...}, and {"success": 0 or 1} on its last state where the env reports success."""
    from envs.video import write_video

    states = episode_states(env, module, agent_state, seed=seed)
    pixels = isinstance(states.obs, dict) and "pixels" in states.obs  # a pixel agent: its input beside the cameras
    path = write_video(Path(run_dir) / "video.mp4", env, states, height=size, observations=pixels)  # real time
    score = {"return": float(np.sum(np.asarray(states.reward)[1:]))}  # the rewards of the steps taken
    if "success" in states.metrics:
        score["success"] = float(np.asarray(states.metrics["success"])[-1])
    return path, score
