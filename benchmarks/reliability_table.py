"""Issue 25's table: each writing command against an adversarial case, as a user would hit it.

Every row runs the real ``oneact-gym`` in a subprocess at small size and reports what a user
sees and what is on disk afterwards::

    command | case | exit | stderr lines | last stderr line | on disk afterwards | inputs

"inputs" is ``same`` when the sha256 of every input file is unchanged by the command (and
``CHANGED`` otherwise). The cases: the reproductions of issue 25 (items 1-10), and for every
command that writes (record, demo show/trim, augment, train, run, bench, export, hardware,
eval's cache) a concurrent writer (a real process holding the output's lock), a full disk (a
real 256 KiB tmpfs, filled), a ``kill -9`` mid-write followed by the same command again, and
an output that is also an input. The tests in ``tests/test_reliability_*.py`` assert the same
behaviour; this script only prints it. Full-disk rows need ``mount`` (root); without it they
say so.

Run: ``python benchmarks/reliability_table.py [--work DIR] [--only TEXT]`` (about 10 minutes on
a 2-core machine).
"""

# ruff: noqa: E501 -- the case tables below are one row a line, read as a table

from __future__ import annotations

import argparse
import hashlib
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PUSH_DEMO = REPO / "oneact_gym" / "demo" / "bundled" / "push.json"
TINY = ["--set", "hidden_dim=32", "n_heads=2", "dim_feedforward=64", "chunk_size=8"]
TRAIN = ["--steps", "2", "--no-progress", "--no-tensorboard", *TINY]
OG = [sys.executable, "-m", "oneact_gym"]

HOLDER = textwrap.dedent(
    """
    import sys, time
    from oneact_gym._outputs import output_lock
    with output_lock(sys.argv[1], "holder " + sys.argv[1], folder=sys.argv[2] == "folder"):
        print("locked", flush=True)
        time.sleep(600)
    """
)


@dataclass
class Case:
    """One row: ``argv`` (after ``oneact-gym``) built from the workspace, with its inputs."""

    command: str
    case: str
    argv: Callable[[Path], list[str]]
    inputs: Callable[[Path], list[Path]] = lambda ws: []
    shows: Callable[[Path], list[Path]] = lambda ws: []  # what "on disk afterwards" lists
    kind: str = "plain"  # plain | held | full | kill9
    held: Callable[[Path], tuple[Path, bool]] | None = None  # (path, is_folder) for "held"
    kill_when: Callable[[Path], bool] | None = None  # "kill9": kill once this is true
    env: dict[str, str] = field(default_factory=dict)
    prepare: Callable[[Path], None] | None = None
    rerun_extra: tuple[str, ...] = ()  # "kill9": added to the rerun (train's --resume)


def _sha_tree(paths: list[Path]) -> dict[str, str]:
    out = {}
    for root in paths:
        files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
        for p in files:
            out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _listing(paths: list[Path]) -> str:
    """A short description of what is at ``paths`` now."""
    parts = []
    for p in paths:
        if not p.exists():
            parts.append(f"{p.name}: absent")
        elif p.is_file():
            parts.append(f"{p.name}: file {p.stat().st_size} B")
        else:
            names = sorted(q.name for q in p.iterdir())
            tmp = sum(n.endswith(".tmp") for n in names)
            shown = ", ".join(names[:4]) + (f", +{len(names) - 4}" if len(names) > 4 else "")
            parts.append(
                f"{p.name}/: {len(names)} entries ({shown})" + (f", {tmp} .tmp" if tmp else "")
            )
    return "; ".join(parts) or "-"


def _cli(argv: list[str], env: dict[str, str], timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*OG, *argv], capture_output=True, text=True, timeout=timeout, env={**os.environ, **env}
    )


def _hold(path: Path, folder: bool) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(path), "folder" if folder else "file"],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "locked"
    return proc


def _kill_mid(argv: list[str], when: Callable[[], bool], env: dict[str, str]) -> str:
    """Start the command, ``kill -9`` it once ``when()`` holds; describe what happened."""
    proc = subprocess.Popen(
        [*OG, *argv], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        env={**os.environ, **env},
    )  # fmt: skip
    deadline = time.monotonic() + 600
    while not when():
        if proc.poll() is not None:
            return f"finished (exit {proc.returncode}) before the kill point"
        if time.monotonic() > deadline:
            proc.kill()
            return "kill point never reached"
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    return "killed -9"


class Tmpfs:
    """A real 256 KiB tmpfs at ``path``, filled up to the last 4 KiB page."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __enter__(self) -> Path | None:
        self.path.mkdir(parents=True, exist_ok=True)
        r = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(self.path)],
            capture_output=True,
        )
        if r.returncode != 0:
            return None
        with open(self.path / "fill", "wb", buffering=0) as fh:
            try:
                while True:
                    fh.write(b"\0" * 4096)
            except OSError:
                pass
        return self.path

    def __exit__(self, *exc: object) -> None:
        subprocess.run(["umount", "-l", str(self.path)], capture_output=True)


# ---------------------------------------------------------------------- the workspace
def make_workspace(ws: Path) -> None:
    """The inputs every row reads: a demo, a 4-episode dataset, a tiny policy, an events file."""
    ws.mkdir(parents=True, exist_ok=True)
    shutil.copy(PUSH_DEMO, ws / "demo.json")
    (ws / "demo_dir").mkdir(exist_ok=True)
    shutil.copy(PUSH_DEMO, ws / "demo_dir" / "demo.json")
    if not (ws / "D" / "meta.json").exists():
        r = _cli(["augment", "--task", "push", "--demos", "4", "--out", str(ws / "D")], {})
        assert r.returncode == 0, r.stderr
    if not (ws / "P" / "policy.json").exists():
        code = (
            "import sys; from oneact_gym.policies import ActionChunkPolicy as P; "
            "P.from_dataset(sys.argv[1], preset='cpu', hidden_dim=32, n_heads=2, "
            "dim_feedforward=64, chunk_size=8).save(sys.argv[2])"
        )
        subprocess.run([sys.executable, "-c", code, str(ws / "D"), str(ws / "P")], check=True)
    if not (ws / "in.events.jsonl").exists():
        code = textwrap.dedent(
            """
            import sys, gymnasium as gym
            from oneact_gym.envs import ENV_IDS
            from oneact_gym.teleop.events import EventLog
            from oneact_gym.teleop.scripted import keyboard_events
            env = gym.make(ENV_IDS["push"], terminate_on_success=False)
            env.reset(seed=3)
            pos = env.unwrapped.body_positions()
            log = EventLog(task="push", seed=3, device="scripted keyboard")
            log.extend(keyboard_events("push", pos["ee"], pos))
            log.write(sys.argv[1])
            """
        )
        subprocess.run([sys.executable, "-c", code, str(ws / "in.events.jsonl")], check=True)
    (ws / "robot.toml").write_text(ROBOT_TOML)
    (ws / "robot_nan.toml").write_text(
        ROBOT_TOML.replace("nullspace_stiffness = 10.0", "nullspace_stiffness = nan")
    )


ROBOT_TOML = (
    '[robot]\nbackend = "simulated"\nsim_mode = "kinematic"\nrealtime = false\n'
    "nullspace_stiffness = 10.0\n"
    '[task]\nobs_mode = "state"\n'
)


def _cases() -> list[Case]:
    D = lambda ws: ws / "D"  # noqa: E731
    P = lambda ws: ws / "P"  # noqa: E731
    demo = lambda ws: ws / "demo.json"  # noqa: E731
    ev = lambda ws: ws / "in.events.jsonl"  # noqa: E731
    full = lambda ws: ws / "full"  # noqa: E731
    c: list[Case] = []

    # item 2 and the "input is the output" column: every writing command
    c += [
        Case("demo show", "--png is the demo", lambda ws: ["demo", "show", str(demo(ws)), "--png", str(demo(ws))], lambda ws: [demo(ws)], lambda ws: [demo(ws)]),
        Case("demo trim", "--out is the demo", lambda ws: ["demo", "trim", str(demo(ws)), "--out", str(demo(ws))], lambda ws: [demo(ws)], lambda ws: [demo(ws)]),
        Case("record", "--out X.json beside its own X.events.jsonl", lambda ws: ["record", "--task", "pick_and_place", "--device", f"events:{ws / 'X.events.jsonl'}", "--out", str(ws / "X.json")], lambda ws: [ws / "X.events.jsonl"], lambda ws: [ws / "X.events.jsonl", ws / "X.json"], prepare=lambda ws: shutil.copy(ev(ws), ws / "X.events.jsonl")),
        Case("augment", "--out holds the --demo", lambda ws: ["augment", "--task", "push", "--demo", str(ws / "demo_dir" / "demo.json"), "--demos", "2", "--out", str(ws / "demo_dir")], lambda ws: [ws / "demo_dir"], lambda ws: [ws / "demo_dir"]),
        Case("train", "--out is --data", lambda ws: ["train", "--data", str(D(ws)), "--out", str(D(ws)), *TRAIN], lambda ws: [D(ws)], lambda ws: [D(ws)]),
        Case("run", "--out holds the --demo", lambda ws: ["run", "--demo", str(ws / "demo_dir" / "demo.json"), "--demos", "2", "--steps", "2", "--out", str(ws / "demo_dir")], lambda ws: [ws / "demo_dir"], lambda ws: [ws / "demo_dir"]),
        Case("eval", "--out is the policy", lambda ws: ["eval", str(P(ws)), "--episodes", "1", "--out", str(P(ws))], lambda ws: [P(ws)], lambda ws: [P(ws)]),
        Case("bench", "--out is a --policy", lambda ws: ["bench", "--budget", "smoke", "--no-grid", "--no-progress", "--policy", f"p={P(ws)}", "--out", str(P(ws))], lambda ws: [P(ws)], lambda ws: [P(ws)]),
        Case("export", "OUT is the dataset", lambda ws: ["export", str(D(ws)), str(D(ws)), "--format", "lerobot"], lambda ws: [D(ws)], lambda ws: [D(ws)]),
    ]  # fmt: skip

    # item 3: a second writer, for every command that writes (the holder is a real process)
    def held(name: str, argv: Callable[[Path, Path], list[str]], inputs, folder: bool = True):
        return Case(
            name,
            "a second writer holds OUT",
            lambda ws: argv(ws, ws / f"held_{name.split()[0]}"),
            inputs,
            lambda ws: [ws / f"held_{name.split()[0]}"],
            kind="held",
            held=lambda ws: (ws / f"held_{name.split()[0]}", folder),
        )

    c += [
        held("augment", lambda ws, o: ["augment", "--task", "push", "--demos", "2", "--out", str(o)], lambda ws: []),
        held("train", lambda ws, o: ["train", "--data", str(D(ws)), "--out", str(o), *TRAIN], lambda ws: [D(ws)]),
        held("run", lambda ws, o: ["run", "--demos", "2", "--steps", "2", "--out", str(o)], lambda ws: []),
        held("bench", lambda ws, o: ["bench", "--budget", "smoke", "--no-grid", "--no-progress", "--policy", f"p={P(ws)}", "--out", str(o)], lambda ws: [P(ws)]),
        held("eval (cache)", lambda ws, o: ["eval", str(P(ws)), "--episodes", "1", "--out", str(o)], lambda ws: [P(ws)]),
        held("export robomimic", lambda ws, o: ["export", str(D(ws)), str(o), "--format", "robomimic"], lambda ws: [D(ws)], folder=False),
        held("record", lambda ws, o: ["record", "--device", f"events:{ev(ws)}", "--out", str(o)], lambda ws: [ev(ws)], folder=False),
        held("demo trim", lambda ws, o: ["demo", "trim", str(demo(ws)), "--out", str(o)], lambda ws: [demo(ws)], folder=False),
    ]  # fmt: skip

    # item 4: a full disk (a real tmpfs), for every command that writes
    def onfull(name: str, argv: Callable[[Path], list[str]], inputs, out: str):
        return Case(
            name, "OUT on a full disk", argv, inputs, lambda ws: [full(ws) / out], kind="full"
        )

    c += [
        onfull("augment", lambda ws: ["augment", "--task", "push", "--demos", "4", "--out", str(full(ws) / "D")], lambda ws: [], "D"),
        onfull("train", lambda ws: ["train", "--data", str(D(ws)), "--out", str(full(ws) / "M"), *TRAIN], lambda ws: [D(ws)], "M"),
        onfull("run", lambda ws: ["run", "--demos", "2", "--steps", "2", "--out", str(full(ws) / "R")], lambda ws: [], "R"),
        onfull("bench", lambda ws: ["bench", "--budget", "smoke", "--no-grid", "--no-progress", "--policy", f"p={P(ws)}", "--out", str(full(ws) / "B")], lambda ws: [P(ws)], "B"),
        onfull("eval (cache)", lambda ws: ["eval", str(P(ws)), "--episodes", "1", "--out", str(full(ws) / "E")], lambda ws: [P(ws)], "E"),
        onfull("export robomimic", lambda ws: ["export", str(D(ws)), str(full(ws) / "x.hdf5"), "--format", "robomimic"], lambda ws: [D(ws)], "x.hdf5"),
        onfull("export lerobot", lambda ws: ["export", str(D(ws)), str(full(ws) / "L"), "--format", "lerobot"], lambda ws: [D(ws)], "L"),
        onfull("record", lambda ws: ["record", "--device", f"events:{ev(ws)}", "--out", str(full(ws) / "r.json")], lambda ws: [ev(ws)], "r.json"),
        onfull("demo show", lambda ws: ["demo", "show", str(demo(ws)), "--png", str(full(ws) / "d.png")], lambda ws: [demo(ws)], "d.png"),
        onfull("demo trim", lambda ws: ["demo", "trim", str(demo(ws)), "--out", str(full(ws) / "t.json")], lambda ws: [demo(ws)], "t.json"),
    ]  # fmt: skip

    # kill -9 mid-write, then the same command again (the row shows the rerun)
    def killed(name: str, argv, inputs, out: str, when, extra: tuple[str, ...] = ()):
        return Case(
            name,
            "kill -9 mid-write, then the same command",
            argv,
            inputs,
            lambda ws: [ws / out],
            kind="kill9",
            kill_when=when,
            rerun_extra=extra,
        )

    c += [
        killed("augment", lambda ws: ["augment", "--task", "push", "--demos", "6", "--no-progress", "--out", str(ws / "K_aug")], lambda ws: [], "K_aug", lambda ws: (ws / "K_aug" / "episode_1.hdf5").exists()),
        killed("train", lambda ws: ["train", "--data", str(D(ws)), "--out", str(ws / "K_tr"), "--seed", "0", "--steps", "400", "--checkpoint-every", "50", "--no-progress", "--no-tensorboard", *TINY], lambda ws: [D(ws)], "K_tr", lambda ws: (ws / "K_tr" / "checkpoints" / "last.pt").exists(), ("--resume",)),
        killed("export lerobot", lambda ws: ["export", str(D(ws)), str(ws / "K_ex"), "--format", "lerobot"], lambda ws: [D(ws)], "K_ex", lambda ws: any(ws.glob(".K_ex*")) or (ws / "K_ex").exists()),
        killed("bench", lambda ws: ["bench", "--budget", "smoke", "--no-grid", "--no-progress", "--policy", f"p={P(ws)}", "--out", str(ws / "K_b")], lambda ws: [P(ws)], "K_b", lambda ws: any((ws / "K_b").rglob("*.json"))),
        killed("eval (cache)", lambda ws: ["eval", str(P(ws)), "--episodes", "3", "--out", str(ws / "K_ev")], lambda ws: [P(ws)], "K_ev", lambda ws: any((ws / "K_ev").glob("*.json"))),
        killed("run", lambda ws: ["run", "--demos", "3", "--steps", "20", "--episodes", "2", "--no-progress", "--out", str(ws / "K_run")], lambda ws: [], "K_run", lambda ws: (ws / "K_run" / "data" / "meta.json").exists()),
    ]  # fmt: skip

    # the other reproductions of issue 25
    c += [
        Case("augment", "item 1: rerun while another process has episode_1 open", lambda ws: ["augment", "--task", "push", "--demos", "4", "--no-progress", "--out", str(ws / "D_open")], lambda ws: [ws / "D_open"], lambda ws: [ws / "D_open"], kind="openep"),
        Case("augment", "item 1: rerun over episodes of a newer format (valid checksums)", lambda ws: ["augment", "--task", "push", "--demos", "4", "--no-progress", "--out", str(ws / "D_new")], lambda ws: [ws / "D_new"], lambda ws: [ws / "D_new"], prepare=_newer_format),
        Case("augment", "item 1: rerun over a truncated episode (proven damage)", lambda ws: ["augment", "--task", "push", "--demos", "4", "--no-progress", "--out", str(ws / "D_cut")], lambda ws: [], lambda ws: [ws / "D_cut"], prepare=_truncated),
        Case("eval", "item 5: policy.json hidden_dim = 1e9", lambda ws: ["eval", str(ws / "P_big"), "--episodes", "1", "--out", str(ws / "E_big")], lambda ws: [ws / "P_big"], lambda ws: [ws / "P_big"], prepare=lambda ws: _tamper(P(ws), ws / "P_big", "hidden_dim", 1e9)),
        Case("eval", "item 5: policy.json without 'stats'", lambda ws: ["eval", str(ws / "P_nostats"), "--episodes", "1", "--out", str(ws / "E_nostats")], lambda ws: [ws / "P_nostats"], lambda ws: [ws / "P_nostats"], prepare=lambda ws: _tamper(P(ws), ws / "P_nostats", "stats", None)),
        Case("hardware", "item 6: nullspace_stiffness = nan", lambda ws: ["hardware", "check", "--config", str(ws / "robot_nan.toml"), "--seconds", "0"], lambda ws: [ws / "robot_nan.toml"], lambda ws: [ws / "robot_nan.toml"]),
        Case("eval", "item 8: a push policy on pick_and_place", lambda ws: ["eval", str(P(ws)), "--task", "pick_and_place", "--episodes", "1", "--out", str(ws / "E_pnp")], lambda ws: [P(ws)], lambda ws: [P(ws)]),
        Case("run", "item 9: MUJOCO_GL=egl, fetch_push", lambda ws: ["run", "--task", "fetch_push", "--demos", "2", "--steps", "2", "--episodes", "1", "--modes", "none", "--out", str(ws / "egl")], lambda ws: [], lambda ws: [ws / "egl"], env={"MUJOCO_GL": "egl"}),
        Case("export", "item 10: a 250-byte OUT name", lambda ws: ["export", str(D(ws)), str(ws / ("r" * 245 + ".hdf5")), "--format", "robomimic"], lambda ws: [D(ws)], lambda ws: [ws / ("r" * 245 + ".hdf5")]),
        Case("record", "item 10: events 'finish' at tick 1e9", lambda ws: ["record", "--device", f"events:{ws / 'far.events.jsonl'}", "--out", str(ws / "far_out.json")], lambda ws: [ws / "far.events.jsonl"], lambda ws: [ws / "far_out.json"], prepare=_far_events),
        Case("record", "item 10: a non-UTF-8 events file", lambda ws: ["record", "--device", f"events:{ws / 'bad.events.jsonl'}", "--out", str(ws / "bad_out.json")], lambda ws: [ws / "bad.events.jsonl"], lambda ws: [ws / "bad_out.json"], prepare=lambda ws: (ws / "bad.events.jsonl").write_bytes(EVENTS_HEADER.encode().replace(b"keyboard", b"key\xff"))),
        Case("validate", "item 10: a folder where meta.json should be", lambda ws: ["validate", str(ws / "D_dirmeta")], lambda ws: [ws / "D_dirmeta"], lambda ws: [ws / "D_dirmeta"], prepare=_dir_meta),
    ]  # fmt: skip
    return c


def _tamper(src: Path, dst: Path, key: str, value: object) -> None:
    import json

    shutil.rmtree(dst, ignore_errors=True)
    shutil.copytree(src, dst)
    meta = json.loads((dst / "policy.json").read_text())
    config = meta.get("config", meta)
    if value is None:
        meta.pop(key, None)
    elif key in config:
        config[key] = value
    else:
        meta[key] = value
    (dst / "policy.json").write_text(json.dumps(meta))


EVENTS_HEADER = (
    '{"oneact_events": 1, "task": "push", "seed": 0, "device": "keyboard", '
    '"control_period_s": 0.04}\n'
)


def _far_events(ws: Path) -> None:
    (ws / "far.events.jsonl").write_text(
        EVENTS_HEADER + '{"tick": 10, "move": [1.0, 0.0, 0.0]}\n'
        '{"tick": 1000000000, "button": "finish"}\n'
    )


def _newer_format(ws: Path) -> None:
    """What a newer oneact-gym would write: the same episodes, valid checksums, version 2."""
    code = textwrap.dedent(
        """
        import shutil, sys
        from pathlib import Path
        from oneact_gym.data.episodes import Episode, read_episode, write_episode
        src, dst = Path(sys.argv[1]), Path(sys.argv[2])
        shutil.rmtree(dst, ignore_errors=True)
        shutil.copytree(src, dst)
        for i in range(4):
            ep = read_episode(dst / f"episode_{i}.hdf5")
            attrs = {**ep.attrs, "version": 2}
            write_episode(dst, i, Episode(ep.qpos, ep.action, ep.scene, attrs=attrs))
        """
    )
    subprocess.run([sys.executable, "-c", code, str(ws / "D"), str(ws / "D_new")], check=True)


def _truncated(ws: Path) -> None:
    dst = ws / "D_cut"
    shutil.rmtree(dst, ignore_errors=True)
    shutil.copytree(ws / "D", dst)
    ep = dst / "episode_2.hdf5"
    ep.write_bytes(ep.read_bytes()[: ep.stat().st_size // 2])


def _dir_meta(ws: Path) -> None:
    dst = ws / "D_dirmeta"
    shutil.rmtree(dst, ignore_errors=True)
    shutil.copytree(ws / "D", dst)
    (dst / "meta.json").unlink()
    (dst / "meta.json").mkdir()


# ---------------------------------------------------------------------- running a row
def run_case(case: Case, ws: Path) -> list[str]:
    """Run one row; return its table cells."""
    if case.prepare is not None:
        case.prepare(ws)
    argv = case.argv(ws)
    inputs = case.inputs(ws)
    before = _sha_tree(inputs)
    note = ""
    if case.kind == "held":
        path, folder = case.held(ws)  # type: ignore[misc]
        holder = _hold(path, folder)
        try:
            r = _cli(argv, case.env)
        finally:
            holder.kill()
            holder.wait()
    elif case.kind == "full":
        with Tmpfs(ws / "full") as mnt:
            if mnt is None:
                return [
                    case.command,
                    case.case,
                    "-",
                    "-",
                    "skipped: cannot mount a tmpfs (not root)",
                    "-",
                    "-",
                ]
            r = _cli(argv, case.env)
            shown = _listing(case.shows(ws))
    elif case.kind == "kill9":
        note = _kill_mid(argv, lambda: case.kill_when(ws), case.env) + "; rerun: "  # type: ignore[misc]
        r = _cli([*argv, *case.rerun_extra], case.env)
    elif case.kind == "openep":
        target = ws / "D_open"
        shutil.rmtree(target, ignore_errors=True)
        shutil.copytree(ws / "D", target)
        code = "import h5py,sys,time; f=h5py.File(sys.argv[1],'a'); print('ready',flush=True); time.sleep(120)"
        opener = subprocess.Popen(
            [sys.executable, "-c", code, str(target / "episode_1.hdf5")],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert opener.stdout is not None and opener.stdout.readline().strip() == "ready"
        before = _sha_tree([target])  # opening for writing marks the file: hash it open
        try:
            r = _cli(argv, case.env)
        finally:
            opener.kill()
            opener.wait()
    else:
        r = _cli(argv, case.env)
    if case.kind != "full":
        shown = _listing(case.shows(ws))
    after = _sha_tree([p for p in inputs if p.exists()])
    err = [line for line in r.stderr.splitlines() if line.strip()]
    last = err[-1] if err else (r.stdout.strip().splitlines() or [""])[-1]
    same = "same" if after == before else "CHANGED"
    return [
        case.command,
        case.case,
        note + str(r.returncode),
        str(len(err)),
        _cell(last),
        _cell(shown),
        same if inputs else "-",
    ]


def _cell(text: str, width: int = 160) -> str:
    text = text.replace("|", "\\|").replace(str(Path.cwd()), ".")
    text = re.sub(r"(.)\1{19,}", lambda m: f"{m.group(1)}x{len(m.group(0))}", text)  # r x245
    return text if len(text) <= width else text[: width - 3] + "..."


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--work", type=Path, default=None, help="workspace (default: a temp dir)")
    parser.add_argument("--only", default="", help="run the rows whose command or case has TEXT")
    args = parser.parse_args(argv)
    ws = args.work or Path(tempfile.mkdtemp(prefix="reliability_"))
    make_workspace(ws)
    header = [
        "command",
        "case",
        "exit",
        "stderr lines",
        "last stderr line (or stdout)",
        "on disk afterwards",
        "inputs (sha256)",
    ]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for case in _cases():
        if args.only and args.only not in case.command + " " + case.case:
            continue
        row = run_case(case, ws)
        print("| " + " | ".join(row).replace(str(ws), "WS") + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
