"""Adam and SGD exactly as `torch.optim` computes them, without importing `torch._dynamo`.

`torch.optim.Optimizer` marks `add_param_group`, `zero_grad`, `state_dict` and `load_state_dict` as
not to be compiled (`torch._disable_dynamo`), and every `step()` runs through
`_use_grad_for_differentiable`, which calls `torch._dynamo.graph_break()`. Both import `torch._dynamo`
on first use, and with it sympy: 70 MiB of resident memory and 2.5 s on the first optimiser, in a
process that never compiles anything (`python -m benchmarks bench_memory`). The subclasses here call
the same methods with those two wrappers peeled off, in eager mode, so an update is bit for bit the
one `torch.optim` makes (tests/policy/test_optimizers.py). A wrapper this module does not know is
left in place: a newer torch can only cost memory again, never change a result.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

# The code objects' names (`functools.wraps` copies `__qualname__`, not `co_qualname`) of the wrappers
# that only matter under torch.compile, and of the profiler hook that `Optimizer.__init__` puts around
# a class's `step` (a subclass gets its own, around the `step` defined here).
_EAGER_NO_OPS = frozenset(
    {
        "_disable_dynamo.<locals>.inner",
        "_use_grad_for_differentiable.<locals>._use_grad",
        "Optimizer.profile_hook_step.<locals>.wrapper",
    }
)


def eager(method: Callable[..., Any]) -> Callable[..., Any]:
    """`method` without the compile-only wrappers around it (see the module docstring)."""
    while _code_name(method) in _EAGER_NO_OPS and hasattr(method, "__wrapped__"):
        method = method.__wrapped__
    return method


def _code_name(function: Callable[..., Any]) -> str | None:
    code = getattr(function, "__code__", None)
    return None if code is None else str(code.co_qualname)


class _Eager(torch.optim.Optimizer):
    """The base class's dynamo-guarded methods, unguarded. Only for `differentiable=False` (the
    default, and all the trainer uses): `step` then runs under `no_grad`, as torch's wrapper sets it."""

    _step: Callable[..., Any]

    def add_param_group(self, param_group: dict[str, Any]) -> None:
        _ADD_PARAM_GROUP(self, param_group)

    def zero_grad(self, set_to_none: bool = True) -> None:
        _ZERO_GRAD(self, set_to_none)

    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = _STATE_DICT(self)
        return state

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        _LOAD_STATE_DICT(self, state_dict)

    def step(self, closure: Callable[[], float] | None = None) -> float | None:  # type: ignore[override]
        if self.defaults.get("differentiable", False):
            raise ValueError(f"{type(self).__name__} supports differentiable=False only")
        with torch.no_grad():
            loss: float | None = type(self)._step(self, closure)
        return loss


_ADD_PARAM_GROUP = eager(torch.optim.Optimizer.add_param_group)
_ZERO_GRAD = eager(torch.optim.Optimizer.zero_grad)
_STATE_DICT = eager(torch.optim.Optimizer.state_dict)
_LOAD_STATE_DICT = eager(torch.optim.Optimizer.load_state_dict)


class EagerAdam(_Eager, torch.optim.Adam):
    """`torch.optim.Adam`, same arguments, same state, same updates."""

    _step = staticmethod(eager(torch.optim.Adam.step))


class EagerSGD(_Eager, torch.optim.SGD):
    """`torch.optim.SGD`, same arguments, same state, same updates."""

    _step = staticmethod(eager(torch.optim.SGD.step))


__all__ = ["EagerAdam", "EagerSGD", "eager"]
