"""stack_table.py lays out each group's per-seed results as mean ± std beside the published anchors."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))

import stack_table  # noqa: E402


def test_cells_are_mean_and_std_over_seeds(monkeypatch):
    # Two seeds: success 0.6 and 0.8 on every triplet, returns 100 and 200 (seed = run folder).
    fake = {"a": dict(success_rate=0.6, return_mean=100.0), "b": dict(success_rate=0.8, return_mean=200.0)}
    monkeypatch.setattr(stack_table, "evaluate", lambda d, k, n, cache=None: fake[d])
    text = stack_table.table({"trained on 1": ["a", "b"], "trained on all": []}, episodes=5, with_oracle=False)
    lines = text.splitlines()
    assert len(lines) == 2 + 5
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert header[:3] == ["triplet", "trained on 1: success %", "trained on 1: return"]
    row2 = [c.strip() for c in lines[3].strip("|").split("|")]
    assert row2[0] == "2"
    assert row2[1] == "70.0 ± 10.0 (2 seeds)" and row2[2] == "150.0 ± 50.0 (2 seeds)"
    assert row2[3] == "47.4" and row2[4] == "24.4"  # teacher on triplet 2, the SLAC report's triplet 2


def test_results_read_from_eval_json_lines(tmp_path):
    # Lines as `jaxrl-stack eval --json` writes them (wrapped or not); the later line for a folder and
    # triplet wins, and a missing pair or another episode count is an error, not a silent gap.
    import json

    import pytest

    def line(run, k, success, ret, episodes=5, wrap=False):
        r = dict(run_dir=run, changed_env_options={"triplet": k}, episodes=episodes,
                 success_rate=success, return_mean=ret)
        return json.dumps({"run": run, "triplet": k, "result": r} if wrap else r)

    rows = [line("x", k, 0.1, 10.0) for k in stack_table.TRIPLETS]
    rows += [line("x", 3, 0.5, 50.0, wrap=True)] + [line("y", k, 0.3, 30.0) for k in stack_table.TRIPLETS]
    f = tmp_path / "evals.jsonl"
    f.write_text("\n".join(rows) + "\n")
    look_up = stack_table.from_evals(stack_table.read_evals(f))
    text = stack_table.table({"trained on 1 + demos": ["x", "y"]}, episodes=5, with_oracle=False,
                             evaluate_fn=look_up)
    row3 = [c.strip() for c in text.splitlines()[4].strip("|").split("|")]
    assert row3[:3] == ["3", "40.0 ± 10.0 (2 seeds)", "40.0 ± 10.0 (2 seeds)"]
    with pytest.raises(SystemExit, match="no evaluation of z on triplet 1"):
        look_up("z", 1, 5)
    with pytest.raises(SystemExit, match="has 5 episodes"):
        look_up("x", 1, 50)


def test_an_every_triplet_evaluation_stands_for_each_triplet_it_drew(tmp_path):
    # One `eval --env.triplet 0 --episodes 10` line gives each triplet's success and return over the episodes
    # that drew it, counted as 2 episodes a triplet; a triplet that no episode drew has no result.
    import json

    import pytest

    labels = [f"triplet{k}" for k in stack_table.TRIPLETS]
    r = dict(run_dir="m", changed_env_options={"triplet": 0}, episodes=10, success_rate=0.5, return_mean=100.0,
             success_by_task=dict(zip(labels, (0.0, 0.25, 0.5, 1.0, None))),
             return_by_task=dict(zip(labels, (10.0, 20.0, 30.0, 40.0, None))),
             episodes_by_task=dict(zip(labels, (2, 4, 2, 2, 0))))
    f = tmp_path / "evals.jsonl"
    f.write_text(json.dumps(r) + "\n")
    evals = stack_table.read_evals(f)
    assert sorted(k for _, k in evals) == [1, 2, 3, 4]
    got = stack_table.from_evals(evals)("m", 2, 2)
    assert (got["success_rate"], got["return_mean"], got["episodes_drawn"]) == (0.25, 20.0, 4)
    with pytest.raises(SystemExit, match="no evaluation of m on triplet 5"):
        stack_table.from_evals(evals)("m", 5, 2)


def test_page_from_evals_carries_the_note(tmp_path):
    # The whole command: a page written from --evals alone, with the runs' note under its header.
    import json

    f = tmp_path / "evals.jsonl"
    f.write_text("".join(json.dumps(dict(run_dir="c", changed_env_options={"triplet": k}, episodes=5,
                                         success_rate=0.04 * k, return_mean=200.0)) + "\n"
                         for k in stack_table.TRIPLETS))
    out = tmp_path / "page.md"
    stack_table.main(["--trained-on-1", "c", "--evals", str(f), "--episodes", "5", "--out", str(out),
                      "--note", "Checkpoints at 5.12M env steps; c trained with a curriculum."])
    text = out.read_text()
    assert "\n\nCheckpoints at 5.12M env steps; c trained with a curriculum.\n\n| triplet |" in text
    assert "| 5 | 20.0 (1 seed) | 200.0 (1 seed) |" in text
    assert "Every run here trained with demonstration envs" not in text
    # A pixel policy is its own column, under the label that says what saw the state.
    stack_table.main(["--trained-on-1", "c", "--pixels", "c", "--pixels-label", "cameras (oracle labels)",
                      "--evals", str(f), "--episodes", "5", "--out", str(out)])
    plain, cameras = [part.splitlines()[0] for part in out.read_text().split("| triplet |")[1:]]
    assert "cameras" not in plain
    assert cameras == (" cameras (oracle labels): success % | cameras (oracle labels): return | teacher success % |"
                       " SLAC (vision) return | MPO (vision) return |")


def test_evals_from_several_files_later_lines_win(tmp_path):
    # Evaluations made in different calls: one page from both files, a later file's line replacing an earlier.
    import json

    def write(name, run, ret):
        f = tmp_path / name
        f.write_text("".join(json.dumps(dict(run_dir=run, changed_env_options={"triplet": k}, episodes=5,
                                             success_rate=0.0, return_mean=ret)) + "\n"
                             for k in stack_table.TRIPLETS))
        return str(f)

    first, second = write("a.jsonl", "c", 10.0), write("b.jsonl", "d", 30.0)
    again = write("c.jsonl", "c", 20.0)
    out = tmp_path / "page.md"
    stack_table.main(["--trained-on-1", "c", "d", "--evals", first, second, again, "--episodes", "5",
                      "--out", str(out)])
    text = out.read_text()
    assert "| 1 | 0.0 ± 0.0 (2 seeds) | 25.0 ± 5.0 (2 seeds) |" in text
    assert f"`{first}`, `{second}`, `{again}`" in text


def test_a_sweep_folder_stands_for_its_seeds(tmp_path):
    # A sweep's folder, here or known only from evaluations made elsewhere, is a group of its seed folders.
    import json

    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "config.json").write_text(json.dumps(dict(seed=3, seeds=2)))
    (tmp_path / "single").mkdir()
    (tmp_path / "single" / "config.json").write_text(json.dumps(dict(seed=3)))
    assert stack_table.seed_folders(sweep) == [str(sweep / "seed_3"), str(sweep / "seed_4")]
    assert stack_table.seed_folders(tmp_path / "single") == [str(tmp_path / "single")]
    rows = [dict(run_dir=f"far/seed_{s}", changed_env_options={"triplet": k}, episodes=5,
                 success_rate=0.1 * s, return_mean=10.0 * s) for s in (10, 2) for k in stack_table.TRIPLETS]
    f = tmp_path / "evals.jsonl"
    f.write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert stack_table.seed_folders("far", stack_table.read_evals(f)) == ["far/seed_2", "far/seed_10"]
    out = tmp_path / "page.md"
    stack_table.main(["--trained-on-all", "far", "--evals", str(f), "--episodes", "5", "--out", str(out)])
    text = out.read_text()
    assert "| 1 | 60.0 ± 40.0 (2 seeds) | 60.0 ± 40.0 (2 seeds) |" in text
    assert "trained on all: far/seed_2, far/seed_10" in text


def test_a_variant_is_its_own_labelled_column(tmp_path, capsys):
    # --column LABEL DIRS... adds a column to the second table, beside the teacher and SLAC; a clash with
    # another column's name is an error.
    import json

    import pytest

    f = tmp_path / "evals.jsonl"
    f.write_text("".join(json.dumps(dict(run_dir=run, changed_env_options={"triplet": k}, episodes=5,
                                         success_rate=rate, return_mean=100.0 * rate)) + "\n"
                         for run, rate in (("c", 0.2), ("w", 0.6)) for k in stack_table.TRIPLETS))
    out = tmp_path / "page.md"
    stack_table.main(["--trained-on-all", "c", "--column", "trained on all, wide", "w", "--evals", str(f),
                      "--episodes", "5", "--out", str(out)])
    text = out.read_text()
    plain, variants = text.split("Variants and runs with help in training:")
    assert "| 4 | 20.0 (1 seed) | 20.0 (1 seed) | 79.9 | 98.9 | 87.5 | 53.0 |" in plain and "wide" not in plain
    assert ("| triplet | trained on all, wide: success % | trained on all, wide: return | teacher success % |"
            " SLAC (vision) return |") in variants
    assert "| 4 | 60.0 (1 seed) | 60.0 (1 seed) | 79.9 | 98.9 |" in variants
    assert "trained on all, wide: w" in text
    with pytest.raises(SystemExit, match="'trained on all' is another column's name"):
        stack_table.main(["--column", "trained on all", "w", "--evals", str(f), "--episodes", "5", "--out", str(out)])
    with pytest.raises(SystemExit, match="has no run folders"):
        stack_table.main(["--column", "lonely", "--evals", str(f), "--episodes", "5", "--out", str(out)])


def test_policies_on_the_cameras_are_a_table_of_their_own(tmp_path):
    # --pixel-column LABEL DIRS... and --pixels go to a third table, after the variants and the runs with
    # demonstrations, beside the report's agents from vision; a label taken by another column is an error.
    import json

    import pytest

    f = tmp_path / "evals.jsonl"
    f.write_text("".join(json.dumps(dict(run_dir=run, changed_env_options={"triplet": k}, episodes=5,
                                         success_rate=rate, return_mean=100.0 * rate)) + "\n"
                         for run, rate in (("c", 0.2), ("d", 0.5), ("p", 0.1), ("q", 0.3))
                         for k in stack_table.TRIPLETS))
    out = tmp_path / "page.md"
    stack_table.main(["--trained-on-1", "c", "--demos", "d", "--pixels", "p", "--pixels-label", "cameras, DAgger",
                      "--pixel-column", "cameras, SLAC", "q", "--evals", str(f), "--episodes", "5",
                      "--out", str(out)])
    text = out.read_text()
    plain, rest = text.split("Variants and runs with help in training:")
    helped, cameras = rest.split("From the cameras:")
    assert "cameras," not in plain and "cameras," not in helped and "demos" in helped
    assert ("| triplet | cameras, DAgger: success % | cameras, DAgger: return | cameras, SLAC: success % |"
            " cameras, SLAC: return | teacher success % | SLAC (vision) return | MPO (vision) return |") in cameras
    assert "| 5 | 10.0 (1 seed) | 10.0 (1 seed) | 30.0 (1 seed) | 30.0 (1 seed) | 89.5 | 73.2 | 31.9 |" in cameras
    assert "cameras, SLAC: q" in text
    with pytest.raises(SystemExit, match="--pixel-column 'cameras, DAgger' is another column's name"):
        stack_table.main(["--pixels", "p", "--pixels-label", "cameras, DAgger", "--pixel-column",
                          "cameras, DAgger", "q", "--evals", str(f), "--episodes", "5", "--out", str(out)])
