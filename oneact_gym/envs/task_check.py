"""What a task env must do when built and stepped: the constructor contract
(:data:`CONSTRUCTOR_KWARGS`, checked before a command builds an env) and the deep check,
:func:`~oneact_gym.envs.protocol.check_task_env` with ``deep=True``, which builds nothing new
but steps the env it is given.

What it checks, beyond the protocol's members:

- the constructor takes the keyword arguments the commands pass
  (:data:`~oneact_gym.envs.protocol.CONSTRUCTOR_KWARGS`);
- determinism: ``reset(seed=5)`` and the same 20 targets give the same trajectory (every body,
  and ``obs["state"]``, within 1e-6 m) before and after another episode (seed 11) ran in
  between -- augmentation, evaluation and resumed runs all rely on a scene that depends on
  its seed alone;
- ``reset(seed=5, options={body: xyz})`` puts each object where it was asked (within 5 mm),
  using the positions of another scene so that they are valid;
- every ``step`` returns ``info["is_success"]``.

The env is left reset (seed 5). Units: metres.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "CONSTRUCTOR_KWARGS",
    "DETERMINISM_TOL_M",
    "PLACEMENT_TOL_M",
    "TaskEnvError",
    "check_task_constructor",
    "constructor_problems",
    "deep_problems",
]


class TaskEnvError(TypeError):
    """An env does not implement :class:`~oneact_gym.envs.protocol.TaskEnv`; the message lists
    each missing piece."""


SEED_A, SEED_B = 5, 11
N_STEPS = 20
#: largest difference between two runs of one seed [m]
DETERMINISM_TOL_M = 1e-6
#: largest distance of a placed object from where ``options`` asked [m]
PLACEMENT_TOL_M = 5e-3


def _targets(base: Any, ee: np.ndarray) -> list[np.ndarray]:
    """Absolute targets ``[x, y, z, width]``: a short diagonal move from the hand, fingers open."""
    low, high = base.action_space.low, base.action_space.high
    out = []
    for t in range(1, N_STEPS + 1):
        target = np.r_[ee + np.array([0.004, 0.003, 0.002]) * t, high[3]]
        out.append(np.clip(target, low, high).astype(base.action_space.dtype))
    return out


def _trajectory(env: Any, seed: int) -> tuple[np.ndarray, list[str]]:
    """Reset with ``seed``, step the fixed targets; every body and ``obs["state"]`` per step."""
    base = env.unwrapped
    obs, _ = env.reset(seed=seed)
    ee = np.asarray(base.body_positions()["ee"], dtype=np.float64)
    rows, missing = [], []
    for i, action in enumerate(_targets(base, ee)):
        obs, _, _, _, info = env.step(action)
        if "is_success" not in info and not missing:
            missing.append(f"step {i + 1} after reset(seed={seed}) returned no info['is_success']")
        pos = base.body_positions()
        rows.append(
            np.concatenate([np.ravel(pos[k]) for k in sorted(pos)] + [np.ravel(obs["state"])])
        )
    return np.asarray(rows, dtype=np.float64), missing


def deep_problems(env: Any) -> list[str]:
    """What the stepped ``env`` falls short of, one line each (empty: ok)."""
    base = env.unwrapped
    name = type(base).__name__
    spec = getattr(env, "spec", None)
    problems = list(constructor_problems(spec.entry_point if spec is not None else type(base)))
    first, missing = _trajectory(env, SEED_A)
    problems += [f"{name}: {m} (evaluation reads it every step)" for m in missing]
    _trajectory(env, SEED_B)  # another episode in between
    again, _ = _trajectory(env, SEED_A)
    gap = float(np.max(np.abs(first - again))) if first.shape == again.shape else float("inf")
    if gap > DETERMINISM_TOL_M:
        problems.append(
            f"{name}: reset(seed={SEED_A}) and the same {N_STEPS} targets gave trajectories "
            f"{1000 * gap:.3g} mm apart once another episode (seed {SEED_B}) ran in between: "
            "the scene must depend on the seed alone (reset every cache, contact and solver "
            "state in reset; docs/custom_env.md, 'Determinism')"
        )
    env.reset(seed=SEED_B)
    elsewhere = base.body_positions()
    placed = {b: np.asarray(elsewhere[b], dtype=np.float64) for b in base.task_spec.objects}
    env.reset(seed=SEED_A, options={b: p.tolist() for b, p in placed.items()})
    now = base.body_positions()
    for body, want in placed.items():
        off = float(np.linalg.norm(np.asarray(now[body], dtype=np.float64) - want))
        if off > PLACEMENT_TOL_M:
            problems.append(
                f"{name}: reset(options={{{body!r}: {np.round(want, 3).tolist()}}}) left "
                f"{body!r} {1000 * off:.3g} mm away: reset must place each body named in "
                "options (augmentation places the demo's objects that way)"
            )
    env.reset(seed=SEED_A)
    return problems


#: the keyword arguments oneact-gym's commands pass to ``gym.make(env_id, ...)`` of a task env
#: (``run``, ``bench``, ``train``'s evaluation, ``eval``, ``augment``); an env takes them all
#: (or ``**kwargs``), and may refuse a value it cannot do (``obs_mode="pixels"`` without
#: cameras) with a ``ValueError`` that says so
CONSTRUCTOR_KWARGS: dict[str, str] = {
    "obs_mode": "'state', 'pixels' or 'both' (augmentation records 'both' for a camera policy)",
    "image_size": "camera image side [px]",
    "terminate_on_success": "end an episode at its first success (evaluation: True)",
    "k_pos": "the controller's position gain [1/m] (evaluation: 20, the published gain)",
}


def constructor_problems(entry_point: Any) -> list[str]:
    """What the constructor ``entry_point`` (``"module:Class"`` or a callable) lacks of
    :data:`CONSTRUCTOR_KWARGS`, one line (empty: ok, or a signature Python cannot read)."""
    import inspect

    from gymnasium.envs.registration import load_env_creator

    target = entry_point
    if isinstance(entry_point, str):
        try:  # as gym.make resolves it
            target = load_env_creator(entry_point)
        except (ImportError, AttributeError, ValueError) as exc:
            return [f"its entry point {entry_point!r} cannot be imported: {exc}"]
    try:
        params = inspect.signature(target).parameters
    except (TypeError, ValueError):
        return []
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return []
    missing = [k for k in CONSTRUCTOR_KWARGS if k not in params]
    if not missing:
        return []
    name = getattr(target, "__qualname__", str(target))
    return [
        f"{name}() takes no {', '.join(missing)}: oneact-gym builds a task env as gym.make(id, "
        + ", ".join(f"{k}=..." for k in CONSTRUCTOR_KWARGS)
        + ") (docs/custom_env.md, 'The constructor')"
    ]


def check_task_constructor(task: str) -> None:
    """Raise :class:`TaskEnvError` (one line) unless the registered ``task``'s env constructor
    takes :data:`CONSTRUCTOR_KWARGS`: checked before a command builds the env."""
    from oneact_gym.tasks import get_task

    spec = get_task(task)
    problems = constructor_problems(spec.entry_point)
    if problems:
        raise TaskEnvError(f"task {spec.name!r} ({spec.env_id}): {problems[0]}")
