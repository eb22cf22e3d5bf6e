"""A sampled action's log-density may be positive (a confident Gaussian); its type log-probability may not."""

from __future__ import annotations

import pytest

from agent.errors import DataError
from agent.trials import SampledAction
from agent.types import PrimitiveType

pytestmark = pytest.mark.unit


def _action(*, log_prob_types: float, log_prob_params: float) -> SampledAction:
    return SampledAction(
        types=(PrimitiveType.OPEN,),
        grasp_offset=(0.0, 0.0, 0.0),
        params=(0.5,),
        log_prob_types=log_prob_types,
        log_prob_params=log_prob_params,
        policy_version=0,
    )


def test_positive_log_density_of_the_parameters_is_accepted() -> None:
    assert _action(log_prob_types=-0.1, log_prob_params=2.7).log_prob_params == 2.7


def test_positive_log_probability_of_the_types_is_rejected() -> None:
    with pytest.raises(DataError, match=r"log_prob_types = 0\.5 is not a log-probability"):
        _action(log_prob_types=0.5, log_prob_params=-1.0)


def test_non_finite_log_density_is_rejected() -> None:
    with pytest.raises(DataError, match="log_prob_params = nan is not a finite log-density"):
        _action(log_prob_types=-0.1, log_prob_params=float("nan"))
