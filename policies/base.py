"""The policy interface: a small object with ``reset()`` and ``act(obs)``.

Anything that maps an observation to an action plugs in through
:class:`CallablePolicy` — a function, a lambda, or a Stable-Baselines3 model
(whose ``predict(obs, deterministic=True)`` is used).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Policy(Protocol):
    def reset(self) -> None: ...

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray: ...


class CallablePolicy:
    """Wrap a callable ``obs -> action`` or an SB3-style model with ``predict``."""

    def __init__(self, fn: Callable[[dict], Any] | Any) -> None:
        if hasattr(fn, "predict") and callable(fn.predict):
            self._fn = lambda obs: fn.predict(obs, deterministic=True)[0]
        elif callable(fn):
            self._fn = fn
        else:
            raise ValueError(f"expected a callable or an object with predict(), got {fn!r}")

    def reset(self) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        action = np.asarray(self._fn(obs), dtype=np.float32).reshape(-1)
        if action.shape != (4,):
            raise ValueError(f"controller returned an action of shape {action.shape}, expected (4,)")
        return action
