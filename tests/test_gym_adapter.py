"""gymnasium adapter over the JAX Grid World: env_checker passes (Dict and flat Box), registration works,
episodes end with the terminal observation."""

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

from envs.grid_world import GridWorld  # noqa: E402
from envs.gym_adapter import ENV_CLASSES, JaxGymEnv, register_envs  # noqa: E402


@pytest.fixture(scope="module")
def grid():
    env = GridWorld(size=10, bank_size=4)
    empty = np.zeros((10, 10), bool)
    params = env.bank_from_maps(empty, [(1, 1), (8, 8)], [(1, 5), (2, 2)], [0, 4], max_steps=20)
    return env, params


@pytest.mark.parametrize("flatten", [False, True])
def test_check_env_passes(grid, flatten):
    env, params = grid
    gym_env = JaxGymEnv(env, params, flatten=flatten)
    check_env(gym_env, skip_render_check=True)
    if flatten:
        assert gym_env.observation_space.shape == (7 * 7 * 2 + 6,)
    else:
        assert set(gym_env.observation_space.spaces) == {"image", "vector"}


def test_episode_ends_with_terminal_observation(grid):
    env, params = grid
    gym_env = JaxGymEnv(env, params, flatten=True)
    obs, _ = gym_env.reset(seed=3)
    assert gym_env.observation_space.contains(obs)
    steps = 0
    while steps < 25:
        obs, reward, terminated, truncated, info = gym_env.step(0)  # forward until the wall or the goal
        steps += 1
        if terminated or truncated:
            break
    assert terminated and (info["success"] or info["collision"])
    assert reward in (10.0, -10.0)
    # The terminal observation, not the auto-reset one: time in info equals the episode length.
    assert info["time"] == steps
    with pytest.raises(ValueError, match="action"):
        gym_env.step(3)


def test_register_and_make():
    ids = register_envs()
    assert "sspdqn/GridWorld-v0" in ids and set(ids) == set(ENV_CLASSES)
    assert register_envs() == ids  # idempotent
    env = gym.make("sspdqn/GridWorld-v0", flatten=True, env_kwargs={"size": 8, "bank_size": 4})
    obs, _ = env.reset(seed=0)
    assert obs.shape == (7 * 7 * 2 + 6,) and env.action_space.n == 3
    env.close()
