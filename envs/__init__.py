"""Pure-JAX vectorized environments: Grid World and the MJX lidar robot."""
