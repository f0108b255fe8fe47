"""The parameter rules of vmj.params: each constraint, the messages, validate()."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from vmj.errors import ParameterError, VmjError
from vmj.params import InstanceOf, Interval, OneOf, Table, check, describe, validate


@pytest.mark.parametrize(
    ("interval", "good", "bad"),
    [
        (Interval(int, 1, None), [1, 2, np.int64(7), 10**12], [0, -1, 1.0, True, "1", None]),
        (Interval(float, 0, None, closed="neither"), [1e-300, 2, 0.5], [0, 0.0, -1e-9, np.inf]),
        (Interval(float, 0, 1, closed="right"), [1.0, 0.5, 1], [0.0, 1.0000001, np.nan]),
        (Interval(float, 0, 1, closed="left"), [0.0, 0.999], [1.0, -0.0 - 1e-12]),
        (Interval(float, None, 5), [-1e9, 5.0], [5.0001, -np.inf]),
    ],
)
def test_interval_membership(interval: Interval, good: list[Any], bad: list[Any]) -> None:
    for v in good:
        assert interval.is_satisfied_by(v), v
    for v in bad:
        assert not interval.is_satisfied_by(v), v


def test_interval_words() -> None:
    assert str(Interval(int, 1, None)) == "an integer >= 1"
    assert str(Interval(float, 0, None, closed="neither")) == "a finite number > 0"
    assert str(Interval(float, 0, 1, closed="right")) == "a finite number in (0, 1]"
    assert str(Interval(float, None, 2.5, closed="left")) == "a finite number < 2.5"
    assert describe([Interval(int, 1, None), None]) == "an integer >= 1 or None"


def test_bad_intervals_are_refused() -> None:
    with pytest.raises(TypeError):
        Interval(str, 0, 1)
    with pytest.raises(ValueError, match="empty"):
        Interval(float, 2, 1)


def test_one_of_and_instance_of() -> None:
    c = OneOf("fixed", "residual")
    assert c.is_satisfied_by("fixed")
    assert not c.is_satisfied_by("Fixed")
    assert not c.is_satisfied_by(None)
    assert str(c) == "one of fixed, residual"
    b = InstanceOf(bool)
    assert b.is_satisfied_by(False)
    assert not b.is_satisfied_by(0)
    assert not InstanceOf(int).is_satisfied_by(True)


def test_check_message_and_cli_wording() -> None:
    with pytest.raises(ParameterError) as info:
        check("max_iter", 0, [Interval(int, 1, None)])
    err = info.value
    assert str(err) == "max_iter must be an integer >= 1, got 0"
    assert err.message_for("--max-iter") == "--max-iter must be an integer >= 1, got 0"
    assert isinstance(err, VmjError)
    assert isinstance(err, ValueError)
    check("k", None, [Interval(int, 1, None), None])


def test_validate_table_order_and_unknown_names() -> None:
    table: Table = {"a": [Interval(int, 0, None)], "b": [OneOf("x", "y")]}
    validate({"a": 3, "b": "y"}, table)
    with pytest.raises(ParameterError, match=r"^a must"):
        validate({"b": "z", "a": -1}, table)
    with pytest.raises(VmjError, match="unknown parameter 'c'"):
        validate({"a": 1, "c": 2}, table)
    validate({"a": 1, "c": 2}, table, strict=False)


def test_matches_and_the_scheduler_address() -> None:
    from vmj.params import Matches
    from vmj.study.sweep import SCHEDULER_ADDRESS

    assert Matches("a+", "some a").is_satisfied_by("aaa")
    assert not Matches("a+", "some a").is_satisfied_by("aab")
    assert not Matches("a+", "some a").is_satisfied_by(3)
    good = ["tcp://127.0.0.1:8786", "127.0.0.1:8786", "tls://host.example:1", "[::1]:8786",
            "inproc://192.168.1.2/1234/1"]  # fmt: skip
    bad = ["not-an-address", "tcp://host", "tcp://host:port", "", "tcp://:8786", "gopher://h:1"]
    assert all(SCHEDULER_ADDRESS.is_satisfied_by(a) for a in good)
    assert not any(SCHEDULER_ADDRESS.is_satisfied_by(a) for a in bad)
    with pytest.raises(ParameterError, match="must be an address like tcp://HOST:PORT"):
        check("scheduler", "not-an-address", [SCHEDULER_ADDRESS, None])
