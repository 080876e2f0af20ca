"""SS-PER-DQN in JAX: replay, networks, losses, trainer, evaluation."""
