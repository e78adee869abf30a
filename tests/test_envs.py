"""Env contract: shapes, dtypes, fresh auto-reset, truncation and termination flags."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs


def _leaves_sig(tree):
    return [(x.shape, x.dtype, getattr(x, "weak_type", False)) for x in jax.tree.leaves(tree)]


def test_registry_lists_and_rejects():
    assert "cartpole_swingup" in envs.names() and "cheetah_run" in envs.names()
    with pytest.raises(ValueError, match="unknown env 'nope'.*valid envs: .*cartpole_swingup"):
        envs.make("nope")
    with pytest.raises(ValueError, match="unknown option env.bogus.*valid options"):
        envs.make("toy_point", bogus=1)


@pytest.fixture(scope="module")
def cartpole():
    """One env and one compiled reset/step pair (3 envs), shared by the tests below."""
    env = envs.make("cartpole_swingup", action_repeat=4, episode_steps=40)
    return env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))


def test_locomotion_contract(cartpole):
    env, reset, step = cartpole
    spec = envs.spec(env)
    assert spec.obs.shape == (5,) and spec.obs.dtype == jnp.float32
    assert spec.action_size == 1 and spec.episode_length == 10 and spec.action_repeat == 4
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    s0 = reset(keys)
    s1 = step(s0, jnp.zeros((3, 1)))
    # Identical pytree structure, shapes, dtypes and weak types after reset and step: a valid scan carry.
    assert jax.tree.structure(s0) == jax.tree.structure(s1)
    assert _leaves_sig(s0) == _leaves_sig(s1)
    assert s0.obs.dtype == jnp.float32 and s0.obs.shape == (3, 5)
    np.testing.assert_array_equal(s0.info["first"], 1.0)
    np.testing.assert_array_equal(s1.info["first"], 0.0)


def test_truncation_then_fresh_reset(cartpole):
    env, reset, step = cartpole
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    s = reset(keys)
    first_obs = [np.asarray(s.obs)]
    dones, truncs, firsts = [], [], []
    for _ in range(22):
        s = step(s, jnp.zeros((3, 1)))
        dones.append(np.asarray(s.done)); truncs.append(np.asarray(s.info["truncation"]))
        firsts.append(np.asarray(s.info["first"]))
        if firsts[-1].all():
            first_obs.append(np.asarray(s.obs))
    dones, truncs, firsts = map(np.stack, (dones, truncs, firsts))
    # 10 agent steps per episode: the 10th step is done + truncated, the next is a fresh reset.
    assert dones[9].all() and truncs[9].all() and not dones[:9].any()
    assert firsts[10].all() and not dones[10].any() and dones[20].all()
    assert step._cache_size() == 1
    # Each reset draws a new random initial state (not a cached one).
    assert len(first_obs) == 3
    assert not np.allclose(first_obs[0], first_obs[1]) and not np.allclose(first_obs[1], first_obs[2])


def test_termination_is_not_truncation():
    env = envs.make("toy_point", episode_length=100)
    s = env.reset(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    for t in range(100):
        s = step(s, jnp.ones(1))
        if s.done:
            break
    assert s.done == 1.0 and s.info["truncation"] == 0.0 and t < 99
    s = step(s, jnp.ones(1))
    assert s.info["first"] == 1.0 and s.reward == 0.0


def test_action_repeat_sums_rewards():
    env1 = envs.make("toy_point", episode_length=100, action_repeat=1)
    env3 = envs.make("toy_point", episode_length=100, action_repeat=3)
    key = jax.random.PRNGKey(3)
    a, b = env1.reset(key), env3.reset(key)
    total = 0.0
    for _ in range(3):
        a = env1.step(a, jnp.full(1, 0.3))
        total += float(a.reward)
    b = env3.step(b, jnp.full(1, 0.3))
    np.testing.assert_allclose(b.reward, total, rtol=1e-5)
    np.testing.assert_allclose(b.obs, a.obs, rtol=1e-5)


def test_step_batch_equals_vmapped_step():
    """The batched auto-reset (resets only when some env is done) gives vmap(step)'s states."""
    env = envs.make("toy_point", episode_length=7)
    keys = jax.random.split(jax.random.PRNGKey(5), 4)
    s_vmap = s_batch = jax.vmap(env.reset)(keys)
    vstep, bstep = jax.jit(jax.vmap(env.step)), jax.jit(envs.batch_step(env))
    rng = np.random.default_rng(0)
    firsts = []
    for _ in range(20):
        # Different actions per env: toy_point terminates at the goal, so episodes end at different steps.
        a = jnp.asarray(rng.uniform(-1, 1, (4, env.action_size)), jnp.float32)
        s_vmap, s_batch = vstep(s_vmap, a), bstep(s_batch, a)
        jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-6), s_vmap, s_batch)
        firsts.append(np.asarray(s_batch.info["first"]))
    firsts = np.stack(firsts)
    assert firsts.any() and not firsts.all(axis=0).any()  # resets happened, on some steps only
    assert bstep._cache_size() == 1


def test_batch_step_under_seed_vmap_keeps_the_reset_branch():
    """Vmapped over seeds, batch_step equals stepping each seed alone, and the reset stays a `cond`."""
    env = envs.make("toy_point", episode_length=5)
    seeds, n = 3, 4
    keys = jax.random.split(jax.random.PRNGKey(2), seeds * n).reshape(seeds, n, 2)
    states = jax.vmap(jax.vmap(env.reset))(keys)
    bstep = envs.batch_step(env)
    sweep = jax.jit(jax.vmap(bstep))
    rng = np.random.default_rng(1)
    for _ in range(12):
        a = jnp.asarray(rng.uniform(-1, 1, (seeds, n, env.action_size)), jnp.float32)
        alone = [bstep(jax.tree.map(lambda x: x[i], states), a[i]) for i in range(seeds)]
        states = sweep(states, a)
        for i in range(seeds):
            jax.tree.map(lambda x, y: np.testing.assert_allclose(x[i], y, rtol=1e-6, atol=1e-6), states, alone[i])
    assert states.info["first"].any()
    # Two nested vmaps too; the jaxpr keeps a cond (a plain vmap would lower it to a select).
    nested = jax.make_jaxpr(jax.vmap(jax.vmap(bstep)))(jax.tree.map(lambda x: x[None], states), a[None])
    assert "cond[" in str(nested)
    assert "cond[" not in str(jax.make_jaxpr(jax.vmap(jax.vmap(env.step)))(states, a))
