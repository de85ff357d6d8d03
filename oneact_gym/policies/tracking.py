"""Experiment tracking: TensorBoard (the default) and, asked for, Weights & Biases beside it.

Every TensorBoard writer of the toolkit comes from :func:`open_writer`. Inside
:func:`wandb_tracking` (``oneact-gym train --wandb``, ``run --wandb``) that writer is a
:class:`TeeWriter`: what goes to TensorBoard -- every scalar, the hyper-parameters, the rollout
videos -- goes to the one W&B run too, through W&B's own library (the ``[wandb]`` extra;
``WANDB_MODE=offline`` keeps the run on disk, ``wandb sync`` uploads it later). TensorBoard's
separate runs (``act_1``, ``eval_none_1``, ...) become key prefixes in the W&B run
(``eval_none/eval/success_rate``); the training run's keys have none (``loss/l1``).

Rollout videos (an evaluation's ``.mp4`` files) go to TensorBoard as animated images (the
Images tab plays them; encoded with Pillow, no moviepy needed) and to W&B as ``wandb.Video``.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

__all__ = ["TeeWriter", "add_video_file", "active_wandb_run", "open_writer", "wandb_tracking"]

_ACTIVE: dict[str, Any] = {"run": None}
_INSTALL = 'pip install "oneact-gym[wandb]"'


def active_wandb_run() -> Any:
    """The W&B run of the enclosing :func:`wandb_tracking` block, or ``None``."""
    return _ACTIVE["run"]


@contextlib.contextmanager
def wandb_tracking(
    project: str, directory: str | os.PathLike, config: Mapping[str, Any] | None = None,
    name: str | None = None,
) -> Iterator[Any]:  # fmt: skip
    """One W&B run for the block; every :func:`open_writer` inside mirrors into it.

    Args:
        project: the W&B project.
        directory: where W&B keeps its files (``<directory>/wandb/``; an offline run stays there).
        config: the command's settings, logged as the run's config.
        name: the run's display name.
    """
    try:
        import wandb
    except ImportError as exc:
        raise ImportError(f"--wandb needs the wandb package ({_INSTALL})") from exc
    Path(directory).mkdir(parents=True, exist_ok=True)
    run = wandb.init(project=project, dir=str(directory), config=dict(config or {}), name=name,
                     reinit=True)  # fmt: skip
    previous, _ACTIVE["run"] = _ACTIVE["run"], run
    try:
        yield run
    finally:
        _ACTIVE["run"] = previous
        run.finish()


def _prefix(run_dir: Path, main: bool) -> str:
    """``eval_none_1`` -> ``eval_none/``; the training run (``main``) has no prefix."""
    return "" if main else re.sub(r"_\d+$", "", run_dir.name) + "/"


class TeeWriter:
    """A TensorBoard ``SummaryWriter`` whose scalars, hyper-parameters and videos also go to a
    W&B run (``prefix`` before each key)."""

    def __init__(self, writer: Any, run: Any, prefix: str = "") -> None:
        self.writer, self.run, self.prefix = writer, run, prefix

    def add_scalar(self, tag: str, value: float, step: int | None = None) -> None:
        self.writer.add_scalar(tag, value, step)
        self.run.log({self.prefix + tag: float(value)}, step=step)

    def log_hparams(self, hparams: Mapping[str, Any]) -> None:
        """The hyper-parameters TensorBoard's HPARAMS tab shows, as the W&B run's config."""
        self.run.config.update({self.prefix + k: v for k, v in hparams.items()},
                               allow_val_change=True)  # fmt: skip

    def add_video_file(self, tag: str, path: str | os.PathLike, step: int) -> None:
        _tensorboard_video(self.writer, tag, path, step)
        import wandb

        self.run.log({self.prefix + tag: wandb.Video(str(path), format="mp4")}, step=step)

    def __getattr__(self, name: str) -> Any:  # add_text, add_images, flush, close, ...
        return getattr(self.writer, name)


def open_writer(run_dir: str | os.PathLike, purge_step: int | None = None,
                main: bool = False) -> Any:  # fmt: skip
    """A TensorBoard writer for ``run_dir`` (a :class:`TeeWriter` inside
    :func:`wandb_tracking`; ``main``: the training run, whose W&B keys have no prefix)."""
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(run_dir), purge_step=purge_step)
    run = active_wandb_run()
    return writer if run is None else TeeWriter(writer, run, _prefix(Path(run_dir), main))


def add_video_file(writer: Any, tag: str, path: str | os.PathLike, step: int) -> None:
    """Log the ``.mp4`` at ``path`` as a video: TensorBoard (and W&B through a TeeWriter)."""
    if hasattr(writer, "add_video_file"):
        writer.add_video_file(tag, path, step)
    else:
        _tensorboard_video(writer, tag, path, step)


def _tensorboard_video(writer: Any, tag: str, path: str | os.PathLike, step: int,
                       max_frames: int = 50, fps: float = 25.0) -> None:  # fmt: skip
    """TensorBoard's video summary: an animated GIF image (what ``add_video`` writes, encoded
    here with Pillow from the mp4's frames, every second frame past ``max_frames``)."""
    import cv2
    from PIL import Image
    from tensorboard.compat.proto.summary_pb2 import Summary

    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(Image.fromarray(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)))
    cap.release()
    if not frames:
        return
    stride = max(1, -(-len(frames) // max_frames))
    frames = frames[::stride]
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:],
                   duration=int(1000 * stride / fps), loop=0)  # fmt: skip
    w, h = frames[0].size
    image = Summary.Image(height=h, width=w, colorspace=3, encoded_image_string=buf.getvalue())
    writer._get_file_writer().add_summary(
        Summary(value=[Summary.Value(tag=tag, image=image)]), step
    )
