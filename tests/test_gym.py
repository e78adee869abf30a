"""The Gymnasium door (envs/gym.py): Gymnasium's own checks, the vector API contract, and equality
with the JAX env it wraps. Most checks use the pure-JAX toy env; one uses the stacking task's pixels."""
import collections
import os
import subprocess
import sys
import warnings
from itertools import combinations

import jax
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils import env_checker
from gymnasium.utils import passive_env_checker as passive
from gymnasium.vector import AutoresetMode, VectorEnv

import envs
from envs import core
from envs.gym import JaxVectorEnv, make_vec

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _reference_reset(env, seed, num_envs):
    """The documented key chain of `reset(seed=seed)`, run on the JAX env itself."""
    _, sub = jax.random.split(jax.random.PRNGKey(seed))
    return jax.vmap(env.reset)(jax.random.split(sub, num_envs))


class _CountingTraces(core.Wrapper):
    """Counts how often reset and the batched step are traced: once each for one compiled program."""

    def __init__(self, env):
        super().__init__(env)
        self.traces = collections.Counter()

    def reset(self, key):
        self.traces["reset"] += 1
        return self.env.reset(key)

    def step_batch(self, states, actions):
        self.traces["step"] += 1
        return self.env.step_batch(states, actions)


def test_gymnasium_checks_and_the_vector_contract():
    counted = _CountingTraces(envs.make("toy_point", episode_length=4))
    vec = JaxVectorEnv(counted, 3, name="toy_point")
    before = collections.Counter(counted.traces)  # the spaces' shape evaluations
    assert isinstance(vec, VectorEnv) and vec.num_envs == 3
    assert vec.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert vec.single_action_space == spaces.Box(-1.0, 1.0, (1,), np.float32)
    assert vec.action_space.shape == (3, 1) and vec.observation_space.shape == (3, 2)
    for space in (vec.single_observation_space, vec.observation_space):
        passive.check_observation_space(space)
    for space in (vec.single_action_space, vec.action_space):
        passive.check_action_space(space)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning of Gymnasium's checks fails the test
        env_checker.check_seed_deprecation(vec)
        env_checker.check_reset_return_info_deprecation(vec)
        env_checker.check_reset_return_type(vec)
        env_checker.check_reset_seed_determinism(vec)
        env_checker.check_reset_options(vec)
        passive.env_reset_passive_checker(vec, seed=0)

        # Gymnasium's step checks assume one env (scalar flags); here are the same checks, batched.
        vec.action_space.seed(0)
        actions = [vec.action_space.sample() for _ in range(6)]

        def rollout():
            return [vec.reset(seed=5)] + [vec.step(a) for a in actions]

        first = rollout()
        traced = dict(counted.traces)
        again = rollout()
        assert env_checker.data_equivalence(first, again, exact=True)  # seeded steps are deterministic
        for call in first[1:]:
            obs, rewards, terminated, truncated, infos = call
            passive.check_obs(obs, vec.observation_space, "step")
            assert obs in vec.observation_space
            assert rewards.shape == (3,) and rewards.dtype == np.float32
            assert terminated.dtype == truncated.dtype == np.bool_ and terminated.shape == truncated.shape == (3,)
            assert not (terminated & truncated).any()
            assert set(infos) == {"position"} and infos["position"].shape == (3,)
        assert first[4][3].all()  # the time limit of 4 steps truncates every env
        vec.step(actions[0].astype(np.float64))  # Gymnasium users pass any float dtype
        # One compiled program each for reset and step, whatever was passed in: no trace after the first rollout.
        assert traced == dict(before + collections.Counter(reset=1, step=1)) and counted.traces == traced
    # Every call returns fresh buffers: modifying one result never changes another.
    returned = [(call[0], call[-1]) for call in first]
    for one, other in combinations(returned, 2):
        assert not passive.data_shares_objects(one, other)
    first[1][0][:] = 7.0  # writable, and owned by the caller: the same step of the second rollout is untouched
    assert not np.array_equal(again[1][0], first[1][0])

    # reset(seed) restarts the key chain, reset() continues it, envs of one batch differ.
    o1, _ = vec.reset(seed=5)
    o2, _ = vec.reset()
    o3, _ = vec.reset(seed=5)
    o4, _ = vec.reset()
    o5, _ = vec.reset(seed=6)
    np.testing.assert_array_equal(o1, o3)
    np.testing.assert_array_equal(o2, o4)
    assert not np.array_equal(o1, o2) and not np.array_equal(o1, o5)
    assert len(np.unique(o1[:, 0])) == 3


@pytest.mark.parametrize("policy, episode_length, steps", [("random", 3, 7), ("push", 50, 30)])
def test_rewards_and_autoreset_equal_the_jax_env(policy, episode_length, steps):
    """Random actions (episodes end on the time limit) and a constant push (they terminate)."""
    num_envs, seed = 4, 11
    vec = make_vec("toy_point", num_envs=num_envs, episode_length=episode_length)
    env = envs.make("toy_point", episode_length=episode_length)
    obs, _ = vec.reset(seed=seed)
    state = _reference_reset(env, seed, num_envs)
    np.testing.assert_array_equal(obs, state.obs)
    step = jax.jit(jax.vmap(env.step))  # the env's own step, not the batched one behind the door
    vec.action_space.seed(3)
    ended = np.zeros(num_envs, bool)
    seen = {"terminated": 0, "truncated": 0, "restarted": 0}
    for _ in range(steps):
        actions = vec.action_space.sample() if policy == "random" else np.ones((num_envs, 1), np.float32)
        obs, rewards, terminated, truncated, infos = vec.step(actions)
        state = step(state, actions)
        np.testing.assert_array_equal(rewards, state.reward)
        np.testing.assert_array_equal(obs, state.obs)
        np.testing.assert_array_equal(infos["position"], state.metrics["position"])
        np.testing.assert_array_equal(truncated, state.info["truncation"] > 0)
        np.testing.assert_array_equal(terminated, (state.done > 0) & ~(state.info["truncation"] > 0))
        # NEXT_STEP: the step after an episode's end is a fresh start, reward 0, both flags false.
        assert (np.asarray(state.info["first"])[ended] == 1).all()
        assert (rewards[ended] == 0).all() and not (terminated | truncated)[ended].any()
        assert (obs[ended, 1] == 0).all() and (np.abs(obs[ended, 0]) <= 1).all()
        seen["terminated"] += int(terminated.sum())
        seen["truncated"] += int(truncated.sum())
        seen["restarted"] += int(ended.sum())
        ended = terminated | truncated
    ends = "truncated" if policy == "random" else "terminated"
    assert seen[ends] >= num_envs and seen["restarted"] >= num_envs, seen


def test_stack_pixels_spaces_and_render_show_what_the_agent_sees():
    size = 16
    vec = make_vec("stack_pixels", num_envs=2, size=size, render_mode="rgb_array", render_size=(size, size))
    pixels = vec.single_observation_space["pixels"]
    assert isinstance(vec.single_observation_space, spaces.Dict)
    assert pixels == spaces.Box(0, 255, (size, size, 3), np.uint8)
    assert vec.single_action_space.shape == (envs.make("stack").action_size,)
    obs, infos = vec.reset(seed=0)
    assert obs in vec.observation_space and obs["pixels"].dtype == np.uint8
    assert infos and all(v.shape[0] == 2 for v in infos.values())
    frames = vec.render()
    assert len(frames) == 2 and all(f.shape == (size, 2 * size, 3) and f.dtype == np.uint8 for f in frames)
    assert not np.array_equal(frames[0], frames[1])  # two random starts
    # The observation is the two front cameras side by side with column pairs averaged.
    for frame, seen in zip(frames, obs["pixels"]):
        pooled = np.round(frame.astype(np.float32).reshape(size, size, 2, 3).mean(axis=2)).astype(np.uint8)
        np.testing.assert_array_equal(pooled, seen)
    state_env = make_vec("stack", num_envs=2)
    assert state_env.single_observation_space == spaces.Box(-np.inf, np.inf, envs.spec(state_env.jax_env).obs.shape,
                                                            np.float32)


@pytest.mark.parametrize("call, message", [
    (lambda: make_vec("stak"), "unknown env 'stak'; valid envs:"),
    (lambda: make_vec("toy_point", num_envs=0), "num_envs=0 must be an integer >= 1"),
    (lambda: make_vec("toy_point", num_envs=2.0), "num_envs=2.0 must be"),
    (lambda: make_vec("toy_point", episode_lenght=3), "unknown option env.episode_lenght for env 'toy_point'"),
    (lambda: make_vec("toy_point", episode_length=0), "episode_length=0 must be >= 1"),
    (lambda: make_vec("toy_point", render_mode="human"), "render_mode='human' is not valid; valid: None, 'rgb_array'"),
    (lambda: make_vec("toy_point", render_mode="rgb_array"), "no MuJoCo model to render; valid render_mode"),
    (lambda: make_vec("stack", render_mode="rgb_array", render_cameras="top"), "unknown camera 'top'; valid cameras:"),
    (lambda: make_vec("stack", render_mode="rgb_array", render_size=(0, 8)), "render_size=(0, 8) must be"),
    (lambda: make_vec("toy_point").reset(seed=-1), "seed=-1 must be an integer"),
    (lambda: make_vec("toy_point").reset(options={"reset_mask": 1}), "reset options ['reset_mask'] are not supported"),
    (lambda: make_vec("toy_point").render(), "render() needs render_mode='rgb_array'"),
    (lambda: make_vec("toy_point").step(np.zeros((1, 1))), "call reset() before step()"),
    (lambda: _reset(make_vec("toy_point", num_envs=2)).step(np.zeros(2)), "actions of shape (2,) do not fit"),
])
def test_bad_arguments_are_one_line_errors(call, message):
    with pytest.raises((ValueError, RuntimeError)) as err:
        call()
    assert message in str(err.value) and "\n" not in str(err.value)


def _reset(vec):
    vec.reset(seed=0)
    return vec


def test_envs_import_without_gymnasium_and_the_door_names_the_install():
    code = ("import sys; sys.modules['gymnasium'] = None\n"
            "import envs; envs.make('toy_point')\n"
            "try:\n    import envs.gym\nexcept ImportError as e:\n    print(e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         env=dict(os.environ, PYTHONPATH=ROOT, JAX_PLATFORMS="cpu"), check=True)
    assert out.stdout.strip() == "envs.gym needs gymnasium, an optional extra: pip install -e '.[gym]'"
