"""Callbacks of the host loop (`train.Runner.run`): the hook protocol, and the loggers built on it.

A callback is a `Callback` (override the hooks you need) or a plain function of one `Evaluation`,
called at each evaluation row. metrics.csv is always written, since resuming and the plots read it;
`--log tensorboard` and `--log wandb` add TensorBoard event files (through tensorboardX) and a
Weights & Biases run, each with every metrics column.
"""
from __future__ import annotations

import csv
import dataclasses
import importlib.util
import math
import os
import secrets
import sys
from pathlib import Path
from typing import Any

import numpy as np

from jaxrl_stack.config import ConfigError


@dataclasses.dataclass
class Evaluation:
    """One evaluation row, as the callbacks see it."""
    chunk: int  # chunks done, 1 .. num_chunks
    env_steps: int  # per seed
    wall_time: float  # seconds since the run started (a resumed run counts its earlier parts)
    sps: float  # env steps per second since the previous row, over all seeds
    metrics: dict  # name -> float, or -> [seeds] array for a sweep: the chunk's and the evaluation's
    seeds: list | None  # the seeds of a sweep, None for one run
    chunk_s: float  # seconds of the chunk, of the pre-training after it (0 if none) and of the evaluation
    pretrain_s: float
    eval_s: float
    carry: Any  # the training state after this chunk (device arrays), valid during on_evaluation only:
    #             the next chunk takes over (donates) its buffers

    def rows(self) -> list[dict]:
        """One metrics.csv row per seed (one for a single run): the metrics, env_steps, wall_time, sps."""
        out = []
        for s in range(len(self.seeds) if self.seeds else 1):
            row = {k: float(np.asarray(v)[s] if self.seeds else v) for k, v in self.metrics.items()}
            row.update(env_steps=self.env_steps, wall_time=round(self.wall_time, 2), sps=round(self.sps, 1))
            out.append(row)
        return out

    def summary(self) -> dict:
        """A sweep's summary.csv row: the evaluation return's mean and std over seeds."""
        er = np.asarray(self.metrics["eval_return"])
        ep = np.asarray(self.metrics["episode_return"])
        return dict(env_steps=self.env_steps, wall_time=round(self.wall_time, 2), sps=round(self.sps, 1),
                    eval_return_mean=float(er.mean()), eval_return_std=float(er.std()),
                    episode_return_mean=float(np.nanmean(ep)) if np.any(np.isfinite(ep)) else float("nan"))

    def final(self) -> dict:
        """What `train.train` returns: the row, or for a sweep each metric as a list over seeds."""
        if not self.seeds:
            return self.rows()[0]
        return dict({k: np.asarray(v).tolist() for k, v in self.metrics.items()}, env_steps=self.env_steps)


@dataclasses.dataclass
class Outcome:
    """How a run ended, given to every callback's `on_end`."""
    status: str  # "finished" (all chunks), "stopped" (a signal, the time limit or a callback), "interrupted"
    #              (KeyboardInterrupt: a second signal, or raised in a callback), "failed" (any other error)
    reason: str  # why it stopped, in words ("SIGTERM", "the next chunk would pass the time limit", the error)
    env_steps: int  # env steps (per seed) that `carry` has reached
    carry: Any  # the state at env_steps; None where it is unusable (failed, or interrupted inside a chunk)
    last: Evaluation | None  # the last evaluation row of this call


class Callback:
    """The hooks of `train.Runner.run`; each does nothing unless overridden."""

    def on_start(self, runner, env_steps: int):
        """Before compiling; env_steps > 0 when the run resumes there."""

    def on_phase(self, runner, phase: str):
        """The run enters "compiling", "pre-training" or "training"."""

    def on_pretrain(self, runner, env_steps: int, metrics: dict):
        """After the model pre-training, with its final metrics (host values)."""

    def on_evaluation(self, runner, evaluation: Evaluation) -> bool | None:
        """After each evaluation row; return True to stop the run there (it saves and can be resumed)."""

    def on_end(self, runner, outcome: Outcome):
        """Once, when the run ends for any reason."""


class FunctionCallback(Callback):
    """A plain function of one `Evaluation` as a callback (its return value may ask to stop)."""

    def __init__(self, fn):
        self.fn = fn

    def on_evaluation(self, runner, evaluation):
        return self.fn(evaluation)


def as_callback(cb) -> Callback:
    if isinstance(cb, Callback):
        return cb
    if callable(cb):
        return FunctionCallback(cb)
    raise TypeError(f"a callback is a loggers.Callback or a function of one Evaluation, not {cb!r}")


def seed_folders(run_dir: Path, seeds) -> list[Path]:
    """Where each seed's files go: the run folder, or seed_<s>/ inside it for a sweep."""
    return [Path(run_dir) / f"seed_{s}" for s in seeds] if seeds else [Path(run_dir)]


# ---------------------------------------------------------------- metrics.csv

class MetricsWriter:
    """Appends rows to a CSV file and flushes each one, so an interrupted run keeps its rows."""

    def __init__(self, path: Path, columns, keep_until: float | None = None):
        """`keep_until` (resuming): keep the file's rows up to that many env steps and append after them."""
        self.columns = list(columns)
        kept = []
        if keep_until is not None and Path(path).exists():
            with open(path) as f:
                kept = [r for r in csv.DictReader(f) if float(r["env_steps"]) <= keep_until]
        self.file = open(path, "w", newline="")
        self.writer = csv.DictWriter(self.file, fieldnames=self.columns, extrasaction="ignore")
        self.writer.writeheader()
        for r in kept:
            self.writer.writerow(r)
        self.file.flush()

    def write(self, row: dict):
        self.writer.writerow({k: _fmt(row.get(k, "")) for k in self.columns})
        self.file.flush()

    def close(self):
        self.file.close()


def _fmt(v):
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    return v


SUMMARY_COLUMNS = ["env_steps", "wall_time", "sps", "eval_return_mean", "eval_return_std", "episode_return_mean"]


class CsvLogger(Callback):
    """metrics.csv in each seed's folder (and summary.csv for a sweep); returns.png at the end.

    A resumed run keeps the rows up to the step it resumes from and writes the later ones again.
    """

    def __init__(self, run_dir):
        self.run_dir = Path(run_dir)
        self.writers, self.summary = [], None

    def on_start(self, runner, env_steps):
        keep = env_steps if env_steps else None
        folders = seed_folders(self.run_dir, runner.seed_list)
        for d in folders:
            d.mkdir(parents=True, exist_ok=True)
        self.writers = [MetricsWriter(d / "metrics.csv", runner.columns, keep) for d in folders]
        if runner.seed_list:
            self.summary = MetricsWriter(self.run_dir / "summary.csv", SUMMARY_COLUMNS, keep)

    def on_evaluation(self, runner, evaluation):
        for w, row in zip(self.writers, evaluation.rows()):
            w.write(row)
        if self.summary:
            self.summary.write(evaluation.summary())

    def on_end(self, runner, outcome):
        for w in self.writers + ([self.summary] if self.summary else []):
            w.close()
        for d in seed_folders(self.run_dir, runner.seed_list):
            plot(d)


def plot(run_dir: Path):
    """returns.png: training and evaluation return against environment steps."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    path = Path(run_dir) / "metrics.csv"
    if not path.exists():
        return
    with open(path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    steps = [float(r["env_steps"]) for r in rows]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for col in ("episode_return", "eval_return", "eval_return_sampled"):
        pts = [(s, float(r[col])) for s, r in zip(steps, rows) if r.get(col)]
        if pts:
            ax.plot(*zip(*pts), label=col, marker="o" if col.startswith("eval") else None)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("return")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(Path(run_dir) / "returns.png", dpi=100)
    plt.close(fig)


def _scalars(row: dict):
    """(name, value) of a row's finite numbers, env_steps aside (it is the step)."""
    for k, v in row.items():
        if k != "env_steps" and isinstance(v, (int, float)) and math.isfinite(v):
            yield k, float(v)


# ---------------------------------------------------------------- TensorBoard

class TensorBoardLogger(Callback):
    """TensorBoard event files (tensorboardX) in each seed's folder: every metrics column, by its
    column name, against env steps; pre-training metrics as pretrain/NAME; a sweep's summary in the
    run folder. `tensorboard --logdir runs/` shows every run. A resumed run purges the events after
    the step it resumes from, which it writes again."""

    def __init__(self, run_dir):
        _require("tensorboardX", "tensorboard")
        self.run_dir = Path(run_dir)
        self.writers, self.summary = [], None

    def on_start(self, runner, env_steps):
        from tensorboardX import SummaryWriter

        purge = env_steps + 1 if env_steps else None
        self.writers = [SummaryWriter(str(d), purge_step=purge) for d in seed_folders(self.run_dir, runner.seed_list)]
        if runner.seed_list:
            self.summary = SummaryWriter(str(self.run_dir), purge_step=purge)

    def on_pretrain(self, runner, env_steps, metrics):
        for s, w in enumerate(self.writers):
            for k, v in metrics.items():
                value = float(np.asarray(v)[s] if runner.seed_list else v)
                if math.isfinite(value):
                    w.add_scalar(f"pretrain/{k}", value, env_steps)

    def on_evaluation(self, runner, evaluation):
        for w, row in zip(self.writers, evaluation.rows()):
            for k, v in _scalars(row):
                w.add_scalar(k, v, evaluation.env_steps)
            w.flush()
        if self.summary:
            for k, v in _scalars(evaluation.summary()):
                self.summary.add_scalar(k, v, evaluation.env_steps)
            self.summary.flush()

    def on_end(self, runner, outcome):
        for w in self.writers + ([self.summary] if self.summary else []):
            w.close()


# ---------------------------------------------------------------- Weights & Biases

class WandbLogger(Callback):
    """A Weights & Biases run (project $WANDB_PROJECT, default "jaxrl-stack", named after the run
    folder, with the run's configuration): every metrics column against env steps; a sweep's as
    seed_<s>/NAME plus the summary's columns. A resumed run continues the same W&B run (its id is
    kept in the run folder's wandb_id); `WANDB_MODE=offline` works without a network."""

    ID_FILE = "wandb_id"

    def __init__(self, run_dir):
        _require("wandb", "wandb")
        self.run_dir = Path(run_dir)
        self.wandb = None

    def on_start(self, runner, env_steps):
        import wandb

        id_file = self.run_dir / self.ID_FILE
        run_id = id_file.read_text().strip() if id_file.exists() else secrets.token_hex(4)
        id_file.write_text(run_id + "\n")
        self.wandb = wandb.init(project=os.environ.get("WANDB_PROJECT", "jaxrl-stack"), name=self.run_dir.name,
                                id=run_id, resume="allow", dir=str(self.run_dir),
                                config=dict(runner.config.to_json(), seeds=runner.seed_list))

    def on_pretrain(self, runner, env_steps, metrics):
        data = {f"pretrain/{k}": float(np.mean(v)) for k, v in metrics.items()}
        self.wandb.log(data, step=env_steps)

    def on_evaluation(self, runner, evaluation):
        rows = evaluation.rows()
        if runner.seed_list:
            data = {f"seed_{s}/{k}": v for s, row in zip(runner.seed_list, rows) for k, v in _scalars(row)}
            data.update(_scalars(evaluation.summary()))
        else:
            data = dict(_scalars(rows[0]))
        self.wandb.log(data, step=evaluation.env_steps)

    def on_end(self, runner, outcome):
        if self.wandb is not None:
            self.wandb.finish(exit_code=0 if outcome.status in ("finished", "stopped") else 1)


# ---------------------------------------------------------------- progress bar

class ProgressBar(Callback):
    """A tqdm bar on stderr: env steps done, phase, steps/s and the latest returns."""

    bar = None

    def on_start(self, runner, env_steps):
        from tqdm import tqdm

        self.bar = tqdm(total=runner.total_steps, unit="step", unit_scale=True, dynamic_ncols=True, file=sys.stderr,
                        bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}{postfix}]")
        self.bar.update(env_steps)

    def on_phase(self, runner, phase):
        self.bar.set_description("train" if phase == "training" else phase)

    def on_evaluation(self, runner, evaluation):
        m = evaluation.metrics
        self.bar.update(evaluation.env_steps - self.bar.n)
        ep = np.asarray(m["episode_return"])
        ret = np.nanmean(ep) if np.any(np.isfinite(ep)) else float("nan")
        self.bar.set_postfix_str(f"sps={evaluation.sps:,.0f} return={ret:.1f} eval={np.mean(m['eval_return']):.1f}")

    def on_end(self, runner, outcome):
        if self.bar is not None:
            self.bar.close()


LOGGERS = {"csv": None, "tensorboard": TensorBoardLogger, "wandb": WandbLogger}  # csv: always written


def parse(names) -> list[str]:
    """"tensorboard,wandb" (or a list of names) -> the logger names, checked: an unknown name or a
    missing package is a one-line ConfigError, before anything compiles."""
    if isinstance(names, str):
        names = names.split(",")
    out = []
    for name in (n.strip() for n in names):
        if name not in LOGGERS:
            raise ConfigError(f"unknown logger {name!r} for --log; valid loggers: {', '.join(LOGGERS)} "
                              f"(comma-separated; metrics.csv is always written)")
        if name == "tensorboard":
            _require("tensorboardX", "tensorboard")
        if name == "wandb":
            _require("wandb", "wandb")
        if name not in out:
            out.append(name)
    return out


def make(names, run_dir) -> list[Callback]:
    """The loggers named (see `parse`) for a run folder, metrics.csv's first."""
    return [CsvLogger(run_dir)] + [LOGGERS[n](run_dir) for n in parse(names) if LOGGERS[n] is not None]


def _require(module: str, name: str):
    if importlib.util.find_spec(module) is None:
        raise ConfigError(f"--log {name} needs the {module} package, which is not installed: pip install {module}")
