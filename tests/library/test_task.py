"""Task files: the example parses, round trips through a dict and the library; bad files fail
with the step index and the field."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from library_helpers import EXAMPLES

from cdmp.errors import LibraryError
from cdmp.protocol import GripperAction, RetreatPolicy, Space
from library.store import Library
from library.task import (
    GripperStep,
    PrimitiveStep,
    Task,
    TaskFileError,
    WaitStep,
    load_task,
)

HEAD = 'name = "t"\n'


def test_choices_are_the_protocol_enums_and_dicts_keep_the_wire_strings() -> None:
    grip = GripperStep("grasp")
    step = PrimitiveStep("reach", space="task", retreat="retrace")
    assert grip.action is GripperAction.GRASP
    assert step.space is Space.TASK and step.retreat is RetreatPolicy.RETRACE
    assert PrimitiveStep("reach").space is Space.JOINT  # the defaults are members too
    for value in (grip.to_dict()["action"], step.to_dict()["space"], step.to_dict()["retreat"]):
        assert type(value) is str  # plain strings in what the library stores
    assert GripperStep(GripperAction.OPEN) == GripperStep("open")
    with pytest.raises(TaskFileError) as err:
        GripperStep("release")
    assert err.value.allowed == ("open", "close", "grasp")


def test_burndy_example_is_the_thesis_task() -> None:
    task = load_task(EXAMPLES / "burndy.toml")
    assert task.name == "burndy"
    assert task.primitives == ("reach-object-vicinity", "go-down-extended-pose", "turn-and-pull")
    kinds = [s.kind for s in task.steps]
    assert kinds == ["gripper", "primitive", "primitive", "gripper", "wait", "primitive"]
    assert task.steps[0] == GripperStep("open")
    assert task.steps[3] == GripperStep("grasp")
    reach = task.steps[1]
    assert isinstance(reach, PrimitiveStep)
    assert reach.space == "task"
    # Table 5.11 "New Goal", mm -> m
    assert reach.goal == pytest.approx((0.51989, 0.57694, 0.28124))
    assert reach.start is None  # starts from the robot's actual pose
    for step in task.steps:
        if isinstance(step, PrimitiveStep):
            assert step.timeout > 0 and step.threshold > 0


def test_task_round_trips_through_dict_and_library(tmp_path: Path) -> None:
    task = load_task(EXAMPLES / "burndy.toml")
    assert Task.from_dict(task.to_dict()) == task
    lib = Library(tmp_path)
    lib.put("task", task.name, task.to_dict(), label="burndy")
    again = Task.from_dict(Library(tmp_path).get("task", "burndy").body)
    assert again == task


def test_defaults_and_text_source() -> None:
    task = load_task(
        HEAD + '[[steps]]\nkind = "primitive"\nprimitive = "p"\n'
        '[[steps]]\nkind = "wait"\nseconds = 0\n'
    )
    step = task.steps[0]
    assert step == PrimitiveStep("p")
    assert (step.space, step.tau, step.retreat, step.goal) == ("joint", 1.0, "phase", None)
    assert task.steps[1] == WaitStep(0.0)
    assert task.description == ""


def test_task_space_quaternion_goal_is_normalised() -> None:
    step = PrimitiveStep("p", space="task", goal=(0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0005))
    norm = math.sqrt(sum(c * c for c in step.goal[3:]))
    assert norm == pytest.approx(1.0, abs=1e-12)
    assert step.goal[:3] == (0.1, 0.2, 0.3)


def test_integers_are_accepted_as_numbers() -> None:
    task = load_task(
        HEAD + '[[steps]]\nkind = "primitive"\nprimitive = "p"\ntau = 2\n'
        "goal = [0, 1, 2]\ntimeout = 10\n"
    )
    assert task.steps[0].tau == 2.0 and isinstance(task.steps[0].tau, float)
    assert task.steps[0].goal == (0.0, 1.0, 2.0)


def _prim(extra: str) -> str:
    return (
        HEAD + '[[steps]]\nkind = "wait"\nseconds = 1\n'
        '[[steps]]\nkind = "primitive"\nprimitive = "p"\n' + extra
    )


# (toml text, step index or None, field or None, words in the message)
BAD = [
    ("", None, "name", "required"),
    (HEAD, None, "steps", "required"),
    (HEAD + "steps = []\n", None, "steps", "1-1000 steps"),
    (HEAD + "steps = 3\n", None, "steps", "array of tables"),
    (HEAD + "colour = 1\n[[steps]]\nkind='wait'\nseconds=1\n", None, "colour", "unknown top-level"),
    ('name = "../x"\n[[steps]]\nkind="wait"\nseconds=1\n', None, "name", "path"),
    ('name = 3\n[[steps]]\nkind="wait"\nseconds=1\n', None, "name", "string"),
    (HEAD + 'description = 5\n[[steps]]\nkind="wait"\nseconds=1\n', None, "description", "string"),
    ("schema = 2\n" + HEAD + '[[steps]]\nkind="wait"\nseconds=1\n', None, "schema", "newer"),
    ("schema = 0\n" + HEAD + '[[steps]]\nkind="wait"\nseconds=1\n', None, "schema", "unknown"),
    ('schema = "1"\n' + HEAD + '[[steps]]\nkind="wait"\nseconds=1\n', None, "schema", "integer"),
    (HEAD + "[[steps]]\nseconds = 1\n", 0, "kind", "missing"),
    (HEAD + '[[steps]]\nkind = "dance"\n', 0, "kind", "unknown step kind 'dance'"),
    (HEAD + "[[steps]]\nkind = 7\n", 0, "kind", "unknown step kind"),
    (HEAD + '[[steps]]\nkind = "wait"\n', 0, "seconds", "required"),
    (HEAD + '[[steps]]\nkind = "wait"\nseconds = -1\n', 0, "seconds", ">= 0"),
    (HEAD + '[[steps]]\nkind = "wait"\nseconds = nan\n', 0, "seconds", "finite"),
    (HEAD + '[[steps]]\nkind = "wait"\nseconds = inf\n', 0, "seconds", "finite"),
    (HEAD + '[[steps]]\nkind = "wait"\nseconds = "1"\n', 0, "seconds", "number"),
    (HEAD + '[[steps]]\nkind = "wait"\nseconds = true\n', 0, "seconds", "number"),
    (HEAD + '[[steps]]\nkind = "wait"\nseconds = 1\nextra = 2\n', 0, "extra", "unknown key"),
    (HEAD + '[[steps]]\nkind = "gripper"\naction = "squeeze"\n', 0, "action", "'grasp'"),
    (HEAD + '[[steps]]\nkind = "gripper"\n', 0, "action", "required"),
    (_prim(""), None, None, None),  # control: the helper itself makes a valid task
    (_prim("timeout = -5.0\n"), 1, "timeout", "> 0"),
    (_prim("timeout = 0\n"), 1, "timeout", "> 0"),
    (_prim("timeout = nan\n"), 1, "timeout", "finite"),
    (_prim("tau = 0\n"), 1, "tau", "> 0"),
    (_prim("tau = -inf\n"), 1, "tau", "finite"),
    (_prim("threshold = -0.01\n"), 1, "threshold", "> 0"),
    (_prim('space = "cartesian"\n'), 1, "space", "'joint', 'task'"),
    (_prim('retreat = "run"\n'), 1, "retreat", "'retrace'"),
    (_prim("goal = []\n"), 1, "goal", "list of 1-64"),
    (_prim("goal = 0.5\n"), 1, "goal", "list of"),
    (_prim("goal = [0.1, nan]\n"), 1, "goal", "element 1"),
    (_prim('goal = [0.1, "a"]\n'), 1, "goal", "element 1"),
    (_prim("goal = [1, 2]\nstart = [1, 2, 3]\n"), 1, "start", "'goal' has 2"),
    (_prim('space = "task"\ngoal = [1, 2]\n'), 1, "goal", "3 values"),
    (_prim('space = "task"\ngoal = [0, 0, 0, 2, 0, 0, 0]\n'), 1, "goal", "unit norm"),
    (_prim('space = "task"\nstart = [0, 0, 0, 0, 0, 0, 0]\n'), 1, "start", "unit norm"),
    (_prim('primitive = "a/b"\n'), None, None, "not valid TOML"),  # duplicate key
    (HEAD + '[[steps]]\nkind = "primitive"\nprimitive = "a/b"\n', 0, "primitive", "path"),
    (HEAD + '[[steps]]\nkind = "primitive"\n', 0, "primitive", "required"),
    (HEAD + "steps = [1]\n", 0, None, "must be a table"),
    ("name = \n", None, None, "not valid TOML"),
]


@pytest.mark.parametrize(("text", "index", "field", "words"), BAD)
def test_bad_task_files_name_the_step_and_field(
    text: str, index: int | None, field: str | None, words: str | None
) -> None:
    if words is None:
        load_task(text)
        return
    with pytest.raises(TaskFileError) as err:
        load_task(text)
    exc = err.value
    assert isinstance(exc, LibraryError)
    assert words in exc.message
    assert exc.index == index
    assert exc.field == field
    assert exc.source == "<text>"
    if index is not None:
        assert f"steps[{index}]" in exc.message
    if field is not None:
        assert repr(field) in exc.message


def test_file_errors_name_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.toml"
    with pytest.raises(TaskFileError, match="nope.toml.*cannot read"):
        load_task(missing)
    bad = tmp_path / "bad.toml"
    bad.write_text(HEAD + '[[steps]]\nkind = "wait"\nseconds = -2\n')
    with pytest.raises(TaskFileError) as err:
        load_task(bad)
    assert err.value.source == str(bad) and err.value.index == 0
    assert str(bad) in err.value.message
    huge = tmp_path / "huge.toml"
    huge.write_bytes(b"#" * (2 << 20))
    with pytest.raises(TaskFileError, match="larger than"):
        load_task(huge)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe")
    with pytest.raises(TaskFileError, match="UTF-8"):
        load_task(str(binary))


def test_from_dict_refuses_what_toml_cannot_express() -> None:
    good = load_task(EXAMPLES / "burndy.toml").to_dict()
    bad = dict(good, steps=[*good["steps"][:2], {"kind": "wait", "seconds": float("nan")}])
    with pytest.raises(TaskFileError) as err:
        Task.from_dict(bad, source="library task 'burndy'")
    assert err.value.index == 2 and err.value.field == "seconds"
    assert err.value.message.startswith("library task 'burndy': steps[2]")
    with pytest.raises(TaskFileError, match="a task must be a table"):
        Task.from_dict([1, 2])  # type: ignore[arg-type]
    with pytest.raises(TaskFileError, match="must be a PrimitiveStep"):
        Task("t", steps=({"kind": "wait"},))  # type: ignore[arg-type]


def test_library_refuses_an_invalid_task_body(lib: Library) -> None:
    with pytest.raises(TaskFileError, match=r"steps\[0\]: field 'seconds'"):
        lib.put("task", "t", {"name": "t", "steps": [{"kind": "wait", "seconds": -1}]})
    assert lib.list() == ((), ())


def test_dataclasses_are_frozen_and_validate_on_construction() -> None:
    step = WaitStep(1.0)
    with pytest.raises(AttributeError):
        step.seconds = 2.0  # type: ignore[misc]
    with pytest.raises(TaskFileError, match="'timeout'"):
        PrimitiveStep("p", timeout=-1.0)
