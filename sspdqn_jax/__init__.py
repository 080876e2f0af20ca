"""SS-PER-DQN in JAX: replay, networks, losses, trainer, evaluation, experiments."""

__version__ = "0.1.0"  # the package version (pyproject.toml reads it from here)
