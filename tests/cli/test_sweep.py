"""``vmj sweep`` through the command line: dry run, JSON, resuming, one-line errors."""

from __future__ import annotations

import inspect
import json
import sys
from pathlib import Path
from types import UnionType
from typing import Annotated, Any, Literal, Union, get_args, get_origin, get_type_hints

import pytest

from tests.conftest import RunVmj
from tests.study.conftest import SMALL_PLAN


@pytest.fixture
def plan(tmp_path: Path) -> Path:
    path = tmp_path / "plan.toml"
    path.write_text(SMALL_PLAN)
    return path


def test_dry_run_lists_the_cells_and_writes_nothing(
    tmp_path: Path, vmj: RunVmj, plan: Path
) -> None:
    out = tmp_path / "out"
    r = vmj("sweep", plan, "-o", out, "--dry-run")
    assert r.code == 0, r.err
    lines = r.out.splitlines()
    assert len(lines) == 8
    assert lines[0] == "memory_seed=1/corrupt_type=occlusion/corrupt_fraction=0.0  to compute"
    assert r.err.startswith("8 cells, 8 to compute; about ")
    assert not out.exists()
    r = vmj("sweep", plan, "-o", out, "--dry-run", "--json")
    doc = json.loads(r.out)
    assert doc["to_compute"] == 8 and doc["estimate_s"] > 0 and len(doc["cells"]) == 8


def test_run_then_resume(tmp_path: Path, vmj: RunVmj, plan: Path) -> None:
    out = tmp_path / "out"
    r = vmj("sweep", plan, "-o", f"{out}/", "--json", "-q")
    assert r.code == 0, r.err
    doc = json.loads(r.out)
    assert (doc["cells"], doc["computed"], doc["skipped"]) == (8, 8, 0)
    assert {"collect", "neighbours", "estimate", "write"} <= set(doc["stages_s"])
    r = vmj("sweep", plan, "-o", out)
    assert r.code == 0, r.err
    assert "wrote " + str(out) + ": 0 cells computed, 8 already done" in r.err
    r = vmj("sweep", plan, "-o", out, "--dry-run")
    assert r.out.splitlines()[0].endswith("  done")
    # the plan given from the directory itself resumes too (its copy is not rewritten)
    assert vmj("sweep", out / "plan.toml", "-o", out, "-q").code == 0


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (["--workers", 0], "vmj: error: --workers must be an integer >= 1, got 0"),
        (["--workers", 2, "--scheduler", "tcp://127.0.0.1:1"],
         "vmj: error: give workers or scheduler, not both"),
    ],
)  # fmt: skip
def test_execution_options(
    tmp_path: Path, vmj: RunVmj, plan: Path, args: list[object], line: str
) -> None:
    r = vmj("sweep", plan, "-o", tmp_path / "out", *args)
    assert r.code == 2 and r.err == line + "\n"


def test_bad_plans_are_one_line_errors(tmp_path: Path, vmj: RunVmj, plan: Path) -> None:
    out = tmp_path / "out"
    for text, line in [
        (SMALL_PLAN.replace("[corrupt]", "[corupt]"), "unknown section [corupt]"),
        (SMALL_PLAN.replace("shift", "x").replace("seed = 3", "shift = 1"),
         "[corrupt] unknown key 'shift': vmj corrupt has no option --shift"),
        (SMALL_PLAN.replace("k = [20, 40]", "k = []"), "[estimate] k: empty axis"),
        (SMALL_PLAN.replace("n = 150", 'n = "150"'), "[memory] n: expected an integer"),
        (SMALL_PLAN.replace("fraction = [0.0, 0.3]", "fraction = [0.0, 2.0]"),
         "[corrupt] fraction must be a finite number in [0, 1], got 2.0"),
    ]:  # fmt: skip
        plan.write_text(text)
        r = vmj("sweep", plan, "-o", out)
        assert r.code == 2
        assert r.err == f"vmj: error: {plan}: {line}" + r.err.split(line, 1)[1]
        assert r.err.count("\n") == 1
    assert not out.exists()  # checked before any work
    r = vmj("sweep", tmp_path / "none.toml", "-o", out)
    assert (r.code, r.err) == (2, f"vmj: error: {tmp_path / 'none.toml'}: no such file\n")


def test_missing_dask_names_the_extra(
    tmp_path: Path, vmj: RunVmj, plan: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)
    r = vmj("sweep", plan, "-o", tmp_path / "out", "--workers", 2)
    assert r.code == 2
    assert r.err.count("\n") == 1 and "vmj[distributed]" in r.err, r.err
    assert not (tmp_path / "out").exists()


#: options of the commands that steer only their own output or files, not the numbers
_NOT_PLAN_KEYS = {"quiet", "json_out", "again", "list_scenarios", "require_converged"}


def _option_keys(func: Any) -> dict[str, tuple[str, Any, bool]]:
    """A command's options read from its Typer signature: name -> (kind, default, required);
    paths and output switches left out (how the sweep read its keys before the layers
    declared them)."""
    hints = get_type_hints(func, include_extras=True)
    out = {}
    for name, param in inspect.signature(func).parameters.items():
        base = get_args(hints[name])[0] if get_origin(hints[name]) is Annotated else hints[name]
        args = [a for a in get_args(base) if a is not type(None)]
        if get_origin(base) in (Union, UnionType) and len(args) == 1:
            base = args[0]
        kind = "str" if get_origin(base) is Literal else _KINDS.get(base)
        if kind is None or name in _NOT_PLAN_KEYS:
            continue
        required = param.default is inspect.Parameter.empty
        out[name] = (kind, None if required else param.default, required)
    return out


_KINDS: dict[Any, str] = {bool: "bool", int: "int", float: "float", str: "str"}


def test_the_declared_plan_keys_are_the_commands_options() -> None:
    # the layers declare the keys (vmj.study.keys); the commands take the same options
    from vmj.cli.collect import collect_command
    from vmj.cli.corrupt import corrupt_command
    from vmj.cli.estimate import estimate_command
    from vmj.cli.servo import servo_command
    from vmj.study.keys import plan_schema
    from vmj.study.plan import COMMANDS

    commands = {"collect": collect_command, "corrupt": corrupt_command,
                "estimate": estimate_command, "servo": servo_command}  # fmt: skip
    schema = plan_schema()
    for section, name in COMMANDS.items():
        declared = {k.name: (k.kind, k.default, k.required) for k in schema[section].values()}
        assert declared == _option_keys(commands[name]), section
        assert all(k.option == "--" + k.name.replace("_", "-") for k in schema[section].values())
