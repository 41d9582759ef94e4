"""Functional environments (Brax ``Env`` protocol): reset(key) -> State, step(state, a) -> State."""

from ddhrl.protocol import Env, State

__all__ = ["Env", "State"]
