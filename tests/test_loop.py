"""Loop: one trace of the chunk, determinism for a seed, sweep equivalence, run-folder outputs."""
import csv
import dataclasses
import json
import time

import jax
import numpy as np
import pytest

import envs
from envs.toy import PointMass
from jaxrl_stack import loop, train
from jaxrl_stack.agents import sac
from jaxrl_stack.config import resolve

CFG = loop.TrainConfig(total_steps=400, num_envs=4, warmup_steps=80, updates_per_step=2, eval_every=100,
                       eval_episodes=3)
AGENT_CFG = sac.Config(hidden=(32, 32), batch_size=32)


@pytest.fixture(scope="module")
def program():
    env = envs.make("toy_point", episode_length=20)
    return loop.build(env, sac.AGENT, AGENT_CFG, CFG)


def _run(program, seed, chunks=3):
    chunk = jax.jit(program.chunk)
    carry = jax.jit(program.init)(jax.random.PRNGKey(seed))
    out = []
    for _ in range(chunks):
        carry, m = chunk(carry)
        out.append(jax.device_get(m))
    return carry, out, chunk


def test_chunk_traced_once_and_updates_run(program):
    traces = []

    def counted(c):
        traces.append(1)
        return program.chunk(c)

    chunk = jax.jit(counted)
    carry = jax.jit(program.init)(jax.random.PRNGKey(0))
    for _ in range(4):
        carry, m = chunk(carry)
    assert len(traces) == 1
    assert int(carry.agent.step) > 0 and float(m["updates"]) == program.steps_per_chunk * CFG.updates_per_step
    assert np.isfinite(float(m["critic_loss"]))


def test_deterministic_for_a_seed(program):
    _, a, _ = _run(program, 3)
    _, b, _ = _run(program, 3)
    _, c, _ = _run(program, 4)
    for x, y in zip(a, b):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])
    assert not np.allclose(a[-1]["critic_loss"], c[-1]["critic_loss"])


def test_sweep_seed_matches_single_run(program):
    chunk = jax.jit(jax.vmap(program.chunk))
    carry = jax.jit(jax.vmap(program.init))(jax.vmap(jax.random.PRNGKey)(np.arange(2, 5)))
    swept = []
    for _ in range(3):
        carry, m = chunk(carry)
        swept.append(jax.device_get(m))
    for i, seed in enumerate((2, 3, 4)):
        _, single, _ = _run(program, seed)
        for s_row, row in zip(swept, single):
            for k in row:
                np.testing.assert_allclose(s_row[k][i], row[k], rtol=2e-4, atol=1e-5, err_msg=f"seed {seed} {k}")


def test_train_writes_run_folder(tmp_path):
    run = resolve("toy_point", "sac", seed=0, overrides={
        "train.total_steps": 200, "train.num_envs": 2, "train.warmup_steps": 40, "train.eval_every": 100,
        "train.eval_episodes": 2, "agent.hidden": "16,16", "agent.batch_size": 16, "env.episode_length": 10})
    final = train.train(run, tmp_path, progress=False, log=lambda m: None)
    cfg = json.load(open(tmp_path / "config.json"))
    assert cfg["agent_config"]["hidden"] == [16, 16] and cfg["train"]["num_envs"] == 2
    rows = list(csv.DictReader(open(tmp_path / "metrics.csv")))
    assert len(rows) == 2
    for col in ("env_steps", "wall_time", "sps", "episode_return", "eval_return", "critic_loss", "actor_loss"):
        assert col in rows[0]
    assert (tmp_path / "checkpoint").exists() and (tmp_path / "returns.png").exists()
    assert final["env_steps"] == 200
    # The checkpoint restores to the same parameters.
    from jaxrl_stack import checkpoint
    _, module, spec, _ = train.build(run)
    fresh = module.init(jax.random.PRNGKey(123), spec, run.agent_config)
    restored = checkpoint.restore(tmp_path / "checkpoint", fresh)
    assert not np.allclose(jax.tree.leaves(fresh.actor)[0], jax.tree.leaves(restored.actor)[0])


def test_sweep_writes_per_seed_and_summary(tmp_path):
    run = resolve("toy_point", "sac", seed=5, overrides={
        "train.total_steps": 100, "train.num_envs": 2, "train.warmup_steps": 40, "train.eval_every": 100,
        "train.eval_episodes": 2, "agent.hidden": "16", "agent.batch_size": 16, "env.episode_length": 10,
        "train.checkpoint": False})
    train.train(run, tmp_path, progress=False, seeds=2, log=lambda m: None)
    for s in (5, 6):
        assert len(list(csv.DictReader(open(tmp_path / f"seed_{s}" / "metrics.csv")))) == 1
    summary = list(csv.DictReader(open(tmp_path / "summary.csv")))
    assert {"eval_return_mean", "eval_return_std"} <= set(summary[0])


def test_nan_stops_with_message_and_keeps_files(tmp_path):
    run = resolve("toy_point", "sac", seed=0, overrides={
        "train.total_steps": 200, "train.num_envs": 2, "train.warmup_steps": 40, "train.eval_every": 100,
        "train.eval_episodes": 2, "agent.hidden": "16", "agent.batch_size": 16, "agent.lr": "1e30",
        "env.episode_length": 10, "train.checkpoint": False})
    with pytest.raises(train.TrainingError, match=r"non-finite \w+ .* at env step \d+"):
        train.train(run, tmp_path, progress=False, log=lambda m: None)
    assert (tmp_path / "config.json").exists() and (tmp_path / "metrics.csv").exists()


def test_interrupt_keeps_rows_and_saves_checkpoint(tmp_path):
    """A KeyboardInterrupt raised in a callback (as a second Ctrl-C is) propagates after the rows
    written so far and the orbax checkpoint of the state reached."""
    run = resolve("toy_point", "sac", seed=0, overrides={
        "train.total_steps": 300, "train.num_envs": 2, "train.warmup_steps": 40, "train.eval_every": 100,
        "train.eval_episodes": 2, "agent.hidden": "16", "agent.batch_size": 16, "env.episode_length": 10})

    def interrupt_second(ev):
        if ev.chunk == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train.train(run, tmp_path, [interrupt_second], progress=False, log=lambda m: None)
    rows = list(csv.DictReader(open(tmp_path / "metrics.csv")))
    assert len(rows) == 2 and (tmp_path / "config.json").exists()
    assert (tmp_path / "checkpoint").exists() and not (tmp_path / "final.json").exists()


def _metric_rows(path):
    drop = ("wall_time", "sps")
    return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(open(path))]


@pytest.mark.parametrize("seeds", [0, 2])
def test_resume_after_interrupt_equals_an_unbroken_run(tmp_path, seeds):
    """A run stopped by SIGINT at its 2nd evaluation saves state.npz there; resumed, it writes the unbroken run's rows."""
    import os
    import signal

    run = resolve("toy_point", "sac", seed=3, overrides={
        "train.total_steps": 400, "train.num_envs": 2, "train.warmup_steps": 40, "train.eval_every": 100,
        "train.eval_episodes": 2, "agent.hidden": "16", "agent.batch_size": 16, "env.episode_length": 10,
        "train.checkpoint": False, "train.save_state": True, "train.save_state_every": 0})
    train.train(run, tmp_path / "whole", progress=False, seeds=seeds, log=lambda m: None)

    def ctrl_c_at_second(ev):
        if ev.chunk == 2:
            os.kill(os.getpid(), signal.SIGINT)

    logs = []
    out = train.train(run, tmp_path / "parts", [ctrl_c_at_second], progress=False, seeds=seeds, log=logs.append)
    assert out["stopped"] and out["stop_reason"] == "SIGINT" and out["env_steps"] == 200
    assert f"resume with: jaxrl-stack train --resume {tmp_path / 'parts'}" in logs[-1]
    sub = [f"seed_{s}" for s in (3, 4)] if seeds else ["."]
    assert all(len(_metric_rows(tmp_path / "parts" / d / "metrics.csv")) == 2 for d in sub)
    logs = []
    train.train(run, tmp_path / "parts", progress=False, seeds=seeds, log=logs.append, resume=True)
    assert logs and "at env step 200" in logs[0]
    for d in sub:
        whole, parts = (_metric_rows(tmp_path / r / d / "metrics.csv") for r in ("whole", "parts"))
        assert len(whole) == 4 and parts == whole


def test_time_limit_stops_saves_and_resumes(tmp_path, monkeypatch):
    """A run past its stop_at stops at the first evaluation, saves its state there even with
    save_state_every 0, writes no final.json, and resumed writes the unbroken run's rows;
    save_state_every 2 saves after every second evaluation."""
    from jaxrl_stack import checkpoint

    overrides = {"train.total_steps": 400, "train.num_envs": 2, "train.warmup_steps": 40, "train.eval_every": 100,
                 "train.eval_episodes": 2, "agent.hidden": "16", "agent.batch_size": 16, "env.episode_length": 10,
                 "train.checkpoint": False, "train.save_state": True}
    real, saved = checkpoint.save_state, []

    def record(path, carry, env_steps, wall, config):
        saved.append(env_steps)
        real(path, carry, env_steps, wall, config)

    monkeypatch.setattr(checkpoint, "save_state", record)
    run = resolve("toy_point", "sac", seed=1, overrides=dict(overrides, **{"train.save_state_every": 2}))
    train.train(run, tmp_path / "whole", progress=False, log=lambda m: None)
    assert saved == [200, 400]

    saved.clear()
    run = resolve("toy_point", "sac", seed=1, overrides=dict(overrides, **{"train.save_state_every": 0}))
    logs = []
    out = train.train(run, tmp_path / "parts", progress=False, log=logs.append, stop_at=time.time())
    assert out["stopped"] and out["env_steps"] == 100 and saved == [100]
    assert "stopping at env step 100 of 400" in logs[-1] and "--resume" in logs[-1]
    assert not (tmp_path / "parts" / "final.json").exists()
    out = train.train(run, tmp_path / "parts", progress=False, log=lambda m: None, resume=True)
    assert "stopped" not in out and saved == [100] and (tmp_path / "parts" / "final.json").exists()
    whole, parts = (_metric_rows(tmp_path / r / "metrics.csv") for r in ("whole", "parts"))
    assert len(whole) == 4 and parts == whole


def test_resume_errors(tmp_path, capsys):
    import shutil

    from jaxrl_stack import cli

    assert cli.main(["train", "--resume", str(tmp_path)]) == 2
    assert "no config.json in" in capsys.readouterr().err
    run = resolve("toy_point", "sac", seed=0, overrides={
        "train.total_steps": 100, "train.num_envs": 2, "train.warmup_steps": 40, "train.eval_every": 100,
        "train.eval_episodes": 2, "agent.hidden": "16", "agent.batch_size": 16, "env.episode_length": 10,
        "train.checkpoint": False})
    train.train(run, tmp_path, progress=False, log=lambda m: None)
    assert cli.main(["train", "--resume", str(tmp_path), "--agent.lr", "1"]) == 2
    assert "--resume takes every option from" in capsys.readouterr().err
    assert cli.main(["train", "--resume", str(tmp_path)]) == 2
    assert "already finished (100 of 100 env steps)" in capsys.readouterr().err.strip().splitlines()[-1]
    (tmp_path / "unsaved").mkdir()  # a run stopped before its first save: its config.json and no state
    shutil.copy(tmp_path / "config.json", tmp_path / "unsaved" / "config.json")
    assert cli.main(["train", "--resume", str(tmp_path / "unsaved")]) == 2
    assert "no state.npz in" in capsys.readouterr().err.strip().splitlines()[-1]
    # Through the command line: stopped by hand, resumed, and then nothing is left to resume.
    args = ["--env", "toy_point", "--total-steps", "200", "--num-envs", "2", "--train.warmup_steps", "40",
            "--train.eval_every", "100", "--train.eval_episodes", "2", "--agent.hidden", "16",
            "--agent.batch_size", "16", "--train.save_state", "true", "--no-progress", "--train.checkpoint", "false"]
    assert cli.main(["train", "--run-dir", str(tmp_path / "cli"), *args]) == 0
    assert cli.main(["train", "--resume", str(tmp_path / "cli"), "--no-progress"]) == 2
    assert "already finished (200 of 200 env steps)" in capsys.readouterr().err
    assert cli.main(["train", "--run-dir", str(tmp_path / "cli2"), *args, "--time-limit", "0"]) == 2
    assert "--time-limit 0 must be > 0 seconds" in capsys.readouterr().err
    assert not (tmp_path / "cli2").exists()
    # A time limit that has passed by the first evaluation: stopped there, saved, resumable.
    assert cli.main(["train", "--run-dir", str(tmp_path / "cli2"), *args, "--time-limit", "0.001"]) == 0
    out = capsys.readouterr()
    row = json.loads(out.out.strip().splitlines()[-1])
    assert row["stopped"] is True and row["env_steps"] == 100 and row["run_dir"] == str(tmp_path / "cli2")
    assert "stopping at env step 100 of 200" in out.err
    assert cli.main(["train", "--resume", str(tmp_path / "cli2"), "--no-progress", "--time-limit", "600"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["env_steps"] == 200


def test_eval_sampled_evaluates_the_sampling_policy_too(tmp_path):
    """train.eval_sampled adds eval_return_sampled: the same episodes' count with sampled actions,
    which for an untrained SAC policy (wide Gaussian) give other returns than its mean action."""
    env = envs.make("toy_point", episode_length=20)
    both = loop.build(env, sac.AGENT, AGENT_CFG, dataclasses.replace(CFG, eval_sampled=True))
    agent_state = jax.jit(both.init)(jax.random.PRNGKey(0)).agent
    out = jax.device_get(jax.jit(both.evaluate)(agent_state, jax.random.PRNGKey(1)))
    assert {"eval_return", "eval_return_std", "eval_return_sampled", "eval_return_sampled_std"} <= set(out)
    assert np.isfinite(out["eval_return_sampled"]) and out["eval_return_sampled"] != out["eval_return"]
    # The mean-action evaluation is the one a run without the option reports, for the same key.
    plain = jax.device_get(jax.jit(loop.build(env, sac.AGENT, AGENT_CFG, CFG).evaluate)(agent_state, jax.random.PRNGKey(1)))
    assert set(plain) == {"eval_return", "eval_return_std"}
    assert plain["eval_return"] == pytest.approx(float(out["eval_return"]))

    run = resolve("toy_point", "sac", seed=0, overrides={
        "train.total_steps": 100, "train.num_envs": 2, "train.warmup_steps": 40, "train.eval_every": 100,
        "train.eval_episodes": 2, "train.eval_sampled": "true", "agent.hidden": "16,16", "agent.batch_size": 16,
        "env.episode_length": 10, "train.checkpoint": "false"})
    train.train(run, tmp_path, progress=False, log=lambda m: None)
    row, = csv.DictReader(open(tmp_path / "metrics.csv"))
    assert np.isfinite(float(row["eval_return_sampled"])) and np.isfinite(float(row["eval_return_sampled_std"]))


class _Tasks(PointMass):
    """The point mass, each episode drawing task 1 or 2 of the three it names; success is having drawn 2."""

    tasks = ("task", (1, 2, 3))

    def reset(self, key):
        state = super().reset(key)
        task = jax.random.randint(jax.random.fold_in(key, 1), (), 1, 3)
        return state.replace(metrics=dict(state.metrics, success=(task == 2).astype(np.float32)), info={"task": task})

    def step(self, state, action):
        out = super().step(state, action)
        return out.replace(metrics=dict(out.metrics, success=state.metrics["success"]))


def test_evaluation_reports_the_success_and_return_of_each_task_an_env_names():
    # Per task, the mean success and return over the evaluation episodes that drew it, and their number: task 2's
    # episodes all succeed, task 1's none, task 3 is never drawn (NaN, 0 episodes); the overall success and
    # return are the episode-weighted means of the tasks'.
    from envs import core

    env = core.wrap(_Tasks(), episode_length=5)
    program = loop.build(env, sac.AGENT, AGENT_CFG, dataclasses.replace(CFG, eval_episodes=16, eval_sampled=True))
    per_task = [f"eval_{what}{{}}_task{t}" for what in ("success", "return", "episodes") for t in (1, 2, 3)]
    assert program.eval_names == tuple(
        name for suffix in ("", "_sampled")
        for name in (f"eval_return{suffix}", f"eval_return{suffix}_std", f"eval_success{suffix}",
                     *(n.format(suffix) for n in per_task)))
    agent_state = jax.jit(program.init)(jax.random.PRNGKey(0)).agent
    out = jax.device_get(jax.jit(program.evaluate)(agent_state, jax.random.PRNGKey(1)))
    for suffix in ("", "_sampled"):
        assert out[f"eval_success{suffix}_task1"] == 0.0 and out[f"eval_success{suffix}_task2"] == 1.0
        assert np.isnan(out[f"eval_success{suffix}_task3"]) and 0.0 < out[f"eval_success{suffix}"] < 1.0
        counts = np.array([out[f"eval_episodes{suffix}_task{t}"] for t in (1, 2)])
        returns = np.array([out[f"eval_return{suffix}_task{t}"] for t in (1, 2)])
        assert counts.sum() == 16 and counts.min() > 0 and out[f"eval_episodes{suffix}_task3"] == 0
        assert np.isnan(out[f"eval_return{suffix}_task3"]) and returns[0] != returns[1]
        np.testing.assert_allclose(counts @ returns / 16, out[f"eval_return{suffix}"], rtol=1e-5)
        np.testing.assert_allclose(counts[1] / 16, out[f"eval_success{suffix}"], rtol=1e-6)
    # A task that no evaluation episode drew stops no run: training's finiteness check leaves these columns out.
    assert program.task_names == tuple(n for n in program.eval_names if "_task" in n)
    nan = {k: out[k] for k in program.task_names}
    train.check_finite(nan, 0, unchecked=program.task_names)
    with pytest.raises(train.TrainingError, match="non-finite eval_success_task3"):
        train.check_finite(nan, 0)
    # An env that names one task reports the overall success alone.
    one = type("_OneTask", (_Tasks,), {"tasks": ("task", (1,))})()
    assert loop.build(core.wrap(one, episode_length=5), sac.AGENT, AGENT_CFG, CFG).eval_names == (
        "eval_return", "eval_return_std", "eval_success")


def test_replay_rows_align_obs_action_and_the_reward_it_earned(program):
    """Row t holds obs_t and the action taken at obs_t; row t+1 the obs and reward that action led to.

    toy_point is deterministic: vel' = vel + 0.1 * a, pos' = pos + 0.1 * vel', reward' = 1 - |pos'|.
    """
    carry, _, _ = _run(program, seed=3, chunks=2)
    data = jax.device_get(carry.replay.data)
    rows = int(carry.replay.size)
    obs, action, reward, first = (np.asarray(data[k])[:rows] for k in ("obs", "action", "reward", "first"))
    same_episode = first[1:] == 0  # [rows - 1, envs]: row t+1 continues row t's episode
    assert same_episode.sum() > 0.8 * same_episode.size
    vel = obs[:-1, :, 1] + 0.1 * np.clip(action[:-1, :, 0], -1, 1)
    pos = obs[:-1, :, 0] + 0.1 * vel
    np.testing.assert_allclose(np.where(same_episode, obs[1:, :, 1], 0), np.where(same_episode, vel, 0), atol=1e-5)
    np.testing.assert_allclose(np.where(same_episode, obs[1:, :, 0], 0), np.where(same_episode, pos, 0), atol=1e-5)
    earned = np.maximum(1 - np.abs(pos), 0)
    np.testing.assert_allclose(np.where(same_episode, reward[1:], 0), np.where(same_episode, earned, 0), atol=1e-5)
    assert np.abs(action).max() > 0.1  # actions vary, so a shifted action column would not pass


def test_an_agent_that_crosses_episodes_gets_such_samples(monkeypatch):
    """The Agent record's crosses_episodes(config) (default: False) reaches replay.sample's cross_episodes."""
    seen = []
    real = loop.rb.sample

    def recording(replay, key, batch, length, cross_episodes=False):
        seen.append(cross_episodes)
        return real(replay, key, batch, length, cross_episodes)

    monkeypatch.setattr(loop.rb, "sample", recording)
    env = envs.make("toy_point", episode_length=20)
    for crosses in (False, True):
        agent = dataclasses.replace(sac.AGENT, crosses_episodes=lambda config: True) if crosses else sac.AGENT
        seen.clear()
        program = loop.build(env, agent, AGENT_CFG, CFG)
        jax.eval_shape(program.chunk, jax.eval_shape(program.init, jax.random.PRNGKey(0)))
        assert seen and set(seen) == {crosses}


def test_demo_envs_act_with_the_scripted_policy_and_store_rows_like_the_agent():
    env = envs.make("toy_point", episode_length=20)
    cfg = dataclasses.replace(CFG, demo_envs=1)
    demo = lambda obs, key: jax.numpy.full((obs.shape[0], 1), 0.5)  # noqa: E731
    program = loop.build(env, sac.AGENT, AGENT_CFG, cfg, demo_act=demo)
    carry = jax.jit(program.init)(jax.random.PRNGKey(0))
    carry, _ = jax.jit(program.chunk)(carry)
    data = jax.device_get(carry.replay.data)
    rows = int(carry.replay.size)
    np.testing.assert_array_equal(data["action"][:rows, 0], 0.5)  # env 0: the demonstrator, warm-up included
    assert not np.allclose(data["action"][:rows, 1], 0.5)  # env 1: the agent (random while warming up)
    # The demonstrator's rows line up as the agent's do: obs[t+1] follows obs[t] under action[t] (toy dynamics).
    obs, first = data["obs"][:rows, 0], data["first"][:rows, 0]
    cont = first[1:] == 0
    vel = obs[:-1, 1] + 0.1 * 0.5
    np.testing.assert_allclose(obs[1:, 1][cont], vel[cont], rtol=1e-5)
    np.testing.assert_allclose(data["reward"][1:rows, 0][cont], np.maximum(1 - np.abs(obs[1:, 0]), 0)[cont], rtol=1e-5)


def test_demo_envs_need_an_oracle_and_an_agent_env():
    from jaxrl_stack.config import ConfigError

    with pytest.raises(ConfigError, match="train.demo_envs=4"):
        resolve("toy_point", "sac", overrides={"train.num_envs": "4", "train.demo_envs": "4"})
    with pytest.raises(ConfigError, match="scripted oracle"):  # found by resolve, before anything is built
        resolve("toy_point", "sac", overrides={"train.num_envs": "4", "train.demo_envs": "1"})


def test_every_registered_agent_is_an_agent_record_and_the_loop_takes_only_those():
    from jaxrl_stack import agents

    for name in agents.names():
        agent = agents.get(name)
        assert isinstance(agent, agents.Agent) and agent.doc.strip(), name
        config = agent.Config()
        assert agent.sequence_length(config) >= 1 and agent.batch_size(config) >= 1, name
        assert isinstance(agent.crosses_episodes(config), bool), name
        assert agent.pretrain_steps(config) == 0 or agent.pretrain_update is not None, name
    # Defaults of the optional hooks: no memory, acting advances it, no pre-training, one episode per sample.
    plain = agents.get("random")
    assert plain.init_carry(None, 3) == () and plain.observe is None
    assert plain.pretrain_steps(plain.Config()) == 0 and plain.pretrain_update is None
    assert plain.crosses_episodes(plain.Config()) is False
    with pytest.raises(TypeError, match="pretrain_steps needs pretrain_update"):
        dataclasses.replace(plain, pretrain_steps=lambda config: 5)
    with pytest.raises(TypeError, match="agents.Agent record"):
        loop.build(envs.make("toy_point", episode_length=20), sac, AGENT_CFG, CFG)


def test_pre_training_runs_at_the_end_of_the_chunk_in_which_warm_up_ends():
    base = {"train.total_steps": 480, "train.num_envs": 2, "train.eval_every": 120, "env.size": 8}
    at = {w: train.Runner(resolve("toy_point_pixels", "slac", overrides=dict(base, **{"train.warmup_steps": w})))
          .pretrain_env_step() for w in (80, 120, 130, 480)}
    assert at == {80: 120, 120: 120, 130: 240, 480: 480}
    assert train.Runner(resolve("toy_point", "sac")).pretrain_env_step() is None


def test_sample_together_draws_one_sample_per_step_and_splits_it_among_the_updates(monkeypatch):
    sizes, update_batches = [], []
    real_sample, real_update = loop.rb.sample, sac.AGENT.update

    def recording(replay, key, batch, length, cross_episodes=False):
        sizes.append(batch)
        return real_sample(replay, key, batch, length, cross_episodes)

    def update(state, batch, key):
        update_batches.append(jax.tree.map(lambda x: x.shape[:2], batch))
        return real_update(state, batch, key)

    monkeypatch.setattr(loop.rb, "sample", recording)
    env = envs.make("toy_point", episode_length=20)
    cfg = dataclasses.replace(CFG, updates_per_step=3, sample_together=True)
    program = loop.build(env, dataclasses.replace(sac.AGENT, update=update), AGENT_CFG, cfg)
    sizes.clear(), update_batches.clear()
    carry, m = jax.jit(program.chunk)(jax.jit(program.init)(jax.random.PRNGKey(0)))
    b = AGENT_CFG.batch_size
    assert sizes == [3 * b]  # one draw for the step's three updates
    assert update_batches and all(s == (2, b) for leaf in update_batches for s in jax.tree.leaves(
        leaf, is_leaf=lambda x: isinstance(x, tuple)))
    ready_steps = program.steps_per_chunk - CFG.warmup_steps // CFG.num_envs  # after the warm-up
    assert float(m["updates"]) == ready_steps * 3 and np.isfinite(float(m["critic_loss"]))
    # A different draw from one sample per update, from the same seed.
    _, per_update, _ = _run(loop.build(env, sac.AGENT, AGENT_CFG, dataclasses.replace(cfg, sample_together=False)),
                            0, chunks=1)
    assert not np.allclose(per_update[0]["critic_loss"], m["critic_loss"])
