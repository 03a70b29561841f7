"""JAX environments with one API: `reset(key) -> State`, `step(State, action) -> State`."""
from envs.core import (Env, State, make, make_state, names, register, scale_action,
                       step_with_auto_reset)

__all__ = ["Env", "State", "make", "make_state", "names", "register", "scale_action",
           "step_with_auto_reset"]
