"""TD-MPC: the planner on an analytic model, TOLD learning, tracing, warm starts and shapes."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.core import EnvSpec
from jaxrl_stack.agents import tdmpc

OBS, ACT = 4, 2
SPEC = EnvSpec(obs=jax.ShapeDtypeStruct((OBS,), jnp.float32), action_size=ACT, episode_length=50, action_repeat=1)
SMALL = tdmpc.Config(horizon=3, iterations=3, num_samples=32, num_elites=8, mixture_coef=0.25, batch_size=16,
                     latent_dim=8, enc_dim=32, mlp_dim=32)
N = 3  # envs in every act call, so that all tests share one compilation
TRACES = {"act": 0, "eval": 0, "update": 0}


def _counted(name, fn):
    def wrapped(*args):
        TRACES[name] += 1
        return fn(*args)
    return wrapped


ACT_EXPLORE = jax.jit(_counted("act", lambda s, c, o, f, k: tdmpc.act(s, c, o, f, k, True)))
ACT_EVAL = jax.jit(_counted("eval", lambda s, c, o, f, k: tdmpc.act(s, c, o, f, k, False)))
UPDATE = jax.jit(_counted("update", tdmpc.update))


# A point mass moved by velocity commands: z' = z + 0.5 a, reward -20 |z'|^2, so the best first
# action drives z to the origin at once: a* = clip(-2 z, -1, 1) in each coordinate.
Z = jnp.array([[0.2, -0.3], [3.0, -2.0], [0.45, 0.0], [-0.1, 1.0]])
OPTIMUM = jnp.clip(-2.0 * Z, -1.0, 1.0)


def point_mass(z, a):
    z_next = z + 0.5 * a
    return z_next, -20.0 * jnp.sum(z_next ** 2, -1)


def zero_value(z, key):
    return jnp.zeros(z.shape[:-1])


def zero_policy(z, key):
    return jnp.zeros(z.shape[:-1] + (2,))


def optimal_policy(z, key):
    return jnp.clip(-2.0 * z, -1.0, 1.0)


def _plan(config, policy, key=0):
    init_mean = jnp.zeros((Z.shape[0], config.horizon, 2))
    fn = jax.jit(lambda k: tdmpc.plan(config, Z, init_mean, config.min_std, k, point_mass, zero_value, policy))
    return fn(jax.random.PRNGKey(key))


def test_planner_finds_point_mass_optimum():
    config = tdmpc.Config(iterations=30)
    mean, std, elites, score = _plan(config, zero_policy)
    np.testing.assert_allclose(mean[:, 0], OPTIMUM, atol=0.06)
    assert mean.shape == (4, 5, 2) and std.shape == (4, 5, 2)
    assert elites.shape == (4, 64, 5, 2) and score.shape == (4, 64)
    np.testing.assert_allclose(score.sum(-1), 1.0, rtol=1e-5)


def test_planner_uses_policy_rollouts():
    # With the default 6 iterations the Gaussian samples alone stop short; good policy roll-outs win.
    mean, *_ = _plan(tdmpc.Config(), optimal_policy)
    np.testing.assert_allclose(mean[:, 0], OPTIMUM, atol=0.03)


def _fixed_batch(key, length, batch):
    """Sequences from a linear system with reward = first obs coordinate; one sequence cut by the mask."""
    k_obs, k_act = jax.random.split(key)
    obs0 = jax.random.normal(k_obs, (batch, OBS))
    actions = jax.random.uniform(k_act, (length, batch, ACT), minval=-1, maxval=1)
    obs = [obs0]
    for t in range(length - 1):
        obs.append(0.9 * obs[-1] + 0.3 * jnp.pad(actions[t], ((0, 0), (0, OBS - ACT))))
    obs = jnp.stack(obs)
    reward = jnp.concatenate([jnp.zeros((1, batch)), obs[1:, :, 0]], 0)
    mask = jnp.ones((length, batch)).at[2:, 0].set(0.0)
    return dict(obs=obs, action=actions, reward=reward, terminal=jnp.zeros((length, batch)),
                first=jnp.zeros((length, batch)), mask=mask)


def test_told_losses_fall_on_fixed_batch():
    state = tdmpc.init(jax.random.PRNGKey(0), SPEC, SMALL)
    batch = _fixed_batch(jax.random.PRNGKey(1), tdmpc.sequence_length(SMALL), SMALL.batch_size)
    history = []
    for i in range(150):
        state, metrics = UPDATE(state, batch, jax.random.PRNGKey(i))
        history.append(jax.device_get(metrics))
    first, last = history[0], history[-1]
    assert last["reward_loss"] < 0.2 * first["reward_loss"]
    assert last["total_loss"] < 0.5 * first["total_loss"]
    assert last["value_loss"] < first["value_loss"]
    assert all(np.isfinite(v) for m in history for v in m.values())
    assert int(state.step) == 150


def test_act_and_update_trace_once():
    state = tdmpc.init(jax.random.PRNGKey(0), SPEC, SMALL)
    carry = tdmpc.init_carry(state, N)
    batch = _fixed_batch(jax.random.PRNGKey(1), tdmpc.sequence_length(SMALL), SMALL.batch_size)
    for i in range(3):
        key = jax.random.PRNGKey(i)
        obs = jax.random.normal(key, (N, OBS))
        first = jnp.array([1.0, 0.0, float(i % 2)])
        _, carry = ACT_EXPLORE(state, carry, obs, first, key)
        _, carry = ACT_EVAL(state, carry, obs, first, key)
        state, _ = UPDATE(state, batch, key)
    assert TRACES == {"act": 1, "eval": 1, "update": 1}


def test_warm_start_resets_where_an_episode_ended():
    state = tdmpc.init(jax.random.PRNGKey(0), SPEC, SMALL)
    fresh = tdmpc.init_carry(state, N)
    stale = tdmpc.ActorCarry(mean=jnp.full_like(fresh.mean, 0.9))
    obs = jax.random.normal(jax.random.PRNGKey(1), (N, OBS))
    first = jnp.array([1.0, 0.0, 0.0])  # env 0 just reset, envs 1 and 2 are mid-episode
    key = jax.random.PRNGKey(2)
    a_fresh, c_fresh = ACT_EXPLORE(state, fresh, obs, first, key)
    a_stale, c_stale = ACT_EXPLORE(state, stale, obs, first, key)
    # Env 0 forgot the stale plan: same samples, same result as from a fresh carry.
    np.testing.assert_allclose(a_stale[0], a_fresh[0], atol=1e-6)
    np.testing.assert_allclose(c_stale.mean[0], c_fresh.mean[0], atol=1e-6)
    # Env 1 kept its (shifted) plan, so its plan differs.
    assert np.abs(np.asarray(c_stale.mean[1] - c_fresh.mean[1])).max() > 1e-3
    # During random warm-up (observe) the plan is shifted, and cleared where an episode starts.
    seen = tdmpc.observe(state, stale, obs, first, jnp.zeros((N, ACT)))
    np.testing.assert_allclose(seen.mean[0], 0.0)
    np.testing.assert_allclose(seen.mean[1, :-1], 0.9)
    np.testing.assert_allclose(seen.mean[1, -1], 0.0)


def test_output_shapes_and_ranges():
    state = tdmpc.init(jax.random.PRNGKey(0), SPEC, SMALL)
    assert tdmpc.sequence_length(SMALL) == SMALL.horizon + 1 and tdmpc.batch_size(SMALL) == SMALL.batch_size
    carry = tdmpc.init_carry(state, N)
    assert carry.mean.shape == (N, SMALL.horizon, ACT) and carry.mean.dtype == jnp.float32
    obs = 3.0 * jax.random.normal(jax.random.PRNGKey(1), (N, OBS))
    for act in (ACT_EXPLORE, ACT_EVAL):
        action, new = act(state, carry, obs, jnp.ones(N), jax.random.PRNGKey(2))
        assert action.shape == (N, ACT) and action.dtype == jnp.float32
        assert bool(jnp.all(jnp.abs(action) <= 1.0))
        assert jax.tree.map(lambda x: (x.shape, x.dtype), new) == jax.tree.map(lambda x: (x.shape, x.dtype), carry)
    batch = _fixed_batch(jax.random.PRNGKey(3), tdmpc.sequence_length(SMALL), SMALL.batch_size)
    new_state, metrics = UPDATE(state, batch, jax.random.PRNGKey(4))
    assert jax.tree.structure(new_state) == jax.tree.structure(state)
    for name, value in metrics.items():
        assert value.shape == () and value.dtype == jnp.float32, name


def test_policy_exploration_skips_the_planner():
    """plan_explore off: training acts with the policy prior plus the std floor's noise, keeps the warm
    start in step with episodes, and evaluation still plans."""
    config = tdmpc.Config(**{**SMALL.__dict__, "plan_explore": False})
    state = tdmpc.init(jax.random.PRNGKey(0), SPEC, config)
    world, policy = tdmpc.build_networks(config, SPEC)
    stale = tdmpc.ActorCarry(mean=jnp.full((N, config.horizon, ACT), 0.9))
    obs = jax.random.normal(jax.random.PRNGKey(1), (N, OBS))
    first = jnp.array([1.0, 0.0, 0.0])
    key = jax.random.PRNGKey(2)
    action, carry = jax.jit(lambda *a: tdmpc.act(*a, True))(state, stale, obs, first, key)
    prior = policy.apply(state.policy, world.apply(state.world, obs, method=tdmpc.World.encode))
    expected = jnp.clip(prior + config.std_start * jax.random.normal(key, prior.shape), -1.0, 1.0)
    np.testing.assert_allclose(action, expected, atol=1e-6)
    np.testing.assert_allclose(carry.mean[0], 0.0)
    np.testing.assert_allclose(carry.mean[1, :-1], 0.9)
    planned, _ = jax.jit(lambda *a: tdmpc.act(*a, False))(state, stale, obs, first, key)
    assert np.abs(np.asarray(planned - expected)).max() > 1e-3
    # eval_plan off: evaluation acts with the prior's mean, which is not the planner's mean.
    prior_state = tdmpc.init(jax.random.PRNGKey(0), SPEC, dataclasses.replace(config, eval_plan=False))
    greedy, carry = jax.jit(lambda *a: tdmpc.act(*a, False))(prior_state, stale, obs, first, key)
    np.testing.assert_allclose(greedy, jnp.clip(prior, -1.0, 1.0), atol=1e-6)
    np.testing.assert_allclose(carry.mean[0], 0.0)
    assert np.abs(np.asarray(planned - greedy)).max() > 1e-3


def test_prior_rollout_follows_the_policy_through_the_model():
    actions = tdmpc.prior_rollout(Z, lambda z: optimal_policy(z, None), lambda z, a: point_mass(z, a), 3)
    z, expected = Z, []
    for _ in range(3):
        a = optimal_policy(z, None)
        expected.append(a)
        z = point_mass(z, a)[0]
    np.testing.assert_allclose(actions, jnp.stack(expected, axis=1), atol=1e-6)


def test_planning_from_the_prior_stays_near_it():
    """plan_from_prior with a small init_std: one MPPI iteration searches around the prior's roll-out, so the
    planned action is the prior's to within that std; TD-MPC's warm start from zero with std 2 is not."""
    config = dataclasses.replace(SMALL, iterations=1, mixture_coef=0.0)
    near = dataclasses.replace(config, plan_from_prior=True, init_std=1e-3)
    obs = jax.random.normal(jax.random.PRNGKey(1), (N, OBS))
    first, key = jnp.ones(N), jax.random.PRNGKey(2)
    actions = {}
    for name, c in (("td-mpc", config), ("near", near)):
        state = tdmpc.init(jax.random.PRNGKey(0), SPEC, c)
        actions[name], _ = jax.jit(lambda *a: tdmpc.act(*a, False))(state, tdmpc.init_carry(state, N), obs, first, key)
    world, policy = tdmpc.build_networks(config, SPEC)
    prior = jnp.clip(policy.apply(state.policy, world.apply(state.world, obs, method=tdmpc.World.encode)), -1, 1)
    assert np.abs(np.asarray(actions["near"] - prior)).max() < 1e-2
    assert np.abs(np.asarray(actions["td-mpc"] - prior)).max() > 0.1


def test_tdmpc2_switches_share_the_code_path():
    config = tdmpc.Config(**{**SMALL.__dict__, "layer_norm_mish": True, "simnorm_dim": 4, "num_q": 5})
    state = tdmpc.init(jax.random.PRNGKey(0), SPEC, config)
    world, _ = tdmpc.build_networks(config, SPEC)
    z = world.apply(state.world, jnp.ones((3, OBS)), method=tdmpc.World.encode)
    np.testing.assert_allclose(z.reshape(3, -1, 4).sum(-1), 1.0, rtol=1e-5)  # SimNorm groups
    qs = world.apply(state.world, z, jnp.zeros((3, ACT)), method=tdmpc.World.q)
    assert qs.shape == (5, 3)
    batch = _fixed_batch(jax.random.PRNGKey(1), tdmpc.sequence_length(config), config.batch_size)
    state, metrics = jax.jit(tdmpc.update)(state, batch, jax.random.PRNGKey(2))
    assert all(np.isfinite(float(v)) for v in metrics.values())


def test_bad_config_names_the_value():
    with pytest.raises(ValueError, match="simnorm_dim"):
        tdmpc.init(jax.random.PRNGKey(0), SPEC, tdmpc.Config(latent_dim=50, simnorm_dim=8))
    with pytest.raises(ValueError, match="num_elites"):
        tdmpc.init(jax.random.PRNGKey(0), SPEC, tdmpc.Config(num_samples=8, num_elites=64))
    with pytest.raises(ValueError, match=r"agent.init_std=3.0 must be in \(0, agent.max_std=2.0\]"):
        tdmpc.init(jax.random.PRNGKey(0), SPEC, tdmpc.Config(init_std=3.0))
    pixels = EnvSpec(obs={"pixels": jax.ShapeDtypeStruct((64, 64, 3), jnp.uint8)}, action_size=ACT, episode_length=10,
                     action_repeat=1)
    with pytest.raises(ValueError, match="state observations"):
        tdmpc.init(jax.random.PRNGKey(0), pixels, SMALL)


@pytest.mark.parametrize("obs_norm", [True, False])
def test_obs_norm_makes_learning_and_planning_blind_to_the_observations_scale(obs_norm):
    """With obs_norm, an agent trained and acting on 10 obs + 3 is the agent trained and acting on obs:
    the standardised inputs are the same. Without it the two differ."""
    config = tdmpc.Config(**{**SMALL.__dict__, "obs_norm": obs_norm})
    batch = _fixed_batch(jax.random.PRNGKey(1), tdmpc.sequence_length(config), config.batch_size)
    scaled = dict(batch, obs=10.0 * batch["obs"] + 3.0)
    obs = jax.random.normal(jax.random.PRNGKey(5), (N, OBS))
    # Off, the config is SMALL's, so the module's compiled functions serve.
    update, act = (jax.jit(tdmpc.update), jax.jit(lambda *a: tdmpc.act(*a, False))) if obs_norm else (UPDATE, ACT_EVAL)
    plain = tdmpc.init(jax.random.PRNGKey(0), SPEC, config)
    moved = plain
    for i in range(3):
        plain, m_plain = update(plain, batch, jax.random.PRNGKey(i))
        moved, m_moved = update(moved, scaled, jax.random.PRNGKey(i))
    carry = tdmpc.init_carry(plain, N)
    a_plain, _ = act(plain, carry, obs, jnp.ones(N), jax.random.PRNGKey(7))
    a_moved, _ = act(moved, carry, 10.0 * obs + 3.0, jnp.ones(N), jax.random.PRNGKey(7))
    same = [np.allclose(x, y, rtol=1e-3, atol=1e-4) for x, y in
            zip(jax.tree.leaves(plain.world), jax.tree.leaves(moved.world))]
    if obs_norm:
        assert all(same)
        np.testing.assert_allclose(a_moved, a_plain, atol=1e-3)
        np.testing.assert_allclose(m_moved["total_loss"], m_plain["total_loss"], rtol=1e-3)
        np.testing.assert_allclose(moved.obs_stats["mean"], 10.0 * plain.obs_stats["mean"] + 3.0, rtol=1e-4)
    else:
        assert plain.obs_stats is None and not all(same)
        assert np.abs(np.asarray(a_moved - a_plain)).max() > 1e-2


def test_n_step_targets_sum_rewards_and_stop_at_the_episode_end():
    # Horizon 2, n 3: sequences of 5 rows. Column 0 stays in its episode; column 1 leaves it after row 3
    # (row 4 belongs to the next episode); column 2 ends with a terminal at row 2.
    config = tdmpc.Config(horizon=2, n_step=3, discount=0.5)
    reward = jnp.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0], [4.0, 4.0, 4.0], [8.0, 8.0, 8.0]])
    mask = jnp.ones((5, 3)).at[4, 1].set(0.0).at[3:, 2].set(0.0)
    terminal = jnp.zeros((5, 3)).at[2, 2].set(1.0)
    batch = dict(obs=jnp.arange(15.0).reshape(5, 3, 1), action=jnp.zeros((5, 3, 1)), reward=reward,
                 terminal=terminal, first=jnp.zeros((5, 3)), mask=mask)
    assert tdmpc.sequence_length(config) == 5
    seq = jax.device_get(tdmpc.sequences(batch, config))
    # t = 0 sums rows 1-3 wherever they are in the episode; t = 1 sums rows 2-4.
    np.testing.assert_allclose(seq["target_reward"], [[1 + 0.5 * 2 + 0.25 * 4, 1 + 0.5 * 2 + 0.25 * 4, 1 + 0.5 * 2],
                                                       [2 + 0.5 * 4 + 0.25 * 8, 2 + 0.5 * 4, 2.0]])
    # Bootstraps from the last row in the episode (row 3, 4 or 2), with no bootstrap after the terminal.
    np.testing.assert_array_equal(seq["target_row"] + 1, [[3, 3, 2], [4, 3, 2]])
    np.testing.assert_allclose(seq["target_discount"], [[0.125, 0.125, 0.0], [0.125, 0.25, 0.0]])
    # The model's own losses still read the first H transitions only.
    assert seq["next_obs"].shape == (2, 3, 1) and seq["weight"].shape == (2, 3)
    np.testing.assert_allclose(seq["reward"], reward[1:3])


def test_one_step_targets_are_tdmpcs_own():
    batch = _fixed_batch(jax.random.PRNGKey(4), tdmpc.sequence_length(SMALL), SMALL.batch_size)
    batch["terminal"] = batch["terminal"].at[2, 3].set(1.0)
    seq = jax.device_get(tdmpc.sequences(batch, SMALL))
    in_episode = np.asarray(batch["mask"][1:SMALL.horizon + 1]) > 0
    np.testing.assert_array_equal(seq["target_row"], np.broadcast_to(np.arange(SMALL.horizon)[:, None], in_episode.shape))
    np.testing.assert_allclose(seq["target_reward"][in_episode], np.asarray(batch["reward"][1:SMALL.horizon + 1])[in_episode])
    np.testing.assert_allclose(seq["target_discount"], SMALL.discount * (1 - np.asarray(batch["terminal"][1:SMALL.horizon + 1])))


def test_bad_n_step_is_refused_in_one_line():
    for bad in (0, -2, True, 1.5):
        with pytest.raises(ValueError, match=r"agent.n_step=.* valid choices: an integer >= 1"):
            tdmpc.init(jax.random.PRNGKey(0), SPEC, tdmpc.Config(n_step=bad))
