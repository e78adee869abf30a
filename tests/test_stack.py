"""Stacking task: oracle success, reward stages, gripper kinematics, rest stability, reset, options,
the mixture of triplets (triplet 0) and the curriculum's starts.

CPU-sized: the triplet-1 tests share one compiled rollout (16 envs x 200
steps, vmapped and scanned), whose per-env policy is either the oracle or a
given open-loop action sequence; the triplet-0 tests share one short rollout
of the wrapped env (auto-reset included) with both curriculum starts on.
"""
from __future__ import annotations

import functools
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.stack import layout as L
from envs.stack import scene
from envs.stack.oracle import policy
from envs.stack.shapes import TRIPLETS
from envs.stack.task import HELD_DEPTH, PREGRASP_CLEARANCE, StackEnv

NUM_ENVS = 16
STEPS = 200  # the oracle stacks by about step 150


@functools.lru_cache(maxsize=None)
def _env():
    return StackEnv(triplet=1)


@functools.lru_cache(maxsize=None)
def _rollout_fn():
    env = _env()

    @functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 3})  # runs long: full opt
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
    """Envs 0-15 run the oracle in one call; a second call runs the scripted tests."""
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


@functools.lru_cache(maxsize=None)
def _default_env_and_reset():
    env = envs.make("stack")
    return env, jax.jit(env.reset)


def test_reset_deterministic_per_key_and_varied_across_keys():
    env, reset = _default_env_and_reset()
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
    ({"triplet": 6}, "6"), ({"triplet": -1}, "-1"), ({"episode_steps": 0}, "0"),
    ({"sparse": "yes"}, "yes"), ({"bogus": 1}, "bogus"),
    ({"pregrasp": 1.5}, "1.5"), ({"pregrasp": -0.1}, "-0.1"), ({"pregrasp": True}, "True"),
    ({"held": "half"}, "half"), ({"pregrasp": 0.7, "held": 0.4}, "0.4"),
    ({"above": 2}, "2"), ({"held": 0.5, "above": 0.6}, "above=0.6"),
    ({"fallen": 1.5}, "1.5"), ({"held": 0.5, "fallen": 0.6}, "fallen=0.6"),
])
def test_bad_options_raise(options, bad):
    with pytest.raises(ValueError, match=bad) as err:
        envs.make("stack", **options)
    assert len(str(err.value).splitlines()) == 1
    assert "valid" in str(err.value)


def test_oracle_agent_contract():
    from jaxrl_stack import agents

    oracle = agents.get("oracle")
    env, reset = _default_env_and_reset()
    spec = envs.spec(env)
    state = oracle.init(jax.random.PRNGKey(0), spec, oracle.Config())
    carry = oracle.init_carry(state, 2)
    obs = jnp.stack([reset(jax.random.PRNGKey(i)).obs for i in range(2)])
    action, carry = oracle.act(state, carry, obs, jnp.ones(2), jax.random.PRNGKey(1), False)
    assert action.shape == (2, 5) and bool(jnp.all(jnp.abs(action) <= 1))
    state, metrics = oracle.update(state, None, jax.random.PRNGKey(2))
    assert metrics == {} and oracle.sequence_length(oracle.Config()) >= 1 and oracle.batch_size(oracle.Config()) >= 1


# ---------------------------------------------------------------- triplet 0 and the curriculum
MIX_ENVS = 32
MIX_EPISODE = 24  # steps per episode: every env auto-resets at step MIX_EPISODE
MIX_STEPS = MIX_EPISODE + 2
PREGRASP, HELD, ABOVE = 0.4, 0.2, 0.2
OPEN_AT, RISE = 3, slice(12, 20)  # above starts: open the fingers from this step, then rise


@functools.lru_cache(maxsize=None)
def _mixture():
    """Triplet 0 with the three curriculum starts, 32 envs: close the fingers for 10 steps, lift for 10, then
    hold; envs that start with red over blue instead open the fingers from step OPEN_AT and rise during RISE."""
    env = envs.make("stack", triplet=0, pregrasp=PREGRASP, held=HELD, above=ABOVE, episode_steps=MIX_EPISODE)
    actions = np.zeros((MIX_STEPS, MIX_ENVS, 5), np.float32)
    actions[..., 4] = 1.0
    actions[10:20, :, 2] = 1.0
    release = actions.copy()
    release[OPEN_AT:, :, 4] = -1.0
    release[:, :, 2] = 0.0
    release[RISE, :, 2] = 1.0

    @functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})  # 26 steps: compile fast
    def rollout(keys, actions, release):
        start = jax.vmap(env.reset)(keys)
        over_blue = jnp.linalg.norm(start.obs[:, L.RED:L.RED + 2] - start.obs[:, L.BLUE:L.BLUE + 2], axis=1) < 1e-5

        def body(s, a):
            s = envs.batch_step(env)(s, jnp.where(over_blue[:, None], a[1], a[0]))
            return s, (s.obs, s.metrics, s.info["triplet"], s.info["first"])

        return start, jax.lax.scan(body, start, (actions, release))[1]

    start, (obs, metrics, triplet, first) = jax.device_get(
        rollout(jax.random.split(jax.random.PRNGKey(0), MIX_ENVS), jnp.asarray(actions), jnp.asarray(release)))
    return start, obs, metrics, triplet, first


def _half_extents(triplets):
    return np.array([[s.half_extents for s in TRIPLETS[int(t)].shapes] for t in triplets]).reshape(len(triplets), 9)


def _start_kinds(start):
    """Which envs start in the pregrasp, held and above poses, read off the physical state."""
    obs = start.obs
    red_half = obs[:, L.HALF_EXTENTS][:, :3]
    yaw = np.arctan2(obs[:, L.YAW_SIN], obs[:, L.YAW_COS])
    q = obs[:, L.RED + 3:L.RED + 7]
    red_yaw = np.arctan2(2 * (q[:, 1] * q[:, 2] + q[:, 0] * q[:, 3]), 1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2))
    aligned = np.abs(np.sin(red_yaw - yaw)) < 1e-3  # finger axis along red's grasp axis, mod pi
    centred = np.linalg.norm(obs[:, L.RED_FROM_TCP], axis=1) < 1e-3  # TCP at red's centre
    opening = obs[:, L.OPENING]
    pregrasp = aligned & centred & np.isclose(opening, 2 * (red_half[:, 0] + PREGRASP_CLEARANCE), atol=1e-5)
    grasp = aligned & centred & np.isclose(opening, 2 * (red_half[:, 0] - HELD_DEPTH), atol=1e-5)
    over_blue = np.linalg.norm(obs[:, L.RED:L.RED + 2] - obs[:, L.BLUE:L.BLUE + 2], axis=1) < 1e-5
    return pregrasp, grasp & ~over_blue, grasp & over_blue


def test_triplet_0_draws_every_triplet_and_redraws_per_episode():
    start, obs, _, triplet, first = _mixture()
    drawn = start.info["triplet"]
    assert set(drawn.tolist()) == {1, 2, 3, 4, 5}
    np.testing.assert_allclose(start.obs[:, L.HALF_EXTENTS], _half_extents(drawn), rtol=1e-6)
    # Auto-reset: the step after the last of an episode starts a new one, with a new draw.
    assert np.all(first[MIX_EPISODE] == 1) and np.all(first[:MIX_EPISODE] == 0)
    assert np.all(triplet[:MIX_EPISODE] == drawn[None])
    redrawn = triplet[MIX_EPISODE]
    assert set(redrawn.tolist()) == {1, 2, 3, 4, 5}
    assert np.mean(redrawn != drawn) > 0.5  # about 4 in 5 envs change triplet
    np.testing.assert_allclose(obs[MIX_EPISODE][:, L.HALF_EXTENTS], _half_extents(redrawn), rtol=1e-6)


def test_pregrasp_and_held_starts_grasp_and_lift():
    start, obs, metrics, _, _ = _mixture()
    pregrasp, held, above = _start_kinds(start)
    normal = ~pregrasp & ~held & ~above
    # Drawn with the set probabilities (binomial bounds of about +-3 standard deviations).
    assert 5 <= pregrasp.sum() <= 21 and 1 <= held.sum() <= 13 and 1 <= above.sum() <= 13 and normal.any(), (
        pregrasp.sum(), held.sum(), above.sum())
    tcp_z = start.obs[:, 2]
    assert np.all(tcp_z[normal] >= 0.12) and np.all(start.obs[normal, L.OPENING] > 0.0849)
    red_z0 = start.obs[:, L.RED + 2]
    red_z, grasped = obs[:, :, L.RED + 2], metrics["grasped"]
    # Pregrasp: open, not touching, red between the pads; closing grasps it, lifting raises it.
    assert np.all(grasped[0, pregrasp] == 0)
    assert np.all(grasped[9, pregrasp] == 1)
    assert np.all(red_z[19, pregrasp] - red_z[9, pregrasp] > 0.02)
    # Held: grasped from the first step, red neither drops nor jumps while held still, lifting raises it.
    assert np.all(grasped[:20, held] == 1)
    assert np.all(np.abs(red_z[9, held] - red_z0[held]) < 1e-3)
    assert np.all(red_z[19, held] - red_z[9, held] > 0.02)
    # Normal starts (12-20 cm high) grasp nothing in these 20 steps.
    assert np.all(grasped[:20, normal] == 0)


def test_above_start_holds_red_over_blue_and_opening_stacks_it():
    # Red held over blue's centre (stage 2), at rest while the fingers stay closed; opening them and rising
    # stacks red on blue in every such env, whatever its triplet.
    start, obs, metrics, triplet, _ = _mixture()
    _, _, above = _start_kinds(start)
    assert len(set(start.info["triplet"][above].tolist())) >= 2
    red, blue, half = start.obs[above, L.RED:L.RED + 3], start.obs[above, L.BLUE:L.BLUE + 3], start.obs[above, L.HALF_EXTENTS]
    gap = (red[:, 2] - half[:, 2]) - (blue[:, 2] + half[:, 8])  # red's bottom over blue's top
    assert np.all(gap > 0.004) and np.all(gap < 0.026), gap
    m = {k: v[:, above] for k, v in metrics.items()}
    assert np.all(m["grasped"][:OPEN_AT] == 1) and np.all(m["stage"][:OPEN_AT] == 2)
    assert np.all(m["success"][:OPEN_AT] == 0)  # not while the pads hold red
    assert np.all(np.abs(obs[OPEN_AT - 1][above, L.RED + 2] - red[:, 2]) < 1e-3)
    end = RISE.stop + 2  # still in the first episode (MIX_EPISODE steps)
    assert np.all(m["success"][end] == 1) and np.all(m["stage"][end] == 4), (m["success"][end], m["stage"][end])


def test_fallen_start_lays_red_on_its_side():
    # A quarter turn about red's grasp axis: that axis stays horizontal, red's own vertical axis lies flat,
    # its bottom on the table, clear of the other objects; the other envs start upright as before.
    env = envs.make("stack", triplet=0, fallen=0.5)
    start = jax.device_get(jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), MIX_ENVS)))
    obs, triplet = start.obs, start.info["triplet"]
    q = obs[:, L.RED + 3:L.RED + 7]
    upright = 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2)  # world z of red's own z axis
    grasp_z = 2 * (q[:, 1] * q[:, 3] - q[:, 0] * q[:, 2])  # world z of red's grasp (x) axis
    fallen = np.abs(upright) < 1e-5
    assert 7 <= fallen.sum() <= 25 and np.all(np.isclose(upright[~fallen], 1.0, atol=1e-5)), upright
    assert len(set(triplet[fallen].tolist())) >= 3
    assert np.all(np.abs(grasp_z) < 1e-5)
    assert len({bool(x) for x in q[fallen, 1] > 0}) == 2  # turned both ways
    half = _half_extents(triplet)
    bottom = obs[:, L.RED + 2] - np.where(fallen, half[:, 1], half[:, 2])
    np.testing.assert_allclose(bottom, 2e-4, atol=1e-6)
    radius = np.hypot(half[:, 0], half[:, 2])  # red's footprint on its side spans x and z, at most this far
    for other in (L.GREEN, L.BLUE):
        gap = np.linalg.norm(obs[:, L.RED:L.RED + 2] - obs[:, other:other + 2], axis=1)
        assert np.all(gap[fallen] > radius[fallen] + 0.02), gap[fallen]


def test_curriculum_off_by_default():
    _, reset = _default_env_and_reset()
    starts = [reset(k) for k in jax.random.split(jax.random.PRNGKey(1), 32)]
    start = jax.device_get(jax.tree.map(lambda *x: jnp.stack(x), *starts))
    pregrasp, held, above = _start_kinds(start)
    assert not pregrasp.any() and not held.any() and not above.any()
    assert np.all(start.obs[:, 2] >= 0.12) and np.all(start.obs[:, L.OPENING] > 0.0849)


def test_eval_options_resets_the_curriculum():
    train = {"triplet": 0, "pregrasp": 0.5, "held": 0.2, "above": 0.1, "sparse": True}
    assert envs.eval_options("stack", train) == {"triplet": 0, "pregrasp": 0.0, "held": 0.0, "above": 0.0,
                                                 "sparse": True}
    assert envs.eval_options("stack_pixels", {"size": 32, "pregrasp": 1.0}) == {"size": 32, "pregrasp": 0.0}
    assert set(envs.training_only("stack")) == {"pregrasp", "held", "above", "fallen", "triplet_weights"}
    weighted = dict(train, triplet_weights=(1.0, 1.0, 1.0, 2.0, 2.0))  # evaluation draws the triplets uniformly
    assert envs.eval_options("stack", weighted)["triplet_weights"] == (1.0,) * 5
    assert envs.eval_options("cheetah_run", {"episode_steps": 10}) == {"episode_steps": 10}
    assert envs.make("stack", **envs.eval_options("stack", train)).unwrapped.pregrasp == 0.0
    with pytest.raises(ValueError, match="unknown env"):
        envs.eval_options("nope", {})
    # What evaluation and `eval --video` run on, for a run trained with the curriculum.
    from jaxrl_stack.config import resolve
    from jaxrl_stack.train import evaluation_env

    run = resolve("stack", "sac", overrides={"env.held": 0.3, "env.above": 0.3, "env.triplet": 2}, profile=None)
    task = evaluation_env(run).unwrapped
    assert (task.held, task.above, task.pregrasp, task.triplet) == (0.0, 0.0, 0.0, 2)


def test_triplet_weights_draw_in_proportion_and_equal_weights_draw_as_none():
    from envs.stack.task import draw_triplet, triplet_logits

    keys = jax.random.split(jax.random.PRNGKey(5), 4000)
    logits = triplet_logits((0.0, 0.0, 1.0, 0.0, 3.0), 5)
    drawn = np.asarray(jax.vmap(lambda k: draw_triplet(k, logits, 5))(keys))
    assert set(drawn.tolist()) == {2, 4}  # weight 0 is never drawn
    assert abs(np.mean(drawn == 4) - 0.75) < 0.03  # about 4 standard deviations of 4000 draws
    # Equal weights are the uniform draw itself, key for key, so runs without weights keep their draws.
    assert triplet_logits((2, 2, 2, 2, 2), 5) is None and triplet_logits(None, 5) is None
    uniform = jax.vmap(lambda k: draw_triplet(k, None, 5))(keys)
    np.testing.assert_array_equal(uniform, jax.vmap(lambda k: jax.random.randint(k, (), 0, 5))(keys))


@pytest.mark.parametrize("options,needle", [
    (dict(triplet=0, triplet_weights=(1.0, 2.0)), "five non-negative numbers"),
    (dict(triplet=0, triplet_weights=(1.0, -1.0, 1.0, 1.0, 1.0)), "five non-negative numbers"),
    (dict(triplet=0, triplet_weights=(0.0,) * 5), "not all 0"),
    (dict(triplet=2, triplet_weights=(1.0, 1.0, 1.0, 2.0, 2.0)), "env.triplet=0 (a drawn triplet) or equal weights"),
])
def test_bad_triplet_weights_are_one_line(options, needle):
    with pytest.raises(ValueError, match=re.escape(needle)) as e:
        envs.make("stack", **options)
    assert "\n" not in str(e.value) and "env.triplet_weights=" in str(e.value)


def test_a_weighted_mixture_resets_into_its_weighted_triplets():
    env = envs.make("stack", triplet=0, triplet_weights=(0.0, 0.0, 0.0, 1.0, 3.0))
    start = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 64))
    drawn = np.asarray(start.info["triplet"])
    assert set(drawn.tolist()) == {4, 5} and 32 < np.sum(drawn == 5) < 60  # 3 in 4 of 64 draws, within 4 std
    np.testing.assert_allclose(start.obs[:, L.HALF_EXTENTS], _half_extents(drawn), rtol=1e-6)
