"""experiments/plot_runs.py: run curves and published curves (mean and std over seeds) on one figure."""
import csv
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))
import plot_runs  # noqa: E402


def _write(path, header, rows):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    return path


def test_reference_mean_std_filter_and_figure(tmp_path):
    ref = _write(tmp_path / "ref.csv", ["trial_id", "decoder_var", "OriginalEnvironmentSteps", "AverageReturnEvalPolicy"],
                 [[0, 0.1, 0, 10], [1, 0.1, 0, 30], [0, 0.1, 100, 100], [1, 0.1, 100, 200], [0, 1.0, 100, 999]])
    steps, mean, std, seeds = plot_runs.reference_curve(ref, {"decoder_var": "0.1"})
    np.testing.assert_allclose(steps, [0, 100])
    np.testing.assert_allclose(mean, [20, 150])
    np.testing.assert_allclose(std, [10, 50])
    assert seeds == 2
    assert plot_runs.reference_curve(ref, {})[1][1] == pytest.approx((100 + 200 + 999) / 3)

    run = tmp_path / "run"
    run.mkdir()
    _write(run / "metrics.csv", ["env_steps", "eval_return", "episode_return"], [[50, 5, 1], [100, ""], [150, 7, 2]])
    steps, mean, std = plot_runs.run_curve(run)
    np.testing.assert_allclose(steps, [50, 150])
    assert std is None
    out = tmp_path / "fig.png"
    plot_runs.main([str(run), "--reference", f"{ref}:paper", "--where", "decoder_var=0.1", "--out", str(out)])
    assert out.stat().st_size > 1000


def test_sweep_summary_and_bad_reference(tmp_path):
    _write(tmp_path / "summary.csv", ["env_steps", "eval_return_mean", "eval_return_std"], [[10, 3, 1], [20, 4, 2]])
    steps, mean, std = plot_runs.run_curve(tmp_path)
    np.testing.assert_allclose(std, [1, 2])
    lines = tmp_path / "bench.jsonl"
    lines.write_text('{"phase": "setup", "compile_s": 1}\n{"env_steps": 5, "eval_return": 0.5}\nnoise\n'
                     '{"env_steps": 9, "eval_return": 2.0}\n{"phase": "summary", "env_steps": 9}\n')
    steps, mean, std = plot_runs.run_curve(lines)
    np.testing.assert_allclose(steps, [5, 9])
    np.testing.assert_allclose(mean, [0.5, 2.0])
    lines.write_text('{"phase": "setup"}\n')
    with pytest.raises(SystemExit, match="no JSON line"):
        plot_runs.run_curve(lines)
    bad = _write(tmp_path / "bad.csv", ["x", "y"], [[1, 2]])
    with pytest.raises(SystemExit, match="has none of the columns step"):
        plot_runs.reference_curve(bad, {})


def test_sampled_policy_curve(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    _write(run / "metrics.csv", ["env_steps", "eval_return", "eval_return_sampled"], [[50, 5, 4], [100, 6, ""], [150, 7, 9]])
    steps, returns = plot_runs.sampled_curve(run)
    np.testing.assert_allclose(steps, [50, 150])
    np.testing.assert_allclose(returns, [4, 9])
    plain = tmp_path / "plain"
    plain.mkdir()
    _write(plain / "metrics.csv", ["env_steps", "eval_return"], [[50, 5]])
    assert plot_runs.sampled_curve(plain) is None
    out = tmp_path / "fig.png"
    plot_runs.main([str(run), str(plain), "--sampled", "--out", str(out)])
    assert out.stat().st_size > 1000


def test_many_curves_put_the_legend_beside_the_axes(tmp_path):
    runs = []
    for i in range(7):
        run = tmp_path / f"run{i}"
        run.mkdir()
        _write(run / "metrics.csv", ["env_steps", "eval_return"], [[50, i], [100, i + 1]])
        runs.append(str(run))
    few, many = tmp_path / "few.png", tmp_path / "many.png"
    plot_runs.main(runs[:2] + ["--out", str(few)])
    plot_runs.main(runs + ["--out", str(many)])
    (h_few, w_few), (h_many, w_many) = plt.imread(few).shape[:2], plt.imread(many).shape[:2]
    assert h_many == h_few and w_many > 1.3 * w_few  # a wider figure, the legend in the extra width
