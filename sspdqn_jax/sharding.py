"""Shard the agent axis over devices: every leaf's leading axis is split over a 1-D mesh named "agents".

    mesh = make_mesh(n_devices)                 # jax.devices()[:n_devices]
    hps, n_real = pad_agents(hps, mesh.size)    # repeat the last agent until the count divides the devices
    hps = shard_agents(hps, mesh)
    state = jax.jit(jax.vmap(trainer.init))(hps, shard_agents(keys, mesh))  # GSPMD keeps the agent sharding
    results = unpad(jax.device_get(state), n_real)

Agents never communicate, so each device runs its own agents' whole program; the only cross-device traffic is
the host reading results. See docs/sharding.md.
"""

from typing import Any

import jax
import jax.numpy as jnp
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "agents"


def make_mesh(n_devices: int | None = None) -> Mesh:
    """A 1-D mesh with axis "agents" over the first `n_devices` of `jax.devices()` (None: all of them)."""
    devices = jax.devices()
    n = len(devices) if n_devices is None else n_devices
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= len(devices):
        raise ValueError(
            f"devices={n_devices!r} must be an integer in 1..{len(devices)} (len(jax.devices()))"
        )
    return Mesh(devices[:n], (AXIS,))


def _n_agents(tree: Any) -> int:
    sizes = {x.shape[0] if x.ndim else None for x in jax.tree.leaves(tree)}
    if len(sizes) != 1 or None in sizes:
        raise ValueError(f"every leaf needs the same leading agent axis; got leading sizes {sizes}")
    return sizes.pop()


def pad_agents(tree: Any, n_devices: int) -> tuple[Any, int]:
    """Repeat the last agent so the agent count is a multiple of `n_devices`; returns (padded, n_real).

    The copies train like any agent (same hyper-parameters and key, so the same numbers as the last agent);
    callers drop them with `unpad` before writing results.
    """
    if isinstance(n_devices, bool) or not isinstance(n_devices, int) or n_devices < 1:
        raise ValueError(f"n_devices={n_devices!r} must be an integer >= 1")
    n_real = _n_agents(tree)
    n_pad = -n_real % n_devices
    if n_pad == 0:
        return tree, n_real
    pad = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], n_pad, axis=0)], axis=0)
    return jax.tree.map(pad, tree), n_real


def unpad(tree: Any, n_real: int) -> Any:
    """The first `n_real` agents of every leaf (drops what `pad_agents` added)."""
    n = _n_agents(tree)
    if isinstance(n_real, bool) or not isinstance(n_real, int) or not 1 <= n_real <= n:
        raise ValueError(f"n_real={n_real!r} must be an integer in 1..{n} (the leading axis)")
    return jax.tree.map(lambda x: x[:n_real], tree)


def agent_sharding(mesh: Mesh) -> NamedSharding:
    """Leading axis split over "agents", every other axis whole on its device."""
    return NamedSharding(mesh, PartitionSpec(AXIS))


def shard_agents(tree: Any, mesh: Mesh) -> Any:
    """Place every leaf with its leading (agent) axis split over `mesh`; the count must divide the mesh size."""
    n = _n_agents(tree)
    if n % mesh.size:
        raise ValueError(f"agent count {n} must be a multiple of the mesh size {mesh.size}; use pad_agents")
    return jax.device_put(tree, agent_sharding(mesh))
