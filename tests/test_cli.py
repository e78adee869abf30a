"""CLI: bad input stops before any compilation with a one-line error naming the value and the choices."""
import json
import re
from pathlib import Path

import pytest

from jaxrl_stack import cli, loop
from jaxrl_stack.config import resolve

ROOT = Path(__file__).resolve().parent.parent


def _err(capsys, argv):
    try:
        code = cli.main(argv)
    except SystemExit as e:  # argparse's own errors
        code = e.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1 or err[0].startswith("run folder"), err  # one line, no traceback
    return err[-1]


@pytest.fixture
def no_compile(monkeypatch):
    monkeypatch.setattr(loop, "build", lambda *a, **k: pytest.fail("compiled despite bad input"))


@pytest.mark.parametrize("argv, pattern", [
    (["train", "--env", "cartpol"], "unknown env 'cartpol'; valid envs: .*cartpole_swingup"),
    (["train", "--agent", "ppo"], "unknown agent 'ppo'; valid agents: .*sac"),
    (["train", "--agent.lrr", "1"], r"unknown option agent.lrr for agent 'sac'; valid options: .*lr"),
    (["train", "--agent.lr", "fast"], r"agent.lr: expected float, got 'fast'"),
    (["train", "--env.bogus", "1"], r"unknown option env.bogus for env 'cartpole_swingup'; valid options: "),
    (["train", "--train.num_envs", "x"], r"train.num_envs: expected int, got 'x'"),
    (["train", "--train.sample_together", "maybe"], r"train.sample_together: expected bool \(true or false\), got 'maybe'"),
    (["train", "--num-envs", "0"], r"train.num_envs=0 must be >= 1"),
    (["train", "--total-steps", "-5"], r"train.total_steps=-5 must be >= 1"),
    (["train", "--bogus", "1"], r"unrecognised argument '--bogus'"),
    (["train", "--train.warmup_steps", "8", "--num-envs", "1"], r"too few for a batch of 256"),
    (["train", "--preset", "tpu"], r"unknown preset 'tpu'; valid presets: cpu, gpu"),
    (["train", "--seed", "x"], r"argument --seed: invalid int value: 'x'"),
    # Values that the env's factory refuses, not the option parser.
    (["train", "--env", "toy_point", "--env.episode_length", "0"], r"env 'toy_point': episode_length=0 must be >= 1"),
    (["train", "--env", "stack", "--env.triplet", "9"], r"env 'stack': env.triplet=9 is not valid; valid choices: "),
    # An agent given an env it cannot use, or a value that only the agent's init checks.
    (["train", "--env", "toy_point", "--agent", "slac"], r"agent 'slac' on env 'toy_point': slac learns from pixels"),
    (["train", "--env", "toy_point", "--agent", "oracle"], r"agent 'oracle' on env 'toy_point': .*valid env: stack"),
    (["train", "--env", "toy_point", "--agent", "tdmpc", "--agent.num_q", "1"], r"agent.num_q=1 must be >= 2"),
    (["train", "--env", "toy_point", "--agent", "tdmpc", "--agent.n_step", "0"],
     r"agent.n_step=0 is not valid; valid choices: an integer >= 1"),
    (["train", "--env", "stack_pixels", "--agent", "slac", "--agent.n_step", "9"],
     r"agent.n_step=9 is not valid; valid choices: an integer from 1 to agent.history_length \(8\)"),
    (["eval", "--run-dir", "runs/none", "--video", "--video-seed", "-1"], r"--video-seed -1 must be >= 0"),
    (["eval", "--run-dir", "runs/none", "--video-seed", "3"], r"--video-seed picks the episode of --video; give --video"),
    (["eval", "--run-dir", "runs/none", "--episode-seed", "-2"], r"--episode-seed -2 must be >= 0"),
    (["train", "--env", "toy_point", "--train.demo_envs", "1"], r"train.demo_envs=1 needs the env's scripted oracle"),
    (["train", "--env", "stack", "--agent", "dagger", "--agent.teacher", "runs/none"],
     r"agent.teacher='runs/none' is not valid: no run folder runs/none.*valid choices: oracle, or the folder of a sac run"),
    (["list", "--agent", "ppo"], r"unknown agent 'ppo'; valid agents: "),
    (["list", "--env", "nope"], r"unknown env 'nope'; valid envs: "),
])
def test_bad_input_is_one_line(capsys, argv, pattern, no_compile):
    line = _err(capsys, argv)
    assert line.startswith("error: ") and re.search(pattern, line), line


def test_list_shows_options_with_defaults_and_docs(capsys):
    assert cli.main(["list", "--agent", "sac"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    i = lines.index("  --agent.lr 0.0003")
    assert "learning rate" in lines[i + 1].lower()  # the field's docstring, under its name and default
    assert "--env." not in out and "--train." not in out  # only what was asked for
    assert cli.main(["list", "--env", "toy_point", "--train"]) == 0
    out = capsys.readouterr().out
    assert "--env.episode_length 50" in out and "Agent steps per episode" in out
    assert "--train.updates_per_step 1" in out and "Gradient updates after each" in out
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    assert "tdmpc" in out and "stack_pixels" in out and "list --agent NAME" in out


def test_train_help_says_where_options_are(capsys):
    with pytest.raises(SystemExit):
        cli.main(["train", "--help"])
    assert "jaxrl-stack list --agent" in capsys.readouterr().out


def test_compile_cache_flag_and_environment_default(capsys, monkeypatch, tmp_path, no_compile):
    seen = []
    monkeypatch.setattr(cli, "compile_cache", seen.append)
    monkeypatch.setenv(cli.COMPILE_CACHE_ENV, str(tmp_path / "env"))
    _err(capsys, ["train", "--agent", "ppo"])
    _err(capsys, ["eval", "--run-dir", str(tmp_path / "none"), "--compile-cache", str(tmp_path / "flag")])
    monkeypatch.delenv(cli.COMPILE_CACHE_ENV)
    _err(capsys, ["sweep", "--seeds", "2", "--agent", "ppo"])
    assert seen == [str(tmp_path / "env"), str(tmp_path / "flag")]


@pytest.mark.parametrize("content, pattern", [
    (None, r"no config.json in "),
    ('{"env": "toy_point", "agent', r"config.json is not valid JSON"),
    ('{"model": "resnet50"}', r"config.json is not a run's configuration: 'env' is missing"),
    ('[1, 2]', r"config.json is not a run's configuration"),
])
def test_damaged_or_foreign_run_folder_is_one_line(capsys, tmp_path, content, pattern, no_compile):
    if content is not None:
        (tmp_path / "config.json").write_text(content)
    for argv in (["eval", "--run-dir", str(tmp_path)], ["train", "--resume", str(tmp_path)]):
        line = _err(capsys, argv)
        assert re.search(pattern, line), line


def _saved_run(tmp_path, env, agent, **overrides):
    """A run folder holding only the config.json that training writes first."""
    run = resolve(env, agent, overrides=overrides)
    (tmp_path / "config.json").write_text(json.dumps(run.to_json()))
    return tmp_path


def test_eval_ensemble_of_an_agent_with_memory_is_one_line(capsys, tmp_path, no_compile):
    run_dir = _saved_run(tmp_path, "toy_point", "tdmpc")
    line = _err(capsys, ["eval", "--run-dir", str(run_dir), "--ensemble", str(run_dir)])
    assert re.search(r"--ensemble with agent tdmpc: .*without actor memory; valid agents: .*dagger.*sac", line), line


def test_eval_refuses_bad_env_options_and_other_groups(capsys, tmp_path, no_compile):
    run_dir = _saved_run(tmp_path, "stack", "random", **{"env.episode_steps": 5})
    line = _err(capsys, ["eval", "--run-dir", str(run_dir), "--env.triplet", "9"])
    assert re.search(r"env 'stack': env.triplet=9 is not valid; valid choices: ", line), line
    line = _err(capsys, ["eval", "--run-dir", str(run_dir), "--env.triplets", "2"])
    assert re.search(r"unknown option env.triplets for env 'stack'; valid options: .*triplet", line), line
    line = _err(capsys, ["eval", "--run-dir", str(run_dir), "--agent.hidden", "8"])
    assert re.search(r"eval changes env options \(--env.NAME VALUE\); --agent.hidden is fixed", line), line
    line = _err(capsys, ["eval", "--run-dir", str(run_dir), "--env.triplet", "2"])
    assert re.search(r"no checkpoint in ", line), line
    (run_dir / "checkpoint").mkdir()
    (run_dir / "checkpoint" / "_METADATA").write_text("{not json")
    line = _err(capsys, ["eval", "--run-dir", str(run_dir)])
    assert "the checkpoint in " in line and "cannot be restored" in line, line


def test_eval_changes_the_acting_options_an_agent_names(capsys, tmp_path, no_compile):
    """TD-MPC's eval_plan may change at evaluation; its other options and a bad value are one line each."""
    run_dir = _saved_run(tmp_path, "toy_point", "tdmpc")
    line = _err(capsys, ["eval", "--run-dir", str(run_dir), "--agent.eval_plan", "false"])
    assert re.search(r"no checkpoint in ", line), line  # the option was accepted; the folder has no checkpoint
    line = _err(capsys, ["eval", "--run-dir", str(run_dir), "--agent.eval_plan", "sometimes"])
    assert "agent.eval_plan" in line and "sometimes" in line, line
    line = _err(capsys, ["eval", "--run-dir", str(run_dir), "--agent.horizon", "3"])
    assert re.search(r"eval changes env options \(--env.NAME VALUE, --agent.eval_plan VALUE, .*--agent.init_std VALUE"
                     r".*\); --agent.horizon is fixed", line), line
    run, _ = cli.eval_config(run_dir, {"agent.eval_plan": "false"}, 2)
    assert run.agent_config.eval_plan is False and run.agent_config.horizon == resolve("toy_point", "tdmpc").agent_config.horizon


def test_train_and_eval_end_to_end(tmp_path, capsys):
    run_dir = tmp_path / "run"
    code = cli.main(["train", "--env", "toy_point", "--agent", "sac", "--total-steps", "100", "--num-envs", "2",
                     "--run-dir", str(run_dir), "--no-progress", "--train.warmup_steps", "40",
                     "--train.eval_every", "100", "--train.eval_episodes", "2", "--agent.hidden", "16",
                     "--agent.batch_size", "16", "--env.episode_length", "10"])
    assert code == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["env_steps"] == 100
    assert cli.main(["eval", "--run-dir", str(run_dir), "--episodes", "3"]) == 0
    table = capsys.readouterr().out
    assert "3 episodes" in table and re.search(r"return\s+-?\d+\.\d+ ± \d+\.\d+", table), table
    # Another env option: the saved config with only that option changed.
    assert cli.main(["eval", "--run-dir", str(run_dir), "--episodes", "4", "--env.episode_length", "7",
                     "--json"]) == 0
    ev = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    saved = json.loads((run_dir / "config.json").read_text())
    used = ev["config"]
    assert ev["changed_env_options"] == {"episode_length": 7} and ev["episodes"] == 4
    assert used["env_options"] == dict(saved["env_options"], episode_length=7)
    assert used["train"] == dict(saved["train"], eval_episodes=4)
    assert {k: used[k] for k in ("env", "agent", "seed", "agent_config")} == \
        {k: saved[k] for k in ("env", "agent", "seed", "agent_config")}
    assert ev["return_std"] >= 0 and "success_rate" not in ev  # toy_point has no success metric
    # --sampled adds the exploring policy's episodes and leaves the deterministic ones as they were.
    assert cli.main(["eval", "--run-dir", str(run_dir), "--episodes", "4", "--env.episode_length", "7", "--json",
                     "--sampled"]) == 0
    both = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {k: both[k] for k in ("return_mean", "return_std")} == {k: ev[k] for k in ("return_mean", "return_std")}
    assert both["sampled"]["episodes"] == 4 and both["sampled"]["return_mean"] != both["return_mean"]
    assert cli.main(["eval", "--run-dir", str(run_dir), "--episodes", "3", "--sampled"]) == 0
    assert re.search(r"return \(sampled\)\s+-?\d+\.\d+ ± \d+\.\d+", capsys.readouterr().out)
    # --episode-seed: the run's own seed draws the same episodes as the default, another seed others.
    runs = {}
    for seed in ("0", "1"):
        assert cli.main(["eval", "--run-dir", str(run_dir), "--episodes", "4", "--env.episode_length", "7", "--json",
                         "--episode-seed", seed]) == 0
        runs[seed] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert ev["episode_seed"] == 0 and runs["1"]["episode_seed"] == 1
    assert runs["0"]["return_mean"] == ev["return_mean"] and runs["1"]["return_mean"] != ev["return_mean"]


def test_eval_of_a_sweep_seed_is_that_seed_trained_alone(tmp_path, capsys):
    tiny = ["--env", "toy_point", "--agent", "sac", "--total-steps", "100", "--num-envs", "2", "--no-progress",
            "--train.warmup_steps", "40", "--train.eval_every", "100", "--train.eval_episodes", "2",
            "--agent.hidden", "16", "--agent.batch_size", "16", "--env.episode_length", "10"]
    assert cli.main(["sweep", "--seeds", "2", "--seed", "3", "--run-dir", str(tmp_path / "sweep"), *tiny]) == 0
    assert cli.main(["train", "--seed", "4", "--run-dir", str(tmp_path / "alone"), *tiny]) == 0
    capsys.readouterr()
    evals = {}
    for name, folder in (("swept", tmp_path / "sweep" / "seed_4"), ("alone", tmp_path / "alone")):
        assert cli.main(["eval", "--run-dir", str(folder), "--episodes", "3", "--env.episode_length", "12",
                         "--json"]) == 0
        evals[name] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    swept, alone = evals["swept"], evals["alone"]
    assert swept["config"]["seed"] == 4 and swept["changed_env_options"] == {"episode_length": 12}
    assert swept["config"] == alone["config"]
    assert swept["return_mean"] == pytest.approx(alone["return_mean"], rel=1e-3, abs=1e-3)
    # The sweep's own folder: every seed in one vmapped program, a JSON line per seed as its folder gives.
    assert cli.main(["eval", "--run-dir", str(tmp_path / "sweep"), "--episodes", "3", "--env.episode_length", "12",
                     "--json"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.strip().splitlines()]
    assert [x["run_dir"] for x in lines] == [str(tmp_path / "sweep" / f"seed_{s}") for s in (3, 4)]
    assert lines[1]["config"] == swept["config"] and lines[1]["changed_env_options"] == {"episode_length": 12}
    assert lines[1]["return_mean"] == pytest.approx(swept["return_mean"], rel=1e-3, abs=1e-3)
    assert lines[0]["config"]["seed"] == 3 and lines[0]["return_mean"] != lines[1]["return_mean"]
    # --episode-seed S on a sweep: its seed N draws the episodes of S + N - its first seed, as N's folder would.
    assert cli.main(["eval", "--run-dir", str(tmp_path / "sweep"), "--episodes", "3", "--env.episode_length", "12",
                     "--json", "--episode-seed", "4"]) == 0
    shifted = [json.loads(x) for x in capsys.readouterr().out.strip().splitlines()]
    assert [x["episode_seed"] for x in shifted] == [4, 5] and [x["episode_seed"] for x in lines] == [3, 4]
    assert cli.main(["eval", "--run-dir", str(tmp_path / "sweep" / "seed_3"), "--episodes", "3", "--env.episode_length",
                     "12", "--json", "--episode-seed", "4"]) == 0
    one = json.loads(capsys.readouterr().out.strip())
    assert one["return_mean"] == pytest.approx(shifted[0]["return_mean"], rel=1e-3, abs=1e-3)
    assert shifted[0]["return_mean"] != lines[0]["return_mean"]
    assert cli.main(["eval", "--run-dir", str(tmp_path / "sweep"), "--episodes", "3"]) == 0
    text = capsys.readouterr().out
    assert "seeds 3..4" in text and "seed 4" in text and "over the 2 seeds" in text
    # --video of a sweep, a seed it did not run and a seed folder given to --resume: one line each.
    line = _err(capsys, ["eval", "--run-dir", str(tmp_path / "sweep"), "--video"])
    assert "sweep" in line and "seed_N" in line, line
    line = _err(capsys, ["eval", "--run-dir", str(tmp_path / "sweep" / "seed_9")])
    assert re.search(r"seed_9 is not a seed of the run in .*: its seeds are 3..4", line), line
    line = _err(capsys, ["train", "--resume", str(tmp_path / "sweep" / "seed_3")])
    assert "one seed of the sweep" in line and "--resume" in line, line
    # --ensemble: one policy acting with the mean of the members' actions.
    import jax
    import numpy as np

    from jaxrl_stack import agents

    run = resolve("toy_point", "sac", overrides={"agent.hidden": "16", "agent.batch_size": "16",
                                                  "env.episode_length": "10"})
    members = cli.restore_checkpoints(run, [tmp_path / "sweep" / "seed_3", tmp_path / "sweep" / "seed_4"])
    sac, obs, key = agents.get("sac"), jax.random.normal(jax.random.PRNGKey(1), (5, 2)), jax.random.PRNGKey(2)
    mean, _ = agents.ensemble(sac).act(tuple(members), (), obs, np.zeros(5), key, False)
    each = [sac.act(m, (), obs, np.zeros(5), key, False)[0] for m in members]
    assert not np.allclose(each[0], each[1])
    np.testing.assert_allclose(mean, (each[0] + each[1]) / 2, rtol=1e-6, atol=1e-6)
    # The sweep's seeds as one policy, on the first seed's episodes; a policy with its own twin is that policy.
    assert cli.main(["eval", "--run-dir", str(tmp_path / "sweep"), "--ensemble", "--episodes", "3",
                     "--env.episode_length", "12", "--json"]) == 0
    both = json.loads(capsys.readouterr().out.strip())
    assert both["ensemble"] == [str(tmp_path / "sweep" / f"seed_{s}") for s in (3, 4)]
    assert both["episodes"] == 3 and both["changed_env_options"] == {"episode_length": 12}
    assert all(both["return_mean"] != x["return_mean"] for x in lines)
    assert cli.main(["eval", "--run-dir", str(tmp_path / "alone"), "--ensemble", str(tmp_path / "sweep" / "seed_4"),
                     "--episodes", "3", "--env.episode_length", "12", "--json"]) == 0
    twins = json.loads(capsys.readouterr().out.strip())
    assert twins["return_mean"] == pytest.approx(alone["return_mean"], rel=1e-3, abs=1e-3)
    assert cli.main(["eval", "--run-dir", str(tmp_path / "sweep"), "--ensemble", "--episodes", "3"]) == 0
    assert "the mean action of 2 policies" in capsys.readouterr().out
    # One policy, exploration, or a member trained on other options or with another agent: one line each.
    line = _err(capsys, ["eval", "--run-dir", str(tmp_path / "alone"), "--ensemble"])
    assert "--ensemble needs at least two policies" in line, line
    line = _err(capsys, ["eval", "--run-dir", str(tmp_path / "sweep"), "--ensemble", "--sampled"])
    assert "--sampled or --ensemble, not both" in line, line
    (tmp_path / "other").mkdir()
    other = _saved_run(tmp_path / "other", "toy_point", "sac", **{"env.episode_length": 11})
    line = _err(capsys, ["eval", "--run-dir", str(tmp_path / "alone"), "--ensemble", str(other)])
    assert re.search(r"--ensemble .*other: its env options \{'episode_length': 11\}, against \{'episode_length': "
                     r"10\}.*valid members: runs of the same agent", line), line


def test_eval_of_another_triplet_runs_the_task_without_the_training_only_options(tmp_path):
    # A sweep trained on the mixture with triplet weights and a curriculum (a measured config, weights added):
    # those options only shape training, so eval on triplet 3 runs the task itself, with the sweep's seeds.
    from jaxrl_stack.config import ConfigError, load_run_config

    saved = json.loads((ROOT / "experiments/results/stack_learning/sac_all_wide_sweep3_config.json").read_text())
    saved["env_options"]["triplet_weights"] = [1, 0.5, 1, 1.5, 2]
    (tmp_path / "config.json").write_text(json.dumps(saved))
    with pytest.raises(ConfigError, match="env.triplet=0 .a drawn triplet. or equal weights"):
        load_run_config(tmp_path, {"env.triplet": "3"})  # the saved options with only the triplet changed
    run, seeds = cli.eval_config(tmp_path, {"env.triplet": "3"}, episodes=7)
    assert seeds == 3 and run.seed == 0 and run.train.eval_episodes == 7
    assert run.env_options == dict(saved["env_options"], triplet=3, pregrasp=0.0, held=0.0, above=0.0,
                                   fallen=0.0, triplet_weights=(1.0,) * 5)  # fallen: newer than the config
    assert run.agent_config.hidden == (512, 512, 512)  # the agent as trained


def test_eval_reports_each_task_with_its_episodes_and_none_where_no_episode_drew_it(capsys):
    # The evaluation outputs of an env of two named tasks, one never drawn, as eval's result and its printout.
    nan = float("nan")
    out = {"eval_return": 2.5, "eval_return_std": 1.0, "eval_success": 0.25,
           "eval_success_a": 0.25, "eval_success_b": nan, "eval_return_a": 2.5, "eval_return_b": nan,
           "eval_episodes_a": 8.0, "eval_episodes_b": 0.0}
    result = cli.eval_result(out, 8, tasks=("a", "b"))
    assert result["success_by_task"] == {"a": 0.25, "b": None} and result["return_by_task"] == {"a": 2.5, "b": None}
    assert result["episodes_by_task"] == {"a": 8, "b": 0}
    json.dumps(result, allow_nan=False)  # no NaN reaches --json
    cli.print_result(result)
    printed = capsys.readouterr().out
    assert "a  success 25.0 %, return 2.50, 8 episodes" in printed and "b  no episode" in printed
