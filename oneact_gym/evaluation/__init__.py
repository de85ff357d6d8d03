"""Evaluation: seeded success rates of any SB3-``predict`` policy, and the statistics of reports.

* :mod:`~oneact_gym.evaluation.rollouts` -- :func:`evaluate_success` (seeded, vectorised),
  :class:`EvalResult`, TensorBoard logging of a result;
* :mod:`~oneact_gym.evaluation.statistics` -- Wilson intervals, exact McNemar tests;
* :mod:`~oneact_gym.evaluation.ray_eval` -- the same evaluation as Ray tasks (``--backend ray``).
"""

from __future__ import annotations

from oneact_gym.evaluation.rollouts import (
    EvalResult,
    evaluate_success,
    log_to_tensorboard,
    stack_observations,
)
from oneact_gym.evaluation.statistics import mcnemar_exact, wilson_interval

__all__ = [
    "EvalResult",
    "evaluate_success",
    "log_to_tensorboard",
    "mcnemar_exact",
    "stack_observations",
    "wilson_interval",
]
