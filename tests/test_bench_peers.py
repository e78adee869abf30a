"""experiments/bench_peers.py: both frameworks get the matched settings, train, and report every field.

The MJX CheetahRun step takes minutes to compile on a small CPU, so the run here swaps in the toy
point mass for both frameworks (Brax's SAC takes it through Playground's wrapper unchanged); the
settings test resolves the real task's configuration, which compiles nothing.
"""
import json
import math
import sys
from pathlib import Path

import jax
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))
import bench_peers as bench  # noqa: E402
from envs.toy import PointMass  # noqa: E402
from jaxrl_stack.config import resolve  # noqa: E402


class PointMassForBrax(PointMass):
    """The point mass keeping metrics it did not write, as Brax's wrappers need (they add their own)."""

    def step(self, state, action):
        nxt = super().step(state, action)
        return nxt.replace(metrics={**state.metrics, **nxt.metrics})


def test_both_frameworks_get_the_matched_settings_on_cheetah_run():
    args = bench.parse_args(["--num-envs", "1024", "--total-steps", "2000000"])
    run = resolve(bench.OUR_ENV, "sac", 0, bench.our_overrides(args, 1024))
    assert (bench.OUR_ENV, bench.PLAYGROUND_TASK) == ("cheetah_run", "CheetahRun")
    cfg, train = run.agent_config, run.train
    assert (cfg.hidden, cfg.lr, cfg.batch_size, cfg.gamma, cfg.tau) == ((256, 256, 256), 1e-3, 512, 0.99, 0.005)
    assert (train.num_envs, train.updates_per_step, train.warmup_steps) == (1024, 8, 8192)
    assert run.env_options == {"action_repeat": 1, "episode_steps": 1000}
    assert train.capacity_per_env * train.num_envs >= train.total_steps  # the whole run, as Brax's replay
    brax = bench.brax_settings(args, 1024)
    assert (brax["num_envs"], brax["batch_size"], brax["grad_updates_per_step"], brax["learning_rate"]) == (
        1024, 512, 8, 1e-3)
    assert (brax["discounting"], brax["tau"], brax["action_repeat"], brax["min_replay_size"]) == (
        0.99, 0.005, 1, train.warmup_steps)
    assert (brax["num_eval_envs"], brax["num_evals"] - 1) == (train.eval_episodes, train.total_steps // train.eval_every)
    assert not (cfg.obs_norm or cfg.critic_layer_norm or brax["normalize_observations"])
    args = bench.parse_args(["--normalize-observations", "--critic-layer-norm"])
    cfg = resolve(bench.OUR_ENV, "sac", 0, bench.our_overrides(args, 128)).agent_config
    assert cfg.obs_norm and cfg.critic_layer_norm and bench.brax_settings(args, 128)["normalize_observations"]


def test_bad_values_are_one_line_errors_before_anything_runs(capsys):
    with pytest.raises(SystemExit) as e:
        bench.main(["--total-steps", "100", "--warmup-steps", "200"])
    assert e.value.code == 2
    assert "--warmup-steps 200 must be >= 0 and below --total-steps 100" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.main(["--num-envs", "128", "1024", "--total-steps", "1", "2", "3"])
    assert "--total-steps takes one value or one per --num-envs value (2), got 3" in capsys.readouterr().err
    # Too few warm-up rows for one batch of 512: our config's own check, before Brax starts.
    assert bench.main(["--num-envs", "4", "--total-steps", "10000", "--warmup-steps", "100"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: the replay holds 25 rows x 4 envs") and "\n" not in err


def test_the_device_put_replicated_shim_stacks_one_copy_per_device():
    had = hasattr(jax, "device_put_replicated")
    assert bench.restore_device_put_replicated() is (not had)
    x = jax.device_put_replicated({"a": jax.numpy.arange(3.0)}, jax.local_devices()[:1])
    assert x["a"].shape == (1, 3) and x["a"].addressable_shards[0].data.shape == (1, 3)


def test_main_runs_both_frameworks_and_prints_every_field(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(bench, "OUR_ENV", "toy_point")
    monkeypatch.setattr(bench, "brax_env", PointMassForBrax)
    monkeypatch.setattr(bench, "our_env_options", lambda length: {"env.episode_length": length})
    out = tmp_path / "peers.md"
    written = []  # the frameworks of the page at each write: Brax's alone first, in case ours is cut short
    real_write = bench.write_out
    monkeypatch.setattr(bench, "write_out", lambda o, lines, *a: (written.append([x["framework"] for x in lines]),
                                                                  real_write(o, lines, *a)))
    # 256 envs: 2 vectorised steps fill the replay with one batch, 2 more train (8 updates of 512 each).
    assert bench.main(["--num-envs", "256", "--total-steps", "768", "--warmup-steps", "512", "--num-evals", "2",
                       "--eval-episodes", "2", "--episode-length", "20", "--out", str(out)]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.startswith("{")]
    assert [x["framework"] for x in lines] == ["brax", "ours"]
    for x in lines:
        for name in ("train_sps", "eval_return", "best_eval_return", "threshold", "wall_to_threshold_s", "wall_s",
                     "sps_ratio", "time_ratio"):
            assert math.isfinite(x[name]), (x["framework"], name, x[name])
        assert x["train_sps"] > 0 and x["env_steps"] >= 768 and x["eval_at"] >= 768
    brax, ours = lines
    assert brax["settings"]["hidden_layer_sizes"] == [256, 256, 256]
    agent, train = ours["settings"]["agent_config"], ours["settings"]["train"]
    assert (agent["hidden"], agent["lr"], agent["batch_size"]) == ([256, 256, 256], 1e-3, 512)
    assert (train["updates_per_step"], train["num_envs"]) == (8, 256)
    assert ours["sps_ratio"] == pytest.approx(ours["train_sps"] / brax["train_sps"], rel=1e-2)
    assert [json.loads(x) for x in out.with_suffix(".jsonl").read_text().splitlines()] == lines
    assert written == [["brax"], ["brax", "ours"]]
    text = out.read_text()
    assert "| 256 | brax |" in text and "| 256 | ours |" in text and "Not matched" in text
