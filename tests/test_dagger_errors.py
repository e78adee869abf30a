"""experiments/dagger_errors.py: a DAgger run's departure from its teacher, per reward stage and action dimension."""
import json
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import dagger_errors  # noqa: E402


def test_errors_are_split_by_the_stage_of_each_step():
    action = np.zeros((2, 2, 5))
    label = np.zeros((2, 2, 5))
    label[0, 0, 0] = 1.0  # stage 0: an x error of 1 on one of its two steps
    label[1, 1, 4] = -0.5  # stage 2: the gripper opens where the policy holds it at 0
    action[1, 1, 4] = 0.5
    stage = np.array([[0.3, 0.9], [1.5, 2.2]])
    rows = dagger_errors.summarise(action, label, stage, np.array([1.0, 0.0]))
    by = {r["stage"]: r for r in rows}
    assert [r["stage"] for r in rows] == [0, 1, 2, "all"]
    assert by[0]["share"] == 0.5 and by[0]["err_x"] == 0.5 and by[0]["err_sum"] == 0.5
    assert by[2]["err_gripper"] == 1.0 and by[2]["gripper_agreement"] == 0.0
    assert by["all"]["err_sum"] == 0.5 and by["all"]["gripper_agreement"] == 0.75 and by["all"]["success"] == 0.5


def test_a_run_folder_is_played_against_its_teacher(tmp_path, capsys):
    # A freshly built state policy saved as a run: every step of its episodes compared with the oracle's label.
    from jaxrl_stack import checkpoint
    from jaxrl_stack.agents import dagger
    from jaxrl_stack.config import env_spec, resolve

    run = resolve("stack", "dagger", 0, {"agent.hidden": "8", "env.episode_steps": 12}, profile=None)
    state = dagger.init(jax.random.PRNGKey(0), env_spec(run.env, **run.env_options), run.agent_config)
    (tmp_path / "config.json").write_text(json.dumps(run.to_json()))
    checkpoint.save(tmp_path / "checkpoint", state)
    assert dagger_errors.main(["--run-dir", str(tmp_path), "--episodes", "2"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert lines[-1]["stage"] == "all" and lines[-1]["episodes"] == 2 and lines[-1]["share"] == 1.0
    assert sum(r["share"] for r in lines[:-1]) == 1.0
    assert lines[-1]["err_sum"] > 0.01  # an untrained policy is far from the oracle
    assert dagger_errors.main(["--run-dir", str(tmp_path / "missing")]) == 2
    assert "no run folder" in capsys.readouterr().err
