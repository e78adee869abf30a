"""experiments/bench_slac_update.py: the kernel count of a scan's body, and the parts of the model update."""
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))
import bench_slac_update as bench  # noqa: E402


def _scan_of(body):
    def run(x):
        return jax.lax.scan(lambda c, _: (body(c), None), x, None, length=4)[0]
    return jax.jit(run).lower(jnp.ones((16, 16))).compile()


def test_launches_counts_the_loop_body_only():
    w = jnp.asarray(np.random.default_rng(0).normal(size=(16, 16)), jnp.float32)
    one = bench.launches(_scan_of(lambda x: jnp.tanh(x @ w)))
    three = bench.launches(_scan_of(lambda x: jnp.tanh(jnp.tanh(jnp.tanh(x @ w) @ w.T) @ w)))
    assert one >= 1
    assert three >= one + 2  # two more matmuls, each its own kernel


def test_parts_of_the_model_update_run_and_change_the_model():
    from envs.core import EnvSpec
    from jaxrl_stack.agents import slac
    from jaxrl_stack.config import resolve

    # A tiny model on 8x8 images: what is checked is which parts run and change the model, not their speed.
    spec = EnvSpec(obs={"pixels": jax.ShapeDtypeStruct((8, 8, 3), jnp.uint8)}, action_size=2,
                   episode_length=50, action_repeat=1)
    cfg = resolve("cheetah_run_pixels", "slac", profile="cpu", overrides={
        "agent.base_depth": 4, "agent.feature_size": 16, "agent.latent1_size": 4, "agent.latent2_size": 8,
        "agent.model_hidden": 16, "agent.history_length": 2, "agent.model_batch_size": 2}).agent_config
    state = jax.jit(lambda key: slac.init(key, spec, cfg))(jax.random.PRNGKey(0))
    batch = bench.batch_for(cfg, 8, 2, np.random.default_rng(0))
    parts = bench.parts(state, batch, jax.random.PRNGKey(1))
    assert set(parts) == {"sgd", "encode", "decode", "filter", "adam", "pretrain_update"}
    before = jax.tree.leaves(state.model)
    for name, fn in parts.items():
        new, metrics = jax.jit(fn)(state, batch, jax.random.PRNGKey(2))
        assert np.isfinite(float(metrics["model_loss"])), name
        changed = [not np.array_equal(a, b) for a, b in zip(before, jax.tree.leaves(new.model))]
        assert any(changed), name  # each part feeds the next iteration, so a scan cannot hoist it
