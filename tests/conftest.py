import atexit
import os
import shutil
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# Optimisation level 0: the tests' tiny programs compile faster, and that outweighs their
# slower runs. The few tests whose programs run long (the oracle's 400-step rollouts) compile theirs at
# XLA's default level 3, through jax.jit(..., compiler_options={"xla_backend_optimization_level": 3}).
# Both sides of every comparison are compiled alike.
# XLA's older CPU fusion emitters (xla_cpu_use_fusion_emitters=false) compile the suite's programs in about two
# thirds of the time. They contract a * b + c into one FMA wherever a fusion allows it, so that two programs of
# the same arithmetic (the gymnasium door's step and the env's own) could round differently; AVX, the newest
# instruction set below AVX2, has no FMA, so that float results do not depend on fusion, as with the default
# emitters. XLA aborts on a flag it does not know: drop the first once jaxlib has none.
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1 --xla_backend_optimization_level=0 "
                                   "--xla_cpu_use_fusion_emitters=false --xla_cpu_max_isa=AVX")

# One persistent compilation cache for the whole session, shared by pytest-xdist workers and by the
# subprocesses the tests start: many tests compile the same tiny program, and each compile after the
# first loads it instead. These are the settings of jaxrl_stack.config.compile_cache, given as JAX's
# environment variables because that function sets them in one process only, and the subprocesses
# (`python -c ...` among them) need them too. The controller (or a lone process) makes the folder and
# removes it at exit; workers inherit it through the environment.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="jaxrl-test-xla-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "-1")

# The files that take longest start first, so that the last files to start are short ones and the two
# workers finish together. With `--dist loadfile --no-loadscope-reorder` (the Makefile's), pytest-xdist
# hands out files in this collection order; the rest keep theirs.
SLOW_FIRST = {name: i for i, name in enumerate(
    ("test_sharding.py", "test_dagger.py", "test_stack.py", "test_loop.py", "test_camera.py", "test_slac.py",
     "test_pixel_probe.py", "test_cli.py", "test_tdmpc.py", "test_bench_peers.py", "test_envs.py", "test_sac.py",
     "test_gym.py", "test_train.py", "test_dagger_errors.py", "test_slac_probe.py", "test_sac_asym.py",
     "test_bench_slac_update.py", "test_config.py", "test_replay.py", "test_networks.py"))}


def pytest_collection_modifyitems(items):
    items.sort(key=lambda item: SLOW_FIRST.get(item.path.name, len(SLOW_FIRST)))
