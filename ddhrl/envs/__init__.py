"""Functional environments (Brax ``Env`` protocol): reset(key) -> State, step(state, a) -> State."""

from ddhrl.envs.base import Env, State

__all__ = ["Env", "State"]
