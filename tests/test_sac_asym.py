"""Asymmetric SAC on the point mass seen as an image: one trace of training, a policy that
reads pixels only, critics that read the state, evaluation from a run folder with an env option
changed, demonstrations on a pixel observation, and the one-line errors of a pixel env without its state."""
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from jaxrl_stack import agents, cli, loop, train
from jaxrl_stack.agents import sac, sac_asym
from jaxrl_stack.config import ConfigError, RunConfig, resolve

AGENT_CFG = sac_asym.Config(base_depth=4, feature_size=16, hidden=(16,), critic_hidden=(32,), batch_size=8, shift=2,
                            n_step=2, obs_norm=True, critic_layer_norm=True)
SIZE = 16
act = jax.jit(sac_asym.act, static_argnums=5)  # eager dispatch of every op is the slow way on a CPU
update = jax.jit(sac_asym.update)


@pytest.fixture(scope="module")
def env():
    return envs.make("toy_point_pixels", size=SIZE, include_state=True, episode_length=10)


@pytest.fixture(scope="module")
def state(env):
    spec = envs.spec(env)
    return jax.jit(lambda key: sac_asym.init(key, spec, AGENT_CFG))(jax.random.PRNGKey(0))


def _obs(env, n=3, seed=1):
    return jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(seed), n)).obs


def test_the_policy_reads_the_pixels_and_never_the_state(env, state):
    obs = _obs(env)
    garbage = dict(obs, state=jnp.full_like(obs["state"], jnp.nan))
    key = jax.random.PRNGKey(5)
    for explore in (True, False):
        a, _ = act(state, (), obs, jnp.ones(3), key, explore)
        b, _ = act(state, (), garbage, jnp.ones(3), key, explore)
        c, _ = act(state, (), {"pixels": obs["pixels"]}, jnp.ones(3), key, explore)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
        assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1)
    # Other pixels, another action: the policy does look at the image.
    moved, _ = act(state, (), dict(obs, pixels=jnp.roll(obs["pixels"], 5, axis=2)), jnp.ones(3), key, False)
    assert not np.allclose(moved, act(state, (), obs, jnp.ones(3), key, False)[0])
    # The actor's first layer is the image encoder's conv; its MLP head takes the encoder's features.
    params = state.actor["params"]
    assert set(params) == {"encoder", "head"}
    assert params["encoder"]["Conv_0"]["kernel"].shape == (5, 5, 3, AGENT_CFG.base_depth)
    assert params["head"]["MLP_0"]["Dense_0"]["kernel"].shape == (AGENT_CFG.feature_size, AGENT_CFG.hidden[0])


def test_the_critics_read_the_state(env, state):
    obs = _obs(env)
    critic = sac.critic_network(AGENT_CFG)
    kernel = state.critic["params"]["MLP_0"]["Dense_0"]["kernel"]
    assert kernel.shape[0] == 2 + 1  # state (position, velocity) and the action
    action = jnp.zeros((3, 1))
    q = jax.jit(critic.apply)
    q1, q2 = q(state.critic, obs["state"], action)
    r1, r2 = q(state.critic, obs["state"] + jnp.array([0.5, -0.3]), action)
    assert not np.allclose(q1, r1) and not np.allclose(q2, r2)
    # Through update: the same sequences with other states give another critic loss.
    batch = dict(obs=jax.tree.map(lambda x: jnp.stack([x, x, x]), obs), action=jnp.zeros((3, 3, 1)),
                 reward=jnp.ones((3, 3)), terminal=jnp.zeros((3, 3)), first=jnp.zeros((3, 3)), mask=jnp.ones((3, 3)))
    other = dict(batch, obs=dict(batch["obs"], state=batch["obs"]["state"] * 3.0 + 1.0))
    _, m1 = update(state, batch, jax.random.PRNGKey(0))
    _, m2 = update(state, other, jax.random.PRNGKey(0))
    assert float(m1["q_mean"]) != float(m2["q_mean"])


def test_random_shift_moves_each_image_within_the_pad():
    images = jnp.broadcast_to(jnp.arange(8.0)[None, None, :, None], (64, 8, 8, 1))  # column index as value
    shifted = sac_asym.random_shift(images, jax.random.PRNGKey(0), 2)
    assert shifted.shape == images.shape
    offsets = np.asarray(shifted[:, 4, 4, 0] - 4.0)  # away from the repeated edges: the shift itself
    assert set(offsets.tolist()) == {-2.0, -1.0, 0.0, 1.0, 2.0}
    np.testing.assert_array_equal(sac_asym.random_shift(images, jax.random.PRNGKey(0), 0), images)


def test_a_pixel_env_without_its_state_is_a_one_line_error():
    with pytest.raises(ConfigError, match=r"agent 'sac_asym' needs obs\['state'\].*set --env.include_state true") as e:
        resolve("toy_point_pixels", "sac_asym", overrides={"env.size": "16"}, profile=None)
    assert len(str(e.value).splitlines()) == 1
    with pytest.raises(ConfigError, match="sac_asym needs obs\\['pixels'\\]"):
        resolve("toy_point", "sac_asym", profile=None)
    # The scripted demonstrations read the state too.
    with pytest.raises(ConfigError, match=r"train.demo_envs=1 \(the scripted oracle\) needs obs\['state'\].*"
                                          r"include_state true"):
        resolve("toy_point_pixels", "random", overrides={"train.num_envs": "4", "train.demo_envs": "1"}, profile=None)
    with pytest.raises(ConfigError, match="agent.shift=-1"):
        resolve("toy_point_pixels", "sac_asym", overrides={"agent.shift": "-1", "env.include_state": "true"},
                profile=None)


def test_demonstrations_act_on_the_state_of_a_pixel_observation():
    spec = envs.EnvSpec(obs={"pixels": jax.ShapeDtypeStruct((SIZE, SIZE, 3), jnp.uint8),
                             "state": jax.ShapeDtypeStruct((60,), jnp.float32)},
                        action_size=5, episode_length=10, action_repeat=1)
    run = RunConfig(env="stack_pixels", agent="sac_asym", seed=0, env_options={}, agent_config=AGENT_CFG,
                    train=loop.TrainConfig(num_envs=4, demo_envs=1))
    demo = train.demo_policy(run, spec)
    state = jax.random.uniform(jax.random.PRNGKey(0), (3, 60), minval=0.01, maxval=0.1)
    pixels = jnp.zeros((3, SIZE, SIZE, 3), jnp.uint8)
    oracle = agents.get("oracle")
    flat = oracle.act(oracle.init(jax.random.PRNGKey(0), envs.EnvSpec(spec.obs["state"], 5, 10, 1), oracle.Config()),
                      (), state, None, None, False)[0]
    np.testing.assert_array_equal(demo({"pixels": pixels, "state": state}, jax.random.PRNGKey(1)), flat)


def test_one_trace_of_training_then_eval_from_the_run_folder(tmp_path, capsys, monkeypatch):
    traces = []

    def counted(state, batch, key):
        traces.append(1)
        return sac_asym.update(state, batch, key)

    get = agents.get
    monkeypatch.setattr(agents, "get", lambda name: dataclasses.replace(get(name), update=counted)
                        if name == "sac_asym" else get(name))
    run_dir = tmp_path / "run"
    code = cli.main(["train", "--env", "toy_point_pixels", "--agent", "sac_asym", "--run-dir", str(run_dir),
                     "--no-progress", "--total-steps", "160", "--num-envs", "2", "--train.warmup_steps", "40",
                     "--train.eval_every", "80", "--train.eval_episodes", "2", "--env.include_state", "true",
                     "--env.size", "16", "--env.episode_length", "10", "--agent.base_depth", "4",
                     "--agent.feature_size", "8", "--agent.hidden", "8", "--agent.batch_size", "8"])
    assert code == 0
    # Two chunks of training: one abstract evaluation of the update when the program is built (the shapes of its
    # metrics) and one trace inside the chunk, which both chunks share.
    assert len(traces) == 2
    capsys.readouterr()
    assert cli.main(["eval", "--run-dir", str(run_dir), "--episodes", "2", "--env.episode_length", "7", "--json"]) == 0
    ev = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert ev["changed_env_options"] == {"episode_length": 7} and ev["config"]["agent"] == "sac_asym"
    assert 0 <= ev["return_mean"] <= 7  # 7 steps of a reward in [0, 1]
