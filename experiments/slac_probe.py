"""What a trained SLAC model knows of the stacking scene: linear probes from its features and latents to the state.

    python experiments/slac_probe.py --run-dir runs/stack/slac_demos-s0 --teacher runs/stack/sac_no_ln-s0

SLAC's actor acts on the encoder features of its last frames and its critics on the filtered latent, and
neither trains the encoder: whatever the actor-critic needs of the scene must already be in what the latent
model learned from reconstructing the images. This measures how much of it is there.

The teacher (`--teacher`, a sac run folder on the stack env, or `oracle`) plays `--envs` episodes of the
run's stack_pixels env with Gaussian noise of `--noise` on its actions (`pixel_probe.collect`). The run's
latent model encodes every frame, and its filter runs the posterior over each whole episode with the
actions taken, as the critics' latents are drawn in training. A ridge regression (`--ridge`, on standardised
inputs; several values give a row each) from (a) one frame's encoder features and (b) the filtered latent
(z1 and z2) to each group of state features is fit on the first episodes and scored on the last
`--test-envs`: held-out R^2 and RMSE (metres for positions). The same probes of a model of the same config
at initialisation (`init` rows) are the floor that random convolutional features give. `--mlp-steps N`
adds a nonlinear readout, an MLP fit for N Adam steps, for what the linear one cannot see. With `--dagger
RUN_DIR`, a DAgger pixel policy's encoder (the same convolutions, trained end to end to act) on the same
frames gives `dagger` rows: what an encoder that acts well holds. One JSON line per model, input, readout
and group.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# Groups of the stack env's state (envs/stack/layout.py): what a policy must know to grasp and place red.
GROUPS = {"tcp_position": (0, 3), "finger_opening": (5, 6), "red_position": (6, 9), "green_position": (19, 22),
          "blue_position": (32, 35), "red_from_tcp": (45, 48), "blue_from_red": (48, 51)}


MOVES = 1e-3  # metres: features whose std over the frames is below this (blue's height) are left out of r2


def latents(state, pixels, actions, seed: int = 0):
    """Encoder features [T, N, F] and filtered latents [T, N, Z] of a SLAC agent state over whole episodes:
    pixels [T, N, ...] uint8, actions [T, N, A] (the action taken at each frame). One compiled program
    serves every state of one config: the parameters are its arguments, not its constants."""
    import jax
    import jax.numpy as jnp

    return jax.jit(_filter)(state, jnp.asarray(pixels), jnp.asarray(actions), jax.random.PRNGKey(seed))


def _filter(state, pixels, actions, key):
    import jax
    import jax.numpy as jnp

    from jaxrl_stack.agents import slac

    model, _, _ = slac.build_networks(state.config, state.spec)
    params = state.model
    images = slac.model_images(pixels, state.spec)
    features = jax.vmap(lambda x: model.apply(params, x, method=slac.LatentModel.encode))(images)
    k0, k_rest = jax.random.split(key)
    z1, z2, _, _ = model.apply(params, features[0], k0, method=slac.LatentModel.first_posterior)

    def step(z2_prev, inputs):
        feature, action_prev, key = inputs
        z1, z2, _, _ = model.apply(params, feature, z2_prev, action_prev, key, method=slac.LatentModel.next_posterior)
        return z2, jnp.concatenate([z1, z2], -1)

    keys = jax.random.split(k_rest, features.shape[0] - 1)
    _, rest = jax.lax.scan(step, z2, (features[1:], actions[:-1], keys))
    return features, jnp.concatenate([jnp.concatenate([z1, z2], -1)[None], rest], 0)


def dagger_features(state, pixels):
    """The encoder features [T, N, F] of a DAgger pixel policy on pixels [T, N, ...] uint8."""
    import jax
    import jax.numpy as jnp

    from jaxrl_stack.agents import dagger

    return jax.jit(_dagger_encode)(state, jnp.asarray(pixels))


def _dagger_encode(state, pixels):  # the parameters as arguments, not constants
    import jax

    from jaxrl_stack.agents import dagger

    net, params = dagger.network(state.config, state.spec), dagger.acting_params(state)
    images = jax.vmap(lambda p: dagger.policy_input(state, {"pixels": p}))(pixels)
    return jax.vmap(lambda x: net.apply(params, x, method=lambda m, x: m.encoder(x)))(images)


def _standardised(inputs, train, test):
    """Training and held-out frames [frames, F] of inputs [T, N, F], standardised by the training frames."""
    import numpy as np

    x_train, x_test = (inputs[:, envs].reshape(-1, inputs.shape[-1]).astype(np.float64) for envs in (train, test))
    mean, std = x_train.mean(0), x_train.std(0) + 1e-6
    return (x_train - mean) / std, (x_test - mean) / std


def ridge_predict(x_train, y_train, x_test, ridge: float):
    """Held-out predictions [frames, D] of a ridge regression with an intercept (penalty per training frame)."""
    import numpy as np

    x_train, x_test = (np.concatenate([x, np.ones((len(x), 1))], 1) for x in (x_train, x_test))
    gram = x_train.T @ x_train + ridge * len(x_train) * np.eye(x_train.shape[1])
    return x_test @ np.linalg.solve(gram, x_train.T @ y_train)


def mlp_predict(x_train, y_train, x_test, steps: int, seed: int = 0, hidden: int = 256, batch: int = 512):
    """Held-out predictions [frames, D] of an MLP (one hidden layer, ReLU) fit by Adam (1e-3) for `steps`
    minibatches to the standardised targets: the nonlinear readout, for what a linear one cannot see."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    mean, std = y_train.mean(0), y_train.std(0) + 1e-6
    x, y = jnp.asarray(x_train, jnp.float32), jnp.asarray((y_train - mean) / std, jnp.float32)
    k1, k2, k_draw = jax.random.split(jax.random.PRNGKey(seed), 3)
    params = {"w1": jax.random.normal(k1, (x.shape[1], hidden)) * np.sqrt(2.0 / x.shape[1]), "b1": jnp.zeros(hidden),
              "w2": jax.random.normal(k2, (hidden, y.shape[1])) * np.sqrt(1.0 / hidden), "b2": jnp.zeros(y.shape[1])}
    indices = jax.random.randint(k_draw, (steps, min(batch, len(x))), 0, len(x))
    params = jax.jit(_mlp_fit)(params, x, y, indices)
    return np.asarray(_mlp(params, jnp.asarray(x_test, jnp.float32)), np.float64) * std + mean


def _mlp_fit(params, x, y, indices):
    """Adam (1e-3) on the squared error, one step per row of indices, every step in one program."""
    import jax
    import jax.numpy as jnp
    import optax

    tx = optax.adam(1e-3)

    def one(carry, index):
        params, opt_state = carry
        grads = jax.grad(lambda p: jnp.mean((_mlp(p, x[index]) - y[index]) ** 2))(params)
        updates, opt_state = tx.update(grads, opt_state)
        return (optax.apply_updates(params, updates), opt_state), None

    return jax.lax.scan(one, (params, tx.init(params)), indices)[0][0]


def _mlp(params, x):
    import jax

    return jax.nn.relu(x @ params["w1"] + params["b1"]) @ params["w2"] + params["b2"]


def group_scores(predicted, targets, train, test) -> dict:
    """Held-out scores per state group of predictions [frames, D] of the test envs' frames of targets [T, N, D].
    r2 is 1 - the held-out squared error over the variance of the group's features across all frames (means
    over its features that move, std above MOVES: a feature that stays still within a held-out episode does
    not make it blow up); rmse is the held-out error, and rmse_mean that of predicting the training frames'
    mean."""
    import numpy as np

    y_train, y_test = (targets[:, envs].reshape(-1, targets.shape[-1]).astype(np.float64) for envs in (train, test))
    rows = {}
    for name, (lo, hi) in GROUPS.items():
        error = predicted[:, lo:hi] - y_test[:, lo:hi]
        var = np.concatenate([y_train[:, lo:hi], y_test[:, lo:hi]]).var(0)
        moves = var > MOVES ** 2
        r2 = 1.0 - (error ** 2).mean(0)[moves] / var[moves] if moves.any() else np.zeros(1)
        rows[name] = {"r2": float(r2.mean()), "rmse": float(np.sqrt((error ** 2).mean())),
                      "rmse_mean": float(np.sqrt(((y_test[:, lo:hi] - y_train[:, lo:hi].mean(0)) ** 2).mean()))}
    return rows


def ridge_scores(inputs, targets, train, test, ridge: float) -> dict:
    """group_scores of a ridge regression from inputs [T, N, F] to targets [T, N, D]; train and test select
    envs."""
    x_train, x_test = _standardised(inputs, train, test)
    y_train = targets[:, train].reshape(-1, targets.shape[-1])
    return group_scores(ridge_predict(x_train, y_train, x_test, ridge), targets, train, test)


def mlp_scores(inputs, targets, train, test, steps: int, seed: int = 0) -> dict:
    """group_scores of mlp_predict from inputs [T, N, F] to targets [T, N, D]."""
    x_train, x_test = _standardised(inputs, train, test)
    y_train = targets[:, train].reshape(-1, targets.shape[-1]).astype("float64")
    return group_scores(mlp_predict(x_train, y_train, x_test, steps, seed), targets, train, test)


def probe(run, trained_state, data, test_envs: int, ridges, seed: int = 0, dagger_state=None, mlp_steps: int = 0):
    """JSON rows for the trained model and one at initialisation (and a DAgger policy's encoder): per input
    (features, latent), readout (each ridge penalty; an MLP with mlp_steps > 0) and group."""
    import jax
    import numpy as np

    from jaxrl_stack.agents import slac

    pixels, states, _, actions = data
    n = pixels.shape[1]
    train, test = slice(0, n - test_envs), slice(n - test_envs, None)
    fresh = slac.init(jax.random.PRNGKey(seed + 1), trained_state.spec, run.agent_config)
    inputs = []
    for model_name, state in (("trained", trained_state), ("init", fresh)):
        features, latent = map(np.asarray, latents(state, pixels, actions, seed))
        inputs += [(model_name, "features", features), (model_name, "latent", latent)]
    if dagger_state is not None:
        inputs.append(("dagger", "features", np.asarray(dagger_features(dagger_state, pixels))))
    rows = []
    for model_name, input_name, x in inputs:
        readouts = [({"readout": "ridge", "ridge": r}, ridge_scores(x, states, train, test, r)) for r in ridges]
        if mlp_steps > 0:
            readouts.append(({"readout": "mlp", "steps": mlp_steps}, mlp_scores(x, states, train, test, mlp_steps,
                                                                                  seed)))
        for readout, scores in readouts:
            for group, score in scores.items():
                rows.append({"model": model_name, "input": input_name, **readout, "group": group,
                             **{k: round(v, 4) for k, v in score.items()}})
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run-dir", required=True, help="a slac run folder on stack_pixels, with its checkpoint")
    p.add_argument("--teacher", default="oracle", help="a sac run folder on the stack env, or oracle")
    p.add_argument("--envs", type=int, default=16, help="teacher episodes played")
    p.add_argument("--test-envs", type=int, default=4, help="of those, the last ones held out")
    p.add_argument("--steps", type=int, default=400, help="steps per episode")
    p.add_argument("--noise", type=float, default=0.3, help="std of the noise on the teacher's actions")
    p.add_argument("--dagger", default=None, help="a dagger run folder on the same pixels, whose encoder is "
                   "probed beside")
    p.add_argument("--ridge", type=float, nargs="+", default=[1e-3], help="ridge penalties per training frame")
    p.add_argument("--mlp-steps", type=int, default=0, help="Adam steps of an MLP readout beside the ridge ones "
                   "(0: none)")
    args = p.parse_args(argv)
    from pixel_probe import collect, counts_valid

    checks = [("--envs", args.envs, 2), ("--steps", args.steps, 2), ("--test-envs", args.test_envs, 1),
              ("--mlp-steps", args.mlp_steps, 0)]
    if not counts_valid(checks, args.test_envs, args.envs):
        return 2
    for ridge in args.ridge:
        if ridge < 0:
            print(f"error: --ridge {ridge} is not valid; valid choices: numbers >= 0", file=sys.stderr)
            return 2
    from jaxrl_stack.cli import restore_checkpoints
    from jaxrl_stack.config import ConfigError, load_run_config

    try:
        run = load_run_config(args.run_dir)
        if run.agent != "slac" or run.env != "stack_pixels":
            raise ConfigError(f"--run-dir {args.run_dir} holds a {run.agent} run on {run.env}; valid choices: a "
                              "slac run on stack_pixels")
        (state,) = restore_checkpoints(run, [args.run_dir])
        dagger_state = None
        if args.dagger:
            imitation = load_run_config(args.dagger)
            if imitation.agent != "dagger" or imitation.env != "stack_pixels":
                raise ConfigError(f"--dagger {args.dagger} holds a {imitation.agent} run on {imitation.env}; valid "
                                  "choices: a dagger run on stack_pixels")
            (dagger_state,) = restore_checkpoints(imitation, [args.dagger])
        t0 = time.perf_counter()
        options = run.env_options
        data = collect(args.teacher, args.envs, args.steps, args.noise, options["size"],
                       triplet=options["triplet"] or 1)
        print(f"{data[0].shape[0] * data[0].shape[1]} frames of the teacher in {time.perf_counter() - t0:.0f} s",
              file=sys.stderr, flush=True)
        for row in probe(run, state, data, args.test_envs, args.ridge, dagger_state=dagger_state,
                         mlp_steps=args.mlp_steps):
            print(json.dumps({"run_dir": str(args.run_dir), "frames": int(data[0].shape[0] * data[0].shape[1]),
                              **row}), flush=True)
    except (ConfigError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
