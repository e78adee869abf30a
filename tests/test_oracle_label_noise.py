"""oracle_label_noise.py moves every position the oracle reads and keeps the observation's differences consistent."""
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))

import oracle_label_noise  # noqa: E402
from envs.stack import layout as L  # noqa: E402


def test_displaced_moves_the_positions_and_recomputes_their_differences():
    obs = jax.random.normal(jax.random.PRNGKey(0), (256, L.OBS_SIZE))
    same = oracle_label_noise.displaced(obs, 0.0, jax.random.PRNGKey(1))
    moved = np.asarray(oracle_label_noise.displaced(obs, 0.002, jax.random.PRNGKey(1)))
    obs, same = np.asarray(obs), np.asarray(same)
    positions = [L.TCP, slice(L.RED, L.RED + 3), slice(L.GREEN, L.GREEN + 3), slice(L.BLUE, L.BLUE + 3)]
    for where in positions:  # each axis of each body moved by about 2 mm, independently
        step = moved[:, where] - obs[:, where]
        assert 0.0015 < step.std() < 0.0025 and abs(step.mean()) < 0.0005
    np.testing.assert_allclose(moved[:, L.RED_FROM_TCP], moved[:, L.RED:L.RED + 3] - moved[:, L.TCP], atol=1e-6)
    np.testing.assert_allclose(moved[:, L.BLUE_FROM_RED], moved[:, L.BLUE:L.BLUE + 3] - moved[:, L.RED:L.RED + 3],
                               atol=1e-6)
    rest = np.ones(L.OBS_SIZE, bool)
    for where in positions + [L.RED_FROM_TCP, L.BLUE_FROM_RED]:
        rest[where] = False
    np.testing.assert_array_equal(moved[:, rest], obs[:, rest])  # quaternions, velocities, sizes untouched
    # Sigma 0 leaves the positions as they are; only the differences are recomputed from them.
    np.testing.assert_array_equal(same[:, :L.RED_FROM_TCP.start], obs[:, :L.RED_FROM_TCP.start])
    assert jnp.allclose(same[:, L.RED_FROM_TCP], obs[:, L.RED:L.RED + 3] - obs[:, L.TCP], atol=1e-6)


def test_displaced_along_one_axis_leaves_the_others():
    obs = jax.random.normal(jax.random.PRNGKey(0), (64, L.OBS_SIZE))
    moved = np.asarray(oracle_label_noise.displaced(obs, 0.01, jax.random.PRNGKey(1), axes="x"))
    step = moved[:, L.RED:L.RED + 3] - np.asarray(obs)[:, L.RED:L.RED + 3]
    assert step[:, 0].std() > 0.005
    np.testing.assert_allclose(step[:, 1:], 0.0, atol=1e-6)
