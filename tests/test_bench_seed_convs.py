"""experiments/bench_seed_convs.py: its vmapped form computes what each seed computes alone, and it reports both."""
import json
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))
import bench_seed_convs as bench  # noqa: E402
from jaxrl_stack.networks import ConvEncoder  # noqa: E402


def test_the_vmapped_forms_match_each_seed_alone():
    encoder = ConvEncoder(base_depth=4, features=8)
    images = jax.random.uniform(jax.random.PRNGKey(1), (3, 5, 8, 8, 3))
    params = jax.vmap(lambda k: encoder.init(k, images[0, :1]))(jax.random.split(jax.random.PRNGKey(0), 3))
    f = bench.forms(encoder)
    for name in ("forward", "forward_backward"):
        single, vmapped = f[(name, "single")], f[(name, "vmap")]
        together = vmapped(params, images)
        for s in range(3):
            alone = single(jax.tree.map(lambda x: x[s], params), images[s])
            for a, b in zip(jax.tree.leaves(alone), jax.tree.leaves(jax.tree.map(lambda x: x[s], together))):
                np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    assert not np.allclose(together[1][0], together[1][1])  # the seeds' image gradients differ


def test_main_reports_every_pass_and_form(capsys):
    bench.main(["--seeds", "2", "--batch", "2", "--image", "8", "--base-depth", "4", "--features", "8", "--repeats", "1"])
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [(r["pass"], r["form"]) for r in lines] == [
        ("forward", "single"), ("forward", "vmap"), ("forward_backward", "single"), ("forward_backward", "vmap")]
    assert all(r["ms"] > 0 for r in lines)
    assert [r["seeds"] for r in lines] == [1, 2, 1, 2]
    assert all(r["per_seed_vs_single"] == 1.0 for r in lines if r["form"] == "single")
