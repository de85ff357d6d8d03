"""Evaluation on Ray: one task per ensembling variant (import only after
:func:`~oneact_gym.parallel.backend.import_ray` succeeded: this module imports Ray).

:func:`evaluate_remote` puts the policy in the object store once; each task builds the
evaluation envs the driver would build, runs
:func:`~oneact_gym.evaluation.rollouts.evaluate_success`
and returns the :class:`~oneact_gym.evaluation.rollouts.EvalResult`; the driver caches it
(:func:`oneact_gym.experiments.stages.evaluate_variants`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import ray

__all__ = ["evaluate_remote", "set_threads"]


def set_threads(threads: int | None) -> None:
    """Give torch in this worker the driver's intra-op thread count (same floating-point sums)."""
    if threads is not None:
        import torch

        torch.set_num_threads(int(threads))


@ray.remote(num_cpus=1)
def _evaluate_variant(
    policy: Any,
    mode: str,
    params: Mapping[str, Any],
    task: str,
    n_envs: int,
    env_kwargs: Mapping[str, Any],
    episodes: int,
    eval_seed: int,
    max_steps: int | None,
    threads: int | None,
) -> dict[str, Any]:
    """Evaluate one variant on freshly built envs; the result as :meth:`EvalResult.to_dict`."""
    import gymnasium as gym

    from oneact_gym.evaluation.rollouts import evaluate_success
    from oneact_gym.execution.registry import make_executor
    from oneact_gym.tasks import get_task, load_user_tasks, register_envs

    set_threads(threads)
    register_envs()
    load_user_tasks()  # the driver's --import modules and task entry points
    kw = {"terminate_on_success": True, **env_kwargs}  # as stages.EvalEnvs builds them
    envs = [gym.make(get_task(task).env_id, **kw) for _ in range(int(n_envs))]
    try:
        result = evaluate_success(
            make_executor(mode, policy, **params),
            envs,
            episodes,
            seed=eval_seed,
            max_steps=max_steps,
        )
    finally:
        for env in envs:
            env.close()
    return result.to_dict()


def evaluate_remote(
    policy: Any,
    variants: Mapping[str, tuple[str, Mapping[str, Any]]],
    *,
    task: str,
    n_envs: int,
    env_kwargs: Mapping[str, Any],
    episodes: int,
    eval_seed: int,
    max_steps: int | None,
) -> dict[str, Any]:
    """Evaluate ``policy`` under each variant, one Ray task per variant; name -> EvalResult.

    Each task runs :func:`~oneact_gym.evaluation.rollouts.evaluate_success` on ``n_envs`` envs of
    ``task`` built with ``env_kwargs`` -- the computation the local path runs -- so the results
    are the same.
    """
    import torch

    from oneact_gym.evaluation.rollouts import EvalResult

    policy_ref = ray.put(policy)
    threads = torch.get_num_threads()
    refs = {
        name: _evaluate_variant.remote(
            policy_ref,
            mode,
            dict(params),
            task,
            n_envs,
            dict(env_kwargs),
            episodes,
            eval_seed,
            max_steps,
            threads,
        )
        for name, (mode, params) in variants.items()
    }
    return {name: EvalResult.from_dict(ray.get(ref)) for name, ref in refs.items()}
