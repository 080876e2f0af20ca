"""Double-DQN target and the importance-weighted TD loss (paper eqs. (6)-(8)).

Written for ONE transition, rlax-style (`_tm1` is the state acted in, `_t` the next state); the trainer vmaps
them over the mini-batch. rlax itself has `double_q_learning`, but it drags in distrax and
tensorflow-probability for ten lines of arithmetic, so we keep our own and test it against hand-computed values.
"""

import chex
import jax
import jax.numpy as jnp


def double_q_target(
    r_t: chex.Array, discount_t: chex.Array, q_t_online: chex.Array, q_t_target: chex.Array
) -> chex.Array:
    """y = r_t + discount_t * Q_target(s_t, argmax_a Q_online(s_t, a)) (eqs. 6-7).

    Args:
      r_t: reward, scalar.
      discount_t: gamma * (1 - terminated), scalar: no bootstrap past a termination, but a truncated episode
        (time limit) still bootstraps, since the state itself is not terminal.
      q_t_online: f32[A], online-network Q-values at the next state (selects the action).
      q_t_target: f32[A], target-network Q-values at the next state (evaluates it).
    """
    chex.assert_rank([r_t, discount_t, q_t_online, q_t_target], [0, 0, 1, 1])
    a_star = jnp.argmax(q_t_online)
    return r_t + discount_t * q_t_target[a_star]


def double_q_td_error(
    q_tm1: chex.Array,
    a_tm1: chex.Array,
    r_t: chex.Array,
    discount_t: chex.Array,
    q_t_online: chex.Array,
    q_t_target: chex.Array,
) -> chex.Array:
    """Signed TD error y - Q(s_tm1, a_tm1); the target carries no gradient."""
    chex.assert_rank([q_tm1, a_tm1], [1, 0])
    y = jax.lax.stop_gradient(double_q_target(r_t, discount_t, q_t_online, q_t_target))
    return y - q_tm1[a_tm1]


def weighted_td_loss(td_errors: chex.Array, weights: chex.Array) -> chex.Array:
    """L = (1/B) sum_i w_i * delta_i^2 (eq. 8); with w = 1 it is the plain DQN mean squared TD error."""
    chex.assert_equal_shape([td_errors, weights])
    return jnp.mean(weights * jnp.square(td_errors))
