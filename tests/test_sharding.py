"""Data parallelism: a run split over devices writes the one-device run's rows (SAC, TD-MPC and
SLAC), a sweep's seeds split over devices are the one-device sweep's, the split program holds the
gradient all-reduce and is traced once, a sharded state resumes to the unbroken run's rows, a process
other than 0 writes nothing, and bad device counts are one-line errors.

The device count must be set before JAX starts, and the rest of the suite runs on one device, so the
multi-device runs happen in subprocesses (this file run as a script) with
XLA_FLAGS=--xla_force_host_platform_device_count=4; they write their run folders and facts, which the
tests read. Compiling takes most of their time, so two subprocesses run side by side (the SAC runs;
the TD-MPC and SLAC runs), and every run is as short as the checks allow: two evaluation rows. In the
SAC one, a persistent compile cache lets a run whose programs are compiled already (the resumed run,
the worker, the sample_together runs' init and evaluation) load them instead. The backend's
optimisation level 0 and XLA's older CPU fusion emitters compile faster; both sides of every
comparison are compiled alike.
"""
import contextlib
import csv
import dataclasses
import io
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

DEVICES = 4
# Two chunks of 10 vectorised steps of 4 envs: updates start in the first (SLAC pre-trains at its end),
# and episodes end in each, so that every column of every row is a number.
BASE = {"train.total_steps": 80, "train.num_envs": 4, "train.warmup_steps": 20, "train.eval_every": 40,
        "train.eval_episodes": 2, "agent.batch_size": 16, "env.episode_length": 8, "train.checkpoint": False}
ROWS = BASE["train.total_steps"] // BASE["train.eval_every"]  # the evaluation rows of every run
# Tiny agents: each split program compiles in seconds to tens of seconds on a CPU. SLAC runs on the
# toy task seen as 8x8 images.
AGENT = {"sac": {"agent.hidden": "16,16"},
         "tdmpc": {"agent.latent_dim": 16, "agent.mlp_dim": 16, "agent.num_samples": 16, "agent.num_elites": 4,
                   "agent.iterations": 2, "agent.horizon": 2},
         "slac": {"agent.batch_size": 8, "agent.model_batch_size": 4, "agent.pretrain_steps": 10,
                  "agent.base_depth": 4, "agent.feature_size": 16, "agent.latent1_size": 4, "agent.latent2_size": 8,
                  "agent.model_hidden": 16, "agent.hidden": "16,16", "agent.history_length": 2, "env.size": 8}}
ENV = {"sac": "toy_point", "tdmpc": "toy_point", "slac": "toy_point_pixels"}
VARIANT = {"together": {"train.sample_together": "true"}}  # agent+variant: the agent with these options
RUNS = {  # folder -> (agent[+variant], seed, devices, seeds of a sweep)
    "sac-1": ("sac", 0, 1, 0), "sac-4": ("sac", 0, 4, 0), "sweep-1": ("sac", 0, 1, 2), "sweep-2": ("sac", 0, 2, 2),
    # On sac-4's devices: its init and evaluation programs are the same, and load from the cache.
    "together-1": ("sac+together", 0, 1, 0), "together-4": ("sac+together", 0, 4, 0),
    "tdmpc-1": ("tdmpc", 0, 1, 0), "tdmpc-2": ("tdmpc", 0, 2, 0), "slac-1": ("slac", 0, 1, 0), "slac-4": ("slac", 0, 4, 0)}
# The two subprocesses' runs, of about equal compile time. The first also runs the resume, the worker
# and the bad device counts, whose programs are SAC's, compiled by then.
PARTS = (("sac-1", "sac-4", "sweep-1", "sweep-2", "together-1", "together-4"),
         ("tdmpc-1", "tdmpc-2", "slac-1", "slac-4"))
TIMING = ("wall_time", "sps")


def overrides(agent: str) -> dict:
    agent, _, variant = agent.partition("+")
    return dict(BASE, **AGENT[agent], **VARIANT.get(variant, {}))


# ---------------------------------------------------------------- the subprocess

def _cli(argv) -> tuple[int, str]:
    from jaxrl_stack import cli

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = cli.main(argv)
    return rc, err.getvalue()


def _multi_device_runs(out: Path, part: int):
    """PARTS[part]'s runs and facts (with part 0 the resume, worker and error checks), on DEVICES
    forced host devices; the facts go to facts-<part>.json."""
    import jax

    from jaxrl_stack import config, loggers, loop, sharding, train

    assert jax.local_device_count() == DEVICES
    if part == 0:  # its later runs load SAC's programs
        config.compile_cache(out / "cache")
    else:  # no program here is compiled twice, and writing each to a cache (the suite's, inherited) costs time
        jax.config.update("jax_enable_compilation_cache", False)
    traces = []
    real_build = loop.build

    def counting_build(*args, **kwargs):  # counts the traces of each program's chunk
        program = real_build(*args, **kwargs)
        traces.append(0)
        index = len(traces) - 1

        def chunk(carry):
            traces[index] += 1
            return program.chunk(carry)

        return dataclasses.replace(program, chunk=chunk)

    loop.build = counting_build
    loggers.plot = lambda run_dir: None  # returns.png is not checked here, and drawing them takes seconds
    facts = {"traces": {}, "all_reduce": {}, "seconds": {}}

    class Facts(loggers.Callback):
        def __init__(self, name, stop_after=None):  # stop_after: the evaluation to stop the run at
            self.name, self.stop_after = name, stop_after

        def on_evaluation(self, runner, ev):
            return ev.chunk == self.stop_after

        def on_end(self, runner, outcome):  # the result types of every all-reduce
            facts["all_reduce"][self.name] = re.findall(r"= (\S.*?) all-reduce\(", runner.compiled_text())
            facts["traces"][self.name] = traces[-1]

    quiet = dict(progress=False, log=lambda m: None)
    for name in PARTS[part]:
        agent, seed, devices, seeds = RUNS[name]
        start = time.perf_counter()
        name_of_agent = agent.partition("+")[0]
        run = config.resolve(ENV[name_of_agent], name_of_agent, seed=seed, overrides=overrides(agent))
        train.train(run, out / name, [Facts(name)], seeds=seeds, devices=devices, **quiet)
        facts["seconds"][name] = time.perf_counter() - start
    if part == 0:  # the checks that reuse SAC's programs, compiled by now
        # Stopped at its first evaluation on one device, resumed on DEVICES: both programs are compiled already.
        run = config.resolve("toy_point", "sac", seed=0, overrides=overrides("sac"))
        train.train(run, out / "resumed", [Facts("resumed", stop_after=1)], devices=1, **quiet)
        rc, err = _cli(["train", "--resume", str(out / "resumed"), "--devices", str(DEVICES), "--no-progress"])
        facts["resume"] = dict(rc=rc, stderr=err)

        sharding.is_main = lambda: False  # as process 1 of several: computes the same, writes nothing
        facts["worker"] = train.train(run, out / "worker", seeds=0, devices=DEVICES, **quiet)
        facts["worker_wrote"] = (out / "worker").exists()

        toy = ["--env", "toy_point", "--agent", "sac", "--total-steps", str(BASE["train.total_steps"]),
               "--train.warmup_steps", str(BASE["train.warmup_steps"]), "--agent.batch_size",
               str(BASE["agent.batch_size"]), "--no-progress", "--run-dir", str(out / "refused")]
        facts["errors"] = {name: _cli(argv) for name, argv in {
            "too_many": ["train", *toy, "--num-envs", "4", "--devices", "8"],
            "not_a_count": ["train", *toy, "--num-envs", "4", "--devices", "two"],
            "envs": ["train", *toy, "--num-envs", "6", "--devices", "4"],
            "seeds": ["sweep", "--seeds", "3", *toy, "--num-envs", "4", "--devices", "2"],
        }.items()}
        facts["refused_wrote"] = (out / "refused").exists()
    (out / f"facts-{part}.json").write_text(json.dumps(facts))


# ---------------------------------------------------------------- the tests

@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("sharding")
    # xla_cpu_use_fusion_emitters=false: XLA's older CPU fusion emitters, which compile these programs in
    # about two thirds of the time. XLA aborts on a flag it does not know: drop it once jaxlib has none.
    flags = (f"--xla_force_host_platform_device_count={DEVICES} --xla_backend_optimization_level=0 "
             f"--xla_cpu_use_fusion_emitters=false")
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu",
               PYTHONPATH=str(Path(__file__).resolve().parent.parent))
    procs, logs = [], [out / f"part-{part}.log" for part in range(len(PARTS))]
    try:
        for part, log in enumerate(logs):  # side by side: each compiles on its own core
            with open(log, "w") as f:
                procs.append(subprocess.Popen([sys.executable, __file__, str(out), str(part)], env=env,
                                              stdout=f, stderr=subprocess.STDOUT))
        for proc, log in zip(procs, logs):
            assert proc.wait(timeout=900) == 0, log.read_text()[-4000:]
    finally:
        for proc in procs:  # after a failure or a timeout, the other one too
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    facts = json.loads((out / "facts-0.json").read_text())
    for part in range(1, len(PARTS)):  # the other parts' facts are per run: traces, all-reduces, seconds
        for key, per_run in json.loads((out / f"facts-{part}.json").read_text()).items():
            facts[key].update(per_run)
    return out, facts


def _rows(path: Path) -> list[dict]:
    with open(path) as f:
        return [{k: float(v) if v else np.nan for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


def _assert_same_rows(a: Path, b: Path):
    rows_a, rows_b = _rows(a), _rows(b)
    assert len(rows_a) == len(rows_b) == ROWS
    for ra, rb in zip(rows_a, rows_b):
        assert ra.keys() == rb.keys()
        for k in ra:
            np.testing.assert_allclose(rb[k], ra[k], rtol=1e-3, atol=1e-5, err_msg=f"{b} {k} at {ra['env_steps']}")


@pytest.mark.parametrize("one,split", [("sac-1", "sac-4"), ("together-1", "together-4"), ("tdmpc-1", "tdmpc-2"),
                                       ("slac-1", "slac-4")])
def test_a_split_run_writes_the_one_device_rows(runs, one, split):
    out, _ = runs
    _assert_same_rows(out / one / "metrics.csv", out / split / "metrics.csv")
    last = _rows(out / one / "metrics.csv")[-1]
    assert last["updates"] > 0 and all(np.isfinite(v) for k, v in last.items() if k != "eval_return_std")


def test_a_split_sweep_seed_is_the_one_device_sweeps(runs):
    out, _ = runs
    for seed in (0, 1):
        _assert_same_rows(out / "sweep-1" / f"seed_{seed}" / "metrics.csv",
                          out / "sweep-2" / f"seed_{seed}" / "metrics.csv")
    assert _rows(out / "sweep-2" / "seed_0" / "metrics.csv") != _rows(out / "sweep-2" / "seed_1" / "metrics.csv")


def test_the_split_program_all_reduces_gradients_and_is_traced_once(runs):
    _, facts = runs
    hidden_grad = "f32[16,16]"  # the gradient of SAC's 16 x 16 hidden layer
    assert any(hidden_grad in types for types in facts["all_reduce"]["sac-4"]), facts["all_reduce"]["sac-4"]
    assert facts["all_reduce"]["sac-1"] == []
    # A sweep's seeds share no gradients: its one all-reduce is whether any env resets this step.
    assert facts["all_reduce"]["sweep-2"] and all(t == "pred[]" for t in facts["all_reduce"]["sweep-2"])
    assert all(count == 1 for count in facts["traces"].values()), facts["traces"]


def test_a_state_resumes_on_another_device_count_to_the_unbroken_rows(runs):
    out, facts = runs
    assert facts["resume"]["rc"] == 0, facts["resume"]["stderr"]
    assert "resuming" in facts["resume"]["stderr"] and f"split over {DEVICES} cpu devices" in facts["resume"]["stderr"]
    _assert_same_rows(out / "sac-1" / "metrics.csv", out / "resumed" / "metrics.csv")
    assert (out / "resumed" / "final.json").exists() and not (out / "resumed" / "state.npz").exists()


def test_a_process_other_than_0_writes_nothing(runs):
    out, facts = runs
    assert not facts["worker_wrote"]
    final = _rows(out / "sac-1" / "metrics.csv")[-1]
    np.testing.assert_allclose(facts["worker"]["critic_loss"], final["critic_loss"], rtol=1e-3)


@pytest.mark.parametrize("name,needle", [("too_many", "--devices 8 is more than the 4 local cpu device"),
                                         ("not_a_count", "--devices two is not valid; valid choices: all"),
                                         ("envs", "train.num_envs 6 does not split over 4 devices"),
                                         ("seeds", "--seeds 3 does not split over 2 devices")])
def test_a_bad_device_count_is_one_line(runs, name, needle):
    _, facts = runs
    rc, err = facts["errors"][name]
    lines = err.strip().splitlines()  # the error, after at most the "run folder" line
    assert rc == 2 and lines[-1].startswith("error: ") and needle in lines[-1] and "valid choices" in lines[-1], err
    assert all(line.startswith("run folder: ") for line in lines[:-1]) and "Traceback" not in err
    assert not facts["refused_wrote"]


def test_the_host_variables_are_parsed_and_checked():
    from jaxrl_stack import sharding
    from jaxrl_stack.config import ConfigError

    env = {sharding.COORDINATOR: "node0:1234", sharding.NUM_PROCESSES: "2", sharding.PROCESS_ID: "1"}
    assert sharding.distributed_options(env) == dict(coordinator_address="node0:1234", num_processes=2, process_id=1)
    assert sharding.distributed_options({}) is None and sharding.initialize({}) is False
    bad = {"JAXRL_PROCESS_ID set without": {sharding.PROCESS_ID: "0"},
           "valid choices: 0 to 1": dict(env, **{sharding.PROCESS_ID: "2"}),
           "is not valid; give host:port": dict(env, **{sharding.COORDINATOR: "node0"}),
           "must be integers": dict(env, **{sharding.NUM_PROCESSES: "two"})}
    for needle, given in bad.items():
        with pytest.raises(ConfigError, match=re.escape(needle)) as e:
            sharding.distributed_options(given)
        assert "\n" not in str(e.value)


if __name__ == "__main__":
    _multi_device_runs(Path(sys.argv[1]), int(sys.argv[2]))
