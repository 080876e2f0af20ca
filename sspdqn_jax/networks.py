"""The paper's Q-networks (section 2.4, Table 2), as flax linen modules.

Both take the observation dict of an environment (see docs/architecture.md) and return one Q-value per action.
`make_network(example_obs, num_actions)` picks the CNN when the observation has an ``"image"`` part (Grid World)
and the MLP otherwise (lidar robot), so the trainer never branches on the environment's name.
"""

from collections.abc import Mapping, Sequence

import flax.linen as nn
import jax.numpy as jnp


class CNNQNetwork(nn.Module):
    """Grid World Q-network: conv 32 3x3 s1 ReLU, conv 64 3x3 s1 ReLU, flatten, concat the vector part of the
    state (pose and goal displacement), FC 256 ReLU, FC 128 ReLU, linear Q head.

    The paper does not give the padding; we use VALID (no padding) so that cells beyond the sensor patch are
    not invented as zeros (docs/paper-notes.md, "Trainer and losses").
    """

    num_actions: int
    conv_features: Sequence[int] = (32, 64)
    hidden: Sequence[int] = (256, 128)
    padding: str = "VALID"

    @nn.compact
    def __call__(self, obs: Mapping[str, jnp.ndarray]) -> jnp.ndarray:
        x = obs["image"].astype(jnp.float32)
        for f in self.conv_features:
            x = nn.relu(nn.Conv(f, (3, 3), strides=(1, 1), padding=self.padding)(x))
        x = x.reshape(x.shape[:-3] + (-1,))
        x = jnp.concatenate([x, obs["vector"].astype(jnp.float32)], axis=-1)
        for h in self.hidden:
            x = nn.relu(nn.Dense(h)(x))
        return nn.Dense(self.num_actions)(x)


class MLPQNetwork(nn.Module):
    """Lidar-robot Q-network: FC 256, 128, 64 with ReLU, linear Q head, on the 10-dim state vector."""

    num_actions: int
    hidden: Sequence[int] = (256, 128, 64)

    @nn.compact
    def __call__(self, obs: Mapping[str, jnp.ndarray]) -> jnp.ndarray:
        x = obs["vector"].astype(jnp.float32)
        for h in self.hidden:
            x = nn.relu(nn.Dense(h)(x))
        return nn.Dense(self.num_actions)(x)


def make_network(example_obs: Mapping[str, jnp.ndarray], num_actions: int) -> nn.Module:
    """The CNN when the observation carries an image, the MLP otherwise."""
    if "image" in example_obs:
        return CNNQNetwork(num_actions=num_actions)
    return MLPQNetwork(num_actions=num_actions)
