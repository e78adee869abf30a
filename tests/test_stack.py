"""Stacking task: oracle success, reward stages, gripper kinematics, rest stability, reset, options.

CPU-sized: everything below shares one compiled rollout (32 envs x 400 steps,
vmapped and scanned), whose per-env policy is either the oracle or a given
open-loop action sequence.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.stack import layout as L
from envs.stack import scene
from envs.stack.oracle import policy
from envs.stack.task import StackEnv

NUM_ENVS = 32
STEPS = 400


@functools.lru_cache(maxsize=None)
def _env():
    return StackEnv(triplet=1)


@functools.lru_cache(maxsize=None)
def _rollout_fn():
    env = _env()

    @jax.jit
    def rollout(keys, actions, use_oracle):
        """keys [N]; actions [T, N, 5] (used where use_oracle[n] == 0)."""
        start = jax.vmap(env.reset)(keys)

        def body(s, a):
            a = jnp.where(use_oracle[:, None] > 0, jax.vmap(policy)(s.obs), a)
            s = jax.vmap(env.step)(s, a)
            return s, (s.obs, s.reward, s.metrics)

        _, (obs, reward, metrics) = jax.lax.scan(body, start, actions)
        return start.obs, obs, reward, metrics

    return rollout


@functools.lru_cache(maxsize=None)
def _results():
    """Envs 0-31 run the oracle in one call; a second call runs the scripted tests."""
    keys = jax.random.split(jax.random.PRNGKey(0), NUM_ENVS)
    zeros = jnp.zeros((STEPS, NUM_ENVS, 5)).at[..., 4].set(-1.0)
    oracle = jax.device_get(_rollout_fn()(keys, zeros, jnp.ones(NUM_ENVS)))

    # Scripted: envs 0-7 hold still (objects at rest); envs 8-15 move the gripper
    # with constant velocities for 20 steps, then hold.
    commands = np.zeros((STEPS, NUM_ENVS, 5), np.float32)
    commands[..., 4] = -1.0
    rng = np.random.default_rng(0)
    vel = rng.uniform(-1, 1, (8, 4)).astype(np.float32) * 0.9
    vel[:, 2] = np.abs(vel[:, 2])  # upwards: stay clear of the objects
    commands[:20, 8:16, :4] = vel
    keys2 = jax.random.split(jax.random.PRNGKey(1), NUM_ENVS)
    scripted = jax.device_get(_rollout_fn()(keys2, jnp.asarray(commands), jnp.zeros(NUM_ENVS)))
    return oracle, scripted, vel


def test_oracle_succeeds_on_triplet_1():
    (_, obs, reward, metrics), _, _ = _results()
    success = metrics["success"][-1]  # at the end of the episode
    assert success.mean() >= 0.8, f"oracle success {success.mean():.2f} on {NUM_ENVS} resets"
    assert np.all((reward >= 0) & (reward <= 1))
    assert np.all(np.isfinite(obs))


def test_oracle_passes_reward_stages_in_order():
    (_, _, reward, metrics), _, _ = _results()
    stage = metrics["stage"]  # [T, N]
    ok = 0
    for n in np.flatnonzero(metrics["success"][-1] > 0):
        first = [np.argmax(stage[:, n] >= k) if np.any(stage[:, n] >= k) else None for k in range(5)]
        exact = [np.argmax(stage[:, n] == k) if np.any(stage[:, n] == k) else None for k in (1, 2, 4)]
        assert None not in exact, f"env {n}: stages seen {sorted(set(stage[:, n]))}"
        assert exact[0] < exact[1] < exact[2], f"env {n}: first lift/hover/retreat at {exact}"
        assert first == sorted(first)
        # The staged reward only climbs stage by stage: it is 1/5 * (stage + r) in its band.
        assert np.all(reward[:, n] <= (stage[:, n] + 1) / 5 + 1e-6)
        assert np.all(reward[:, n] >= stage[:, n] / 5 - 1e-6)
        ok += 1
    assert ok > 0


def test_velocity_commands_move_gripper_by_commanded_amount():
    _, (start, obs, _, _), vel = _results()
    env_ids = np.arange(8, 16)
    expected = vel[:, :3] * scene.MAX_SPEED * scene.CONTROL_DT * 20
    goal = np.clip(start[env_ids, 0:3] + expected, scene.WORKSPACE_LO, scene.WORKSPACE_HI)
    moved = obs[-1, env_ids, 0:3]
    np.testing.assert_allclose(moved, goal, atol=1.5e-3)
    yaw0 = np.arctan2(start[env_ids, L.YAW_SIN], start[env_ids, L.YAW_COS])
    yaw1 = np.arctan2(obs[-1, env_ids, L.YAW_SIN], obs[-1, env_ids, L.YAW_COS])
    expected_yaw = vel[:, 3] * scene.MAX_YAW_RATE * scene.CONTROL_DT * 20
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw1 - yaw0))), expected_yaw, atol=0.02)
    # Midway (step 10) the TCP is on its way at the commanded speed, lagging by a few mm.
    mid = obs[9, env_ids, 0:3] - start[env_ids, 0:3]
    inside = np.all((goal > scene.WORKSPACE_LO + 0.01) & (goal < scene.WORKSPACE_HI - 0.01), axis=1)
    np.testing.assert_allclose(mid[inside], expected[inside] / 2, atol=5e-3)


def test_objects_at_rest_stay_at_rest():
    _, (start, obs, _, metrics), _ = _results()
    env_ids = np.arange(0, 8)
    for block in (L.RED, L.GREEN, L.BLUE):
        pos0 = start[env_ids, block:block + 3]
        pos = obs[:, env_ids, block:block + 3]  # [T, 8, 3]
        drift = np.linalg.norm(pos - pos0[None], axis=-1).max()
        assert drift < 1e-3, f"object block {block} drifted {drift * 1000:.2f} mm"
        speed = np.abs(obs[-1, env_ids, block + 7:block + 13]).max()
        assert speed < 0.02
    assert np.all(metrics["success"][:, env_ids] == 0)


def test_reset_deterministic_per_key_and_varied_across_keys():
    env = envs.make("stack")
    reset = jax.jit(env.reset)
    a = reset(jax.random.PRNGKey(3))
    b = reset(jax.random.PRNGKey(3))
    c = reset(jax.random.PRNGKey(4))
    np.testing.assert_array_equal(a.obs, b.obs)
    np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
    assert np.abs(np.asarray(a.obs) - np.asarray(c.obs)).max() > 1e-3
    assert a.obs.shape == (L.OBS_SIZE,) and a.obs.dtype == jnp.float32
    assert set(a.metrics) == set(L.METRICS)
    assert all(v.dtype == jnp.float32 and v.shape == () for v in a.metrics.values())
    # Same pytree structure, shapes and dtypes after a step as after reset.
    s = jax.eval_shape(env.step, a, jnp.zeros(5))
    same = jax.tree.map(lambda x, y: x.shape == y.shape and x.dtype == y.dtype, s, jax.eval_shape(lambda: a))
    assert all(jax.tree.leaves(same))


@pytest.mark.parametrize("options, bad", [
    ({"triplet": 6}, "6"), ({"triplet": 0}, "0"), ({"episode_steps": 0}, "0"),
    ({"sparse": "yes"}, "yes"), ({"bogus": 1}, "bogus"),
])
def test_bad_options_raise(options, bad):
    with pytest.raises(ValueError, match=bad) as err:
        envs.make("stack", **options)
    assert len(str(err.value).splitlines()) == 1
    assert "valid" in str(err.value)


def test_oracle_agent_contract():
    from jaxrl_stack import agents

    oracle = agents.get("oracle")
    env = envs.make("stack")
    spec = envs.spec(env)
    state = oracle.init(jax.random.PRNGKey(0), spec, oracle.Config())
    carry = oracle.init_carry(state, 2)
    obs = jnp.stack([env.reset(jax.random.PRNGKey(i)).obs for i in range(2)])
    action, carry = oracle.act(state, carry, obs, jnp.ones(2), jax.random.PRNGKey(1), False)
    assert action.shape == (2, 5) and bool(jnp.all(jnp.abs(action) <= 1))
    state, metrics = oracle.update(state, None, jax.random.PRNGKey(2))
    assert metrics == {} and oracle.sequence_length(oracle.Config()) >= 1 and oracle.batch_size(oracle.Config()) >= 1
