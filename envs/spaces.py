"""gymnax-compatible observation and action spaces of the envs, without a hard dependency on gymnax.

`observation_space(params)` / `action_space(params)` of both envs return gymnax's own `spaces.Box`,
`spaces.Discrete` and `spaces.Dict` when gymnax is installed, so gymnax's converters and wrappers
(`gymnax_space_to_gym_space`, `GymnaxToGymWrapper`, `FlattenObservationWrapper`) accept them. Without gymnax
they are the small classes below: the same constructor arguments and attributes (`n`, `low`, `high`, `shape`,
`dtype`, `spaces`) and the same jittable `sample(key)` / `contains(x)`. gymnax is imported lazily, on the
first space built, because importing it loads all of its environments (seconds), which an env user who never
asks for a space should not pay.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np


class Discrete:
    """The integers 0 .. n - 1 (gymnax `spaces.Discrete`)."""

    def __init__(self, num_categories: int, *, dtype=jnp.int32):
        self.n, self.shape, self.dtype = int(num_categories), (), jnp.dtype(dtype)

    def sample(self, key: jax.Array) -> jax.Array:
        return jax.random.randint(key, (), 0, self.n, dtype=self.dtype)

    def contains(self, x) -> jax.Array:
        x = jnp.asarray(x, self.dtype)
        return (x >= 0) & (x < self.n)


class Box:
    """Arrays of `shape` between elementwise `low` and `high` (gymnax `spaces.Box`)."""

    def __init__(self, low, high, shape, dtype=jnp.float32):
        self.low, self.high, self.shape, self.dtype = low, high, tuple(shape), dtype

    def sample(self, key: jax.Array) -> jax.Array:
        return jax.random.uniform(key, self.shape, minval=self.low, maxval=self.high).astype(self.dtype)

    def contains(self, x) -> jax.Array:
        return jnp.all(x >= self.low) & jnp.all(x <= self.high)


class Dict:
    """A dict of named subspaces (gymnax `spaces.Dict`)."""

    def __init__(self, spaces: dict):
        self.spaces, self.num_spaces = dict(spaces), len(spaces)

    def sample(self, key: jax.Array) -> dict:
        keys = jax.random.split(key, self.num_spaces)
        return {k: s.sample(keys[i]) for i, (k, s) in enumerate(self.spaces.items())}

    def contains(self, x) -> jax.Array:
        return jnp.all(jnp.stack([jnp.asarray(s.contains(x[k])) for k, s in self.spaces.items()]))


@functools.cache
def _classes():
    """(Discrete, Box, Dict) of gymnax when importable, else this module's."""
    try:
        from gymnax.environments import spaces
    except ImportError:
        return Discrete, Box, Dict
    return spaces.Discrete, spaces.Box, spaces.Dict


def discrete(n: int):
    return _classes()[0](int(n))


def box(low, high):
    """Float32 Box with elementwise numpy bounds `low`, `high` (same shape)."""
    low, high = np.asarray(low, np.float32), np.asarray(high, np.float32)
    return _classes()[1](low, high, low.shape, jnp.float32)


def observation_space(bounds: dict, flat: bool):
    """Dict space over {name: (low, high)} (keys sorted, as the observation dict's), or with `flat` one Box
    over the leaves concatenated in sorted-key order (the envs' `flat_obs` layout)."""
    keys = sorted(bounds)
    if flat:
        return box(*(np.concatenate([np.ravel(bounds[k][i]) for k in keys]) for i in (0, 1)))
    return _classes()[2]({k: box(*bounds[k]) for k in keys})


def flatten_obs(obs: dict) -> jax.Array:
    """f32[d]: the observation dict's leaves raveled and concatenated in sorted-key order."""
    return jnp.concatenate([jnp.ravel(obs[k]).astype(jnp.float32) for k in sorted(obs)])
