"""`gymnasium.Env` over ONE JAX env that follows docs/architecture.md (reset / step / num_actions).

For peers and baselines (e.g. Stable-Baselines3 DQN) that expect the gymnasium API. gymnasium is an optional
extra: only this module imports it, the core package never does.

    import gymnasium as gym
    from envs.gym_adapter import register_envs
    register_envs()
    env = gym.make("sspdqn/GridWorld-v0", flatten=True)   # Box obs for SB3 MlpPolicy

To register another JAX env, add its `"id": "module:Class"` to ENV_CLASSES (the class is built with
`env_kwargs`, its params with `make_params(**params_kwargs)`).
"""

import importlib

import gymnasium as gym
import jax
import numpy as np

ENV_CLASSES = {
    "sspdqn/GridWorld-v0": "envs.grid_world:GridWorld",
    "sspdqn/LidarNav-v0": "envs.lidar_nav:LidarNav",
}


class JaxGymEnv(gym.Env):
    """Single (unbatched) JAX env as a gymnasium Env.

    Args:
      env: object with `reset(key, params)`, `step(key, state, action, params)` (auto-reset, with
        `info["final_obs"]`) and `num_actions`; optional `obs_bounds()` -> {name: (low, high)}.
      params: the env's params pytree (default: `env.default_params`).
      flatten: one flat float32 Box (leaves concatenated in sorted-key order, e.g. image then vector) instead of
        a Dict space.
    """

    metadata = {"render_modes": []}

    def __init__(self, env, params=None, flatten: bool = False):
        self.env = env
        self.params = env.default_params if params is None else params
        self.flatten = bool(flatten)
        self._reset = jax.jit(env.reset)
        self._step = jax.jit(env.step)
        obs, _ = self._reset(jax.random.key(0), self.params)
        self._keys = sorted(obs)
        bounds = env.obs_bounds() if hasattr(env, "obs_bounds") else {}
        boxes = {}
        for k in self._keys:
            shape = np.shape(obs[k])
            low, high = bounds.get(k, (np.full(shape, -np.inf), np.full(shape, np.inf)))
            boxes[k] = gym.spaces.Box(
                np.asarray(low, np.float32), np.asarray(high, np.float32), dtype=np.float32
            )
        if self.flatten:
            low = np.concatenate([boxes[k].low.ravel() for k in self._keys])
            high = np.concatenate([boxes[k].high.ravel() for k in self._keys])
            self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        else:
            self.observation_space = gym.spaces.Dict(boxes)
        self.action_space = gym.spaces.Discrete(int(env.num_actions))
        self._key = None
        self._state = None

    def _convert(self, obs):
        obs = {k: np.asarray(obs[k], np.float32) for k in self._keys}
        return np.concatenate([obs[k].ravel() for k in self._keys]) if self.flatten else obs

    def _next_key(self):
        self._key, key = jax.random.split(self._key)
        return key

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # The JAX key stream is drawn from gymnasium's seeded generator, so reset(seed=s) is reproducible.
        self._key = jax.random.key(int(self.np_random.integers(2**31 - 1)))
        obs, self._state = self._reset(self._next_key(), self.params)
        return self._convert(obs), {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an int in [0, {self.action_space.n - 1}], got {action!r}")
        obs, self._state, reward, terminated, truncated, info = self._step(
            self._next_key(), self._state, np.int32(action), self.params
        )
        terminated, truncated = bool(terminated), bool(truncated)
        # gymnasium expects the terminal observation and a reset() call by the user: return final_obs (the JAX
        # env already auto-reset its state, which the next reset() replaces anyway).
        out = self._convert(info["final_obs"] if terminated or truncated else obs)
        info = {k: np.asarray(v).item() for k, v in info.items() if k != "final_obs" and np.size(v) == 1}
        return out, float(reward), terminated, truncated, info


def _load(path: str):
    module, name = path.split(":")
    return getattr(importlib.import_module(module), name)


def make_jax_env(
    env_class: str, env_kwargs: dict | None = None, params_kwargs: dict | None = None, flatten: bool = False
) -> JaxGymEnv:
    """Gymnasium entry point: build `env_class` ("module:Class") and its params, wrap it."""
    env = _load(env_class)(**(env_kwargs or {}))
    params = env.make_params(**(params_kwargs or {})) if params_kwargs else env.default_params
    return JaxGymEnv(env, params, flatten=flatten)


def register_envs(ids=None) -> list[str]:
    """Register the envs of ENV_CLASSES (or the given subset) with gymnasium; idempotent. Returns the ids."""
    ids = list(ENV_CLASSES) if ids is None else list(ids)
    for env_id in ids:
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="envs.gym_adapter:make_jax_env",
                kwargs={"env_class": ENV_CLASSES[env_id]},
                disable_env_checker=False,
            )
    return ids
