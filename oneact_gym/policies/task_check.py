"""Whether a loaded chunk policy (ours or a LeRobot one) fits a task: the checks that
``oneact-gym bench --policy`` and ``oneact-gym eval`` share.

A policy of ours records the task it was trained on (:func:`trained_task`); a LeRobot policy
records none, and only its input sizes can be compared with the task's observations
(:func:`check_policy_inputs`).
"""

from __future__ import annotations

from typing import Any

__all__ = ["check_policy_inputs", "check_policy_task", "trained_task"]


def trained_task(policy: Any) -> str | None:
    """The registered name of the task ``policy`` was trained on (its spelling when this
    process never registered it), or ``None`` when it records none (a LeRobot policy)."""
    from oneact_gym.tasks import canonical_task_name

    trained = getattr(policy, "task", None)
    if trained is None:
        return None
    try:
        return canonical_task_name(trained)
    except ValueError:
        return str(trained)  # a task this process never registered


def check_policy_task(policy: Any, task: str) -> None:
    """Raise ``ValueError`` when ``policy`` records a training task other than ``task``."""
    from oneact_gym.tasks import canonical_task_name

    trained = trained_task(policy)
    if trained is not None and trained != canonical_task_name(task):
        raise ValueError(f"trained on task {trained!r}, not {task!r}")


def check_policy_inputs(policy: Any, env: Any) -> None:
    """Raise ``ValueError`` (one line) unless ``env``'s observations fit what ``policy`` reads:
    ours checks keys, shapes and its task (``check_env``); a LeRobot policy its
    ``observation.state`` / ``observation.environment_state`` sizes."""
    if hasattr(policy, "check_env"):  # ours: observation keys and shapes, and its task
        policy.check_env(env)
        return
    features = getattr(getattr(policy, "config", None), "input_features", {}) or {}
    for feature, key in (
        ("observation.state", "state"),
        ("observation.environment_state", "scene"),
    ):
        if feature not in features or key not in env.observation_space.spaces:
            continue
        want = tuple(features[feature].shape)
        have = tuple(env.observation_space[key].shape)
        if want != have:
            spec = getattr(getattr(env, "unwrapped", env), "task_spec", None)
            task = repr(spec.name) if spec is not None else "this task"
            raise ValueError(
                f"reads {feature} of shape {want} but the task gives {key} of shape {have}: "
                f"it was not trained on {task}"
            )
