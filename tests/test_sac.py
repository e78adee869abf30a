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
        a, carry = sac.act(state, sac.AGENT.init_carry(state, 5), obs, jnp.zeros(5), jax.random.PRNGKey(2), explore)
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
    l1, _ = sac.critic_loss(state.critic, state, sac.transitions(masked, 0.99), jax.random.PRNGKey(0))
    l2, _ = sac.critic_loss(state.critic, state, sac.transitions(poisoned, 0.99), jax.random.PRNGKey(0))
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


def test_n_step_target_on_a_hand_built_sequence():
    # Two sequences of 3 steps (n_step = 3, L = 4). The first stays in one episode and was truncated
    # nowhere: bootstrap from obs[3] with gamma^3. The second leaves its episode after row 2, where
    # the episode terminated: rewards of rows 1-2 only, and no bootstrap.
    g = 0.9
    obs = jnp.arange(8, dtype=jnp.float32).reshape(4, 2, 1) * jnp.ones((1, 1, 3))
    batch = dict(obs=obs, action=jnp.zeros((4, 2, 2)),
                 reward=jnp.array([[9.0, 9.0], [1.0, 1.0], [2.0, 2.0], [4.0, 100.0]]),
                 terminal=jnp.array([[0.0, 0.0], [0.0, 0.0], [0.0, 1.0], [0.0, 0.0]]),
                 first=jnp.array([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 1.0]]),
                 mask=jnp.array([[1.0, 1.0], [1.0, 1.0], [1.0, 1.0], [1.0, 0.0]]))
    tr = sac.transitions(batch, g)
    np.testing.assert_allclose(tr["reward"], [1 + g * 2 + g * g * 4, 1 + g * 2], rtol=1e-6)
    np.testing.assert_allclose(tr["discount"], [g ** 3, 0.0], rtol=1e-6)
    np.testing.assert_allclose(tr["next_obs"][:, 0], [obs[3, 0, 0], obs[2, 1, 0]])
    np.testing.assert_allclose(tr["weight"], [1.0, 1.0])
    # One step: the usual SAC target, whatever the rows beyond the first transition hold.
    one = sac.transitions(jax.tree.map(lambda x: x[:2], batch), g)
    np.testing.assert_allclose(one["reward"], [1.0, 1.0])
    np.testing.assert_allclose(one["discount"], [g, g], rtol=1e-6)
    assert sac.sequence_length(sac.Config(n_step=3)) == 4


def test_bad_n_step_is_refused():
    import pytest

    with pytest.raises(ValueError, match="agent.n_step=0"):
        sac.Config(n_step=0)


def test_obs_norm_tracks_the_weighted_batch_statistics():
    cfg = sac.Config(hidden=(16,), obs_norm=True)
    state = sac.init(jax.random.PRNGKey(0), SPEC, cfg)
    rows = []
    update = jax.jit(sac.update)
    for i in range(3):
        batch = _batch(jax.random.PRNGKey(10 + i))
        batch = dict(batch, obs=batch["obs"] * 3.0 + 5.0, mask=batch["mask"].at[:, :16].set(0.0))
        state, _ = update(state, batch, jax.random.PRNGKey(i))
        rows.append(np.asarray(batch["obs"][0, 16:]))  # rows whose weight is 0 must not count
    seen = np.concatenate(rows)
    np.testing.assert_allclose(state.obs_stats["mean"], seen.mean(0), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(state.obs_stats["var"], seen.var(0), rtol=1e-3)
    z = sac.normalize(state.obs_stats, jnp.asarray(seen))
    np.testing.assert_allclose(np.asarray(z).mean(0), 0.0, atol=1e-3)
    # The policy acts on the standardised obs: moving the statistics changes the action.
    obs = jnp.asarray(seen[:4])
    a1, _ = sac.act(state, (), obs, jnp.zeros(4), jax.random.PRNGKey(0), False)
    moved = state.replace(obs_stats=dict(state.obs_stats, mean=state.obs_stats["mean"] + 3.0))
    a2, _ = sac.act(moved, (), obs, jnp.zeros(4), jax.random.PRNGKey(0), False)
    assert not np.allclose(a1, a2)


def test_ignored_features_change_neither_updates_nor_actions():
    # Feature 2 is ignored: agents updated on batches that differ only there, and acting on such obs, are the
    # same agent; seeing every feature, they differ. With obs_norm its statistics are still kept.
    import pytest

    batch = _batch(jax.random.PRNGKey(1))
    noisy = dict(batch, obs=batch["obs"].at[..., 2].set(jax.random.normal(jax.random.PRNGKey(7), (2, 64)) * 50.0))
    for ignore, same in (((2,), True), ((), False)):
        cfg = sac.Config(hidden=(16,), obs_norm=True, ignore_obs=ignore)
        start = sac.init(jax.random.PRNGKey(0), SPEC, cfg)
        update = jax.jit(sac.update)
        a, b = start, start
        for i in range(3):
            a, _ = update(a, batch, jax.random.PRNGKey(i))
            b, _ = update(b, noisy, jax.random.PRNGKey(i))
        acts = [sac.act(s, (), o[0], jnp.zeros(64), jax.random.PRNGKey(0), False)[0]
                for s, o in ((a, batch["obs"]), (b, noisy["obs"]))]
        leaves = jax.tree.leaves((a.actor, a.critic)), jax.tree.leaves((b.actor, b.critic))
        assert all(np.allclose(x, y, atol=1e-6) for x, y in zip(*leaves)) == same, ignore
        assert np.allclose(acts[0], acts[1], atol=1e-6) == same, ignore
        assert not np.allclose(a.obs_stats["var"][2], b.obs_stats["var"][2])
    with pytest.raises(ValueError, match=r"agent.ignore_obs=\(1, 1\) is not valid"):
        sac.Config(ignore_obs=(1, 1))
    with pytest.raises(ValueError, match="indices below its 3 observation features"):
        sac.init(jax.random.PRNGKey(0), SPEC, sac.Config(ignore_obs=(3,)))


def test_widths_that_are_not_positive_integers_are_one_line_errors():
    import pytest

    from jaxrl_stack.config import ConfigError, resolve

    for option, bad in (("agent.critic_hidden", "wide"), ("agent.critic_hidden", "64,0"), ("agent.hidden", "x")):
        with pytest.raises(ConfigError, match=f"{option}") as e:  # a line before anything is built, not a traceback
            resolve("toy_point", "sac", 0, {option: bad}, profile=None)
        assert "\n" not in str(e.value)


def test_features_constant_in_training_are_held_at_their_mean():
    # Feature 2 is 0.5 in every training row. With constant_obs_std the trained agent acts the same whatever
    # feature 2 is later (it reads its training mean), but still follows feature 1, which varied; without the
    # option feature 2 moves its actions. On the training data itself the option changes nothing.
    import pytest

    batch = _batch(jax.random.PRNGKey(1))
    batch = dict(batch, obs=batch["obs"].at[..., 2].set(0.5))
    obs = batch["obs"][0]
    moved2, moved1 = obs.at[:, 2].set(5.0), obs.at[:, 1].add(2.0)
    agents = {}
    for std in (0.01, 0.0):
        state = sac.init(jax.random.PRNGKey(0), SPEC, sac.Config(hidden=(16,), obs_norm=True, constant_obs_std=std))
        for i in range(3):
            state, _ = jax.jit(sac.update)(state, batch, jax.random.PRNGKey(i))
        agents[std] = state
        act = [sac.act(state, (), o, jnp.zeros(64), jax.random.PRNGKey(0), False)[0] for o in (obs, moved2, moved1)]
        assert np.allclose(act[0], act[1], atol=1e-6) == (std > 0), std
        assert not np.allclose(act[0], act[2], atol=1e-3), std
    leaves = [jax.tree.leaves((a.actor, a.critic)) for a in agents.values()]
    assert all(np.allclose(x, y, atol=1e-6) for x, y in zip(*leaves))
    with pytest.raises(ValueError, match=r"agent.constant_obs_std=-1.0 is not valid"):
        sac.Config(obs_norm=True, constant_obs_std=-1.0)
    with pytest.raises(ValueError, match="needs agent.obs_norm=true"):
        sac.Config(constant_obs_std=0.01)


def test_stacked_critics_are_the_two_critics_with_their_parameters_stacked():
    # critic_stacked computes both Q MLPs as one vmapped MLP: with the two MLPs' parameters stacked
    # on a leading axis it gives the same (q1, q2), and its update moves both critics.
    from jaxrl_stack.agents import actor_critic as ac

    obs, action = jax.random.normal(jax.random.PRNGKey(0), (7, 3)), jnp.ones((7, 2)) * 0.3
    for layer_norm in (False, True):
        two = ac.TwinCritic((16, 8), layer_norm)
        stacked = ac.TwinCritic((16, 8), layer_norm, stacked=True)
        p = two.init(jax.random.PRNGKey(1), obs, action)["params"]
        joined = {"params": {"VmapMLP_0": jax.tree.map(lambda a, b: jnp.stack([a, b]), p["MLP_0"], p["MLP_1"])}}
        assert jax.tree.structure(joined) == jax.tree.structure(stacked.init(jax.random.PRNGKey(1), obs, action))
        for got, want in zip(stacked.apply(joined, obs, action), two.apply({"params": p}, obs, action)):
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
        q1, q2 = two.apply({"params": p}, obs, action)
        assert not np.allclose(q1, q2)  # two critics, not one

    cfg = sac.Config(hidden=(32, 32), critic_stacked=True)
    state = sac.init(jax.random.PRNGKey(0), SPEC, cfg)
    new, m = jax.jit(sac.update)(state, _batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2))
    moved = jax.tree.map(lambda a, b: np.abs(np.asarray(a) - np.asarray(b)).max(axis=tuple(range(1, a.ndim))),
                         new.critic, state.critic)
    assert all(np.all(d > 0) for d in jax.tree.leaves(moved))  # each of the two critics' every leaf
    assert np.isfinite(float(m["critic_loss"]))
