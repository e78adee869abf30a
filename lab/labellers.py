"""Acting-only copies of sac run folders, to label a DAgger policy's states on another machine.

Each copy holds the run's config.json and a checkpoint of `sac.acting_state` (the actor, its observation
statistics and temperature), which `--agent.teacher` and `--agent.triplet_teachers` read as they read the
whole run: a wide agent's 53 MB checkpoint becomes 2.1 MB, small enough to come back from a GPU
machine and to travel to the next one with the call's `carry`. `jaxrl-stack eval --run-dir COPY`
evaluates it as it does the run (eval restores only what acting reads); it cannot be resumed.

Usage, from the repository root: python lab/labellers.py OUT_DIR RUN_DIR [RUN_DIR ...]
writes OUT_DIR/<name of RUN_DIR>/ for each run folder (one run's, not a sweep's).
"""
from __future__ import annotations

import shutil
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__.strip().splitlines()[-2], file=sys.stderr)
        return 2
    import envs
    from jaxrl_stack import checkpoint
    from jaxrl_stack.agents import dagger
    from jaxrl_stack.config import ConfigError, load_run_config

    out = Path(argv[0])
    for folder in map(Path, argv[1:]):
        try:
            run = load_run_config(folder)
            if run.agent != "sac" or run.env != "stack":
                raise ConfigError(f"{folder} holds a {run.agent} run on {run.env}; a labeller is one sac run on stack")
            spec = envs.spec(envs.make(run.env, **run.env_options))
            state = dagger.load_teacher(folder, spec)  # sac.acting_state of its checkpoint
        except (ConfigError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        dest = out / folder.name
        dest.mkdir(parents=True, exist_ok=True)
        shutil.copy(folder / "config.json", dest / "config.json")
        checkpoint.save(dest / "checkpoint", state)
        print(dest)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
