"""Model cards (issue 27, 4): every saved policy folder and every `train --out` folder has a
README.md in the Hugging Face model-card format, naming the task, data, steps and command."""

from __future__ import annotations

import subprocess
import sys

from oneact_gym.policies import ActionChunkPolicy
from oneact_gym.policies.model_card import command_line, render_model_card
from oneact_gym.policies.synthetic import write_synthetic_dataset

TINY = ["--set", "hidden_dim=32", "n_heads=2", "dim_feedforward=64", "chunk_size=8"]


def _front_matter(card: str) -> dict[str, list[str] | str]:
    """The YAML front matter's keys (the subset the Hub reads), parsed by hand."""
    assert card.startswith("---\n")
    head = card.split("---\n")[1]
    out: dict[str, list[str] | str] = {}
    key = ""
    for line in head.splitlines():
        if line.startswith("- "):
            out.setdefault(key, [])
            out[key].append(line[2:])  # type: ignore[union-attr]
        else:
            key, _, value = line.partition(":")
            if value.strip():
                out[key] = value.strip()
    return out


def test_a_saved_policy_folder_has_a_model_card(tmp_path):
    data = write_synthetic_dataset(tmp_path / "data", n_episodes=4, length=12)
    policy = ActionChunkPolicy.from_dataset(data, preset="cpu", hidden_dim=32, n_heads=2,
                                            dim_feedforward=64, chunk_size=8)  # fmt: skip
    folder = policy.save(tmp_path / "p")
    assert sorted(p.name for p in folder.iterdir()) == ["README.md", "policy.json", "weights.pt"]
    card = (folder / "README.md").read_text()
    meta = _front_matter(card)
    assert meta["library_name"] == "oneact-gym" and meta["pipeline_tag"] == "robotics"
    assert "push" in meta["tags"] and "imitation-learning" in meta["tags"]
    assert "- output: chunks of 8 targets" in card and "ActionChunkPolicy.load" in card
    policy.save(folder)  # a second save replaces the folder whole, card included
    assert sorted(p.name for p in folder.iterdir()) == ["README.md", "policy.json", "weights.pt"]
    ActionChunkPolicy.load(folder)  # the card does not disturb loading


def test_train_out_has_model_cards_with_the_data_and_the_command(tmp_path):
    data = write_synthetic_dataset(tmp_path / "data", n_episodes=4, length=12)
    out = tmp_path / "m"
    argv = ["train", "--data", str(data), "--out", str(out), "--steps", "3", "--no-progress",
            "--no-tensorboard", *TINY]  # fmt: skip
    r = subprocess.run([sys.executable, "-m", "oneact_gym", *argv], capture_output=True,
                       text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    for card_path in (out / "README.md", out / "best" / "README.md", out / "final" / "README.md"):
        card = card_path.read_text()
        assert f"- data: 4 episodes of `{data}` (push task" in card, card
        assert f"oneact-gym train --data {data} --out {out}" in card
        assert "- trained: 3 steps, seed 0" in card


def test_results_table_and_command():
    record = {"task": "stack", "config": {"cameras": ["wrist", "iso"], "image_size": [96, 96]},
              "trained_steps": 12000, "seed": 1, "versions": {}}  # fmt: skip
    card = render_model_card(
        record, results={"none": {"success_rate": 0.43, "ci95": [0.34, 0.53], "n_episodes": 100}},
        command="oneact-gym run --task stack --obs pixels",
    )  # fmt: skip
    assert "| none | 43.0 | [34.0, 53.0] | 100 |" in card
    assert "cameras wrist, iso (96x96 px)" in card and "scene vector" not in card
    assert "oneact-gym run --task stack --obs pixels" in card
    assert command_line()  # this process's command, never empty
