"""Data parallelism across devices and hosts, with JAX's own sharding.

One 1-D `jax.sharding.Mesh` with axis "data". A single run puts its per-env arrays on it: the env
batch and the actor memory on their env axis (0), the replay on its per-env axis (1), and the
sampled update batch on its batch axis (1), while parameters, optimiser states, keys and counters
are replicated. XLA inserts the collectives those shardings imply: the losses are means over a
batch split across devices, so each gradient becomes a sum of per-device parts (an all-reduce).
The program is the one-device program; only float reduction order differs. A seed sweep puts its
leading seed axis on the mesh instead, and its seeds never communicate.

Several hosts: start one process per host with these variables set (all three, or none),

    JAXRL_COORDINATOR=host0:1234   address of process 0, reachable from every host
    JAXRL_NUM_PROCESSES=2          how many processes (hosts) take part
    JAXRL_PROCESS_ID=0             this process's index, 0 .. JAXRL_NUM_PROCESSES - 1

and the same command line on each. `initialize` then calls `jax.distributed.initialize`; the mesh
takes `--devices` local devices of every process, each process feeds its own, and only process 0
writes the run folder (give every host the same folder on a shared file system for --resume).
"""
from __future__ import annotations

import os

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxrl_stack.config import ConfigError

AXIS = "data"
COORDINATOR, NUM_PROCESSES, PROCESS_ID = "JAXRL_COORDINATOR", "JAXRL_NUM_PROCESSES", "JAXRL_PROCESS_ID"


# ---------------------------------------------------------------- hosts

def distributed_options(environ=None) -> dict | None:
    """The `jax.distributed.initialize` arguments that the JAXRL_* variables give, or None when none is set;
    a missing or bad variable is a one-line ConfigError."""
    environ = os.environ if environ is None else environ
    names = (COORDINATOR, NUM_PROCESSES, PROCESS_ID)
    given = [n for n in names if environ.get(n, "") != ""]
    if not given:
        return None
    if len(given) < len(names):
        missing = ", ".join(n for n in names if n not in given)
        raise ConfigError(f"{', '.join(given)} set without {missing}; several hosts need all of {', '.join(names)}")
    address = environ[COORDINATOR]
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"{COORDINATOR}={address!r} is not valid; give host:port of process 0, e.g. node0:1234")
    try:
        count, index = int(environ[NUM_PROCESSES]), int(environ[PROCESS_ID])
    except ValueError:
        raise ConfigError(f"{NUM_PROCESSES}={environ[NUM_PROCESSES]!r} and {PROCESS_ID}={environ[PROCESS_ID]!r} "
                          f"must be integers") from None
    if count < 1:
        raise ConfigError(f"{NUM_PROCESSES}={count} is not valid; valid choices: 1 or more")
    if not 0 <= index < count:
        raise ConfigError(f"{PROCESS_ID}={index} is not valid; valid choices: 0 to {count - 1}")
    return dict(coordinator_address=address, num_processes=count, process_id=index)


def initialize(environ=None) -> bool:
    """Joins the processes named by the JAXRL_* variables (before anything touches a device); returns
    whether it did. Without the variables it does nothing: one process, its local devices."""
    options = distributed_options(environ)
    if options is None:
        return False
    jax.distributed.initialize(**options)
    return True


def is_main() -> bool:
    """Whether this process writes the run folder (process 0)."""
    return jax.process_index() == 0


# ---------------------------------------------------------------- devices

def parse_devices(text) -> int | str:
    """`--devices` as given: a positive integer, or "all" (every local device)."""
    if isinstance(text, int) and not isinstance(text, bool) and text >= 1:
        return text
    if str(text).strip().lower() == "all":
        return "all"
    try:
        value = int(str(text))
    except ValueError:
        value = 0
    if value < 1:
        raise ConfigError(f"--devices {text} is not valid; valid choices: all, or 1 to the local device count")
    return value


def local_count(devices) -> int:
    """The local devices that `devices` ("all" or a count) asks for, checked against what this process has."""
    value = parse_devices(devices)
    available = jax.local_device_count()
    if value == "all":
        return available
    if value > available:
        raise ConfigError(f"--devices {value} is more than the {available} local "
                          f"{jax.default_backend()} device(s); valid choices: all, or 1 to {available}")
    return value


def check_divisible(what: str, value: int, local: int):
    """What a mesh of `local` devices per process splits must split evenly: else a one-line ConfigError
    naming the value and the valid choices."""
    processes = jax.process_count()
    total = local * processes
    if value % total == 0:
        return
    hosts = f" on each of {processes} processes" if processes > 1 else ""
    fits = [d for d in range(1, jax.local_device_count() + 1) if value % (d * processes) == 0]
    raise ConfigError(f"{what} {value} does not split over {total} devices (--devices {local}{hosts}); valid "
                      f"choices: {what} a multiple of {total}, or --devices {', '.join(map(str, fits)) or 'none'}")


def mesh_for(devices, num_envs: int, batch_size: int, seeds: int = 0) -> Mesh | None:
    """The mesh of a run on `devices` local devices of every process, after checking that what it splits
    (the envs and the update batch, or a sweep's seeds) splits evenly; None for one device of one process."""
    local = local_count(devices)
    total = local * jax.process_count()
    if total == 1:
        return None
    if seeds:
        check_divisible("--seeds", seeds, local)
    else:
        check_divisible("train.num_envs", num_envs, local)
        check_divisible("the update batch (agent.batch_size)", batch_size, local)
    return make_mesh(local)


def make_mesh(local: int) -> Mesh:
    """A 1-D mesh on axis "data" over the first `local` devices of every process, process by process."""
    devices = [d for p in range(jax.process_count()) for d in jax.local_devices(process_index=p)[:local]]
    return Mesh(np.array(devices), (AXIS,))


# ---------------------------------------------------------------- shardings

def on_axis(mesh: Mesh, axis: int) -> NamedSharding:
    """Arrays split on dimension `axis` over the mesh, whole along every other."""
    return NamedSharding(mesh, PartitionSpec(*([None] * axis), AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def carry_shardings(carry, mesh: Mesh):
    """The sharding of each leaf of a run's `loop.Carry` (arrays or ShapeDtypeStructs): per-env arrays on
    their env axis, everything else (agent state, keys, counters, the replay's write head) replicated."""
    def every(tree, sharding):
        return jax.tree.map(lambda _: sharding, tree)

    envs, rep = on_axis(mesh, 0), replicated(mesh)
    replay = carry.replay.replace(data=every(carry.replay.data, on_axis(mesh, 1)), insert=rep, size=rep)
    return carry.replace(agent=every(carry.agent, rep), actor=every(carry.actor, envs), env=every(carry.env, envs),
                         replay=replay, key=rep, iteration=rep, episode_return=envs, pretrained=rep)


def seed_shardings(carry, mesh: Mesh):
    """A sweep's carry: every leaf split on its leading seed axis."""
    return jax.tree.map(lambda _: on_axis(mesh, 0), carry)


def batch_constraint(mesh: Mesh):
    """loop.build's `shard_batch`: (tree, axis) -> the tree with every leaf split on `axis` over the mesh."""
    def shard(tree, axis: int):
        return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, on_axis(mesh, axis)), tree)

    return shard


def place(tree, shardings):
    """Host arrays (a restored state) onto the devices, each leaf with its sharding; every process
    passes the same values and keeps the shards of its own devices."""
    def put(x, sharding):
        host = np.asarray(x)
        return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])

    return jax.tree.map(put, tree, shardings)


def to_host(tree):
    """The whole value of every leaf as numpy arrays, gathered from every device (and every process:
    a collective, so every process must call it)."""
    if jax.process_count() > 1:
        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.device_get(tree)
