"""DM-Control tasks from MuJoCo Playground, run with the MJX "jax" implementation.

Playground ships the task XMLs, so nothing is downloaded. Its own episode and
action-repeat handling is switched off; ours (envs.core.wrap) is used instead.
Action repeats follow the DM-Control-from-states literature (TD-MPC / PlaNet
conventions): 8 for cartpole, 4 for cheetah, 2 elsewhere.
"""
from __future__ import annotations

from envs import core
from envs.core import State

# name -> (Playground name, default action repeat)
TASKS = {
    "cartpole_swingup": ("CartpoleSwingup", 8),
    "cartpole_balance": ("CartpoleBalance", 8),
    "cheetah_run": ("CheetahRun", 4),
    "walker_walk": ("WalkerWalk", 2),
    "walker_run": ("WalkerRun", 2),
    "hopper_hop": ("HopperHop", 2),
    "humanoid_run": ("HumanoidRun", 2),
    "finger_spin": ("FingerSpin", 2),
    "reacher_easy": ("ReacherEasy", 2),
}

EPISODE_STEPS = 1000  # DM-Control: 1000 control steps per episode

OPTION_DOCS = {
    "action_repeat": "Control steps per agent step, with the action held; 0 takes the task's usual repeat "
                     "(8 cartpole, 4 cheetah, 2 the others).",
    "episode_steps": "Control steps per episode before action repeat (DM-Control: 1000); a multiple of the "
                     "action repeat.",
}


class Playground:
    """Adapter from a Playground MjxEnv to our State (same field names)."""

    def __init__(self, pg_env):
        self._env = pg_env

    def reset(self, key):
        s = self._env.reset(key)
        return State(data=s.data, obs=s.obs, reward=s.reward, done=s.done, metrics=s.metrics, info=s.info)

    def step(self, state, action):
        from mujoco_playground._src.mjx_env import State as PGState

        s = PGState(data=state.data, obs=state.obs, reward=state.reward, done=state.done,
                    metrics=state.metrics, info=state.info)
        s = self._env.step(s, action)
        return State(data=s.data, obs=s.obs, reward=s.reward, done=s.done, metrics=s.metrics, info=s.info)

    @property
    def observation_size(self):
        return self._env.observation_size

    @property
    def action_size(self):
        return self._env.action_size

    @property
    def mj_model(self):
        return self._env.mj_model

    @property
    def mjx_model(self):
        return self._env.mjx_model

    @property
    def unwrapped(self):
        return self

    @property
    def dt(self):
        return self._env.dt


def make_task(name: str, action_repeat: int = 0, episode_steps: int = EPISODE_STEPS):
    """Builds the wrapped task. `action_repeat=0` takes the task's default.

    `episode_steps` counts control steps before action repeat, as in DM-Control.
    """
    from mujoco_playground import registry

    pg_name, default_repeat = TASKS[name]
    action_repeat = action_repeat or default_repeat
    if episode_steps % action_repeat:
        raise ValueError(f"episode_steps={episode_steps} is not a multiple of action_repeat={action_repeat}")
    pg_env = registry.load(pg_name, config_overrides={"impl": "jax", "action_repeat": 1})
    env = Playground(pg_env)
    return core.wrap(env, episode_length=episode_steps // action_repeat, action_repeat=action_repeat)


def _factory(name):
    def make(action_repeat: int = 0, episode_steps: int = EPISODE_STEPS):
        return make_task(name, action_repeat=action_repeat, episode_steps=episode_steps)

    make.__name__ = name
    make.__doc__ = f"DM-Control {name} (Playground {TASKS[name][0]}, default action repeat {TASKS[name][1]})."
    return make


FACTORIES = {name: _factory(name) for name in TASKS}
