"""The model card of a saved policy: ``README.md`` in the Hugging Face model-card format.

Every policy folder gets one when it is saved (:func:`~oneact_gym.policies.serialization.
write_policy_folder`), written from ``policy.json``: the task, the inputs, the preset's network
sizes, the training steps and seed, the versions. The commands that know more add it:
``oneact-gym train`` the dataset, ``oneact-gym run`` the dataset and the success of every
execution mode with its 95 % Wilson interval. Each card names the command that made it, so a
folder can be uploaded to the Hub as it is (``huggingface-cli upload USER/NAME FOLDER``).
"""

from __future__ import annotations

import os
import shlex
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["MODEL_CARD_FILE", "command_line", "render_model_card", "write_model_card"]

MODEL_CARD_FILE = "README.md"


def command_line() -> str:
    """This process's command, as a user would type it (``oneact-gym run --task push``)."""
    argv = list(sys.argv)
    if not argv or not argv[0]:
        return "python (interactive)"
    head = Path(argv[0]).name
    if head in ("oneact-gym", "__main__.py") or head.startswith("oneact-gym"):
        return shlex.join(["oneact-gym", *argv[1:]])
    return shlex.join(["python", *argv])


def _inputs(record: Mapping[str, Any]) -> str:
    cfg = record.get("config") or {}
    parts = ["state (EE xyz + finger width)"]
    if cfg.get("use_scene"):
        parts.append("scene vector (object and goal positions; sim only)")
    cams = cfg.get("cameras") or []
    if cams:
        size = cfg.get("image_size") or ["?", "?"]
        parts.append(f"cameras {', '.join(cams)} ({size[0]}x{size[1]} px)")
    return " + ".join(parts)


def render_model_card(
    record: Mapping[str, Any],
    *,
    data: str | None = None,
    results: Mapping[str, Mapping[str, Any]] | None = None,
    command: str | None = None,
) -> str:
    """The card's Markdown (YAML front matter + sections) for a ``policy.json`` record.

    Args:
        record: the saved ``policy.json`` contents.
        data: what the policy was trained on, in words (``None``: not known here).
        results: execution mode -> ``{"success_rate", "ci95", "n_episodes"}`` (``run``'s).
        command: the command that made it (default: this process's).
    """
    cfg = record.get("config") or {}
    task = record.get("task") or "unknown"
    versions = record.get("versions") or {}
    command = command or command_line()
    lines = [
        "---",
        "library_name: oneact-gym",
        "pipeline_tag: robotics",
        "tags:",
        *[f"- {t}" for t in ("robotics", "imitation-learning", "act", "oneact-gym", task)],
        "---",
        "",
        f"# ACT policy for `{task}` (oneact-gym)",
        "",
        "An Action Chunking Transformer trained from one demonstration with "
        "[oneact-gym](https://pypi.org/project/oneact-gym/): the demo is warped and replayed "
        "into a dataset, ACT predicts chunks of absolute end-effector targets.",
        "",
        "## Model",
        "",
        f"- task: `{task}`",
        f"- inputs: {_inputs(record)}",
        f"- output: chunks of {cfg.get('chunk_size', '?')} targets `[x, y, z, width]` [m]",
        f"- network: hidden {cfg.get('hidden_dim', '?')}, {cfg.get('n_encoder_layers', '?')} "
        f"encoder / {cfg.get('n_decoder_layers', '?')} decoder layers, batch "
        f"{cfg.get('batch_size', '?')}, learning rate {cfg.get('lr', '?')}",
        f"- trained: {record.get('trained_steps', '?')} steps, seed {record.get('seed', '?')}",
        f"- data: {data or 'not recorded with the folder'}",
        f"- versions: oneact-gym {versions.get('oneact_gym', '?')}, "
        f"torch {versions.get('torch', '?')}",
        "",
    ]
    if results:
        lines += [
            "## Success (execution modes, 95 % Wilson interval)",
            "",
            "| mode | success [%] | 95 % interval | episodes |",
            "|---|---|---|---|",
        ]
        for mode, r in results.items():
            lo, hi = r.get("ci95", (float("nan"), float("nan")))
            lines.append(
                f"| {mode} | {100 * r['success_rate']:.1f} | [{100 * lo:.1f}, {100 * hi:.1f}] "
                f"| {r.get('n_episodes', '?')} |"
            )
        lines.append("")
    lines += [
        "## Made with",
        "",
        "```bash",
        command,
        "```",
        "",
        "## Use",
        "",
        "```python",
        "from oneact_gym.policies import ActionChunkPolicy",
        "from oneact_gym.wrappers import TemporalEnsembleWrapper",
        "",
        'policy = ActionChunkPolicy.load("THIS_FOLDER")',
        'agent = TemporalEnsembleWrapper(policy, mode="none")  # action, _ = agent.predict(obs)',
        "```",
        "",
    ]
    return "\n".join(lines)


def write_model_card(folder: str | os.PathLike, **kwargs: Any) -> Path:
    """(Re)write ``folder/README.md`` from ``folder/policy.json`` (see
    :func:`render_model_card` for ``kwargs``); atomic. Returns the card's path."""
    import json

    from oneact_gym._io import atomic_write_text

    folder = Path(folder)
    record = json.loads((folder / "policy.json").read_text())  # serialization.CONFIG_FILE
    path = folder / MODEL_CARD_FILE
    atomic_write_text(path, render_model_card(record, **kwargs))
    return path
