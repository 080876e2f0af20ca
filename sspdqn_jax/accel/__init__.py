"""Opt-in accelerated replay buffers: the same functions over the same `replay.ReplayState`, chosen by
passing one to `trainer.make_train(..., buffer=...)`, never by default. `replay.py` stays the reference
they are tested against (docs/accel.md)."""

from sspdqn_jax.accel.pallas_replay import PALLAS

__all__ = ["PALLAS"]
