"""The command line: summaries, one-line errors, validate, the error path, --help."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from oneact_gym.cli import COMMANDS, build_parser, describe_error, invoke, is_user_error, main
from oneact_gym.policies.synthetic import write_synthetic_dataset

TINY_SET = ["--set", "hidden_dim=32", "n_heads=2", "dim_feedforward=64", "chunk_size=8"]
"""ACTConfig overrides for a model that trains in seconds."""


def _cli(*args, timeout=300, module="oneact_gym.cli"):
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _one_line_error(capsys, argv) -> str:
    """Run ``oneact-gym argv`` in-process; assert exit 2 with one stderr line, return it."""
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's errors exit from parse_args
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"oneact-gym {argv[0]}") and ": error: " in lines[0], lines[0]
    return lines[0]


def test_help_lists_commands():
    r = _cli("--help")
    assert r.returncode == 0
    for cmd in ("augment", "validate"):
        assert cmd in r.stdout


def test_augment_summary_line(tmp_path):
    r = _cli("augment", "--task", "push", "--demos", "2", "--out", str(tmp_path), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "2 episodes in" in r.stdout and "acceptance" in r.stdout
    r = _cli("validate", str(tmp_path))
    assert r.returncode == 0 and "ok: 2 valid episodes" in r.stdout


def test_bad_demo_file_is_one_line_without_traceback(tmp_path):
    bad = tmp_path / "demo.json"
    bad.write_text(json.dumps({"format": "oneact-gym-demo", "version": 1, "task": "push"}))
    r = _cli(
        "augment",
        "--task",
        "push",
        "--demos",
        "2",
        "--out",
        str(tmp_path / "o"),
        "--demo",
        str(bad),
    )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "demo.json" in r.stderr
    r = _cli(
        "augment",
        "--task",
        "push",
        "--out",
        str(tmp_path / "o"),
        "--demo",
        str(tmp_path / "none.json"),
    )
    assert r.returncode == 2 and "no such file" in r.stderr
    r = _cli(
        "augment",
        "--task",
        "stack",
        "--demos",
        "1",
        "--out",
        str(tmp_path / "o2"),
        "--demo",
        "oneact_gym/demo/bundled/push.json",
    )
    assert r.returncode == 2 and "task" in r.stderr


def test_bad_arguments_exit_nonzero():
    r = _cli("augment", "--task", "fold", "--out", "x")
    assert r.returncode == 2 and "unknown task 'fold'" in r.stderr and "--import MODULE" in r.stderr
    r = _cli("augment", "--task", "push", "--demos", "0", "--out", "x")
    assert r.returncode == 2


def test_validate_names_the_broken_file(push_dataset, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(push_dataset, ds)
    with h5py.File(ds / "episode_3.hdf5", "a") as f:
        del f["action"]
    r = _cli("validate", str(ds))
    assert r.returncode == 1
    assert "episode_3.hdf5" in r.stderr and "/action" in r.stderr
    (ds / "episode_2.hdf5").write_bytes(b"not hdf5")
    r = _cli("validate", str(ds))
    assert r.returncode == 1 and "episode_2.hdf5" in r.stderr
    r = _cli("validate", str(tmp_path / "nothing"))
    assert r.returncode == 1 and "meta.json" in r.stderr


def test_validate_says_one_episode_in_the_singular(push_dataset, tmp_path, capsys):
    ds = tmp_path / "ds"
    shutil.copytree(push_dataset, ds)
    for p in sorted(ds.glob("episode_*.hdf5"))[1:]:
        p.unlink()
    meta = json.loads((ds / "meta.json").read_text())
    (ds / "meta.json").write_text(json.dumps({**meta, "n_episodes": 1}))
    assert main(["validate", str(ds)]) == 0
    assert f"ok: 1 valid episode in {ds}" in capsys.readouterr().out


# ---------------------------------------------------------------------- entry points, --help
def test_python_dash_m_oneact_gym_is_the_script():
    from oneact_gym._version import __version__

    for module in ("oneact_gym", "oneact_gym.cli"):
        r = _cli("--version", module=module, timeout=120)
        assert r.returncode == 0 and r.stdout.strip() == f"oneact-gym {__version__}"
    a, b = _cli("train", "--help", module="oneact_gym"), _cli("train", "--help")
    assert a.returncode == b.returncode == 0 and a.stdout == b.stdout
    assert a.stdout.startswith("usage: oneact-gym train")


def test_help_imports_neither_torch_nor_pybullet():
    code = (
        "import sys\n"
        "from oneact_gym.cli import COMMANDS, main\n"
        "for argv in [['--help']] + [[c, '--help'] for c in COMMANDS]:\n"
        "    try:\n"
        "        main(argv)\n"
        "    except SystemExit:\n"
        "        pass\n"
        "print([m for m in ('torch', 'pybullet', 'h5py') if m in sys.modules], file=sys.stderr)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stderr.strip().splitlines()[-1] == "[]"


def test_help_lists_commands_in_workflow_order(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    positions = [out.index(f"    {name}  ") for name in COMMANDS]
    assert positions == sorted(positions)
    workflow = ["record", "demo", "augment", "validate", "export", "train", "run", "eval"]
    workflow += ["bench", "hardware"]
    assert list(COMMANDS) == workflow


def _all_parsers():
    """(label, parser) for every command and sub-action, each built with its arguments."""
    out = []
    for name in COMMANDS:
        root = build_parser(name)
        sub = next(a for a in root._actions if isinstance(a, argparse._SubParsersAction))
        stack = [(name, sub.choices[name])]
        while stack:
            label, p = stack.pop()
            out.append((label, p))
            for a in p._actions:
                if isinstance(a, argparse._SubParsersAction):
                    stack += [(f"{label} {k}", v) for k, v in a.choices.items()]
    return out


def test_every_option_has_help_text_and_its_default_is_shown():
    for label, parser in _all_parsers():
        text = parser.format_help()
        for action in parser._actions:
            if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            name = action.option_strings[-1] if action.option_strings else action.dest
            assert action.help, f"{label} {name} has no help text"
            shown = action.default not in (None, False, [], argparse.SUPPRESS)
            if shown and action.option_strings:
                assert f"(default: {action.default})" in " ".join(text.split()), (label, name)


def test_choices_come_from_the_registry(monkeypatch):
    from oneact_gym.cli.bench import BUDGET_CHOICES
    from oneact_gym.experiments.bench.grid import BUDGETS
    from oneact_gym.tasks import EVAL_SEED, TASKS

    assert BUDGET_CHOICES == tuple(BUDGETS)
    wipe = dataclasses.replace(TASKS["push"], name="wipe", env_id="OneAct/Wipe-v0")
    monkeypatch.setitem(TASKS, "wipe", wipe)
    args = build_parser("augment").parse_args(["augment", "--task", "wipe", "--out", "x"])
    assert args.task == "wipe"
    args = build_parser("run").parse_args(["run", "--task", "Pick-And-Place"])
    assert args.task == "pick_and_place" and args.eval_seed == EVAL_SEED
    args = build_parser("bench").parse_args(["bench", "--tasks", "wipe,stack"])
    assert args.tasks == ("wipe", "stack")


# ---------------------------------------------------------------------- one-line errors
@pytest.mark.parametrize("command", ["augment", "run", "train", "bench"])
def test_out_that_is_a_file_or_under_a_file_is_one_line(command, tmp_path, capsys):
    data = tmp_path / "data"
    data.mkdir()
    afile = tmp_path / "afile"
    afile.write_text("keep me")
    extra = {"augment": ["--task", "push"], "train": ["--data", str(data)]}.get(command, [])
    line = _one_line_error(capsys, [command, *extra, "--out", str(afile)])
    assert "--out" in line and "is a file" in line and "choose" in line
    line = _one_line_error(capsys, [command, *extra, "--out", str(afile / "sub")])
    assert "--out" in line and "under" in line
    assert afile.read_text() == "keep me"


@pytest.mark.parametrize("command", ["augment", "run", "train", "bench"])
def test_read_only_out_folder_is_one_line(command, tmp_path, capsys, monkeypatch):
    locked = tmp_path / "locked"
    locked.mkdir()
    data = tmp_path / "data"
    data.mkdir()
    real_access = os.access

    def access(path, mode, **kw):  # root writes anywhere: deny this folder as chmod would
        if Path(path).absolute() == locked and mode & os.W_OK:
            return False
        return real_access(path, mode, **kw)

    monkeypatch.setattr(os, "access", access)
    extra = {"augment": ["--task", "push"], "train": ["--data", str(data)]}.get(command, [])
    line = _one_line_error(capsys, [command, *extra, "--out", str(locked / "new")])
    assert "not writable" in line and str(locked) in line
    assert list(locked.iterdir()) == []


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["run", "--device", "tpu"], "--device"),
        (["train", "--data", ".", "--out", "o", "--device", "tpu"], "--device"),
        (["run", "--device", "cuda:99"], "--device"),
        (["run", "--eval-seed", "-1"], "--eval-seed"),
        (["run", "--seed", "-1"], "--seed"),
        (["augment", "--task", "push", "--out", "o", "--seed", "-1"], "--seed"),
        (["run", "--image-size", "0"], "--image-size"),
        (["augment", "--task", "push", "--out", "o", "--image-size", "0"], "--image-size"),
        (["run", "--videos", "-1"], "--videos"),
        (["run", "--episodes", "0"], "--episodes"),
        (["run", "--steps", "x"], "--steps"),
        (["augment", "--task", "push", "--out", "o", "--threshold", "nan"], "--threshold"),
        (["train", "--data", ".", "--out", "o", "--lr", "-1"], "--lr"),
        (["train", "--data", ".", "--out", "o", "--val-fraction", "1"], "--val-fraction"),
        (["train", "--data", ".", "--out", "o", "--steps", "0"], "--steps"),
        (["train", "--data", ".", "--out", "o", "--batch-size", "0"], "--batch-size"),
        (["bench", "--tasks", "fold"], "--tasks"),
        (["bench", "--demos", "0,25"], "--demos"),
        (["bench", "--seeds", "-1"], "--seeds"),
        (["bench", "--baselines", "gail"], "--baselines"),
        (["bench", "--cutoffs", "0"], "--cutoffs"),
        (["hardware", "check", "--config", "x.toml", "--seconds", "-1"], "--seconds"),
    ],
)
def test_bad_values_are_one_line_naming_the_flag(argv, flag, capsys):
    line = _one_line_error(capsys, argv)
    assert flag in line


def test_set_keys_are_checked_before_work(tmp_path, capsys):
    line = _one_line_error(capsys, ["run", "--set", "hiden_dim=3", "--out", str(tmp_path / "o")])
    assert "hiden_dim" in line and "hidden_dim" in line
    line = _one_line_error(capsys, ["run", "--set", "cameras=[]", "--out", str(tmp_path / "o")])
    assert "--obs" in line
    line = _one_line_error(capsys, ["run", "--set", "nokey", "--out", str(tmp_path / "o")])
    assert "KEY=VALUE" in line
    line = _one_line_error(capsys, ["run", "--set", "dropout=x", "--out", str(tmp_path / "o")])
    assert "dropout" in line and "expected a number" in line
    argv = ["train", "--data", str(tmp_path), "--out", str(tmp_path / "o")]
    line = _one_line_error(capsys, [*argv, "--set", "pretrained_backbone=maybe"])
    assert "expected true or false" in line
    assert "--lr" in _one_line_error(capsys, [*argv, "--set", "lr=0.1"])
    assert not (tmp_path / "o").exists()


def test_run_modes_are_checked_before_work(tmp_path, capsys):
    line = _one_line_error(capsys, ["run", "--modes", "none,bogus", "--out", str(tmp_path / "o")])
    assert "--modes" in line and "adaptive+reset" in line
    assert not (tmp_path / "o").exists()


def test_hardware_config_problems_are_one_line(tmp_path, capsys):
    assert "hardware check" in _one_line_error(capsys, ["hardware"])
    line = _one_line_error(capsys, ["hardware", "check", "--config", str(tmp_path)])
    assert "is a folder" in line
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot\n")
    assert "bad.toml" in _one_line_error(capsys, ["hardware", "check", "--config", str(bad)])


def test_pretrained_weights_error_names_a_flag_run_and_train_accept(monkeypatch):
    import re
    import urllib.error

    import torchvision

    from oneact_gym.policies.act import PretrainedWeightsError, _resnet18_trunk

    def offline(*args, **kwargs):
        raise urllib.error.URLError("no network")

    monkeypatch.setattr(torchvision.models, "resnet18", offline)
    with pytest.raises(PretrainedWeightsError) as info:
        _resnet18_trunk(pretrained=True)
    flag = re.search(r"CLI: (--set \S+)\)", str(info.value)).group(1).split()
    from oneact_gym.cli._args import act_overrides

    for command in ("run", "train"):
        extra = ["--data", ".", "--out", "o"] if command == "train" else []
        args = build_parser(command).parse_args([command, *extra, *flag])
        assert act_overrides(args.set, reserved={}) == {"pretrained_backbone": False}


def test_run_passes_set_overrides_to_the_pipeline(monkeypatch, tmp_path, capsys):
    import oneact_gym.experiments.run as pipeline

    seen = {}

    def fake_run(cfg):
        seen["cfg"] = cfg
        return {"task": cfg.task, "n_demos": cfg.n_demos, "modes": {}, "wall_time_s": 0.0}

    monkeypatch.setattr(pipeline, "run_pipeline", fake_run)
    monkeypatch.setattr(pipeline, "summary_line", lambda payload: "summary")
    monkeypatch.setattr(pipeline, "set_torch_threads", lambda threads, device: None)
    out = tmp_path / "o"
    argv = ["run", "--obs", "pixels", "--set", "pretrained_backbone=false", "--out", str(out)]
    assert main(argv) == 0
    assert seen["cfg"].act_overrides == {"pretrained_backbone": False}


# ---------------------------------------------------------------------- train
@pytest.fixture()
def tiny_data(tmp_path):
    return write_synthetic_dataset(tmp_path / "data", n_episodes=4, length=12)


def test_train_resume_without_checkpoint_is_refused(tiny_data, tmp_path, capsys):
    out = tmp_path / "model"
    base = ["train", "--data", str(tiny_data), "--out", str(out), "--no-progress"]
    line = _one_line_error(capsys, [*base, "--resume", "--steps", "4"])
    assert "no checkpoint" in line and "drop --resume" in line
    assert not out.exists()  # nothing started over, nothing written
    line = _one_line_error(capsys, [*base, "--resume"])
    assert "no checkpoint" in line and not out.exists()


@pytest.mark.parametrize(
    "extra",
    [
        ["--preset", "paper"],
        ["--seed", "3"],
        ["--lr", "1e-3"],
        ["--val-fraction", "0.5"],
        ["--set", "hidden_dim=64"],
    ],
)
def test_train_resume_refuses_options_the_checkpoint_overrides(extra, tiny_data, tmp_path, capsys):
    out = tmp_path / "model"
    first = ["train", "--data", str(tiny_data), "--out", str(out), "--steps", "2", *TINY_SET]
    assert main([*first, "--no-progress", "--no-tensorboard"]) == 0
    capsys.readouterr()
    argv = ["train", "--data", str(tiny_data), "--out", str(out), "--resume", "--steps", "4"]
    line = _one_line_error(capsys, [*argv, *TINY_SET, *extra])
    assert "--resume continues with the checkpoint's" in line and extra[0] in line


def test_train_non_finite_loss_is_one_line(tiny_data, tmp_path, capsys):
    out = tmp_path / "model"
    argv = ["train", "--data", str(tiny_data), "--out", str(out), "--lr", "1e9", "--steps", "50"]
    line = _one_line_error(capsys, [*argv, "--no-progress", "--no-tensorboard", *TINY_SET])
    assert "non-finite loss" in line and "lr" in line


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty"])
def test_train_resume_of_a_corrupt_checkpoint_is_one_line(damage, tiny_data, tmp_path, capsys):
    from oneact_gym.policies import ActionChunkPolicy

    out = tmp_path / "model"
    policy = ActionChunkPolicy.from_dataset(
        tiny_data, device="cpu", hidden_dim=32, n_heads=2, dim_feedforward=64, chunk_size=8
    )
    policy.learn(tiny_data, 2, out_dir=out, progress_bar=False, tensorboard_log=None)
    for ckpt in (out / "checkpoints").glob("*.pt"):  # every copy, so no fallback can succeed
        data = ckpt.read_bytes()
        ckpt.write_bytes(
            {"truncated": data[: len(data) // 2], "garbage": b"x" * 64}.get(damage, b"")
        )
    argv = ["train", "--data", str(tiny_data), "--out", str(out), "--resume", "--steps", "4"]
    line = _one_line_error(capsys, [*argv, "--no-progress", "--no-tensorboard"])
    assert "checkpoint" in line and ".pt" in line


def test_train_without_a_dataset_is_one_line(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    argv = ["train", "--data", str(tmp_path / "empty"), "--out", str(tmp_path / "m")]
    assert str(tmp_path / "empty") in _one_line_error(capsys, argv)


# ---------------------------------------------------------------------- the error path
def _invoke(fn, debug=False):
    return invoke("oneact-gym test", fn, argparse.Namespace(), debug=debug, resume="do X")


def test_error_path_classifies_errors(capsys):
    from oneact_gym.envs.backends.safety import SafetyLayer, SafetyLimits

    layer = SafetyLayer(SafetyLimits(), period_s=0.04)
    try:  # a RuntimeError our code raises on purpose: the user's to fix
        layer.filter(np.zeros(3), 0.04, np.zeros(3))
    except RuntimeError as exc:
        assert is_user_error(exc)
    for exc in (ValueError("v"), IsADirectoryError(21, "Is a directory", "x"), EOFError()):
        assert is_user_error(exc)
    missing = ModuleNotFoundError("No module named 'imitation'", name="imitation")
    assert is_user_error(missing)
    assert describe_error(missing).endswith('install it: pip install "oneact-gym[imitation]"')
    assert not is_user_error(ModuleNotFoundError("moved", name="oneact_gym.gone"))
    try:
        raise RuntimeError("from a library, not raised on purpose by us")
    except RuntimeError as exc:
        assert not is_user_error(exc)
    assert not is_user_error(AttributeError("bug")) and not is_user_error(TypeError("bug"))


def test_error_path_one_line_bugs_keep_traceback_debug_raises(capsys):
    def os_error(args):
        raise NotADirectoryError(20, "Not a directory", "a/b")

    assert _invoke(os_error) == 2
    err = capsys.readouterr().err.strip()
    fix = "a part of the path is a file: choose a path under a folder"
    assert err == f"oneact-gym test: error: Not a directory: a/b; {fix}"
    with pytest.raises(NotADirectoryError):
        _invoke(os_error, debug=True)

    def bug(args):
        return args.no_such_attribute

    with pytest.raises(AttributeError):
        _invoke(bug)

    def interrupted(args):
        raise KeyboardInterrupt

    assert _invoke(interrupted) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "do X" in err


def test_debug_flag_shows_the_traceback(tmp_path):
    r = _cli("train", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    for argv in (["--debug", "train"], ["train", "--debug"]):
        r = _cli(*argv, "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "o"))
        assert r.returncode == 1 and "Traceback" in r.stderr and "UserError" in r.stderr


# ---------------------------------------------------------------------- bench, scripted demo
def test_bench_summary_counts_in_the_singular(monkeypatch, tmp_path, capsys):
    import oneact_gym.experiments.bench.grid as benchmark

    md = tmp_path / "results.md"
    md.write_text("| table |\n")

    def fake(cfg, out, progress_bar, verbose):
        return {"cells": [object()], "wall_time_s": 1.0, "files": {"md": str(md)}}

    monkeypatch.setattr(benchmark, "run_benchmark", fake)
    argv = ["bench", "--tasks", "push", "--demos", "3", "--seeds", "0", "--out", str(tmp_path)]
    assert main(argv) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("oneact-gym bench smoke: 1 cell (1 task x 1 demo count x 1 seed)")


def test_scripted_demo_records_the_bundled_push_demo(tmp_path):
    out = tmp_path / "push.json"
    r = _cli("--task", "push", "--out", str(out), module="oneact_gym.cli.scripted_demo")
    assert r.returncode == 0, r.stderr
    assert out.read_bytes() == Path("oneact_gym/demo/bundled/push.json").read_bytes()
    r = _cli("--task", "push", "--out", str(tmp_path), module="oneact_gym.cli.scripted_demo")
    assert r.returncode == 2 and "is a folder" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = _cli("--task", "fold", "--out", str(out), module="oneact_gym.cli.scripted_demo")
    assert r.returncode == 2 and "unknown task 'fold'" in r.stderr


# ---------------------------------------------------------------------- issue 17: SIGTERM
def test_sigterm_unwinds_like_ctrl_c(capsys):
    import signal

    def terminated(args):
        os.kill(os.getpid(), signal.SIGTERM)
        raise AssertionError("SIGTERM did not interrupt the command")

    previous = signal.getsignal(signal.SIGTERM)
    assert _invoke(terminated) == 143
    err = capsys.readouterr().err
    assert "terminated" in err and "do X" in err
    assert signal.getsignal(signal.SIGTERM) is previous  # the handler is the command's only


@pytest.mark.parametrize("command_seconds", [0.0, 10.0])
def test_sigterm_swallowed_by_a_finaliser_is_delivered_again(capsys, command_seconds):
    """The signal's exception can be raised inside a ``__del__`` or a weakref callback run by
    the garbage collector, where Python drops it; the command must still stop (CI once saw
    `augment` finish with exit 0 after a SIGTERM that landed in a WeakValueDictionary): at its
    next lines when it goes on, at its end when it returns first."""
    import signal
    import time

    class Finaliser:
        def __del__(self) -> None:
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(100_000):  # the handler runs here, inside the finaliser
                pass

    finished = []

    def run(_):
        Finaliser()  # collected at once
        deadline = time.monotonic() + command_seconds
        while time.monotonic() < deadline:  # the signal, delivered again, stops this loop
            pass
        finished.append(True)
        return 0

    assert invoke("oneact-gym x", run, argparse.Namespace()) == 128 + signal.SIGTERM
    assert "terminated" in capsys.readouterr().err
    assert bool(finished) == (command_seconds == 0.0)


def test_sigterm_during_augment_leaves_a_dataset_that_resumes(tmp_path):
    import signal
    import time

    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "oneact_gym", "augment", "--task", "push", "--demos", "40"]
    proc = subprocess.Popen(
        [*cmd, "--out", str(out), "--no-progress"], stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 120
    while not (out / "episode_1.hdf5").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "terminated" in err.strip().splitlines()[-1]
    assert not list(out.glob(".*.tmp"))  # no partial file left behind
    r = _cli("validate", str(out), module="oneact_gym")
    assert r.returncode == 0, r.stdout + r.stderr
    done = _cli("augment", "--task", "push", "--demos", "3", "--out", str(out), module="oneact_gym")
    assert done.returncode == 0, done.stderr


def test_a_command_is_one_module_and_one_line_in_commands(tmp_path, monkeypatch, capsys):
    """docs/architecture.md, "Where to add: a command": a module with ``add_arguments`` and
    ``run``, one ``COMMANDS`` line; it is listed, parses its options, returns its status and
    reports a ``UserError`` on one line."""
    from oneact_gym.cli import Command

    (tmp_path / "hello_cmd.py").write_text(
        "from oneact_gym.cli import UserError\n"
        "def add_arguments(p):\n"
        "    p.add_argument('--times', type=int, default=1, help='how often')\n"
        "def run(args):\n"
        "    if args.times < 0:\n"
        "        raise UserError('--times must be >= 0')\n"
        "    print('hello ' * args.times)\n"
        "    return 3\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(COMMANDS, "hello", Command("hello_cmd", "say hello"))
    assert "hello" in build_parser().format_help()
    assert main(["hello", "--times", "2"]) == 3
    assert capsys.readouterr().out.strip() == "hello hello"
    assert main(["hello", "--times", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["oneact-gym hello: error: --times must be >= 0"]


def test_eval_takes_a_camera_policy_of_ours(tmp_path, capsys):
    """`eval` builds the env with the policy's cameras and image side (an int, as the envs
    take it; the config holds (height, width))."""
    from oneact_gym.policies import ActionChunkPolicy

    data = write_synthetic_dataset(tmp_path / "data", n_episodes=4, length=12,
                                   cameras=("wrist", "iso"), image_size=32)  # fmt: skip
    policy = ActionChunkPolicy.from_dataset(data, preset="cpu-pixels", hidden_dim=32, n_heads=2,
                                            dim_feedforward=64, chunk_size=8)  # fmt: skip
    folder = policy.save(tmp_path / "p")
    argv = ["eval", str(folder), "--episodes", "1", "--modes", "none", "--max-steps", "3",
            "--out", str(tmp_path / "ev")]  # fmt: skip
    assert main(argv) == 0, capsys.readouterr().err
    assert "(pixels observations)" in capsys.readouterr().out
