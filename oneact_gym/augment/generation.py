"""Dataset generation: replays in attempt order, written crash-safely, resumable, any workers.

:func:`generate_dataset` is the loop behind :meth:`DemoAugmentationEnv.generate
<oneact_gym.wrappers.DemoAugmentationEnv.generate>`. It takes any ``replay(scene_seed) ->
(accepted, final_error_m, episode)`` callable (or, for worker processes, an env spec whose env
has that method), so it knows nothing of warps or demonstrations:

* attempt ``i`` replays the scene seed :func:`attempt_seed` ``(seed, i)`` and results are taken
  in attempt order, so the accepted set depends on ``seed`` only, not on ``workers`` or resumes;
* each accepted episode is written atomically as ``episode_<k>.hdf5`` and ``meta.json`` is
  rewritten after it (:mod:`oneact_gym.data.episodes`);
* a rerun first checks the folder was made with the same settings (:func:`check_dataset_matches`,
  read-only, also what ``run`` calls before any work), then resumes after the last valid episode
  (:func:`find_resume_point`): temporaries, the first unreadable or corrupt episode and everything
  after it are removed and regenerated, identically, since the scenes depend on the seed alone.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from oneact_gym._io import stale_temps
from oneact_gym._outputs import output_lock
from oneact_gym.augment.replay_pool import ReplayPool, refuse_inside_worker
from oneact_gym.data.episodes import (
    DatasetError,
    Episode,
    EpisodeDamaged,
    EpisodeTooNew,
    EpisodeUnavailable,
    append_episode,
    list_episodes,
    read_episode,
    read_meta,
    write_meta,
)

if TYPE_CHECKING:
    from gymnasium.envs.registration import EnvSpec

__all__ = [
    "IDENTITY_KEYS",
    "AugmentationReport",
    "ResumePoint",
    "attempt_seed",
    "check_counts",
    "check_dataset_matches",
    "find_resume_point",
    "generate_dataset",
]

#: ``meta.json`` keys that must match for a folder to be resumed or reused: a dataset made with
#: other values holds other episodes
IDENTITY_KEYS = (
    "task",
    "obs_mode",
    "cameras",
    "image_size",
    "robot_meshes",
    "camera_layout",
    "replay_steps",
    "record_threshold_m",
    "blend_steps",
    "seed",
    "demo_hash",
)

#: what a replay returns: (accepted, largest final object-goal distance [m], the episode)
Replayed = tuple[bool, float, Episode]


def attempt_seed(seed: int, attempt: int) -> int:
    """Scene seed of replay ``attempt`` of a run seeded with ``seed``.

    Derived from both numbers alone, so which scenes are tried (and therefore which episodes
    are accepted) does not depend on the number of workers or on resuming.
    """
    return int(np.random.SeedSequence([int(seed), int(attempt)]).generate_state(1)[0])


@dataclass(frozen=True)
class AugmentationReport:
    """What one :meth:`DemoAugmentationEnv.generate` call did.

    Attributes:
        out_dir: dataset folder.
        n_episodes: valid episodes in the folder at the end.
        accepted: episodes accepted by this call.
        attempts: replays tried by this call.
        acceptance_rate: ``accepted / attempts`` of this call (NaN if nothing was tried).
        wall_time_s: wall time of this call [s].
        seconds_per_accepted: ``wall_time_s / accepted`` [s] (NaN if nothing was accepted).
        workers: worker processes used.
        resumed_from: valid episodes that were already in the folder.
    """

    out_dir: str
    n_episodes: int
    accepted: int
    attempts: int
    acceptance_rate: float
    wall_time_s: float
    seconds_per_accepted: float
    workers: int
    resumed_from: int

    def summary(self) -> str:
        """One line for logs and the CLI."""
        from oneact_gym._text import plural

        return (
            f"{plural(self.n_episodes, 'episode')} in {self.out_dir} ({self.accepted} new of "
            f"{plural(self.attempts, 'replay')}, acceptance {100 * self.acceptance_rate:.1f} %, "
            f"{self.seconds_per_accepted:.2f} s per accepted demo, "
            f"{plural(self.workers, 'worker')}, {self.wall_time_s:.1f} s)"
        )


def check_counts(n_success: int, workers: int) -> None:
    """Raise ``ValueError`` unless ``n_success >= 1`` episode and ``workers >= 1``."""
    if n_success < 1:
        raise ValueError(f"n_success must be >= 1 episode, got {n_success}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")


def check_dataset_matches(out_dir: str | os.PathLike, meta: Mapping[str, Any]) -> None:
    """Check that ``out_dir`` is empty, missing, or a dataset made with the settings of ``meta``.

    Reads only; changes nothing. ``meta`` needs the :data:`IDENTITY_KEYS` (the dict that
    :meth:`DemoAugmentationEnv.dataset_meta` returns has them all).

    Raises:
        DatasetError: ``out_dir`` is a file, holds episodes without ``meta.json``, or was made
            with another value of an identity key (the message names the key and both values).
        ValueError: ``meta`` lacks identity keys.
    """
    missing = [k for k in IDENTITY_KEYS if k not in meta]
    if missing:
        raise ValueError(f"meta lacks the dataset identity keys {missing}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out}: is a file, not a dataset folder; choose another output folder")
    if not (out / "meta.json").exists():
        if out.is_dir() and any(out.glob("episode_*.hdf5")):
            raise DatasetError(f"{out}: has episode files but no meta.json; use a new folder")
        return
    old = read_meta(out)
    for key in IDENTITY_KEYS:
        if old.get(key) != meta[key]:
            raise DatasetError(
                f"{out}: was made with {key}={old.get(key)!r}, this run has {meta[key]!r}; "
                "rerun with the same arguments to resume, or choose a new --out folder"
            )


@dataclass(frozen=True)
class ResumePoint:
    """Where a rerun on a dataset folder continues.

    Attributes:
        n_episodes: valid episodes ``episode_0 .. episode_<n-1>`` kept.
        next_attempt: first attempt index still to replay.
        attempts: replays counted by earlier runs (``meta.json``).
        stale: files a resume removes: temporaries of stopped runs, the first episode whose
            damage the checksums prove (or that is no longer HDF5) and every episode after it
            (regenerated identically), or every episode after a missing index.
        reasons: why each of :attr:`stale` goes (one line each, printed by
            :meth:`remove_stale`).
    """

    n_episodes: int
    next_attempt: int
    attempts: int
    stale: tuple[Path, ...]
    reasons: tuple[str, ...] = ()

    def remove_stale(self, log: Callable[[str], None] | None = None) -> None:
        """Delete :attr:`stale` (files already gone are fine), saying which and why: one line
        per episode file to ``log`` (default: stderr)."""
        log = log or (lambda line: print(line, file=sys.stderr))
        reasons = self.reasons or ("",) * len(self.stale)
        for path, why in zip(self.stale, reasons, strict=True):
            path.unlink(missing_ok=True)
            if why:
                log(f"augment: removed {path}: {why}")


def find_resume_point(out_dir: str | os.PathLike) -> ResumePoint:
    """Scan ``out_dir`` (reads only) and say where a rerun continues; see :class:`ResumePoint`.

    Every episode is read in full (images included) and checked against its checksums. Only
    proven damage is redone (:class:`~oneact_gym.data.episodes.EpisodeDamaged`: a checksum
    mismatch, a file no longer readable as HDF5), with the episodes after it.

    Raises:
        DatasetError: an episode cannot be opened now (a lock, permissions), is of a newer
            format, or is invalid without proof of damage; the message names it, nothing
            is removed.
    """
    out = Path(out_dir)
    if not (out / "meta.json").exists():
        return ResumePoint(0, 0, 0, ())
    old = read_meta(out)
    stale = stale_temps(out)
    reasons = ["a temporary file of a stopped run"] * len(stale)
    files = list_episodes(out)
    have, next_attempt, why, later = 0, 0, "", ""
    for k, path in enumerate(files):
        if path.name != f"episode_{k}.hdf5":
            why = later = f"episode_{k}.hdf5 is missing, and episodes are made again in order"
            break
        try:
            ep = read_episode(path)
        except EpisodeDamaged as exc:
            why = f"damaged ({_cause(exc, path)}); it is made again"
            later = f"follows the damaged {path.name}; episodes are made again in order"
            break
        except (EpisodeUnavailable, EpisodeTooNew):
            raise
        except DatasetError as exc:
            raise DatasetError(
                f"{exc}; resuming would overwrite it, so nothing was changed: move it out of "
                f"{out} (or choose a new --out folder), then rerun"
            ) from exc
        have = k + 1
        next_attempt = int(ep.attrs.get("attempt", -1)) + 1
    for i, path in enumerate(files[have:]):
        stale.append(path)
        reasons.append(why if i == 0 else later)
    attempts = int(old.get("attempts", 0))
    return ResumePoint(have, max(next_attempt, 0), attempts, tuple(stale), tuple(reasons))


def _cause(exc: DatasetError, path: Path) -> str:
    """The message of ``exc`` without the path it starts with and the fix it ends with."""
    text = str(exc).removeprefix(f"{path}: ")
    return text.split("; the file is corrupt")[0]


def generate_dataset(
    replay: Callable[[int], Replayed],
    meta: Mapping[str, Any],
    n_success: int,
    out_dir: str | os.PathLike,
    *,
    workers: int = 1,
    worker_env_spec: EnvSpec | None = None,
    max_attempts: int | None = None,
    progress_bar: bool = True,
    desc: str = "augment",
) -> AugmentationReport:
    """Replay scenes until ``out_dir`` holds ``n_success`` accepted episodes (resuming).

    Args:
        replay: ``replay(scene_seed) -> (accepted, final_error_m, episode)`` (used with one
            worker).
        meta: the dataset's ``meta.json`` content; ``meta["seed"]`` seeds the scene sequence
            and :data:`IDENTITY_KEYS` decide whether an existing folder can be resumed.
        n_success: episodes the folder must hold at the end.
        out_dir: dataset folder (created if missing).
        workers: replay processes (Ray actors inside ``use_backend("ray")``); more than
            one needs ``worker_env_spec``.
        worker_env_spec: spec each worker rebuilds its env from (``gym.make(spec)``), whose env
            has the ``replay`` method.
        max_attempts: stop after this many replays in this call (default ``20 * needed``).
        progress_bar: show a tqdm bar.
        desc: the bar's label.

    Raises:
        DatasetError: ``out_dir`` holds a dataset made with other settings.
        ReplayWorkerError: a worker process failed to start or died (one line with the fix).
    """
    check_counts(n_success, workers)
    if workers > 1:
        if worker_env_spec is None:
            raise ValueError("workers > 1 need worker_env_spec (the spec workers rebuild from)")
        refuse_inside_worker()
    with output_lock(out_dir):  # one writer per dataset folder (re-entrant in this process)
        return _generate_locked(
            replay, meta, n_success, out_dir, workers, worker_env_spec, max_attempts,
            progress_bar, desc,
        )  # fmt: skip


def _generate_locked(
    replay: Callable[[int], Replayed],
    meta: Mapping[str, Any],
    n_success: int,
    out_dir: str | os.PathLike,
    workers: int,
    worker_env_spec: EnvSpec | None,
    max_attempts: int | None,
    progress_bar: bool,
    desc: str,
) -> AugmentationReport:
    """:func:`generate_dataset` once it holds the folder's lock."""
    out = Path(out_dir)
    t0 = time.perf_counter()
    meta = dict(meta)
    seed = int(meta["seed"])
    check_dataset_matches(out, meta)
    point = find_resume_point(out)
    have = point.n_episodes
    need = max(0, n_success - have)
    budget = int(max_attempts) if max_attempts is not None else max(20 * need, 20)
    # Workers start before any file changes: a worker that re-imports an unguarded script runs
    # this function too, and must exit before it touches the folder.
    pool = _replay_workers(worker_env_spec, workers) if need and workers > 1 else None
    bar = None
    try:
        point.remove_stale()
        meta.update(n_episodes=have, attempts=point.attempts, next_attempt=point.next_attempt)
        write_meta(out, meta)
        if not need:
            return _report(out, have, 0, 0, t0, workers)
        if progress_bar:
            from oneact_gym._progress import progress

            bar = progress(total=need, desc=desc, unit="demo")
        attempts = range(point.next_attempt, point.next_attempt + budget)
        if pool is not None:
            results = pool.imap((a, attempt_seed(seed, a)) for a in attempts)
        else:
            # a generator: no replay runs (or asks an operator) after the last accepted one
            results = ((a, replay(attempt_seed(seed, a))) for a in attempts)
        accepted, tried = _accept(results, out, meta, have, need, bar)
    finally:
        if pool is not None:
            pool.close()
        if bar is not None:
            bar.close()
    return _report(out, have + accepted, accepted, tried, t0, workers)


def _replay_workers(env_spec: EnvSpec, workers: int) -> Any:
    """The local :class:`ReplayPool`, or Ray replay actors inside ``use_backend("ray")``
    (:mod:`oneact_gym.parallel`): both yield results in attempt order."""
    from oneact_gym.parallel.backend import active

    if active() is None:
        return ReplayPool(env_spec, workers)
    from oneact_gym.augment.ray_replays import RayReplays

    return RayReplays(env_spec, workers)


def _accept(
    results: Iterator[tuple[int, Replayed]],
    out: Path,
    meta: dict[str, Any],
    have: int,
    need: int,
    bar: Any,
) -> tuple[int, int]:
    """Write accepted results in attempt order until ``need`` more; return (accepted, tried)."""
    prior_attempts = int(meta["attempts"])
    accepted = tried = 0
    try:
        for attempt, (ok, _err, episode) in results:
            tried += 1
            meta.update(attempts=prior_attempts + tried, next_attempt=attempt + 1)
            if not ok:
                continue
            attrs = {**episode.attrs, "attempt": attempt}
            episode = Episode(episode.qpos, episode.action, episode.scene, episode.images, attrs)
            append_episode(out, meta, episode)  # index have + accepted: meta counts them
            accepted += 1
            if bar is not None:
                bar.update(1)
                bar.set_postfix(acceptance=f"{100 * accepted / tried:.0f}%")
            if accepted >= need:
                break  # before the lazy replay iterator runs (and asks about) one more
    finally:
        close = getattr(results, "close", None)
        if close is not None:
            close()
    write_meta(out, meta)  # the replays rejected after the last accepted one count too
    return accepted, tried


def _report(
    out: Path, n_episodes: int, accepted: int, tried: int, t0: float, workers: int
) -> AugmentationReport:
    wall = time.perf_counter() - t0
    return AugmentationReport(
        out_dir=str(out),
        n_episodes=n_episodes,
        accepted=accepted,
        attempts=tried,
        acceptance_rate=accepted / tried if tried else float("nan"),
        wall_time_s=wall,
        seconds_per_accepted=wall / accepted if accepted else float("nan"),
        workers=int(workers),
        resumed_from=n_episodes - accepted,
    )
