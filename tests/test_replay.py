"""Replay: wrap-around, no cross-episode (unless asked) or cross-head samples, termination vs truncation."""
import jax
import jax.numpy as jnp
import numpy as np

from jaxrl_stack import replay as rb


def _fill(capacity, num_envs, steps, episode_len):
    """Writes `steps` rows; row value = global time; episodes of `episode_len` rows per env (offset by env)."""
    example = dict(obs=jnp.zeros(()), action=jnp.zeros(1), reward=jnp.zeros(()), terminal=jnp.zeros(()),
                   first=jnp.zeros(()), episode=jnp.zeros((), jnp.int32))
    state = rb.init(example, capacity, num_envs)
    add = jax.jit(rb.add)
    for t in range(steps):
        pos = (t + np.arange(num_envs)) % episode_len  # env b is shifted by b steps
        ep = (t + np.arange(num_envs)) // episode_len
        row = dict(obs=jnp.full(num_envs, t, jnp.float32), action=jnp.zeros((num_envs, 1)),
                   reward=jnp.ones(num_envs), terminal=jnp.zeros(num_envs),
                   first=jnp.asarray(pos == 0, jnp.float32), episode=jnp.asarray(ep, jnp.int32))
        state = add(state, row)
    return state


def test_wraparound_keeps_latest_rows():
    state = _fill(capacity=8, num_envs=2, steps=13, episode_len=100)
    assert int(state.size) == 8 and int(state.insert) == 13 % 8
    assert sorted(np.asarray(state.data["obs"][:, 0]).tolist()) == list(range(5, 13))


def test_samples_never_cross_head_or_episode():
    state = _fill(capacity=16, num_envs=3, steps=37, episode_len=5)
    batch = jax.jit(rb.sample, static_argnums=(2, 3))(state, jax.random.PRNGKey(0), 512, 4)
    obs, mask, ep = np.asarray(batch["obs"]), np.asarray(batch["mask"]), np.asarray(batch["episode"])
    assert obs.shape == (4, 512) and mask.shape == (4, 512)
    # Chronological: consecutive times, all within the last 16 written (never across the write head).
    assert np.all(np.diff(obs, axis=0) == 1)
    assert obs.min() >= 37 - 16 and obs.max() <= 36
    # Masked-in steps are all from the starting episode; the mask is monotone.
    valid = mask > 0
    assert np.all(ep[valid] == np.broadcast_to(ep[0], ep.shape)[valid])
    assert np.all(np.diff(mask, axis=0) <= 0)
    # Episodes of 5, sequences of 4: one uniform start is whole with p = 2/5; the candidate
    # draws raise that to 1 - (3/5)^4 = 0.87.
    assert mask.all(0).mean() > 0.75
    # And a sample that was cut really does meet an episode start.
    cut = ~mask.all(0)
    if cut.any():
        assert np.all(np.asarray(batch["first"])[1:, cut].any(0))


def test_partial_mask_when_no_full_sequence_fits():
    state = _fill(capacity=32, num_envs=1, steps=30, episode_len=2)
    batch = rb.sample(state, jax.random.PRNGKey(1), 64, 3)
    mask, first = np.asarray(batch["mask"]), np.asarray(batch["first"])
    assert not mask.all(0).any()
    assert np.all(mask[0] == 1)
    # Step 2 is masked exactly when an episode starts at step 1 or 2.
    np.testing.assert_array_equal(mask[2] == 0, (first[1:3] > 0).any(0))


def test_single_step_samples_have_a_mask_row():
    # Length-1 samples (single transitions) carry a [1, B] mask like any other length: ones once a row is
    # written, whatever the episode starts, zeros on an empty buffer.
    state = _fill(capacity=16, num_envs=2, steps=9, episode_len=3)
    for cross in (False, True):
        batch = rb.sample(state, jax.random.PRNGKey(2), 32, 1, cross)
        assert batch["mask"].shape == (1, 32) and batch["obs"].shape == (1, 32)
        assert np.all(np.asarray(batch["mask"]) == 1)
    empty = rb.init(dict(obs=jnp.zeros(()), first=jnp.zeros(())), 4, 2)
    assert float(rb.sample(empty, jax.random.PRNGKey(0), 8, 1)["mask"].sum()) == 0.0


def test_empty_buffer_gives_zero_mask():
    state = _fill(capacity=8, num_envs=2, steps=1, episode_len=10)
    batch = rb.sample(state, jax.random.PRNGKey(0), 8, 2)
    assert float(batch["mask"].sum()) == 0.0


def test_termination_vs_truncation_rows():
    """A truncated episode keeps its true last obs (bootstrap); a terminated one is marked terminal."""
    import envs
    from jaxrl_stack.loop import replay_row

    env = envs.make("toy_point", episode_length=3)
    s = env.reset(jax.random.PRNGKey(0))
    rows = []
    for _ in range(4):
        a = jnp.zeros(1)
        rows.append(replay_row(s.obs, a, s))
        s = env.step(s, a)
    rows.append(replay_row(s.obs, a, s))
    # rows: first, mid, mid, last (truncated: not terminal, holds the real last obs), first of next episode.
    assert [float(r["first"]) for r in rows] == [1, 0, 0, 0, 1]
    assert [float(r["terminal"]) for r in rows] == [0, 0, 0, 0, 0]
    np.testing.assert_allclose(rows[3]["obs"], rows[2]["obs"] + np.array([rows[2]["obs"][1] * 0.1, 0.0]), atol=1e-6)
    # Termination: push the mass out of bounds.
    s = env.reset(jax.random.PRNGKey(0))
    s = s.replace(data=jnp.array([1.99, 1.0]), obs=jnp.array([1.99, 1.0]))
    s = env.step(s, jnp.ones(1))
    r = replay_row(s.obs, jnp.zeros(1), s)
    assert float(r["terminal"]) == 1.0


def test_cross_episode_samples_run_into_the_next_episode_but_not_across_the_head():
    state = _fill(capacity=16, num_envs=3, steps=37, episode_len=5)
    batch = jax.jit(rb.sample, static_argnums=(2, 3, 4))(state, jax.random.PRNGKey(0), 512, 4, True)
    obs, mask, first = np.asarray(batch["obs"]), np.asarray(batch["mask"]), np.asarray(batch["first"])
    assert np.all(np.diff(obs, axis=0) == 1) and obs.min() >= 37 - 16 and obs.max() <= 36
    assert np.all(mask == mask[:1])  # whole sequences in or out
    valid = mask[0] > 0
    # Episodes of 5, sequences of 4: 3 of the 5 starts run into the next episode, one of them only at
    # its last step, which is never kept; so 2 of the 4 kept kinds cross an episode start.
    crosses = first[1:-1].any(0)
    assert 0.3 < crosses[valid].mean() < 0.7
    assert not np.any(first[-1][valid] > 0)
    # The candidate draws leave almost no slot without a valid sequence: 1 - (1/5)^4.
    assert valid.mean() > 0.95
