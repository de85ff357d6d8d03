"""Takeover distillation: a state policy finishes the episodes a camera policy starts.

A camera policy trained on warped replays of one demo only ever saw the replays' states; once it
drifts it meets states no episode shows, and nothing teaches it the way back. Here the camera
policy (the *student*) drives a scene for the first ``t0`` control ticks, ``t0`` drawn per
scene, and a state policy trained on the same demos (the *teacher*, which reads the scene
vector and succeeds far more often) takes over from the state the student reached and finishes
the episode. The teacher's part -- the images, the joints and the teacher's targets from the
student's state on -- becomes a new episode when the teacher succeeds. This is DAgger's idea
(the expert labels the learner's states) in the form of HG-DAgger's takeovers, which keeps the
dataset's format: an episode is still the targets actually executed from its first frame.

Sim-only information is used at training time only: the teacher reads the scene vector, which
a robot does not have; the student still runs from cameras + joints alone.

:func:`takeover_dataset` writes a dataset folder holding the source dataset's episodes (hard
links, or copies across file systems) followed by the accepted takeover episodes, so a policy
fine-tuned on it trains on both. The folder is crash-safe and resumable as an augmentation
folder: each episode is written atomically and counted in ``meta.json`` after it lands.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from oneact_gym._io import atomic_write
from oneact_gym._outputs import writes_output
from oneact_gym.data.episodes import (
    DatasetError,
    Episode,
    append_episode,
    episode_path,
    read_meta,
    write_meta,
)

__all__ = ["TAKEOVER_SEED", "TakeoverReport", "takeover_dataset"]

#: first scene seed of the takeover scenes (the augmentation's scenes are derived from its own
#: seed, the evaluation's start at :data:`oneact_gym.tasks.EVAL_SEED` = 200000)
TAKEOVER_SEED = 300_000


@dataclass(frozen=True)
class TakeoverReport:
    """What :func:`takeover_dataset` did (times in seconds, steps in control ticks).

    Attributes:
        out: the dataset folder.
        n_source: episodes taken from the source dataset.
        n_takeover: takeover episodes in the folder now.
        new: takeover episodes written by this call.
        attempts: scenes tried by this call.
        mean_takeover_tick: mean ``t0`` of the episodes written by this call.
        wall_time_s: wall time of this call.
    """

    out: Path
    n_source: int
    n_takeover: int
    new: int
    attempts: int
    mean_takeover_tick: float
    wall_time_s: float


def _link_source(source: Path, out: Path, n: int) -> None:
    """Episodes ``0 .. n-1`` of ``source`` into ``out`` (hard links where possible)."""
    for i in range(n):
        src, dst = episode_path(source, i), episode_path(out, i)
        if dst.exists():
            continue
        try:
            os.link(src, dst)
        except OSError:  # another file system: a copy, written atomically
            atomic_write(dst, lambda tmp, src=src: shutil.copyfile(src, tmp))


def _make_env(meta: dict[str, Any], extra: Mapping[str, Any]) -> Any:
    import gymnasium as gym

    from oneact_gym.envs.controller import EVAL_K_POS
    from oneact_gym.tasks import get_task

    kwargs: dict[str, Any] = {"obs_mode": "both", "image_size": int(meta["image_size"]),
                              "k_pos": EVAL_K_POS}  # fmt: skip
    if meta.get("robot_meshes"):
        kwargs["robot_meshes"] = meta["robot_meshes"]
    kwargs.update(extra)
    env = gym.make(get_task(meta["task"]).env_id, **kwargs)
    layout = getattr(env.unwrapped, "camera_layout", None)
    if meta.get("camera_layout") is not None and layout != meta["camera_layout"]:
        env.close()
        raise DatasetError(
            "the source dataset's images were made with another camera layout than this "
            "version's cameras: augment it again"
        )
    return env


def _episode(env: Any, student: Any, teacher: Any, seed: int, t0: int, hold: int) -> Any:
    """One scene: the student drives ``t0`` ticks, the teacher the rest; the teacher's part as
    an :class:`Episode` when it succeeds, else ``None``."""
    base = env.unwrapped
    task = base.task_spec
    obs, _ = env.reset(seed=seed)
    limit = int(task.max_episode_steps)
    driven = min(t0, limit - 2)  # the student's ticks; the teacher gets at least two
    student.reset()
    for t in range(driven):
        action, _ = student.predict(obs, episode_start=np.array([t == 0]))
        obs, _, _, truncated, _ = env.step(action)
        if truncated:
            return None
    teacher.reset()
    qpos, scene, actions = [], [], []
    images: dict[str, list[np.ndarray]] = {cam: [] for cam in obs["pixels"]}
    done_at = None
    for t in range(limit - driven):
        qpos.append(np.asarray(obs["state"], np.float32))
        scene.append(task.scene_vector(base.body_positions()).astype(np.float32))
        for cam in images:
            images[cam].append(obs["pixels"][cam])
        action, _ = teacher.predict(obs, episode_start=np.array([t == 0]))
        action = np.clip(action, base.action_space.low, base.action_space.high)
        actions.append(np.asarray(action, np.float32))
        obs, _, _, truncated, info = env.step(action)
        if done_at is None and info.get("is_success"):
            done_at = t
        if done_at is not None and t - done_at >= hold:
            break
        if truncated:
            break
    if done_at is None or len(actions) < 2:
        return None
    return Episode(
        qpos=np.stack(qpos), action=np.stack(actions), scene=np.stack(scene),
        images={cam: np.stack(v) for cam, v in images.items()},
        attrs={"task": task.name, "seed": int(seed), "success": True, "takeover_tick": int(t0),
               "source": "takeover", "control_period_s": float(base.control_period_s)},
    )  # fmt: skip


def _open_folder(
    source: Path, out: Path, meta: dict[str, Any], want: dict[str, Any]
) -> dict[str, Any]:
    """``out``'s meta: read back when it holds a takeover dataset of ``want``'s settings (else
    refused), or made with the source's episodes linked in."""
    out.mkdir(parents=True, exist_ok=True)
    if (out / "meta.json").is_file():
        mine = read_meta(out)
        if mine.get("takeover", {}).get("settings") != want:
            raise DatasetError(f"{out}: holds another dataset; choose a new folder")
        return mine
    mine = {**meta, "takeover": {"settings": want, "attempts": 0},
            "n_episodes": int(want["n_source"])}  # fmt: skip
    _link_source(source, out, int(want["n_source"]))
    write_meta(out, mine)
    return mine


@writes_output("out")
def takeover_dataset(
    source: str | os.PathLike,
    out: str | os.PathLike,
    student: Any,
    teacher: Any,
    n_episodes: int = 100,
    *,
    seed: int = 0,
    mode: str = "none",
    max_takeover_tick: int | None = None,
    hold_steps: int = 5,
    max_attempts: int | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    progress_bar: bool = False,
) -> TakeoverReport:
    """Write ``source``'s episodes plus ``n_episodes`` takeover episodes into ``out``.

    Args:
        source: a camera dataset folder (``oneact-gym augment --obs pixels`` or ``both``): its
            episodes are linked in first, and its task, image size and camera layout are the
            takeover scenes'.
        out: the new dataset folder (resumed when it holds a takeover dataset of ``source``).
        student: the camera chunk policy that starts each scene (``predict_chunk`` on the
            env's observation; run under execution ``mode``).
        teacher: the state chunk policy that takes over and finishes (same ``mode``).
        n_episodes: takeover episodes wanted in ``out``.
        seed: seed of the scenes (``TAKEOVER_SEED + 100000 * seed + attempt``) and of each
            scene's takeover tick.
        mode: the execution mode both policies run under (default plain chunking).
        max_takeover_tick: the largest ``t0`` [control ticks] (default the task's
            ``record_steps``, the demo's length); ``t0`` is drawn uniformly in ``0 ..`` it.
        hold_steps: ticks the teacher's episode goes on after the first success tick.
        max_attempts: scenes to try at most (default ``5 * n_episodes``).
        env_kwargs: ``gym.make`` arguments over the evaluation env's (``obs_mode="both"``,
            the source's image size, the evaluation gain).
        progress_bar: show a tqdm bar.
    """
    from oneact_gym._progress import progress
    from oneact_gym.execution.registry import make_executor
    from oneact_gym.tasks import get_task

    t_start = time.perf_counter()
    source, out = Path(source), Path(out)
    meta = read_meta(source)
    if not meta.get("cameras"):
        raise DatasetError(
            f"{source}: a takeover dataset needs camera images (augment --obs pixels)"
        )
    n_source = int(meta["n_episodes"])
    want = {"source": str(source.resolve()), "n_source": n_source, "seed": int(seed),
            "mode": mode, "hold_steps": int(hold_steps)}  # fmt: skip
    mine = _open_folder(source, out, meta, want)
    have = int(mine["n_episodes"]) - n_source
    task = get_task(meta["task"])
    top = int(task.record_steps if max_takeover_tick is None else max_takeover_tick)
    limit = 5 * n_episodes if max_attempts is None else int(max_attempts)
    env = _make_env(meta, dict(env_kwargs or {}))
    s_exec, t_exec = make_executor(mode, student), make_executor(mode, teacher)
    bar = None
    if progress_bar:
        bar = progress(total=n_episodes, initial=have, desc="takeover", unit="ep")
    new, ticks, attempt = 0, [], int(mine["takeover"]["attempts"])
    first = attempt
    try:
        while have + new < n_episodes and attempt < limit:
            scene_seed = TAKEOVER_SEED + 100_000 * int(seed) + attempt
            t0 = int(np.random.default_rng([int(seed), attempt]).integers(0, top + 1))
            ep = _episode(env, s_exec, t_exec, scene_seed, t0, hold_steps)
            attempt += 1
            mine["takeover"]["attempts"] = attempt
            if ep is not None:
                append_episode(out, mine, ep)  # index n_source + have + new
                new += 1
                ticks.append(t0)
                if bar is not None:
                    bar.update(1)
        write_meta(out, mine)
    finally:
        env.close()
        if bar is not None:
            bar.close()
    return TakeoverReport(
        out=out, n_source=n_source, n_takeover=have + new, new=new, attempts=attempt - first,
        mean_takeover_tick=float(np.mean(ticks)) if ticks else float("nan"),
        wall_time_s=time.perf_counter() - t_start,
    )  # fmt: skip
