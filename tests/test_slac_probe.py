"""experiments/slac_probe.py: linear probes from a SLAC model's features and latents to the stack state."""
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))
import slac_probe  # noqa: E402


def test_ridge_scores_recover_a_linear_readout_and_not_noise():
    rng = np.random.default_rng(0)
    states = rng.normal(size=(50, 6, 60))
    mixing = rng.normal(size=(60, 80))
    readable = states @ mixing  # every state feature is a linear function of these inputs
    noise = rng.normal(size=(50, 6, 80))
    train, test = slice(0, 4), slice(4, None)
    good = slac_probe.ridge_scores(readable, states, train, test, ridge=1e-6)
    bad = slac_probe.ridge_scores(noise, states, train, test, ridge=1e-6)
    assert set(good) == set(slac_probe.GROUPS)
    for group in slac_probe.GROUPS:
        assert good[group]["r2"] > 0.99 and good[group]["rmse"] < 0.05 * good[group]["rmse_mean"]
        assert bad[group]["r2"] < 0.1 and bad[group]["rmse"] > 0.9 * bad[group]["rmse_mean"]


def test_the_mlp_readout_sees_what_a_linear_one_cannot():
    rng = np.random.default_rng(1)
    inputs = rng.normal(size=(400, 6, 4))
    states = np.abs(inputs[..., np.arange(60) % 4])  # even in every input: no linear readout, an easy MLP one
    train, test = slice(0, 5), slice(5, None)
    linear = slac_probe.ridge_scores(inputs, states, train, test, ridge=1e-6)
    mlp = slac_probe.mlp_scores(inputs, states, train, test, steps=1500)
    for group in slac_probe.GROUPS:
        assert linear[group]["r2"] < 0.2
        assert mlp[group]["r2"] > 0.8 and mlp[group]["rmse"] < 0.5 * mlp[group]["rmse_mean"]


def _slac_run_folder(folder: Path, agent: str = "slac") -> Path:
    """A run folder of an untrained tiny agent on stack_pixels: its config.json and checkpoint."""
    import jax

    import envs
    from jaxrl_stack import agents, checkpoint
    from jaxrl_stack.config import resolve

    run = resolve("stack_pixels", agent, 0, {"env.size": 16, "env.include_state": True}, profile="cpu")
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps(run.to_json()))
    module = agents.get(agent)
    spec = envs.spec(envs.make(run.env, **run.env_options))
    checkpoint.save(folder / "checkpoint", module.init(jax.random.PRNGKey(0), spec, run.agent_config))
    return folder


def test_main_probes_trained_and_initial_models_and_a_dagger_encoder(tmp_path, capsys, monkeypatch):
    # The teacher's episodes are random frames of the env's shapes here: playing them is pixel_probe.collect's,
    # tested in test_pixel_probe.py; what is tested is that every model and readout reads them.
    import envs
    import pixel_probe

    asked = []

    def frames(teacher, num_envs, steps, noise, size, seed=0, triplet=1):
        asked.append((teacher, num_envs, steps, size, triplet))
        spec = envs.spec(envs.make("stack_pixels", include_state=True, size=size, triplet=triplet))
        rng = np.random.default_rng(0)
        return (rng.integers(0, 256, (steps, num_envs) + spec.obs["pixels"].shape, dtype=np.uint8),
                rng.normal(size=(steps, num_envs) + spec.obs["state"].shape).astype(np.float32),
                np.zeros((steps, num_envs), np.int32),
                rng.uniform(-1, 1, (steps, num_envs, spec.action_size)).astype(np.float32))

    monkeypatch.setattr(pixel_probe, "collect", frames)
    run_dir, imitation = _slac_run_folder(tmp_path / "slac"), _slac_run_folder(tmp_path / "dagger", "dagger")
    assert slac_probe.main(["--run-dir", str(run_dir), "--envs", "3", "--test-envs", "1", "--steps", "12",
                            "--ridge", "1e-3", "1e-1", "--mlp-steps", "2", "--dagger", str(imitation)]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    # (models x inputs + dagger) x (2 ridge penalties + the MLP) x groups
    assert len(rows) == (2 * 2 + 1) * 3 * len(slac_probe.GROUPS)
    assert sorted({(r["readout"], r.get("ridge"), r.get("steps")) for r in rows}, key=str) == [
        ("mlp", None, 2), ("ridge", 0.001, None), ("ridge", 0.1, None)]
    assert {(r["model"], r["input"]) for r in rows} == {("trained", "features"), ("trained", "latent"),
                                                          ("init", "features"), ("init", "latent"),
                                                          ("dagger", "features")}
    assert all(r["frames"] == 36 and np.isfinite(r["rmse"]) for r in rows)
    assert asked == [("oracle", 3, 12, 16, 1)]  # the run's own image size and triplet
    # A folder of another agent is one line naming it.
    assert slac_probe.main(["--run-dir", str(imitation)]) == 2
    assert "holds a dagger run on stack_pixels; valid choices: a slac run" in capsys.readouterr().err


def test_bad_input_is_one_line(tmp_path, capsys):
    assert slac_probe.main(["--run-dir", "x", "--envs", "2", "--test-envs", "2"]) == 2
    assert slac_probe.main(["--run-dir", "x", "--ridge", "-1"]) == 2
    assert slac_probe.main(["--run-dir", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("error: ") for line in err)
    assert "valid choices: 1 to --envs - 1" in err[0] and "--ridge -1" in err[1] and "missing" in err[2]
