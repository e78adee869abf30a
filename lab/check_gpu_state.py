"""Self-check of lab/gpu_state.sh: unfinished saved runs leave one machine in pieces and continue on the next.

    python lab/check_gpu_state.py

Not a library test (pytest collects tests/ only): it checks an operational script of one GPU setup.
"""
import os
import subprocess
import tempfile
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent / "gpu_state.sh"


def _sh(*args):
    return subprocess.run(["bash", str(SCRIPT), *map(str, args)], capture_output=True, text=True, check=True).stdout


def _run(root, name, state_bytes, finished=False):
    d = root / name
    d.mkdir(parents=True)
    if state_bytes:
        (d / "state.npz").write_bytes(os.urandom(state_bytes))
    (d / "metrics.csv").write_text(f"env_steps\n{name}\n")
    if finished:
        (d / "final.json").write_text("{}")
    return d


def check_pack_returns_unfinished_runs_in_pieces_and_unpack_keeps_warm_copies(tmp_path):
    runs = tmp_path / "machine_a"
    _run(runs, "unfinished", 40_000)
    _run(runs, "finished", 40_000, finished=True)
    _run(runs, "too_large", 90_000)
    _run(runs, "never_saved", 0)
    (runs / "xla_cache").mkdir()
    out = tmp_path / "out"
    printed = _sh("pack", runs, out, 50_000, 10**9)
    assert printed.strip().endswith("bytes: unfinished"), printed  # not the finished, too large or unsaved runs
    assert sorted(p.name for p in out.iterdir()) == ["state_part_aa"]

    fresh = tmp_path / "machine_b"
    _sh("unpack", out, fresh)
    assert sorted(p.name for p in fresh.iterdir()) == ["unfinished"]
    assert (fresh / "unfinished" / "state.npz").read_bytes() == (runs / "unfinished" / "state.npz").read_bytes()

    assert "nothing in" in _sh("unpack", tmp_path / "no_state", tmp_path / "machine_c")

    warm = tmp_path / "machine_a_later"
    newer = _run(warm, "unfinished", 10)
    assert "kept" in _sh("unpack", out, warm)
    assert (newer / "state.npz").stat().st_size == 10


def check_pack_splits_large_states_and_refuses_over_the_total(tmp_path):
    runs = tmp_path / "runs"
    _run(runs, "big", 20 * 2**20)  # random bytes do not compress: two 15 MiB pieces
    out = tmp_path / "out"
    _sh("pack", runs, out)
    parts = sorted(out.iterdir())
    assert [p.name for p in parts] == ["state_part_aa", "state_part_ab"]
    assert parts[0].stat().st_size == 15 * 2**20
    fresh = tmp_path / "fresh"
    _sh("unpack", out, fresh)
    assert (fresh / "big" / "state.npz").read_bytes() == (runs / "big" / "state.npz").read_bytes()

    refused = tmp_path / "refused"
    assert "not returned" in _sh("pack", runs, refused, 60_000_000, 1_000_000)
    assert not refused.exists()


if __name__ == "__main__":
    for check in (check_pack_returns_unfinished_runs_in_pieces_and_unpack_keeps_warm_copies,
                  check_pack_splits_large_states_and_refuses_over_the_total):
        with tempfile.TemporaryDirectory() as tmp:
            check(Path(tmp))
        print(f"ok  {check.__name__}")
