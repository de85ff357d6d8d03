"""Augmentation on Ray: replay actors (import only after :func:`~oneact_gym.parallel.backend.
import_ray` succeeded: this module imports Ray at import time).

:class:`RayReplays` starts ``workers`` replay actors, each holding one env rebuilt from the
augmentation wrapper's gymnasium spec (as the local pool's processes do); jobs
``(attempt, scene_seed)`` go to the actors round robin and results come back to the driver in
attempt order, so :func:`~oneact_gym.augment.generation.generate_dataset` accepts and writes
exactly the episodes it accepts locally, with the same crash-safe writer.
"""

from __future__ import annotations

import collections
from collections.abc import Iterable, Iterator
from typing import TYPE_CHECKING, Any

import ray

if TYPE_CHECKING:
    from gymnasium.envs.registration import EnvSpec

__all__ = ["RayReplays"]

#: replays queued on one actor ahead of the result the driver waits for
_JOBS_PER_ACTOR = 2


@ray.remote(num_cpus=1)
class _ReplayActor:
    """One env rebuilt from the augmentation wrapper's spec; replays scene seeds."""

    def __init__(self, env_spec: EnvSpec) -> None:
        import gymnasium as gym

        from oneact_gym.tasks import load_user_tasks, register_envs

        register_envs()
        load_user_tasks()  # the driver's --import modules and task entry points
        self._env = gym.make(env_spec)

    def replay(self, scene_seed: int) -> Any:
        return self._env.replay(scene_seed)

    def close(self) -> None:
        self._env.close()


class RayReplays:
    """``workers`` replay actors on the connected Ray cluster (same interface as
    :class:`~oneact_gym.augment.replay_pool.ReplayPool`: :meth:`imap`, :meth:`close`).

    Args:
        env_spec: spec of a :class:`~oneact_gym.wrappers.DemoAugmentationEnv`.
        workers: actors (each asks Ray for one CPU).
    """

    def __init__(self, env_spec: EnvSpec, workers: int) -> None:
        self._actors = [_ReplayActor.remote(env_spec) for _ in range(int(workers))]

    def __enter__(self) -> RayReplays:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def imap(self, jobs: Iterable[tuple[int, int]]) -> Iterator[tuple[int, Any]]:
        """Replay each ``(attempt, scene_seed)``; yield ``(attempt, result)`` in job order.

        At most two jobs per actor are in flight, so stopping early abandons only those.
        """
        jobs = iter(jobs)
        pending: collections.deque[tuple[int, Any]] = collections.deque()
        lookahead = _JOBS_PER_ACTOR * len(self._actors)
        submitted = 0
        while True:
            while len(pending) < lookahead:
                job = next(jobs, None)
                if job is None:
                    break
                actor = self._actors[submitted % len(self._actors)]
                pending.append((int(job[0]), actor.replay.remote(int(job[1]))))
                submitted += 1
            if not pending:
                return
            attempt, ref = pending.popleft()
            yield attempt, ray.get(ref)

    def close(self) -> None:
        """Stop the actors (a replay in progress is abandoned; idempotent)."""
        for actor in self._actors:
            ray.kill(actor)
        self._actors = []
