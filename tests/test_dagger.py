"""DAgger from the stack oracle: a policy that reads pixels only, labels that are the oracle on the state,
an update that imitates them, and one trace of the pixel training program."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import envs
from envs.stack import layout
from envs.stack.oracle import policy as oracle_policy
from jaxrl_stack import agents, cli, train
from jaxrl_stack.agents import dagger
from jaxrl_stack.config import ConfigError, load_run_config, resolve

SIZE = 16
PIXEL_SPEC = envs.EnvSpec(obs={"pixels": jax.ShapeDtypeStruct((SIZE, SIZE, 3), jnp.uint8),
                               "state": jax.ShapeDtypeStruct((layout.OBS_SIZE,), jnp.float32)},
                          action_size=5, episode_length=10, action_repeat=1)
PIXEL_CFG = dagger.Config(base_depth=4, feature_size=16, hidden=(16,), batch_size=8, shift=2)
act = jax.jit(dagger.act, static_argnums=5)
update = jax.jit(dagger.update)


@pytest.fixture(scope="module")
def stack_states():
    """64 reset states of the stack env, a third of them with red held and a third with the gripper around red,
    so the oracle's labels come from three of its phases (approach, close, lift)."""
    env = envs.make("stack", held=0.33, pregrasp=0.33)
    return jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 64)).obs


def test_the_policy_reads_the_pixels_and_never_the_state(stack_states):
    state = jax.jit(lambda k: dagger.init(k, PIXEL_SPEC, PIXEL_CFG))(jax.random.PRNGKey(0))
    pixels = jax.random.randint(jax.random.PRNGKey(1), (3, SIZE, SIZE, 3), 0, 256).astype(jnp.uint8)
    obs = {"pixels": pixels, "state": stack_states[:3]}
    garbage = dict(obs, state=jnp.full_like(obs["state"], jnp.nan))
    key = jax.random.PRNGKey(5)
    for explore in (True, False):
        a, _ = act(state, (), obs, jnp.ones(3), key, explore)
        b, _ = act(state, (), garbage, jnp.ones(3), key, explore)
        c, _ = act(state, (), {"pixels": pixels}, jnp.ones(3), key, explore)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
        assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1)
    moved, _ = act(state, (), dict(obs, pixels=jnp.roll(pixels, 5, axis=2)), jnp.ones(3), key, False)
    assert not np.allclose(moved, act(state, (), obs, jnp.ones(3), key, False)[0])
    params = state.policy["params"]
    assert set(params) == {"encoder", "head"}
    assert params["encoder"]["Conv_0"]["kernel"].shape == (5, 5, 3, PIXEL_CFG.base_depth)


def test_spatial_softmax_gives_where_each_map_peaks():
    from jaxrl_stack.networks import spatial_softmax

    maps = jnp.zeros((2, 5, 7, 3)).at[0, 1, 6, 0].set(50.0).at[0, 4, 0, 1].set(50.0).at[1, 2, 3, 2].set(50.0)
    xy = np.asarray(spatial_softmax(maps))  # [2, 6]: x of the 3 maps, then y
    np.testing.assert_allclose(xy[0, [0, 3]], [1.0, -0.5], atol=1e-4)  # row 1 of 5, column 6 of 7
    np.testing.assert_allclose(xy[0, [1, 4]], [-1.0, 1.0], atol=1e-4)  # bottom left
    np.testing.assert_allclose(xy[0, [2, 5]], [0.0, 0.0], atol=1e-6)  # a flat map: the centre
    np.testing.assert_allclose(xy[1, [2, 5]], [0.0, 0.0], atol=1e-4)  # the middle pixel
    cooler = np.asarray(spatial_softmax(maps, temperature=1e4))  # a high temperature flattens every map
    np.testing.assert_allclose(cooler, 0.0, atol=0.01)


def test_a_spatial_softmax_pixel_policy_learns_its_labels():
    # encoder "spatial_softmax": the encoder gives feature_size coordinates in [-1, 1], and 60 updates on one
    # batch of images bring the policy's actions onto fixed labels; a bad encoder name is one line.
    cfg = dataclasses.replace(PIXEL_CFG, encoder="spatial_softmax", lr=3e-3, noise=0.0, shift=0)
    state = jax.jit(lambda k: dagger.init(k, PIXEL_SPEC, cfg))(jax.random.PRNGKey(0))
    assert set(state.policy["params"]["encoder"]) >= {"Conv_0", "Conv_3", "log_temperature"}
    pixels = jax.random.randint(jax.random.PRNGKey(1), (8, SIZE, SIZE, 3), 0, 256).astype(jnp.uint8)
    net = dagger.network(cfg, PIXEL_SPEC)
    features = net.encoder.apply({"params": state.policy["params"]["encoder"]}, pixels / 255.0)
    assert features.shape == (8, cfg.feature_size) and float(jnp.abs(features).max()) <= 1.0
    targets = jax.random.uniform(jax.random.PRNGKey(2), (8, 5), minval=-0.8, maxval=0.8)

    def error(s):
        action = jnp.tanh(net.apply(s.policy, dagger.policy_input(s, {"pixels": pixels})))
        return float(jnp.mean(jnp.sum((action - targets) ** 2, -1)))

    @jax.jit
    def train(s):
        def body(i, s):
            inputs = dagger.policy_input(s, {"pixels": pixels})
            grads = jax.grad(lambda p: dagger.loss(p, s, inputs, targets, jnp.ones(8))[0])(s.policy)
            updates, opt = dagger.optimizer(cfg).update(grads, s.opt, s.policy)
            return s.replace(policy=optax.apply_updates(s.policy, updates), opt=opt)
        return jax.lax.fori_loop(0, 60, body, s)

    assert error(train(state)) < 0.25 * error(state)
    with pytest.raises(ConfigError, match=r"agent.encoder='keypoints' is not valid; valid choices: conv, spatial"):
        resolve("stack_pixels", "dagger", overrides={"agent.encoder": "keypoints"}, profile="cpu")


def test_state_loss_teaches_the_encoder_the_state_and_acting_never_reads_it(stack_states):
    # state_loss 1: 80 updates on one batch bring the state head onto the standardised states of its frames,
    # the encoder's gradient carries that loss (it differs from the imitation loss's alone), and acting still reads the
    # pixels alone. On the stack env, or negative, it is a one-line error.
    cfg = dataclasses.replace(PIXEL_CFG, state_loss=1.0, lr=3e-3, noise=0.0, shift=0)
    state0 = jax.jit(lambda k: dagger.init(k, PIXEL_SPEC, cfg))(jax.random.PRNGKey(0))
    assert set(state0.policy["params"]) == {"encoder", "head", "state_head"}
    pixels = jax.random.randint(jax.random.PRNGKey(1), (8, SIZE, SIZE, 3), 0, 256).astype(jnp.uint8)
    obs = {"pixels": pixels, "state": stack_states[:8]}
    batch = dict(obs=jax.tree.map(lambda x: x[None], obs), action=jnp.zeros((1, 8, 5)), mask=jnp.ones((1, 8)))
    trained, metrics = jax.jit(lambda s: jax.lax.fori_loop(
        0, 80, lambda i, c: update(c[0], batch, jax.random.PRNGKey(i)), (s, update(s, batch, jax.random.PRNGKey(0))[1])
    ))(state0)
    first = update(state0, batch, jax.random.PRNGKey(0))[1]
    assert float(first["state_loss"]) > 4 * float(metrics["state_loss"]), (first, metrics)
    assert float(first["state_loss"]) > 1.0  # it is the sum over 60 standardised features, not their mean
    grad = [jax.grad(lambda p: dagger.loss(p, state0, pixels / 255.0, jnp.zeros((8, 5)), jnp.ones(8), targets)[0])(
        state0.policy)["params"]["encoder"]["Conv_0"]["kernel"] for targets in (stack_states[:8], None)]
    assert not np.allclose(grad[0], grad[1])
    a, _ = act(trained, (), obs, jnp.ones(8), None, False)
    b, _ = act(trained, (), {"pixels": pixels}, jnp.ones(8), None, False)
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ConfigError, match=r"agent.state_loss=1.0 is for the policy on pixels; valid choices"):
        resolve("stack", "dagger", overrides={"agent.state_loss": 1.0}, profile="cpu")
    with pytest.raises(ConfigError, match=r"agent.state_loss=-1.0 is not valid; valid choices: a number >= 0"):
        resolve("stack_pixels", "dagger", overrides={"agent.state_loss": -1.0}, profile="cpu")


def test_updates_imitate_the_oracle_on_the_state_and_skip_masked_rows(stack_states):
    # The state policy, 150 updates on one batch of 64 stack states: its actions move onto the oracle's at
    # those states. Rows with mask 0 carry a state whose label would be different; they change nothing.
    spec = envs.spec(envs.make("stack"))
    cfg = dagger.Config(hidden=(64, 64), batch_size=64, lr=3e-3, noise=0.0)
    state0 = jax.jit(lambda k: dagger.init(k, spec, cfg))(jax.random.PRNGKey(0))
    labels = jax.vmap(oracle_policy)(stack_states)
    assert float(jnp.std(labels, 0).max()) > 0.3  # the labels differ from state to state

    def batch(mask):
        return dict(obs=stack_states[None], action=jnp.zeros((1, 64, 5)), mask=mask[None])

    @jax.jit
    def train(state, mask):
        return jax.lax.fori_loop(0, 150, lambda i, s: dagger.update(s, batch(mask), jax.random.PRNGKey(i))[0], state)

    def error(state):
        action, _ = dagger.act(state, (), stack_states, jnp.zeros(64), None, False)
        return float(jnp.mean(jnp.sum((action - labels) ** 2, -1)))

    trained = train(state0, jnp.ones(64))
    assert error(trained) < 0.25 * error(state0), (error(state0), error(trained))
    # Half the rows masked out, and their states replaced: the same parameters as on those rows' absence.
    keep = jnp.arange(64) < 32
    scrambled = jnp.where(keep[:, None], stack_states, stack_states[::-1])
    a = update(state0, dict(obs=scrambled[None], action=jnp.zeros((1, 64, 5)), mask=keep[None].astype(jnp.float32)),
               jax.random.PRNGKey(0))[0]
    b = update(state0, dict(obs=stack_states[None], action=jnp.zeros((1, 64, 5)),
                            mask=keep[None].astype(jnp.float32)), jax.random.PRNGKey(0))[0]
    for x, y in zip(jax.tree.leaves(a.policy), jax.tree.leaves(b.policy)):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-7)


def test_ignore_obs_hides_those_features_from_the_state_policy_and_not_from_the_teacher(stack_states):
    # With the objects' velocities ignored, the policy's action does not move when they do, and moves when a
    # position does; the labels are the oracle's at the full states. On pixels, and with bad indices, one line.
    velocities = tuple(range(13, 19)) + tuple(range(26, 32)) + tuple(range(39, 45))
    spec = envs.spec(envs.make("stack"))
    cfg = dagger.Config(hidden=(32,), batch_size=64, noise=0.0, ignore_obs=velocities)
    state = jax.jit(lambda k: dagger.init(k, spec, cfg))(jax.random.PRNGKey(0))
    state = state.replace(obs_stats={**state.obs_stats, "var": jnp.ones(layout.OBS_SIZE), "count": jnp.ones(())})
    base = stack_states[:8]
    moved = base.at[:, jnp.asarray(velocities)].add(3.0)
    action = lambda obs: dagger.act(state, (), obs, jnp.zeros(8), None, False)[0]  # noqa: E731
    np.testing.assert_array_equal(action(moved), action(base))
    assert not np.allclose(action(base.at[:, 6].add(0.5)), action(base), atol=1e-4)  # red's x
    seeing = state.replace(config=dataclasses.replace(cfg, ignore_obs=()))
    assert not np.allclose(dagger.act(seeing, (), moved, jnp.zeros(8), None, False)[0], action(base), atol=1e-4)
    np.testing.assert_array_equal(dagger.labels(state, moved), jax.vmap(oracle_policy)(moved))
    with pytest.raises(ConfigError, match=r"agent.ignore_obs=\(13,\) is for the policy on the state"):
        resolve("stack_pixels", "dagger", overrides={"agent.ignore_obs": "13"}, profile="cpu")
    for bad in ("60", "13,13", "-1"):
        with pytest.raises(ConfigError, match="valid choices: distinct feature indices from 0 to 59"):
            resolve("stack", "dagger", overrides={"agent.ignore_obs": bad}, profile="cpu")


def test_ema_decay_acts_with_the_moving_average_of_the_trained_parameters(stack_states):
    # Three updates with ema_decay 0.75: the acting parameters are 0.75 * previous average + 0.25 * trained after
    # each, so they lag the trained ones, and the action is that of the average. With 0 there is no average.
    spec = envs.spec(envs.make("stack"))
    batch = dict(obs=stack_states[None], action=jnp.zeros((1, 64, 5)), mask=jnp.ones((1, 64)))
    plain = jax.jit(lambda k: dagger.init(k, spec, dagger.Config(hidden=(32,), lr=1e-2)))(jax.random.PRNGKey(0))
    assert plain.average is None and dagger.acting_params(plain) is plain.policy
    state = jax.jit(lambda k: dagger.init(k, spec, dagger.Config(hidden=(32,), lr=1e-2, ema_decay=0.75)))(
        jax.random.PRNGKey(0))
    expected = state.policy
    for i in range(3):
        state = update(state, batch, jax.random.PRNGKey(i))[0]
        expected = jax.tree.map(lambda a, p: 0.75 * a + 0.25 * p, expected, state.policy)
    for x, y in zip(jax.tree.leaves(state.average), jax.tree.leaves(expected)):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-7)
    assert not np.allclose(jax.tree.leaves(state.average)[0], jax.tree.leaves(state.policy)[0])
    averaged = act(state, (), stack_states, jnp.zeros(64), None, False)[0]
    trained = act(state.replace(average=state.policy), (), stack_states, jnp.zeros(64), None, False)[0]
    assert not np.allclose(averaged, trained)
    with pytest.raises(ValueError, match="agent.ema_decay=1.0 is not valid"):
        dagger.Config(ema_decay=1.0)


def test_lr_decay_updates_steps_along_a_cosine_to_the_final_scale(stack_states):
    # Adam's step is -lr_t * m_hat / (sqrt(v_hat) + eps); reading m and v from the optimiser's state gives the
    # rate each update used, which follows lr * (f + (1 - f) * (1 + cos(pi * t / T)) / 2) and stays at lr * f.
    spec = envs.spec(envs.make("stack"))
    lr, steps, final = 1e-2, 4, 0.1
    state = jax.jit(lambda k: dagger.init(k, spec, dagger.Config(hidden=(32,), lr=lr, lr_decay_updates=steps,
                                                                 lr_final_scale=final)))(jax.random.PRNGKey(0))
    batch = dict(obs=stack_states[None], action=jnp.zeros((1, 64, 5)), mask=jnp.ones((1, 64)))
    rates = []
    for t in range(1, 7):
        old = state.policy
        state = update(state, batch, jax.random.PRNGKey(t))[0]
        adam = state.opt[0]
        kernel = lambda tree: np.asarray(tree["params"]["Dense_0"]["kernel"], np.float64)
        direction = (kernel(adam.mu) / (1 - 0.9 ** t)) / (np.sqrt(kernel(adam.nu) / (1 - 0.999 ** t)) + 1e-8)
        delta = kernel(state.policy) - kernel(old)
        big = np.abs(direction) > 0.1
        rates.append(float(np.median(-delta[big] / direction[big])))
    expected = [lr * (final + (1 - final) * (1 + np.cos(np.pi * min(t, steps) / steps)) / 2) for t in range(6)]
    np.testing.assert_allclose(rates, expected, rtol=1e-3)
    with pytest.raises(ValueError, match="agent.lr_final_scale=2 is not valid"):
        dagger.Config(lr_final_scale=2)
    with pytest.raises(ValueError, match="agent.lr_decay_updates=-1 is not valid"):
        dagger.Config(lr_decay_updates=-1)


def test_an_env_without_the_stack_state_is_a_one_line_error():
    with pytest.raises(ConfigError, match="agent dagger learns from the stack oracle"):
        resolve("cheetah_run", "dagger", profile="cpu")
    with pytest.raises(ConfigError, match="include_state"):
        resolve("stack_pixels", "dagger", overrides={"env.include_state": False}, profile="cpu")


def test_pixel_training_is_one_trace(monkeypatch):
    # The stack_pixels training program, traced (not compiled): the update is traced once when the program is
    # built (the shapes of its metrics) and once inside the chunk.
    traces = []

    def counted(state, batch, key):
        traces.append(batch["obs"]["pixels"].shape)
        return dagger.update(state, batch, key)

    get = agents.get
    monkeypatch.setattr(agents, "get", lambda name: dataclasses.replace(get(name), update=counted)
                        if name == "dagger" else get(name))
    run = resolve("stack_pixels", "dagger", profile="cpu", overrides={
        "env.size": SIZE, "env.episode_steps": 8, "train.num_envs": 2, "train.total_steps": 32,
        "train.warmup_steps": 16, "train.eval_every": 16, "agent.base_depth": 4, "agent.feature_size": 8,
        "agent.hidden": (8,), "agent.batch_size": 8})
    program = train.build(run)[3]
    jax.jit(program.chunk).lower(jax.eval_shape(program.init, jax.random.PRNGKey(0)))
    assert traces == [(1, 8) + envs.spec(envs.make("stack_pixels", size=SIZE)).obs["pixels"].shape] * 2


def test_a_pixel_policy_evaluates_on_another_triplet_from_its_run_folder_without_its_teacher(tmp_path, capsys):
    # A pixel policy's run folder (its config.json and checkpoint/, as training leaves them) for triplet 1's
    # cameras, labelled by a sac teacher whose folder is then gone, evaluated on triplet 4: the saved pixel
    # agent acts on triplet 4's images (its objects' shapes), and the JSON names the one option changed.
    # Resuming still needs the teacher, whose labels training reads.
    import json
    import shutil

    from jaxrl_stack import checkpoint

    _sac_teacher(tmp_path / "sac")
    run = resolve("stack_pixels", "dagger", 0, {"env.size": "8", "env.episode_steps": "6", "agent.base_depth": "4",
                                                "agent.feature_size": "8", "agent.hidden": "8",
                                                "agent.teacher": str(tmp_path / "sac")}, profile="cpu")
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.json").write_text(json.dumps(run.to_json()))
    spec = envs.spec(envs.make("stack_pixels", **run.env_options))
    saved = dagger.init(jax.random.PRNGKey(5), spec, run.agent_config)
    checkpoint.save(run_dir / "checkpoint", saved)
    shutil.rmtree(tmp_path / "sac")
    acting, _ = cli.eval_config(run_dir, {}, 3)
    assert acting.agent_config.teacher == "oracle" and acting.agent_config.hidden == (8,)
    restored = cli.restore_checkpoints(acting, [run_dir])[0]
    assert restored.teacher is None
    for a, b in zip(jax.tree.leaves(restored.policy), jax.tree.leaves(saved.policy), strict=True):
        np.testing.assert_array_equal(a, b)
    assert cli.main(["eval", "--run-dir", str(run_dir), "--env.triplet", "4", "--episodes", "3", "--json"]) == 0
    ev = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert ev["changed_env_options"] == {"triplet": 4} and ev["episodes"] == 3
    assert ev["config"]["env"] == "stack_pixels" and ev["config"]["env_options"]["size"] == 8
    assert 0.0 <= ev["success_rate"] <= 1.0 and np.isfinite(ev["return_mean"])
    assert cli.main(["eval", "--run-dir", str(run_dir), "--env.triplet", "6"]) == 2
    assert "env.triplet" in capsys.readouterr().err
    with pytest.raises(ConfigError, match=r"agent.teacher=.*no run folder"):
        load_run_config(run_dir)


def _sac_teacher(folder, obs=None, seed=3, env_options=None):
    """A sac run folder on the stack env (config.json and checkpoint/) holding a freshly built agent, its
    running statistics moved by `obs` when given, as `load_teacher` reads one; `env_options` are written into
    its config.json as they are, never resolved here."""
    import json

    from jaxrl_stack import checkpoint
    from jaxrl_stack.agents import sac

    run = resolve("stack", "sac", 0, {"agent.hidden": "16,16", "agent.critic_hidden": "16,16"}, profile=None)
    spec = envs.spec(envs.make("stack"))
    state = sac.init(jax.random.PRNGKey(seed), spec, run.agent_config)
    if obs is not None:
        state = state.replace(obs_stats=sac.update_stats(state.obs_stats, obs, jnp.ones(len(obs))))
    folder.mkdir()
    saved = run.to_json()
    saved["env_options"].update(env_options or {})
    (folder / "config.json").write_text(json.dumps(saved))
    checkpoint.save(folder / "checkpoint", state)
    return state


def test_a_sac_teacher_labels_the_states_with_its_deterministic_action(tmp_path, stack_states):
    # The teacher's labels are the saved sac agent's deterministic actions (its own standardisation included),
    # not the oracle's, and the imitation loss is measured against them, on pixels as on the state.
    from jaxrl_stack.agents import sac

    teacher = _sac_teacher(tmp_path / "sac", stack_states[::2] * 1.5 + 0.1)
    expected = sac.act(teacher, (), stack_states, None, None, False)[0]
    cfg = dataclasses.replace(PIXEL_CFG, teacher=str(tmp_path / "sac"), noise=0.0)
    state = jax.jit(lambda k: dagger.init(k, PIXEL_SPEC, cfg))(jax.random.PRNGKey(0))
    assert state.teacher.critic is None and state.teacher.actor_opt is None  # acting needs the actor only
    got = jax.jit(dagger.labels)(state, stack_states)
    np.testing.assert_allclose(got, expected, atol=1e-5)
    assert not np.allclose(got, jax.vmap(oracle_policy)(stack_states), atol=0.1)
    pixels = jax.random.randint(jax.random.PRNGKey(1), (8, SIZE, SIZE, 3), 0, 256).astype(jnp.uint8)
    batch = {"obs": {"pixels": pixels[None], "state": stack_states[None, :8]}, "mask": jnp.ones((1, 8))}
    action = jnp.tanh(dagger.network(cfg, PIXEL_SPEC).apply(
        state.policy, dagger.policy_input(state, {"pixels": pixels}, jax.random.PRNGKey(7))))
    _, metrics = update(state, batch, jax.random.PRNGKey(7))
    want = np.mean(np.sum((np.asarray(action) - np.asarray(expected[:8])) ** 2, -1))
    np.testing.assert_allclose(metrics["imitation_loss"], want, rtol=1e-4)
    # A folder whose checkpoint holds only what acting reads (sac.acting_state) labels the same; it has no
    # critic for q_weight to climb, which is a one-line error naming the folder.
    import shutil

    from jaxrl_stack import checkpoint

    (tmp_path / "acting").mkdir()
    shutil.copy(tmp_path / "sac" / "config.json", tmp_path / "acting")
    checkpoint.save(tmp_path / "acting" / "checkpoint", sac.acting_state(teacher))
    small = dagger.load_teacher(tmp_path / "acting", PIXEL_SPEC)
    np.testing.assert_allclose(sac.act(small, (), stack_states, None, None, False)[0], expected, atol=1e-6)
    with pytest.raises(ValueError, match=r"^agent.teacher=.*acting.* is not valid: the checkpoint has no critic") as e:
        dagger.load_teacher(tmp_path / "acting", PIXEL_SPEC, critic=True)
    assert "\n" not in str(e.value)
    # eval restores what acting reads (Agent.acting_state): the copy and the whole run give the same policy.
    run = load_run_config(tmp_path / "sac")
    whole, copy = cli.restore_checkpoints(run, [tmp_path / "sac", tmp_path / "acting"])
    assert whole.critic is None and copy.critic is None and copy.actor_opt is None
    for state in (whole, copy):
        np.testing.assert_allclose(sac.act(state, (), stack_states, None, None, False)[0], expected, atol=1e-6)


def test_a_teacher_that_is_no_sac_run_on_stack_is_a_one_line_error(tmp_path):
    import json
    import shutil

    def refused(folder):
        with pytest.raises(ConfigError) as e:
            resolve("stack", "dagger", 0, {"agent.teacher": str(folder)}, profile=None)
        message = str(e.value)
        assert "\n" not in message and "agent.teacher=" in message and "valid choices: oracle" in message
        return message

    assert "no run folder" in refused(tmp_path / "missing")
    _sac_teacher(tmp_path / "sac")
    other = tmp_path / "dagger"
    other.mkdir()
    (other / "config.json").write_text(json.dumps(resolve("stack", "dagger", 0, {}, profile=None).to_json()))
    assert "holds a dagger run on stack" in refused(other)
    (tmp_path / "bare").mkdir()
    (tmp_path / "bare" / "config.json").write_text((tmp_path / "sac" / "config.json").read_text())
    assert "no checkpoint/" in refused(tmp_path / "bare")
    assert resolve("stack", "dagger", 0, {"agent.teacher": str(tmp_path / "sac")}, profile=None).agent == "dagger"
    # A seed of a sweep: its folder has the checkpoint, the sweep's folder the config.
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "config.json").write_text(json.dumps(dict(json.loads((tmp_path / "sac" / "config.json").read_text()),
                                                       seeds=2)))
    shutil.copytree(tmp_path / "sac" / "checkpoint", sweep / "seed_1" / "checkpoint")
    assert resolve("stack", "dagger", 0, {"agent.teacher": str(sweep / "seed_1")}, profile=None).agent == "dagger"
    (sweep / "seed_2").mkdir()
    assert "is not a seed of the run" in refused(sweep / "seed_2")  # the sweep's seeds are 0 and 1


def test_triplet_teachers_label_each_state_with_the_labeller_of_its_triplet(tmp_path, stack_states):
    # Five labellers for triplets 1-5 (two sac runs and the oracle, one run standing for two triplets):
    # each state of a mixture of triplets takes the action of its own triplet's labeller, told by the sizes.
    from envs.stack.shapes import TRIPLETS
    from jaxrl_stack.agents import sac

    triplet = np.arange(len(stack_states)) % 5 + 1  # the states given each triplet's objects' half extents
    sizes = np.array([[h for shape in TRIPLETS[k].shapes for h in shape.half_extents] for k in triplet], np.float32)
    states = jnp.asarray(stack_states).at[:, layout.HALF_EXTENTS].set(sizes)
    env = envs.make("stack")
    a, b = _sac_teacher(tmp_path / "a", states * 1.3, seed=1), _sac_teacher(tmp_path / "b", seed=2)
    entries = (str(tmp_path / "a"), str(tmp_path / "b"), "oracle", str(tmp_path / "a"), str(tmp_path / "b"))
    cfg = dagger.Config(hidden=(16,), batch_size=8, triplet_teachers=entries)
    state = dagger.init(jax.random.PRNGKey(0), envs.spec(env), cfg)
    got = np.asarray(jax.jit(dagger.labels)(state, states))
    want = {1: a, 2: b, 4: a, 5: b}
    for k in range(1, 6):
        rows = triplet == k
        expected = (jax.vmap(oracle_policy)(states[rows]) if k == 3 else
                    sac.act(want[k], (), states[rows], None, None, False)[0])
        np.testing.assert_allclose(got[rows], expected, atol=1e-5)
    assert not np.allclose(got[triplet == 1], sac.act(b, (), states[triplet == 1], None, None, False)[0], atol=0.05)


def test_bad_triplet_teachers_are_one_line_errors(tmp_path):
    # A run on every triplet whose env options no other resolve has seen: its env is built while init is traced.
    _sac_teacher(tmp_path / "sac", env_options={"triplet": 0, "episode_steps": 399})
    run = str(tmp_path / "sac")
    for value, words in (("oracle,oracle", "5 labellers for triplets 1-5"),
                         (f"oracle,{run},oracle,oracle,{tmp_path / 'missing'}", "entry 5"),
                         ):
        with pytest.raises(ConfigError) as e:
            resolve("stack", "dagger", 0, {"agent.triplet_teachers": value}, profile=None)
        assert "\n" not in str(e.value) and words in str(e.value) and "agent.triplet_teachers" in str(e.value)
    with pytest.raises(ConfigError) as e:
        resolve("stack", "dagger", 0, {"agent.triplet_teachers": ",".join([run] * 5), "agent.teacher": run},
                profile=None)
    assert "both name labellers" in str(e.value)
    assert resolve("stack", "dagger", 0, {"agent.triplet_teachers": ",".join([run] * 4 + ["oracle"])},
                   profile=None).agent_config.triplet_teachers[4] == "oracle"


def test_q_weight_climbs_the_sac_teachers_critic(tmp_path, stack_states):
    # With q_weight the loss subtracts the teacher's min Q of the policy's action over the batch's mean |Q|
    # (TD3+BC's form), so updates end at a higher value of the teacher's critic than imitation alone.
    from jaxrl_stack.agents import sac

    teacher = _sac_teacher(tmp_path / "sac", stack_states * 1.2)
    spec = envs.spec(envs.make("stack"))
    states = stack_states[:16]
    batch = {"obs": states[None], "mask": jnp.ones((1, 16))}

    def run(q_weight, updates=40):
        cfg = dagger.Config(hidden=(32,), batch_size=16, noise=0.0, lr=3e-3, teacher=str(tmp_path / "sac"),
                            q_weight=q_weight)
        state = dagger.init(jax.random.PRNGKey(0), spec, cfg)
        for i in range(updates):
            state, metrics = update(state, batch, jax.random.PRNGKey(i))
        return state, metrics

    imitation, m0 = run(0.0)
    assert imitation.teacher.critic is None and "q_policy" not in m0
    climbing, m1 = run(2.5)
    assert climbing.teacher.critic is not None
    # The loss itself: the imitation part minus the scaled value, by hand from sac's critic.
    inputs = dagger.policy_input(climbing, states)
    labels = dagger.labels(climbing, states)
    total, (action, imitation_part, _, value) = dagger.loss(climbing.policy, climbing, inputs, labels, jnp.ones(16),
                                                             None, states)
    q1, q2 = sac.critic_network(teacher.config).apply(
        teacher.critic, sac.features(teacher.config, climbing.teacher.obs_stats, states), action)
    q = np.minimum(np.asarray(q1), np.asarray(q2))
    np.testing.assert_allclose(value, q.mean(), rtol=1e-5)
    np.testing.assert_allclose(total, imitation_part - 2.5 * q.mean() / np.abs(q).mean(), rtol=1e-5)

    def value_of(state):
        act_ = jnp.tanh(dagger.network(state.config, spec).apply(state.policy, dagger.policy_input(state, states)))
        return float(jnp.mean(dagger.teacher_value(climbing.teacher, states, act_)))

    assert value_of(climbing) > value_of(imitation) + 1e-3
    np.testing.assert_allclose(m1["q_policy"], value_of(climbing), rtol=0.2, atol=0.05)  # before the last step
    assert float(m1["imitation_loss"]) > float(m0["imitation_loss"])  # it trades imitation for value


def test_q_weight_without_a_critic_is_a_one_line_error():
    for value, reason in (("1", "needs a critic"), ("-1", "a number >= 0")):
        with pytest.raises(ConfigError) as e:
            resolve("stack", "dagger", 0, {"agent.q_weight": value}, profile=None)
        message = str(e.value)
        assert "\n" not in message and "agent.q_weight=" in message and reason in message
