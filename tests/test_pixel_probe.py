"""experiments/pixel_probe.py: offline cloning of a teacher's frames by dagger pixel policies, scored on held-out episodes."""
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import pixel_probe  # noqa: E402


def test_each_variant_is_trained_on_the_same_frames_and_scored_per_stage(capsys):
    argv = ["--envs", "3", "--test-envs", "1", "--steps", "12", "--size", "16", "--updates", "30",
            "--batch-size", "16", "--variant", "agent.state_loss=1,agent.lr=0"]
    assert pixel_probe.main(argv) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    by = {}
    for line in lines:
        by.setdefault(json.dumps(line["variant"]), []).append(line)
    frozen = '{"agent.state_loss": "1", "agent.lr": "0"}'  # one variant of two options
    assert list(by) == ["{}", frozen]
    for rows in by.values():
        assert rows[-1]["stage"] == "all" and abs(sum(r["share"] for r in rows[:-1]) - 1.0) < 1e-6
    assert "train_state_loss" in by[frozen][-1] and "train_state_loss" not in by["{}"][-1]
    # Trained on the oracle's labels, the policy is nearer them on held-out frames than one that never moved.
    assert by["{}"][-1]["err_sum"] < by[frozen][-1]["err_sum"]


def test_bad_arguments_are_one_line_errors(capsys):
    assert pixel_probe.main(["--envs", "2", "--test-envs", "2"]) == 2
    assert "--test-envs 2 is not valid; valid choices: 1 to --envs - 1 (1)" in capsys.readouterr().err
    assert pixel_probe.main(["--envs", "3", "--test-envs", "1", "--steps", "2", "--size", "16", "--updates", "1",
                             "--variant", "agent.encoder=keypoints"]) == 2
    assert "agent.encoder='keypoints' is not valid" in capsys.readouterr().err
    assert pixel_probe.main(["--variant", "lr"]) == 2
    assert "--variant 'lr' is not valid" in capsys.readouterr().err
