"""EagerAdam and EagerSGD update exactly as torch.optim's Adam and SGD, and never import torch._dynamo."""

from __future__ import annotations

import copy
import subprocess
import sys
from collections.abc import Callable

import pytest
import torch

from agent.policy.optimizers import EagerAdam, EagerSGD

pytestmark = pytest.mark.unit

MakeOptimizer = Callable[[list[torch.nn.Parameter]], torch.optim.Optimizer]
PAIRS: dict[str, tuple[MakeOptimizer, MakeOptimizer]] = {
    "adam": (
        lambda p: torch.optim.Adam(p, lr=1e-2, weight_decay=1e-3),
        lambda p: EagerAdam(p, lr=1e-2, weight_decay=1e-3),
    ),
    "sgd": (
        lambda p: torch.optim.SGD(p, lr=1e-2, momentum=0.9),
        lambda p: EagerSGD(p, lr=1e-2, momentum=0.9),
    ),
}


def _net() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(6, 16), torch.nn.Tanh(), torch.nn.Linear(16, 2))


def _train(net: torch.nn.Module, optimizer: torch.optim.Optimizer, steps: int) -> None:
    generator = torch.Generator().manual_seed(1)
    for _ in range(steps):
        x = torch.randn(8, 6, generator=generator)
        optimizer.zero_grad()
        net(x).square().mean().backward()
        optimizer.step()


@pytest.mark.parametrize("name", sorted(PAIRS))
def test_the_eager_optimizer_gives_torch_optims_weights_bit_for_bit(name: str) -> None:
    make_torch, make_eager = PAIRS[name]
    reference, eager = _net(), _net()
    _train(reference, make_torch(list(reference.parameters())), 5)
    _train(eager, make_eager(list(eager.parameters())), 5)
    for a, b in zip(reference.parameters(), eager.parameters(), strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("name", sorted(PAIRS))
def test_a_state_saved_by_torch_optim_resumes_in_the_eager_optimizer_bit_for_bit(name: str) -> None:
    make_torch, make_eager = PAIRS[name]
    reference = _net()
    reference_opt = make_torch(list(reference.parameters()))
    _train(reference, reference_opt, 3)
    resumed = _net()
    resumed.load_state_dict(reference.state_dict())
    resumed_opt = make_eager(list(resumed.parameters()))
    resumed_opt.load_state_dict(copy.deepcopy(reference_opt.state_dict()))  # its tensors are shared
    _train(reference, reference_opt, 2)
    _train(resumed, resumed_opt, 2)
    for a, b in zip(reference.parameters(), resumed.parameters(), strict=True):
        assert torch.equal(a, b)
    assert str(resumed_opt.state_dict()) == str(reference_opt.state_dict())


def test_differentiable_steps_are_refused() -> None:
    optimizer = EagerAdam(list(_net().parameters()), differentiable=True)
    with pytest.raises(ValueError, match="differentiable=False only"):
        optimizer.step()


PROBE = """
import sys
import torch
from agent.policy.optimizers import EagerAdam, EagerSGD
for make in (EagerAdam, EagerSGD):
    p = torch.nn.Parameter(torch.ones(3))
    optimizer = make([p], lr=0.1)
    p.grad = torch.ones(3)
    optimizer.step()
    optimizer.load_state_dict(optimizer.state_dict())
    optimizer.zero_grad()
print(sorted(m for m in ("torch._dynamo", "sympy") if m in sys.modules))
"""


def test_building_stepping_and_saving_imports_no_dynamo() -> None:
    # A fresh interpreter: this test process may have imported them already.
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"
