"""CLI: bad input stops before any compilation with a one-line error naming the value and the choices."""
import json

import pytest

from jaxrl_stack import cli


def _err(capsys, argv):
    code = cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    return err[-1]


@pytest.mark.parametrize("argv, pattern", [
    (["train", "--env", "cartpol"], "unknown env 'cartpol'; valid envs: .*cartpole_swingup"),
    (["train", "--agent", "ppo"], "unknown agent 'ppo'; valid agents: .*sac"),
    (["train", "--agent.lrr", "1"], r"unknown option agent.lrr for agent 'sac'; valid options: .*lr"),
    (["train", "--agent.lr", "fast"], r"agent.lr: expected float, got 'fast'"),
    (["train", "--env.bogus", "1"], r"unknown option env.bogus for env 'cartpole_swingup'; valid options: "),
    (["train", "--train.num_envs", "x"], r"train.num_envs: expected int, got 'x'"),
    (["train", "--num-envs", "0"], r"train.num_envs=0 must be >= 1"),
    (["train", "--total-steps", "-5"], r"train.total_steps=-5 must be >= 1"),
    (["train", "--bogus", "1"], r"unrecognised argument '--bogus'"),
    (["train", "--train.warmup_steps", "8", "--num-envs", "1"], r"too few for a batch of 256"),
    (["train", "--preset", "tpu"], r"unknown preset 'tpu'; valid presets: cpu, gpu"),
])
def test_bad_input_is_one_line(capsys, argv, pattern, monkeypatch):
    import re

    from jaxrl_stack import loop
    monkeypatch.setattr(loop, "build", lambda *a, **k: pytest.fail("compiled despite bad input"))
    line = _err(capsys, argv)
    assert line.startswith("error: ") and re.search(pattern, line), line


def test_list_shows_options(capsys):
    assert cli.main(["list", "--agent", "sac", "--env", "toy_point"]) == 0
    out = capsys.readouterr().out
    assert "--agent.lr" in out and "--env.episode_length" in out and "--train.updates_per_step" in out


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
    ev = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert "eval_return" in ev
