"""Threefry-2x32 (20 rounds, Salmon et al. 2011), the hash behind jax's default PRNG key, as plain jnp
integer ops, unrolled, so it lowers inside a Pallas (Triton) kernel. With jax's partitionable counters,
`uniform(k1, k2, i)` is `jax.random.uniform(key, shape).ravel()[i]` bit for bit
(tests/test_replay_pallas.py), so the kernels draw what `replay.sample` draws from the same key.
"""

import jax
import jax.numpy as jnp


def _rotl(x: jax.Array, r: int) -> jax.Array:
    return (x << jnp.uint32(r)) | (x >> jnp.uint32(32 - r))


def threefry2x32(k1, k2, x1, x2):
    """The two output words of threefry-2x32 keyed by (k1, k2) on counter words (x1, x2) (uint32)."""
    rotations = ((13, 15, 26, 6), (17, 29, 16, 24))
    ks = (k1, k2, k1 ^ k2 ^ jnp.uint32(0x1BD11BDA))
    x1, x2 = x1 + ks[0], x2 + ks[1]
    for i in range(5):
        for r in rotations[i % 2]:
            x1 = x1 + x2
            x2 = _rotl(x2, r) ^ x1
        x1 = x1 + ks[(i + 1) % 3]
        x2 = x2 + ks[(i + 2) % 3] + jnp.uint32(i + 1)
    return x1, x2


def uniform(k1, k2, counter):
    """f32 uniforms in [0, 1) of uint32 counters i, as jax.random.uniform draws element i (hi word 0)."""
    b1, b2 = threefry2x32(k1, k2, jnp.zeros_like(counter), counter)
    return bits_to_uniform(b1 ^ b2)


def bits_to_uniform(bits):
    """jax.random.uniform's map of 32 random bits to [0, 1): 23 mantissa bits of a float in [1, 2), minus 1."""
    one = jax.lax.bitcast_convert_type((bits >> jnp.uint32(9)) | jnp.uint32(0x3F800000), jnp.float32)
    return one - jnp.float32(1.0)
