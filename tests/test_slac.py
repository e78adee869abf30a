"""SLAC on synthetic uint8 image batches: tiny sizes, CPU, one compile of act and update each."""
from __future__ import annotations

import collections
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.core import EnvSpec
from jaxrl_stack import replay as rb
from jaxrl_stack.agents import slac

SIDE, ACTIONS, ENVS = 8, 2, 3
SPEC = EnvSpec(obs={"pixels": jax.ShapeDtypeStruct((SIDE, SIDE, 3), jnp.uint8)}, action_size=ACTIONS,
               episode_length=20, action_repeat=1)
CFG = slac.Config(history_length=3, feature_size=8, base_depth=2, latent1_size=2, latent2_size=4, model_hidden=8,
                  hidden=(8,), batch_size=6, model_batch_size=3, pretrain_steps=2, model_lr=3e-3)
TRACES = collections.Counter()


def _counted(name, fn):
    def wrapped(*args):
        TRACES[name] += 1
        return fn(*args)
    return wrapped


UPDATE = jax.jit(_counted("update", slac.update))
ACT = jax.jit(_counted("act", slac.act), static_argnums=5)


def _batch(key, length, batch):
    """Smooth moving blobs (learnable) as uint8 frames [L, B, H, W, 3], with actions and rewards."""
    k1, k2 = jax.random.split(key)
    centre = jax.random.uniform(k1, (batch, 2), minval=1, maxval=SIDE - 1)
    actions = jax.random.uniform(k2, (length, batch, ACTIONS), minval=-1, maxval=1)
    pos = centre + jnp.cumsum(actions, 0) * 0.5  # [L, B, 2]
    grid = jnp.arange(SIDE, dtype=jnp.float32)
    dy = (grid[None, None, :, None] - pos[..., 0, None, None]) ** 2
    dx = (grid[None, None, None, :] - pos[..., 1, None, None]) ** 2
    blob = jnp.exp(-(dx + dy) / 4.0)  # [L, B, H, W]
    pixels = (255 * jnp.stack([blob, 1 - blob, 0.5 * blob], -1)).astype(jnp.uint8)
    reward = jnp.concatenate([jnp.zeros((1, batch)), -jnp.abs(actions[:-1]).sum(-1)], 0)
    return dict(obs={"pixels": pixels}, action=actions, reward=reward, terminal=jnp.zeros((length, batch)),
                first=jnp.zeros((length, batch)), mask=jnp.ones((length, batch)))


@pytest.fixture(scope="module")
def state():
    return jax.jit(lambda k: slac.init(k, SPEC, CFG))(jax.random.PRNGKey(0))


@pytest.fixture(scope="module")
def batch():
    return _batch(jax.random.PRNGKey(1), slac.sequence_length(CFG), slac.batch_size(CFG))


def test_paper_sized_network_shapes():
    """The default config on 64x64x3: 256 features, z1 32, z2 256, 64x64x3 decoder means (shapes only)."""
    spec = EnvSpec(obs={"pixels": jax.ShapeDtypeStruct((64, 64, 3), jnp.uint8)}, action_size=6, episode_length=250,
                   action_repeat=4)
    cfg = slac.Config()
    state = jax.eval_shape(lambda k: slac.init(k, spec, cfg), jax.random.PRNGKey(0))
    model, actor, critic = slac.build_networks(cfg, spec)
    images = jax.ShapeDtypeStruct((9, 2, 64, 64, 3), jnp.float32)
    feats = jax.eval_shape(lambda p, x: model.apply(p, x, method=slac.LatentModel.encode), state.model, images)
    assert (feats.shape, feats.dtype) == ((9, 2, 256), jnp.float32)
    z = jax.ShapeDtypeStruct((9, 2, 288), jnp.float32)
    recon = jax.eval_shape(lambda p, z: model.apply(p, z, method=slac.LatentModel.decode), state.model, z)
    assert (recon.shape, recon.dtype) == ((9, 2, 64, 64, 3), jnp.float32)
    x = jax.ShapeDtypeStruct((2, 8 * 256 + 7 * 6), jnp.float32)
    mean, log_std = jax.eval_shape(actor.apply, state.actor, x)
    assert mean.shape == log_std.shape == (2, 6)
    assert slac.sequence_length(cfg) == 9 and slac.batch_size(cfg) == 256 and cfg.model_batch_size == 32
    assert slac.pretrain_steps(cfg) == 100_000
    carry = jax.eval_shape(lambda s: slac.init_carry(s, 4), state)
    assert carry.frames.shape == (4, 8, 64, 64, 3) and carry.frames.dtype == jnp.uint8
    assert carry.actions.shape == (4, 7, 6) and carry.actions.dtype == jnp.float32


def test_layers_start_glorot_uniform_as_in_the_official_model():
    """Every kernel of the model, actor and critic lies within, and fills, its glorot-uniform bound; biases are 0."""
    cfg = slac.Config(base_depth=8, feature_size=32, latent1_size=8, latent2_size=16, model_hidden=32, hidden=(32, 32))
    spec = EnvSpec(obs={"pixels": jax.ShapeDtypeStruct((16, 16, 3), jnp.uint8)}, action_size=ACTIONS,
                   episode_length=20, action_repeat=1)
    st = jax.jit(lambda k: slac.init(k, spec, cfg))(jax.random.PRNGKey(3))
    checked = 0
    for params in (st.model, st.actor, st.critic):
        for path, x in jax.tree_util.tree_leaves_with_path(params):
            name = jax.tree_util.keystr(path)
            if name.endswith("['bias']"):
                assert not np.any(np.asarray(x)), name
            elif name.endswith("['kernel']"):
                receptive = int(np.prod(x.shape[:-2]))
                bound = np.sqrt(6.0 / (receptive * (x.shape[-2] + x.shape[-1])))
                peak = float(np.abs(np.asarray(x)).max())
                assert bound * 0.7 < peak <= bound * (1 + 1e-6), (name, peak, bound)
                checked += 1
    assert checked >= 20


def test_decoder_output_passes_a_leaky_relu():
    """The decoder's means: negative values only as the 0.2-sloped leak of its last layer, as in the official code."""
    dec = slac.ConvDecoder((16, 16, 3), base_depth=4)
    z = jax.random.normal(jax.random.PRNGKey(0), (64, 12))
    params = dec.init(jax.random.PRNGKey(1), z)
    out = np.asarray(dec.apply(params, z))
    linear = dict(params["params"])  # the same decoder with its output layer's kernel and bias negated
    last = sorted(linear, key=lambda k: int(k.split("_")[-1]))[-1]
    linear[last] = jax.tree.map(lambda v: -v, linear[last])
    flipped = np.asarray(dec.apply({"params": linear}, z))
    # leaky(y) for y and -y: where one is y > 0 the other is -0.2 y
    big = np.maximum(out, flipped)
    np.testing.assert_allclose(np.minimum(out, flipped), -0.2 * big, rtol=1e-4, atol=1e-6)
    assert out.min() < 0 < out.max()


def test_network_output_shapes_and_dtypes(state, batch):
    model, actor, critic = slac.build_networks(CFG, SPEC)
    length, b = slac.sequence_length(CFG), slac.batch_size(CFG)
    images = slac.model_images(batch["obs"]["pixels"], SPEC)
    assert images.dtype == jnp.float32 and float(images.max()) <= 1.0 and float(images.min()) >= 0.0
    feats = model.apply(state.model, images, method=slac.LatentModel.encode)
    assert (feats.shape, feats.dtype) == ((length, b, CFG.feature_size), jnp.float32)
    z1, z2, m1, s1 = slac.posterior(model, state.model, feats, batch["action"], jax.random.PRNGKey(2))
    assert z1.shape == m1.shape == s1.shape == (length, b, CFG.latent1_size)
    assert z2.shape == (length, b, CFG.latent2_size)
    assert all(x.dtype == jnp.float32 for x in (z1, z2, m1, s1)) and bool(jnp.all(s1 > 0))
    m_p, s_p = model.apply(state.model, z2[:-1], batch["action"][:-1], method=slac.LatentModel.prior1)
    assert m_p.shape == s_p.shape == (length - 1, b, CFG.latent1_size) and bool(jnp.all(s_p > 0))
    z = jnp.concatenate([z1, z2], -1)
    recon = model.apply(state.model, z, method=slac.LatentModel.decode)
    assert (recon.shape, recon.dtype) == ((length, b, SIDE, SIDE, 3), jnp.float32)
    r_mean, r_std = model.apply(state.model, z[:-1], batch["action"][:-1], z[1:], method=slac.LatentModel.reward_dist)
    assert r_mean.shape == r_std.shape == (length - 1, b) and bool(jnp.all(r_std > 0))
    tr = slac.actor_critic_inputs(state, batch, jax.random.PRNGKey(3))
    h = CFG.history_length
    assert tr["x"].shape == tr["next_x"].shape == (b, h * CFG.feature_size + (h - 1) * ACTIONS)
    assert tr["z"].shape == tr["next_z"].shape == (b, CFG.latent1_size + CFG.latent2_size)
    mean, log_std = actor.apply(state.actor, tr["x"])
    assert mean.shape == log_std.shape == (b, ACTIONS)
    q1, q2 = critic.apply(state.critic, tr["z"], tr["action"])
    assert q1.shape == q2.shape == (b,) and q1.dtype == jnp.float32


def test_critic_model_weight_trains_the_model_on_the_critics_loss(state, batch):
    # With the weight on, the model's step also descends the critics' TD loss through the latent they read:
    # that loss, under the stepped model, falls below the one the ELBO's step alone leaves. The actor-critic
    # step is the same either way, and pre-training leaves the critics' loss out.
    on = state.replace(config=dataclasses.replace(CFG, critic_model_weight=1e4))
    key = jax.random.PRNGKey(7)
    off_next, _ = UPDATE(state, batch, key)  # the module's one trace of update
    on_next, _ = jax.jit(slac.update)(on, batch, key)
    sub = jax.tree.map(lambda x: x[:, :CFG.model_batch_size], batch)
    k_model = jax.random.split(key)[0]  # update's key for the model step, whose critics' term folds in 1
    td = jax.jit(lambda params: slac.critic_model_loss(params, state, sub, jax.random.fold_in(k_model, 1)))
    assert float(td(on_next.model)) < min(float(td(off_next.model)), float(td(state.model)))
    for name in ("actor", "critic", "target_critic", "log_alpha"):
        assert jax.tree.all(jax.tree.map(jnp.array_equal, getattr(on_next, name), getattr(off_next, name)))
    assert not jax.tree.all(jax.tree.map(jnp.array_equal, on_next.model, off_next.model))
    # Pre-training with the weight is the very program without it (so it leaves the same model), traced, not compiled.
    pretrain = lambda s: str(jax.make_jaxpr(slac.pretrain_update)(s, batch, key))  # noqa: E731
    assert pretrain(on) == pretrain(state)
    with pytest.raises(ValueError, match="critic_model_weight=-1.0 is not valid"):
        slac.Config(critic_model_weight=-1.0)


def test_elbo_rises_on_fixed_batch(state, batch):
    losses, elbo_terms = [], []
    s = state
    for i in range(40):
        s, m = UPDATE(s, batch, jax.random.PRNGKey(100 + i))
        losses.append(float(m["model_loss"]))
        elbo_terms.append(float(m["image_log_lik"]) - float(m["kl"]))
    assert all(np.isfinite(losses))
    assert np.mean(losses[-5:]) < np.mean(losses[:5]) - 1.0, losses
    assert np.mean(elbo_terms[-5:]) > np.mean(elbo_terms[:5]), elbo_terms
    assert int(s.model_step) == 40 and int(s.step) == 40


def test_update_keeps_state_structure_and_traces_once(state, batch):
    s1, m1 = UPDATE(state, batch, jax.random.PRNGKey(5))
    masked = dict(batch, mask=batch["mask"].at[2:, :2].set(0.0), terminal=batch["terminal"].at[-1, 3].set(1.0))
    s2, m2 = UPDATE(s1, masked, jax.random.PRNGKey(6))
    assert TRACES["update"] == 1
    assert jax.tree.structure(s2) == jax.tree.structure(state)
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(s2)):
        assert a.shape == b.shape and a.dtype == b.dtype
    for name in ("model_loss", "kl", "critic_loss", "actor_loss", "alpha", "entropy", "q_mean"):
        assert m2[name].shape == () and m2[name].dtype == jnp.float32 and np.isfinite(float(m2[name])), name
    pre_state, pre_metrics = jax.jit(slac.pretrain_update)(state, batch, jax.random.PRNGKey(7))
    assert int(pre_state.model_step) == 1 and int(pre_state.step) == 0
    assert jax.tree.structure(pre_state) == jax.tree.structure(state)


def test_actor_carry_resets_on_first(state):
    key = jax.random.PRNGKey(8)
    frames = jax.random.randint(key, (4, ENVS, SIDE, SIDE, 3), 0, 256).astype(jnp.uint8)
    carry = slac.init_carry(state, ENVS)
    a0, carry = ACT(state, carry, {"pixels": frames[0]}, jnp.ones(ENVS), key, True)
    assert a0.shape == (ENVS, ACTIONS) and a0.dtype == jnp.float32 and bool(jnp.all(jnp.abs(a0) <= 1))
    assert bool(jnp.all(carry.frames == frames[0][:, None]))  # every slot holds the first frame
    np.testing.assert_allclose(carry.actions[:, -1], a0)
    np.testing.assert_allclose(carry.actions[:, :-1], 0.0)
    a1, carry = ACT(state, carry, {"pixels": frames[1]}, jnp.zeros(ENVS), key, True)
    a2, carry = ACT(state, carry, {"pixels": frames[2]}, jnp.array([0.0, 1.0, 0.0]), key, False)
    assert TRACES["act"] == 2  # explore=True and explore=False, each traced once
    # Env 1 restarted: its window is the new frame only, and no past actions.
    assert bool(jnp.all(carry.frames[1] == frames[2][1]))
    np.testing.assert_allclose(carry.actions[1, :-1], 0.0)
    np.testing.assert_allclose(carry.actions[1, -1], a2[1])
    # Envs 0 and 2 slide: frames (0, 1, 2), actions (a1, a2).
    for n in (0, 2):
        for slot in range(3):
            assert bool(jnp.all(carry.frames[n, slot] == frames[slot][n]))
        np.testing.assert_allclose(carry.actions[n], jnp.stack([a1[n], a2[n]]))
    # The policy of an env depends only on its own window.
    b2, _ = ACT(state, carry, {"pixels": frames[3].at[0].set(0)}, jnp.zeros(ENVS), key, False)
    b3, _ = ACT(state, carry, {"pixels": frames[3]}, jnp.zeros(ENVS), key, False)
    np.testing.assert_allclose(b2[1:], b3[1:], rtol=1e-6)


def test_observe_records_the_executed_action(state):
    key = jax.random.PRNGKey(9)
    frames = jax.random.randint(key, (2, ENVS, SIDE, SIDE, 3), 0, 256).astype(jnp.uint8)
    carry = slac.init_carry(state, ENVS)
    executed = jnp.full((ENVS, ACTIONS), 0.25)
    carry = slac.observe(state, carry, {"pixels": frames[0]}, jnp.ones(ENVS), executed)
    carry = slac.observe(state, carry, {"pixels": frames[1]}, jnp.zeros(ENVS), -executed)
    np.testing.assert_allclose(carry.actions[:, -2:], jnp.stack([executed, -executed], 1))
    assert bool(jnp.all(carry.frames[:, -1] == frames[1])) and bool(jnp.all(carry.frames[:, -2] == frames[0]))


def test_replay_sequences_never_cross_an_episode_start():
    """Episodes of random lengths in a wrapped ring buffer; every masked-in step stays in the starting episode."""
    length = slac.sequence_length(slac.Config())
    rng = np.random.default_rng(0)
    example = dict(obs={"pixels": jax.ShapeDtypeStruct((SIDE, SIDE, 3), jnp.uint8)},
                   action=jax.ShapeDtypeStruct((ACTIONS,), jnp.float32), reward=jax.ShapeDtypeStruct((), jnp.float32),
                   terminal=jax.ShapeDtypeStruct((), jnp.float32), first=jax.ShapeDtypeStruct((), jnp.float32),
                   episode=jax.ShapeDtypeStruct((), jnp.int32))
    state = rb.init(example, 40, 2)
    episode, left, next_id = np.zeros(2, np.int32), np.zeros(2, np.int32), 0
    for t in range(97):  # wraps the 40-row buffer
        first = left == 0
        for n in np.flatnonzero(first):
            episode[n], left[n], next_id = next_id, rng.integers(3, 15), next_id + 1
        left -= 1
        step = dict(obs={"pixels": jnp.full((2, SIDE, SIDE, 3), t % 256, jnp.uint8)}, action=jnp.zeros((2, ACTIONS)),
                    reward=jnp.zeros(2), terminal=jnp.zeros(2), first=jnp.asarray(first, jnp.float32),
                    episode=jnp.asarray(episode))
        state = rb.add(state, step)
    sample = jax.jit(rb.sample, static_argnums=(2, 3))
    full = 0
    for i in range(5):
        s = jax.device_get(sample(state, jax.random.PRNGKey(i), 64, length))
        mask, ep, first = s["mask"], s["episode"], s["first"]
        assert mask.shape == (length, 64) and s["obs"]["pixels"].dtype == np.uint8
        assert np.all(mask[0] == 1) and np.all(np.diff(mask, axis=0) <= 0)  # a prefix of each sequence
        assert np.all((ep == ep[0]) | (mask == 0))
        assert np.all((first[1:] == 0) | (mask[1:] == 0))
        # Frames are chronological within the kept part (time stamps t % 256 increase by one).
        t = s["obs"]["pixels"][:, :, 0, 0, 0].astype(int)
        assert np.all((np.diff(t, axis=0) % 256 == 1) | (mask[1:] == 0))
        full += int(mask.all(0).sum())
    assert full > 0.5 * 5 * 64


def test_bfloat16_convs_keep_float32_parameters_and_outputs(state, batch):
    """conv_dtype=bfloat16: the convolutions run in bf16, parameters, gradients, features and means stay f32."""
    cfg = dataclasses.replace(CFG, conv_dtype="bfloat16")
    model, _, _ = slac.build_networks(cfg, SPEC)
    images = slac.model_images(batch["obs"]["pixels"], SPEC)
    jaxpr = str(jax.make_jaxpr(lambda p, x: model.apply(p, x, method=slac.LatentModel.encode))(state.model, images))
    convs = [line for line in jaxpr.splitlines() if "conv_general_dilated" in line]
    assert convs and all("bf16" in line for line in convs)
    feats = model.apply(state.model, images, method=slac.LatentModel.encode)
    assert feats.dtype == jnp.float32
    bf_state = state.replace(config=cfg)
    key = jax.random.PRNGKey(4)
    loss = jax.jit(lambda p, s: slac.model_loss(p, s, batch, key)[0])
    loss32, loss16 = loss(state.model, state), loss(state.model, bf_state)
    assert abs(float(loss16) - float(loss32)) < 0.01 * abs(float(loss32))
    grads = jax.jit(jax.grad(loss))(state.model, bf_state)
    assert all(g.dtype == jnp.float32 for g in jax.tree.leaves(grads))
    assert all(bool(jnp.isfinite(g).all()) for g in jax.tree.leaves(grads))


def test_unknown_conv_dtype_is_a_one_line_config_error():
    from jaxrl_stack.config import ConfigError, resolve

    with pytest.raises(ConfigError, match=r"agent.conv_dtype='float16'.*valid: float32, bfloat16"):
        resolve("stack_pixels", "slac", overrides={"agent.conv_dtype": "float16"})


def test_unknown_decoder_upsample_is_a_one_line_config_error():
    from jaxrl_stack.config import ConfigError, resolve

    with pytest.raises(ConfigError, match=r"agent.decoder_upsample='nearest'.*valid: transpose, subpixel"):
        resolve("stack_pixels", "slac", overrides={"agent.decoder_upsample": "nearest"})


@pytest.mark.parametrize("kernel", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("side", [1, 4, 7])
def test_subpixel_conv_transpose_matches_flax_conv_transpose(kernel, side):
    """Same parameters, same outputs (and input gradients) as nn.ConvTranspose(stride 2, SAME)."""
    import flax.linen as nn

    from jaxrl_stack.networks import SubpixelConvTranspose

    x = jax.random.normal(jax.random.PRNGKey(0), (2, side, side, 5))
    ref = nn.ConvTranspose(6, (kernel, kernel), strides=(2, 2), padding="SAME")
    params = ref.init(jax.random.PRNGKey(1), x)
    # random biases too (they start at zero), and a kernel with no symmetry to hide a flipped tap
    params = jax.tree.map(lambda a: a + jax.random.normal(jax.random.PRNGKey(3), a.shape), params)
    ours = SubpixelConvTranspose(6, kernel)
    assert jax.tree.map(jnp.shape, ours.init(jax.random.PRNGKey(1), x)) == jax.tree.map(jnp.shape, params)
    want, got = ref.apply(params, x), ours.apply(params, x)
    assert got.shape == want.shape == (2, 2 * side, 2 * side, 6)
    np.testing.assert_allclose(got, want, atol=1e-4, rtol=1e-5)
    g_want = jax.grad(lambda x: (ref.apply(params, x) ** 2).sum())(x)
    g_got = jax.grad(lambda x: (ours.apply(params, x) ** 2).sum())(x)
    np.testing.assert_allclose(g_got, g_want, atol=1e-3, rtol=1e-4)


def test_decoder_upsamples_share_parameters_and_outputs():
    """A run saved with one way of upsampling loads and decodes the same with the other."""
    from jaxrl_stack.networks import ConvDecoder

    z = jax.random.normal(jax.random.PRNGKey(0), (3, 40))
    transpose, subpixel = ConvDecoder((32, 32, 3), 8, upsample="transpose"), ConvDecoder((32, 32, 3), 8)
    params = transpose.init(jax.random.PRNGKey(1), z)
    assert jax.tree.map(jnp.shape, subpixel.init(jax.random.PRNGKey(1), z)) == jax.tree.map(jnp.shape, params)
    np.testing.assert_allclose(subpixel.apply(params, z), transpose.apply(params, z), atol=1e-5)
    with pytest.raises(ValueError, match=r"upsample='bilinear' is not valid; valid: transpose, subpixel"):
        ConvDecoder((32, 32, 3), 8, upsample="bilinear").init(jax.random.PRNGKey(1), z)


def test_actor_critic_transition_is_the_last_of_the_sequence(state, batch):
    """With action_t = t, reward_t = 100 + t, terminal_t = t / 100 and mask_t = 1 - t / 200: the critic
    sees (z_{H-1}, a_{H-1}) -> z_H with row H's reward, discount and mask (the reward a_{H-1} earned);
    the actor's input holds actions 0..H-2 and its next input actions 1..H-1."""
    h, length = CFG.history_length, slac.sequence_length(CFG)
    t = jnp.arange(length, dtype=jnp.float32)[:, None]
    b = batch["reward"].shape[1]
    stamped = dict(batch, action=jnp.broadcast_to(t[..., None], batch["action"].shape),
                   reward=jnp.broadcast_to(100 + t, (length, b)), terminal=jnp.broadcast_to(t / 100, (length, b)),
                   mask=jnp.broadcast_to(1 - t / 200, (length, b)))
    tr = slac.actor_critic_inputs(state, stamped, jax.random.PRNGKey(4))
    np.testing.assert_allclose(tr["action"], h - 1)
    np.testing.assert_allclose(tr["reward"], (100 + h) * CFG.reward_scale)
    np.testing.assert_allclose(tr["discount"], CFG.gamma * (1 - h / 100), rtol=1e-6)
    np.testing.assert_array_equal(tr["critic_z"], tr["z"])  # with n_step 1 the critics' step is the actor's
    np.testing.assert_allclose(tr["weight"], 1 - h / 200, rtol=1e-6)
    feats = h * CFG.feature_size
    acts = np.arange(h - 1, dtype=np.float32).repeat(ACTIONS)
    np.testing.assert_allclose(tr["x"][:, feats:], np.broadcast_to(acts, (b, acts.size)))
    np.testing.assert_allclose(tr["next_x"][:, feats:], np.broadcast_to(acts + 1, (b, acts.size)))


@pytest.mark.parametrize("n", [2, 3])
def test_n_step_critic_targets_sum_the_last_n_rewards_and_skip_episode_starts(state, batch, n):
    """With action_t = t, reward_t = 100 + t and terminal_t = t / 100: the critics' transition starts at row
    H - n with its action, sums rewards H - n + 1 .. H with gamma^k and discounts by gamma^n (1 - terminal_H);
    the actor's inputs are those of n_step 1; a sequence with an episode start in rows H - n + 1 .. H has
    weight 0, and one whose start is at row H - n keeps its weight."""
    h, length, g = CFG.history_length, slac.sequence_length(CFG), CFG.gamma
    t = jnp.arange(length, dtype=jnp.float32)[:, None]
    b = batch["reward"].shape[1]
    stamped = dict(batch, action=jnp.broadcast_to(t[..., None], batch["action"].shape),
                   reward=jnp.broadcast_to(100 + t, (length, b)), terminal=jnp.broadcast_to(t / 100, (length, b)))
    one = slac.actor_critic_inputs(state, stamped, jax.random.PRNGKey(4))
    state_n = state.replace(config=dataclasses.replace(CFG, n_step=n, cross_episodes=True))
    tr = slac.actor_critic_inputs(state_n, stamped, jax.random.PRNGKey(4))
    np.testing.assert_allclose(tr["action"], h - n)
    want = sum(g ** k * (100 + h - n + 1 + k) for k in range(n)) * CFG.reward_scale
    np.testing.assert_allclose(tr["reward"], want, rtol=1e-6)
    np.testing.assert_allclose(tr["discount"], g ** n * (1 - h / 100), rtol=1e-6)
    for key in ("z", "next_z", "x", "next_x"):
        np.testing.assert_array_equal(tr[key], one[key])
    model, _, _ = slac.build_networks(CFG, SPEC)  # the posterior sample at row h - n
    feats = model.apply(state.model, slac.model_images(stamped["obs"]["pixels"], SPEC), method=slac.LatentModel.encode)
    z1, z2, _, _ = slac.posterior(model, state.model, feats, stamped["action"], jax.random.PRNGKey(4),
                                  slac.filter_starts(state_n.config, stamped["first"]))
    np.testing.assert_allclose(tr["critic_z"], jnp.concatenate([z1, z2], -1)[h - n], atol=1e-6)
    assert not np.allclose(tr["critic_z"], tr["z"])
    starts = [0, h - n, h - n + 1, h, 0, h][:b]
    tr = slac.actor_critic_inputs(state_n, _with_starts(stamped, starts), jax.random.PRNGKey(4))
    expected = [1.0 if s == 0 or s <= h - n else 0.0 for s in starts]
    np.testing.assert_array_equal(np.asarray(tr["weight"]), expected)


def test_n_step_outside_1_to_history_length_is_a_one_line_error():
    for bad in (0, CFG.history_length + 1):
        with pytest.raises(ValueError, match=rf"agent.n_step={bad} is not valid; valid choices: an integer from 1"):
            dataclasses.replace(CFG, n_step=bad)


def _with_starts(batch, starts):
    """The batch with an episode starting at row starts[b] of sequence b (0: none after row 0)."""
    length, b = batch["first"].shape
    rows = jnp.arange(length)[:, None]
    first = ((rows == jnp.asarray(starts)[None]) & (rows > 0)).astype(jnp.float32)
    return dict(batch, first=first)


def test_cross_episode_windows_are_the_ones_acting_sees(state, batch):
    """The actor-critic's windows of a sequence with an episode start inside equal ActorCarry's windows
    when acting through the same frames, resets and actions."""
    state = state.replace(config=dataclasses.replace(CFG, cross_episodes=True))
    h = CFG.history_length
    starts = [0, 1, 2, 3, 1, 2][:batch["first"].shape[1]]
    seq = _with_starts(batch, starts)
    tr = slac.actor_critic_inputs(state, seq, jax.random.PRNGKey(5))
    model, _, _ = slac.build_networks(CFG, SPEC)
    carry = slac.init_carry(state, len(starts))
    windows = []
    for t in range(h + 1):
        first = jnp.ones(len(starts)) if t == 0 else seq["first"][t]
        frames, actions = slac.slide_window(carry, {"pixels": seq["obs"]["pixels"][t]}, first)
        feats = model.apply(state.model, slac.model_images(frames, SPEC), method=slac.LatentModel.encode)
        windows.append(slac.actor_input(feats, actions))
        carry = slac.observe(state, carry, {"pixels": seq["obs"]["pixels"][t]}, first, seq["action"][t])
    np.testing.assert_allclose(tr["x"], windows[h - 1], atol=1e-5)
    np.testing.assert_allclose(tr["next_x"], windows[h], atol=1e-5)
    # The transition into an episode's first step (start at row h) is left out.
    np.testing.assert_array_equal(np.asarray(tr["weight"]), [0.0 if s == h else 1.0 for s in starts])


def test_filter_restarts_at_an_episode_start(state, batch):
    """Latents from an episode's first step on do not depend on the frames and actions before it, and
    the reward of the step into it is not fitted."""
    state = state.replace(config=dataclasses.replace(CFG, cross_episodes=True))
    model, _, _ = slac.build_networks(CFG, SPEC)
    seq = _with_starts(batch, [2] * batch["first"].shape[1])
    feats = model.apply(state.model, slac.model_images(seq["obs"]["pixels"], SPEC), method=slac.LatentModel.encode)
    other_feats = feats.at[:2].set(feats[:2] + 3.0)
    other_actions = seq["action"].at[:2].set(-seq["action"][:2])
    key = jax.random.PRNGKey(6)
    z = slac.posterior(model, state.model, feats, seq["action"], key, seq["first"])
    z_other = slac.posterior(model, state.model, other_feats, other_actions, key, seq["first"])
    for a, b in zip(z, z_other):
        np.testing.assert_allclose(a[2:], b[2:], atol=1e-6)
        assert not np.allclose(a[:2], b[:2])
    # Without the start, the same change reaches every later step.
    z_plain = slac.posterior(model, state.model, other_feats, other_actions, key)
    assert not np.allclose(z[0][2:], z_plain[0][2:])
    loss = slac.model_loss(state.model, state, seq, key)[0]
    odd_reward = dict(seq, reward=seq["reward"].at[2].set(1e6))
    np.testing.assert_allclose(slac.model_loss(state.model, state, odd_reward, key)[0], loss, rtol=1e-6)
    fitted = dict(seq, reward=seq["reward"].at[3].set(1e6))
    assert float(slac.model_loss(state.model, state, fitted, key)[0]) > float(loss) + 1e3
    # The loss reads the restarted latents: with the filter running on through the start it differs.
    plain = state.replace(config=CFG)
    assert float(slac.model_loss(plain.model, plain, seq, key)[0]) != pytest.approx(float(loss), rel=1e-6)


def test_update_takes_every_gradient_from_the_same_state(state, batch):
    """The actor-critic half of update reads the model as it was before the model half's step."""
    key = jax.random.PRNGKey(7)
    k_model, k_ac = jax.random.split(key)
    new, _ = UPDATE(state, batch, key)
    modelled, _ = jax.jit(slac.pretrain_update)(state, batch, k_model)
    acted, _ = jax.jit(slac.actor_critic_update)(state, batch, k_ac)
    for got, want in ((new.model, modelled.model), (new.actor, acted.actor), (new.critic, acted.critic),
                      (new.target_critic, acted.target_critic), (new.log_alpha, acted.log_alpha)):
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    assert int(new.model_step) == int(state.model_step) + 1 and int(new.step) == int(state.step) + 1
    # The model step does change what the actor-critic would see.
    late, _ = jax.jit(slac.actor_critic_update)(modelled, batch, k_ac)
    assert not all(np.allclose(a, b) for a, b in zip(jax.tree.leaves(late.actor), jax.tree.leaves(acted.actor)))
