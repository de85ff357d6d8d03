"""The demonstration file: validation, our JSON format, the published format, hashing, recording."""

from __future__ import annotations

import copy
import json
import os
import stat
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import oneact_gym
from oneact_gym import tasks
from oneact_gym.demo.formats import fields_from_dict, one_act_play_fields
from oneact_gym.demo.value import (
    FORMAT_NAME,
    FORMAT_VERSION,
    Anchor,
    Demonstration,
    DemonstrationError,
    bundled_demo,
)
from oneact_gym.tasks import get_task

T = 40


def valid_kwargs(task: str = "push") -> dict:
    """Constructor arguments of a small valid demo of ``task``."""
    bodies = get_task(task).anchors
    ee = np.column_stack(
        [np.linspace(0.0, 0.2, T), np.linspace(0.0, -0.1, T), np.linspace(0.2, 0.02, T)]
    )
    step = (T - 1) // len(bodies)
    anchors = tuple(
        Anchor(b, step * (i + 1), [0.05 * (i + 1), -0.05 * i, 0.02]) for i, b in enumerate(bodies)
    )
    return dict(
        task=task,
        ee_positions=ee,
        gripper_widths=np.full(T, 0.08),
        times=np.arange(T) * 0.04,
        anchors=anchors,
        end_wait_portion=0.1,
        source="test",
        metadata={"operator": "unit test", "rate_hz": 25},
    )


def valid_demo(task: str = "push") -> Demonstration:
    return Demonstration(**valid_kwargs(task))


# --------------------------------------------------------------------------- the value
def test_valid_demo_basics():
    demo = valid_demo("stack")
    assert len(demo) == T
    assert demo.duration == pytest.approx((T - 1) * 0.04)
    assert demo.segments() == [
        (0, 9, "ee", "object1"),
        (9, 18, "object1", "target1"),
        (18, 27, "target1", "object2"),
        (27, 36, "object2", "target2"),
    ]
    ids = demo.segment_ids()
    assert ids[0] == 0 and ids[9] == 0 and ids[10] == 1 and ids[27] == 2 and ids[28] == 3
    assert ids[-1] == 3
    assert set(demo.recorded_positions()) == {"ee", *get_task("stack").anchors}
    assert "stack" in repr(demo)
    assert oneact_gym.Demonstration is Demonstration
    assert oneact_gym.bundled_demo is bundled_demo


def test_arrays_are_read_only_float64_copies():
    kw = valid_kwargs()
    kw["gripper_widths"] = [0] * T  # ints are accepted and converted
    demo = Demonstration(**kw)
    for arr in (demo.ee_positions, demo.gripper_widths, demo.times, demo.anchors[0].position):
        assert arr.dtype == np.float64
        assert not arr.flags.writeable
    kw["ee_positions"][0, 0] = 99.0
    assert demo.ee_positions[0, 0] == 0.0
    with pytest.raises(ValueError):
        demo.ee_positions[0, 0] = 1.0
    with pytest.raises(AttributeError):
        demo.task = "stack"  # type: ignore[misc]


def test_from_arrays_with_sample_rate_and_tuples():
    kw = valid_kwargs("pick_and_place")
    demo = Demonstration.from_arrays(
        "pick-and-place",
        kw["ee_positions"],
        kw["gripper_widths"],
        [(a.body, a.index, a.position.tolist()) for a in kw["anchors"]],
        sample_rate_hz=25.0,
    )
    assert demo.task == "pick_and_place"
    np.testing.assert_allclose(demo.times, np.arange(T) / 25.0)
    with pytest.raises(DemonstrationError, match="sample_rate_hz"):
        Demonstration.from_arrays("push", kw["ee_positions"], kw["gripper_widths"], kw["anchors"])


def _mutate(kw: dict, change) -> dict:
    kw = copy.deepcopy(kw)
    change(kw)
    return kw


def _set_anchor(i: int, **fields):
    def change(kw):
        a = kw["anchors"][i]
        new = Anchor(
            fields.get("body", a.body),
            fields.get("index", a.index),
            fields.get("position", a.position),
        )
        kw["anchors"] = kw["anchors"][:i] + (new,) + kw["anchors"][i + 1 :]

    return change


CONSTRUCTOR_CASES = {
    "unknown task": (lambda kw: kw.update(task="pour"), "task"),
    "hyphenated task": (lambda kw: kw.update(task="pick-and-place"), "did you mean"),
    "strings": (lambda kw: kw.update(times=["a"] * T), "times"),
    "ragged rows": (
        lambda kw: kw.update(ee_positions=[[0, 0, 0], [0, 0]] * (T // 2)),
        "ee_positions",
    ),
    "lengths disagree": (
        lambda kw: kw.update(gripper_widths=np.full(T - 1, 0.08)),
        "gripper_widths",
    ),
    "gripper too wide": (lambda kw: kw["gripper_widths"].__setitem__(3, 0.2), "gripper_widths"),
    "end wait too long": (lambda kw: kw.update(end_wait_portion=0.95), "end_wait_portion"),
    "end wait negative": (lambda kw: kw.update(end_wait_portion=-0.1), "end_wait_portion"),
    "extra anchor": (
        lambda kw: kw.update(anchors=kw["anchors"] + (Anchor("target", T - 1, [0, 0, 0]),)),
        "more than once",
    ),
    "swapped bodies": (
        lambda kw: kw.update(
            anchors=(
                Anchor("target", 5, [0.1, 0.0, 0.0]),
                Anchor("object", 10, [0.0, 0.1, 0.0]),
            )
        ),
        "wrong order",
    ),
    "metadata not json": (lambda kw: kw.update(metadata={"x": object()}), "metadata"),
    "source not str": (lambda kw: kw.update(source=3), "source"),
    "anchor index zero": (_set_anchor(0, index=0), "index"),
    "zero-length first segment": (_set_anchor(0, position=[0.0, 0.0, 0.2]), "segment 0"),
}


@pytest.mark.parametrize("case", sorted(CONSTRUCTOR_CASES))
def test_constructor_rejects(case):
    change, field_name = CONSTRUCTOR_CASES[case]
    with pytest.raises(DemonstrationError, match=field_name):
        Demonstration(**_mutate(valid_kwargs(), change))


# --------------------------------------------------------------------------- the task registry
@pytest.fixture
def slide_task(monkeypatch) -> tasks.TaskSpec:
    """A two-anchor task in the registry (no env, no bundled demo), removed after the test."""
    spec = tasks.TaskSpec(
        name="slide",
        env_id="Test/Slide-v0",
        entry_point="tests:none",
        bodies=("puck", "goal"),
        objects=("puck",),
        goals=("goal",),
        success_threshold_m=0.05,
        record_steps=10,
        max_episode_steps=20,
    )
    monkeypatch.setitem(tasks.TASKS, spec.name, spec)
    return spec


def test_anchor_bodies_come_from_the_task_registry(slide_task):
    kw = valid_kwargs("slide")
    demo = Demonstration(**kw)
    assert tuple(a.body for a in demo.anchors) == slide_task.anchors
    with pytest.raises(DemonstrationError, match=r"missing body 'goal'.*\('puck', 'goal'\)"):
        Demonstration(**{**kw, "anchors": kw["anchors"][:1]})
    with pytest.raises(DemonstrationError, match=r"unknown task 'pour'.*'stack', .*'slide'\)"):
        Demonstration(**{**kw, "task": "pour"})
    args = (kw["ee_positions"], kw["gripper_widths"], kw["anchors"])
    assert Demonstration.from_arrays(" Slide", *args, sample_rate_hz=25.0).task == "slide"


def test_task_name_errors_keep_their_messages(tmp_path: Path):
    """The registry's ValueError comes back as a DemonstrationError with the same text."""
    kw = valid_kwargs()
    args = (kw["ee_positions"], kw["gripper_widths"], kw["anchors"])
    from oneact_gym.tasks import task_names

    names = str(task_names())  # every registered task, built-in ones first
    with pytest.raises(DemonstrationError) as info:
        Demonstration.from_arrays("pour", *args, sample_rate_hz=25.0)
    assert str(info.value).startswith(f"task: unknown task 'pour'; use one of {names} ")
    assert "oneact-gym --import MODULE" in str(info.value)  # how to add a task of one's own
    with pytest.raises(DemonstrationError) as info:
        Demonstration.from_arrays(3, *args, sample_rate_hz=25.0)  # type: ignore[arg-type]
    assert str(info.value) == f"task: expected a string, got 3; use one of {names}"
    path = tmp_path / "wipe.json"
    path.write_text(json.dumps(_published(task_name="wipe")))
    with pytest.raises(DemonstrationError) as info:
        Demonstration.load(path)
    assert str(info.value).startswith(f"{path}: task_name: unknown task 'wipe'; use one of {names}")


# --------------------------------------------------------------------------- our file format
def test_round_trip_save_load(tmp_path: Path):
    demo = valid_demo("stack")
    path = demo.save(tmp_path / "demo.json")
    again = Demonstration.load(path)
    assert again == demo
    assert again.hash() == demo.hash()
    data = json.loads(path.read_text())
    assert data["format"] == FORMAT_NAME and data["version"] == FORMAT_VERSION
    # the write is atomic: nothing but the file is left behind
    assert [p.name for p in tmp_path.iterdir()] == ["demo.json"]
    # permissions follow the umask like any other file (not mkstemp's 0600)
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
    # overwriting keeps working
    demo.save(path)
    assert Demonstration.load(path) == demo


def test_floats_round_trip_exactly(tmp_path: Path):
    kw = valid_kwargs()
    kw["ee_positions"] = kw["ee_positions"] + np.random.default_rng(0).normal(0, 1e-3, (T, 3))
    demo = Demonstration(**kw)
    np.testing.assert_array_equal(
        Demonstration.load(demo.save(tmp_path / "d.json")).ee_positions, demo.ee_positions
    )


def test_hash_is_deterministic_and_content_sensitive():
    a, b = valid_demo(), valid_demo()
    assert a.hash() == b.hash()
    assert len(a.hash()) == 64 and int(a.hash(), 16) >= 0
    assert hash(a) == hash(b)
    kw = valid_kwargs()
    kw["ee_positions"] = kw["ee_positions"].copy()
    kw["ee_positions"][5, 2] += 1e-12
    assert Demonstration(**kw).hash() != a.hash()
    # source and metadata describe the demo; they do not change what it is
    kw = valid_kwargs()
    kw.update(source="elsewhere", metadata={})
    assert Demonstration(**kw).hash() == a.hash()
    assert Demonstration(**kw) != a


def _file(kw_task: str = "push") -> dict:
    return valid_demo(kw_task).to_dict()


def _edit(change):
    def build():
        d = _file()
        change(d)
        return json.dumps(d)

    return build


def _rows(key: str, value):
    def change(d):
        d[key] = value(d[key])

    return change


def _anchor(i: int, key: str, value):
    def change(d):
        d["anchors"][i][key] = value

    return change


def _set(key, value):
    return lambda d: d.__setitem__(key, value)


def _nan_in_ee(d):
    d["ee_positions"][3][1] = float("nan")


def _inf_in_times(d):
    d["times"][-1] = float("inf")


MALFORMED_FILES = {
    "NaN": (_edit(_nan_in_ee), "ee_positions"),
    "inf": (_edit(_inf_in_times), "times"),
    "wrong shape": (_edit(_rows("ee_positions", lambda v: [r[:2] for r in v])), "ee_positions"),
    "one sample": (
        _edit(
            lambda d: d.update(
                times=d["times"][:1],
                ee_positions=d["ee_positions"][:1],
                gripper_widths=d["gripper_widths"][:1],
            )
        ),
        "at least 2 samples",
    ),
    "anchors out of order": (_edit(_anchor(1, "index", 5)), "strictly increasing"),
    "index out of range": (_edit(_anchor(1, "index", T)), r"anchors\[1\].*index"),
    "index not int": (_edit(_anchor(0, "index", 3.5)), "index"),
    "unknown body": (_edit(_anchor(1, "body", "goal")), "unknown body 'goal'"),
    "missing body": (
        _edit(lambda d: d.update(anchors=d["anchors"][:1])),
        "missing body 'target'",
    ),
    "zero-length segment": (
        _edit(_anchor(1, "position", [0.05, 0.0, 0.02])),
        r"anchors\[1\].*segment 1",
    ),
    "anchor key missing": (_edit(lambda d: d["anchors"][0].pop("position")), r"anchors\[0\]"),
    "wrong format tag": (_edit(_set("format", "lerobot")), "format"),
    "missing format": (_edit(lambda d: d.pop("format")), "format"),
    "future version": (_edit(_set("version", FORMAT_VERSION + 1)), "version.*upgrade"),
    "bad version": (_edit(_set("version", "one")), "version"),
    "not JSON": (lambda: "{'task': 'push',", "not a JSON file"),
    "not UTF-8": (lambda: b"\xff\xfe\x00garbage", "not UTF-8"),
    "top level list": (lambda: "[1, 2, 3]", "JSON object"),
    "missing key": (_edit(lambda d: d.pop("gripper_widths")), "missing key.*gripper_widths"),
    "unknown key": (_edit(_set("ee_positon", [])), "unknown key.*ee_positon"),
    "negative gripper": (
        _edit(_rows("gripper_widths", lambda v: [-0.01] + v[1:])),
        "gripper_widths",
    ),
    "non-increasing times": (
        _edit(_rows("times", lambda v: v[:4] + [v[3]] + v[5:])),
        r"times.*strictly increasing",
    ),
    "unknown task": (_edit(_set("task", "sort")), "task"),
    "end_wait_portion out of range": (_edit(_set("end_wait_portion", 1.5)), "end_wait_portion"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED_FILES))
def test_malformed_files_are_rejected(tmp_path: Path, case: str):
    build, field_name = MALFORMED_FILES[case]
    text = build()
    path = tmp_path / "bad.json"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    with pytest.raises(DemonstrationError, match=field_name) as info:
        Demonstration.load(path)
    assert str(path) in str(info.value)
    assert isinstance(info.value, ValueError)


def test_missing_file_is_file_not_found(tmp_path: Path):
    with pytest.raises(FileNotFoundError):
        Demonstration.load(tmp_path / "nope.json")


# --------------------------------------------------------------------------- published format
def _published(**changes) -> dict:
    data = {
        "task_name": "pick_and_place",
        "end_wait_portion": 0.1,
        "offset": [0.01, -0.02, 0.03, -0.004],
        "anchor_points": [["object", 2, [0.1, 0.1, 0.02]], ["target", 99, [-0.1, -0.1, 0.12]]],
        "data": [
            [0, [0.0, 0.0, 0.2], 0.08],
            [1, [0.05, 0.05, 0.1], 0.08],
            [2, [0.1, 0.1, 0.03], 0.04],
            [3, [0.0, 0.0, 0.1], 0.02],
            [4, [-0.1, -0.1, 0.13], 0.02],
        ],
    }
    data.update(changes)
    return data


def test_published_import(tmp_path: Path):
    path = tmp_path / "pick_and_place.json"
    path.write_text(json.dumps(_published()))
    demo = Demonstration.from_one_act_play_json(path)
    assert demo.task == "pick_and_place"
    assert len(demo) == 5
    # offset added to every row, xyz and grip; grip already in metres
    np.testing.assert_allclose(demo.ee_positions[2], [0.11, 0.08, 0.06])
    np.testing.assert_allclose(demo.gripper_widths, [0.076, 0.076, 0.036, 0.016, 0.016])
    # anchor positions are body positions: no offset
    np.testing.assert_array_equal(demo.anchors[0].position, [0.1, 0.1, 0.02])
    # past-the-end index means the end
    assert [a.index for a in demo.anchors] == [2, 4]
    assert demo.metadata["anchor_indices_in_file"] == [2, 99]
    np.testing.assert_array_equal(demo.times, [0, 1, 2, 3, 4])
    assert demo.end_wait_portion == 0.1
    assert demo.source == "one_act_play_json:pick_and_place.json"
    # load() detects the format and gives the same value
    assert Demonstration.load(path) == demo
    # and converting to our format keeps it
    assert Demonstration.load(demo.save(tmp_path / "ours.json")) == demo


def test_published_import_time_unit_and_defaults(tmp_path: Path):
    data = _published(task_name="push")
    del data["offset"], data["end_wait_portion"]
    path = tmp_path / "push.json"
    path.write_text(json.dumps(data))
    demo = Demonstration.from_one_act_play_json(path, time_unit_s=0.04)
    np.testing.assert_allclose(demo.times, np.arange(5) * 0.04)
    np.testing.assert_array_equal(demo.ee_positions[0], [0.0, 0.0, 0.2])
    assert demo.end_wait_portion == 0.1


def test_published_import_repeated_timestamps_fall_back_to_uniform(tmp_path: Path):
    data = _published()
    for row, t in zip(data["data"], [0.0, 0.5, 0.5, 1.5, 2.0], strict=True):
        row[0] = t
    path = tmp_path / "dup.json"
    path.write_text(json.dumps(data))
    with pytest.warns(UserWarning, match="not strictly increasing"):
        demo = Demonstration.from_one_act_play_json(path)
    assert len(demo) == 5  # every row kept, anchor indices unchanged
    np.testing.assert_allclose(demo.times, [0.0, 0.5, 1.0, 1.5, 2.0])
    assert demo.metadata["times_from"].startswith("uniform")


def test_published_import_is_deterministic(tmp_path: Path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(_published()))
    b.write_text(json.dumps(_published()))
    assert (
        Demonstration.from_one_act_play_json(a).hash()
        == Demonstration.from_one_act_play_json(b).hash()
    )


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"task_name": "wipe"}, "task_name"),
        ({"data": [[0, [0, 0, 0], 0.08]]}, "at least 2 rows"),
        ({"offset": [0, 0, 0]}, "offset"),
        ({"anchor_points": [["object", 2, [0.1, 0.1, 0.02]]]}, "missing body 'target'"),
        ({"anchor_points": [["object", 2.5, [0, 0, 0]], ["target", 4, [1, 1, 1]]]}, "index"),
        ({"data": [[0, [0, 0, float("nan")], 0.08]] * 3}, "position"),
    ],
)
def test_published_import_rejects(tmp_path: Path, changes, message):
    path = tmp_path / "bad_published.json"
    path.write_text(json.dumps(_published(**changes)))
    with pytest.raises(DemonstrationError, match=message) as info:
        Demonstration.load(path)
    assert str(path) in str(info.value)


def test_published_import_warning_points_at_the_caller(tmp_path: Path):
    data = _published()
    data["data"][2][0] = data["data"][1][0]
    path = tmp_path / "dup.json"
    path.write_text(json.dumps(data))
    for read in (Demonstration.load, Demonstration.from_one_act_play_json):
        with pytest.warns(UserWarning, match="not strictly increasing") as record:
            read(path)
        assert [w.filename for w in record] == [__file__]


def test_file_format_readers_give_fields_and_never_import_the_value(tmp_path: Path):
    demo = valid_demo("stack")
    assert Demonstration(**fields_from_dict(demo.to_dict(), where="memory")) == demo
    data = _published()
    path = tmp_path / "p.json"
    path.write_text(json.dumps(data))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fields = one_act_play_fields(data, where="memory", file_name="p.json")
    assert Demonstration(**fields) == Demonstration.from_one_act_play_json(path)
    # the value imports its file formats, never the other way round (no import cycle)
    code = "import sys, oneact_gym.demo.formats; print('oneact_gym.demo.value' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# --------------------------------------------------------------------------- bundled demos
def test_bundled_demo_unknown_name_lists_valid_ones():
    with pytest.raises(ValueError, match="push.*pick_and_place.*stack"):
        bundled_demo("wipe")


@pytest.fixture
def demos_dir(tmp_path: Path, monkeypatch) -> Path:
    """Point bundled_demo at an empty folder instead of the installed oneact_gym/demo/bundled."""
    import oneact_gym.demo.value as mod

    monkeypatch.setattr(mod.resources, "files", lambda package: tmp_path)
    (tmp_path / "bundled").mkdir()
    return tmp_path / "bundled"


@pytest.mark.parametrize("name", ["push", "pick-and-place", "stack"])
def test_bundled_demo_missing_file_is_named(demos_dir: Path, name: str):
    key = name.replace("-", "_")
    with pytest.raises(FileNotFoundError, match=f"oneact_gym/demo/bundled/{key}.json"):
        bundled_demo(name)


def test_bundled_demo_loads_the_package_file(demos_dir: Path):
    demo = valid_demo("pick_and_place")
    demo.save(demos_dir / "pick_and_place.json")
    assert bundled_demo("pick-and-place") == demo
    assert bundled_demo("pick_and_place") == demo


def test_bundled_demo_of_a_task_without_one_says_so(slide_task):
    with pytest.raises(ValueError, match=r"'slide' ships no demonstration.*--demo FILE"):
        bundled_demo("slide")


#: Content hashes of the shipped demos. Datasets record the hash of the demo they came from, so
#: these change only when a bundled demo is re-recorded on purpose (then update them here).
BUNDLED_HASHES = {
    "push": "b5f6010a5d20f1345a4ac8c19d9f688a856145644b939b0adb95cbbff47be12d",
    "pick_and_place": "03784457f4464ba5f5abfd45e984e12b7bd7ca19afb40c6157cf471b314eec9b",
    "stack": "03111afa71fc28011277f2c6baaa44d458e54b00b0876f4f933f15eb07cb29e3",
}


@pytest.mark.parametrize("task", sorted(BUNDLED_HASHES))
def test_bundled_demos_keep_their_content_hash(task: str, tmp_path: Path):
    demo = bundled_demo(task)
    assert demo.task == task
    assert demo.hash() == BUNDLED_HASHES[task]
    assert hash(demo) == hash(BUNDLED_HASHES[task])
    assert Demonstration.load(demo.save(tmp_path / "again.json")) == demo


# --------------------------------------------------------------------------- recording
@pytest.mark.parametrize("task", ["push", "stack"])
def test_recorder_reproduces_the_bundled_demo(task: str):
    """The scripted operator through DemoRecorder records the shipped file, bit for bit."""
    from oneact_gym.teleop.scripted_operator import record_scripted_demo

    demo, success = record_scripted_demo(task)
    assert success
    assert demo == bundled_demo(task)
    assert demo.metadata["control_period_s"] == 0.04


def test_recorder_names_what_is_wrong():
    import gymnasium as gym

    from oneact_gym.demo.recording import DemoRecorder
    from oneact_gym.envs.protocol import TaskEnvError

    with pytest.raises(TaskEnvError, match="task_spec"):
        DemoRecorder(object())
    env = gym.make("OneAct/Push-v0")
    try:
        rec = DemoRecorder(env)
        assert rec.task == "push"
        with pytest.raises(RuntimeError, match="start"):
            rec.mark_anchor("object")
        rec.start(seed=0)
        with pytest.raises(ValueError, match=r"'object1' is not an anchor of task 'push'"):
            rec.mark_anchor("object1")
    finally:
        env.close()
