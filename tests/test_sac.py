"""SAC: critic loss falls on a fixed batch; the temperature moves toward the target entropy."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import envs
from jaxrl_stack.agents import sac

SPEC = envs.EnvSpec(obs=jax.ShapeDtypeStruct((3,), jnp.float32), action_size=2, episode_length=10, action_repeat=1)


def _batch(key, n=64):
    k1, k2, k3 = jax.random.split(key, 3)
    obs = jax.random.normal(k1, (2, n, 3))
    return dict(obs=obs, action=jax.random.uniform(k2, (2, n, 2), minval=-1, maxval=1),
                reward=jnp.stack([jnp.zeros(n), obs[0, :, 0]]), terminal=jnp.zeros((2, n)),
                first=jnp.zeros((2, n)), mask=jnp.ones((2, n)))


def test_act_shapes_and_bounds():
    cfg = sac.Config(hidden=(32, 32))
    state = sac.init(jax.random.PRNGKey(0), SPEC, cfg)
    obs = jax.random.normal(jax.random.PRNGKey(1), (5, 3)) * 10
    for explore in (True, False):
        a, carry = sac.act(state, sac.init_carry(state, 5), obs, jnp.zeros(5), jax.random.PRNGKey(2), explore)
        assert a.shape == (5, 2) and a.dtype == jnp.float32 and carry == ()
        assert np.all(np.abs(a) <= 1)
    a1, _ = sac.act(state, (), obs, jnp.zeros(5), jax.random.PRNGKey(3), False)
    a2, _ = sac.act(state, (), obs, jnp.zeros(5), jax.random.PRNGKey(4), False)
    np.testing.assert_array_equal(a1, a2)  # evaluation uses the mean action


def test_critic_loss_falls_on_fixed_batch():
    cfg = sac.Config(hidden=(64, 64), lr=1e-3)
    state = sac.init(jax.random.PRNGKey(0), SPEC, cfg)
    batch = _batch(jax.random.PRNGKey(1))
    update = jax.jit(sac.update)
    losses = []
    for i in range(200):
        state, m = update(state, batch, jax.random.PRNGKey(i))
        losses.append(float(m["critic_loss"]))
    assert np.mean(losses[-20:]) < 0.2 * np.mean(losses[:5])
    assert update._cache_size() == 1


def test_masked_transitions_do_not_count():
    cfg = sac.Config(hidden=(32,))
    state = sac.init(jax.random.PRNGKey(0), SPEC, cfg)
    batch = _batch(jax.random.PRNGKey(1))
    masked = dict(batch, mask=batch["mask"].at[1, 32:].set(0.0))
    poisoned = dict(masked, reward=masked["reward"].at[1, 32:].set(1e6))
    l1, _ = sac.critic_loss(state.critic, state, sac._transitions(masked), jax.random.PRNGKey(0))
    l2, _ = sac.critic_loss(state.critic, state, sac._transitions(poisoned), jax.random.PRNGKey(0))
    np.testing.assert_allclose(l1, l2, rtol=1e-6)


def test_temperature_moves_toward_target_entropy():
    # Entropy of the initial policy (std ~ e^-1.5 per dim) is far above -|A|: alpha must fall.
    cfg = sac.Config(hidden=(32,), lr=3e-3, init_alpha=1.0)
    state = sac.init(jax.random.PRNGKey(0), SPEC, cfg)
    batch = _batch(jax.random.PRNGKey(1))
    update = jax.jit(sac.update)
    for i in range(50):
        state, m = update(state, batch, jax.random.PRNGKey(i))
    assert float(m["entropy"]) > -SPEC.action_size
    assert float(m["alpha"]) < 0.95
    # With a target entropy far above the policy's, alpha must rise instead.
    hi = sac.init(jax.random.PRNGKey(0), SPEC, dataclasses.replace(cfg, target_entropy_scale=-20.0))
    for i in range(50):
        hi, m = update(hi, batch, jax.random.PRNGKey(i))
    assert float(m["alpha"]) > 1.05
