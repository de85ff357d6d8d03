"""The evaluation envs: their settings, built in one place, and the envs themselves.

Every evaluation -- ``run``, ``bench``, ``bench --policy``, ``eval``, the execution suite --
steps envs made with :func:`eval_env_kwargs`: the observation the policy reads and the published
evaluation gain ``K_pos`` (:data:`oneact_gym.envs.controller.EVAL_K_POS`; the envs' own default is
the recording gain), with ``terminate_on_success`` (an episode ends at its first success).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from oneact_gym.tasks import TASKS, canonical_task_name

__all__ = ["EvalEnvs", "eval_env_kwargs"]


def eval_env_kwargs(
    obs_mode: str = "state", image_size: int | None = None, k_pos: float | None = None
) -> dict[str, Any]:
    """``gym.make`` keyword arguments of an evaluation env.

    Args:
        obs_mode: ``"state"``, ``"pixels"`` or ``"both"``: what the policy reads.
        image_size: camera image side [px] (cameras only).
        k_pos: controller gain [1/m] (``None``: the published evaluation gain, 20).
    """
    from oneact_gym.envs.controller import EVAL_K_POS

    kw: dict[str, Any] = {"obs_mode": obs_mode, "k_pos": EVAL_K_POS if k_pos is None else k_pos}
    if obs_mode != "state":
        kw["image_size"] = image_size
    return kw


class EvalEnvs:
    """The evaluation envs of one task, built on first use and shared by every variant and
    model evaluated on them (building a PyBullet env costs ~0.5 s, more than a short
    evaluation). Use as a context manager, or call :meth:`close`.

    Args:
        task: a registered task name (the envs are ``gym.make(TASKS[task].env_id, ...)``).
        n_envs: envs stepped in lockstep.
        env_kwargs: their ``gym.make`` keyword arguments (``terminate_on_success=True`` is
            added: an episode ends at its first success).
    """

    def __init__(self, task: str, n_envs: int, env_kwargs: Mapping[str, Any]) -> None:
        from oneact_gym.envs.protocol import check_task_constructor

        task = canonical_task_name(task)  # a ValueError naming the registered tasks
        check_task_constructor(task)  # takes obs_mode=, k_pos=, ...: one line if not
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        self.task = task
        self.n_envs = int(n_envs)
        self.env_kwargs = dict(env_kwargs)
        self._envs: list[Any] = []

    def get(self) -> list[Any]:
        """The envs (built on the first call)."""
        if not self._envs:
            import gymnasium as gym

            kw = {"terminate_on_success": True, **self.env_kwargs}
            self._envs = [gym.make(TASKS[self.task].env_id, **kw) for _ in range(self.n_envs)]
        return self._envs

    def close(self) -> None:
        """Close the envs built so far."""
        for e in self._envs:
            e.close()
        self._envs = []

    def __enter__(self) -> EvalEnvs:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
