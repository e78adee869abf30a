"""The run folder survives: kill -9 and SIGTERM mid-run, damaged or foreign state files, a second
train into the same folder; the loggers (TensorBoard read back, W&B) as callbacks of the Runner."""
import csv
import importlib.machinery
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest

from jaxrl_stack import checkpoint, cli, train
from jaxrl_stack.config import resolve

ROOT = Path(__file__).resolve().parent.parent
TOY = {"train.total_steps": 400, "train.num_envs": 2, "train.warmup_steps": 40, "train.eval_every": 100,
       "train.eval_episodes": 2, "agent.hidden": "16", "agent.batch_size": 16, "env.episode_length": 10,
       "train.checkpoint": False}
TOY_ARGS = ["--env", "toy_point", "--num-envs", "2", "--train.warmup_steps", "40", "--train.eval_every", "100",
            "--train.eval_episodes", "2", "--agent.hidden", "16", "--agent.batch_size", "16",
            "--env.episode_length", "10", "--no-progress"]


def _rows(path):
    """metrics.csv without its timing columns, which differ between any two runs."""
    with open(path) as f:
        return [{k: v for k, v in r.items() if k not in ("wall_time", "sps")} for r in csv.DictReader(f)]


def _python(*args, **kwargs):
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    return subprocess.Popen([sys.executable, *args], env=env, cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)


def _wait_for(predicate, proc, timeout=240):
    end = time.time() + timeout
    while not predicate():
        if proc.poll() is not None:
            pytest.fail(f"the run ended before the test could stop it: {proc.communicate()[1][-2000:]}")
        if time.time() > end:
            proc.kill()
            pytest.fail("the run did not get there in time")
        time.sleep(0.05)


@pytest.fixture(scope="module")
def stopped(tmp_path_factory):
    """A toy run stopped by a callback at its first evaluation (state.npz saved there), logged to
    TensorBoard and to a recording stand-in for the wandb package."""
    d = tmp_path_factory.mktemp("stopped") / "run"
    calls = []
    fake = types.ModuleType("wandb")
    fake.__spec__ = importlib.machinery.ModuleSpec("wandb", None)
    fake.init = lambda **kw: calls.append(("init", kw)) or fake
    fake.log = lambda data, step: calls.append(("log", data, step))
    fake.finish = lambda exit_code: calls.append(("finish", exit_code))
    seen = []

    def stop_at_first(ev):
        seen.append(ev)
        return True

    sys.modules["wandb"] = fake
    try:
        run = resolve("toy_point", "sac", seed=0, overrides=dict(TOY, **{"train.total_steps": 300}))
        out = train.train(run, d, [stop_at_first], progress=False, log=lambda m: None, log_to=("tensorboard", "wandb"))
    finally:
        del sys.modules["wandb"]
    assert out["stopped"] and out["env_steps"] == 100 and out["stop_reason"] == "a callback asked to stop"
    ev, = seen
    assert (ev.chunk, ev.env_steps, ev.seeds) == (1, 100, None) and ev.chunk_s > 0 and ev.eval_s > 0
    assert ev.rows()[0]["eval_return"] == out["eval_return"]
    return d, calls


def test_kill_9_mid_run_then_resume_writes_the_unbroken_rows(tmp_path):
    """A run killed with SIGKILL after its 3rd row (its state saved at the 2nd) resumes from the 2nd
    and writes exactly the rows of a run that was never stopped."""
    overrides = dict(TOY, **{"train.save_state": True, "train.save_state_every": 2})
    run = resolve("toy_point", "sac", seed=3, overrides=overrides)
    script = (
        "import json, sys, time\nfrom pathlib import Path\nfrom jaxrl_stack import train\n"
        "from jaxrl_stack.config import resolve\n"
        "run = resolve('toy_point', 'sac', seed=3, overrides=json.loads(sys.argv[2]))\n"
        "def block_at_third(ev):\n"
        "    if ev.chunk == 3:\n"
        "        Path(sys.argv[1], 'at_third').touch()\n"
        "        time.sleep(600)\n"
        "train.train(run, sys.argv[1], [block_at_third], progress=False, log=lambda m: None)\n")
    parts = tmp_path / "parts"
    proc = _python("-c", script, str(parts), json.dumps(overrides))
    train.train(run, tmp_path / "whole", progress=False, log=lambda m: None)  # while the other process starts
    _wait_for(lambda: (parts / "at_third").exists(), proc)
    proc.kill()
    proc.wait()
    assert len(_rows(parts / "metrics.csv")) == 3
    assert checkpoint.state_info(parts / "state.npz", checkpoint.config_hash(
        json.loads((parts / "config.json").read_text())))[0] == 200
    logs = []
    train.train(run, parts, progress=False, log=logs.append, resume=True)
    assert "at env step 200" in logs[0]
    whole = _rows(tmp_path / "whole" / "metrics.csv")
    assert len(whole) == 4 and _rows(parts / "metrics.csv") == whole


def test_sigterm_mid_run_stops_saves_and_resumes(tmp_path):
    """`jaxrl-stack train` sent SIGTERM mid-run stops at its next evaluation with the checkpoint, the
    full state and a one-line resume message, exits 143, and `--resume` continues from there."""
    d = tmp_path / "run"
    proc = _python("-m", "jaxrl_stack.cli", "train", "--run-dir", str(d), "--total-steps", "200000", *TOY_ARGS)
    _wait_for(lambda: (d / "metrics.csv").exists() and len(_rows(d / "metrics.csv")) >= 1, proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=240)
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    last = err.strip().splitlines()[-1]
    rows = len(_rows(d / "metrics.csv"))
    assert last == (f"stopping at env step {100 * rows} of 200000: SIGTERM; "
                    f"resume with: jaxrl-stack train --resume {d}")
    assert (d / "checkpoint").is_dir() and not (d / "final.json").exists()
    cfg = json.loads((d / "config.json").read_text())
    assert checkpoint.state_info(d / "state.npz", checkpoint.config_hash(cfg))[0] == 100 * rows
    assert cli.main(["train", "--resume", str(d), "--no-progress", "--time-limit", "0.001"]) == 0
    assert len(_rows(d / "metrics.csv")) == rows + 1


def test_a_damaged_or_foreign_state_file_is_refused_in_one_line(stopped, tmp_path, capsys):
    d, _ = stopped
    cases = {}
    for name in ("truncated", "flipped", "foreign"):
        shutil.copytree(d, tmp_path / name)
        cases[name] = tmp_path / name
    state = (cases["truncated"] / "state.npz").read_bytes()
    (cases["truncated"] / "state.npz").write_bytes(state[:len(state) // 2])
    flipped = bytearray(state)
    flipped[len(state) // 2] ^= 0xFF  # inside the replay's arrays
    (cases["flipped"] / "state.npz").write_bytes(bytes(flipped))
    cfg = json.loads((cases["foreign"] / "config.json").read_text())
    (cases["foreign"] / "config.json").write_text(json.dumps(dict(cfg, seed=1)))  # another run's folder
    expect = {"truncated": "is damaged or truncated", "flipped": "is damaged or truncated",
              "foreign": "was written by another run"}
    for name, folder in cases.items():
        assert cli.main(["train", "--resume", str(folder), "--no-progress"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith("error: ") and expect[name] in err[-1], (name, err)
        assert "Traceback" not in "".join(err)


def test_a_second_train_into_a_run_folder_is_refused(stopped, tmp_path, capsys, monkeypatch):
    d = tmp_path / "run"
    shutil.copytree(stopped[0], d)
    before = (d / "metrics.csv").read_text()
    args = ["train", "--run-dir", str(d), "--total-steps", "100", *TOY_ARGS, "--train.checkpoint", "false"]
    with monkeypatch.context() as m:
        from jaxrl_stack import loop
        m.setattr(loop, "build", lambda *a, **k: pytest.fail("compiled despite the refusal"))
        assert cli.main(args) == 2
    assert f"{d} already holds a run; continue it with --resume {d}" in capsys.readouterr().err
    assert (d / "metrics.csv").read_text() == before and (d / "state.npz").exists()
    assert cli.main(args + ["--overwrite", "--seed", "1"]) == 0
    assert json.loads((d / "config.json").read_text())["seed"] == 1
    assert not (d / "state.npz").exists() and not list(d.glob("events.out.tfevents.*"))
    assert len(_rows(d / "metrics.csv")) == 1


def _events(folder):
    """(tag, step, value) of every scalar in a folder's TensorBoard event files (TFRecord framing)."""
    from tensorboardX.proto import event_pb2

    out = []
    for path in sorted(Path(folder).glob("events.out.tfevents.*")):
        data = path.read_bytes()
        i = 0
        while i < len(data):
            (length,) = struct.unpack("<Q", data[i:i + 8])
            event = event_pb2.Event.FromString(data[i + 12:i + 12 + length])
            i += 12 + length + 4  # length, its CRC, the record, its CRC
            out += [(v.tag, event.step, v.simple_value) for v in event.summary.value]
    return out


def test_tensorboard_events_hold_every_metrics_column(stopped):
    d, _ = stopped
    row, = csv.DictReader(open(d / "metrics.csv"))
    events = {tag: (step, value) for tag, step, value in _events(d)}
    columns = {k for k, v in row.items() if v and k != "env_steps"}
    assert "eval_return" in columns and "critic_loss" in columns
    assert columns <= set(events)
    for k in columns:
        step, value = events[k]
        assert step == 100 and value == pytest.approx(float(row[k]), rel=1e-5, abs=1e-6), k


def test_wandb_logs_every_column_and_is_a_one_line_error_without_the_package(stopped, capsys, monkeypatch):
    d, calls = stopped
    (kind, init), *logs, finish = calls
    assert kind == "init" and init["config"]["env"] == "toy_point" and init["resume"] == "allow"
    assert (d / "wandb_id").read_text().strip() == init["id"] and len(init["id"]) == 8
    (_, data, step), = logs
    row, = csv.DictReader(open(d / "metrics.csv"))
    assert step == 100 and {k for k, v in row.items() if v and k != "env_steps"} <= set(data)
    assert data["eval_return"] == pytest.approx(float(row["eval_return"]), rel=1e-5)
    assert finish == ("finish", 0)

    monkeypatch.setitem(sys.modules, "wandb", None)  # as if not installed
    from jaxrl_stack import loop
    monkeypatch.setattr(loop, "build", lambda *a, **k: pytest.fail("compiled despite the missing package"))
    assert cli.main(["train", "--log", "wandb", *TOY_ARGS]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install wandb" in err[0]
    assert cli.main(["train", "--log", "tensorbord", *TOY_ARGS]) == 2
    assert "unknown logger 'tensorbord' for --log; valid loggers: csv, tensorboard, wandb" in capsys.readouterr().err
