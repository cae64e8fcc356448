"""A node's ROS parameters as data, without rclpy: what each one is, and the checks of its values.

Each node writes its parameters once, as the fields of one frozen dataclass (as ros2_controllers'
generate_parameter_library makes one `params_` struct of a YAML file), read as
`node.params.rate_hz`:

    @dataclass(frozen=True)
    class SimParameters(NodeParameterSet):
        rate_hz: float = parameter(0.0, "loop rate in realtime mode", live=True, check=at_least(0.0))

Each field's annotation is its value's type, so editors and mypy see them; `specs()` turns the
fields into `ParameterSpec`s, in their order, which ddpg_ros.ros.parameters declares on a node
and `usage` prints for `--help`; `defaults(**changes)` is an instance for a test. The cores take
these classes, so their tests build parameters without ROS.

Anyone on the ROS domain can set a live parameter (these wheels have no DDS-Security), so each
check refuses what would break the node rather than trusting the caller: NaN and inf where a
finite number is meant, values past an upper bound where a huge one overflows a wait or a
buffer, and paths whose `~user` has no home or that hold a NUL.
"""

from __future__ import annotations

import dataclasses
import math
import os
import stat
from dataclasses import dataclass
from functools import cache
from typing import Any, Callable, Self

from ddpg_ros.user_files import UserFileError, user_path

Check = Callable[[Any], "str | None"]  # why a value is refused, or None

# The longest period, timeout or wait a parameter may give, in seconds: nothing in a loop waits
# an hour for anything, and rcl takes waits and timers in int64 nanoseconds (292 years), which
# 1e300 or inf overflow (OverflowError in the wait).
LONGEST_WAIT_S = 3600.0


@dataclass(frozen=True)
class UnsetArray:
    """The default of an array parameter that has none: only its type, which rclpy declares it by."""

    type_name: str  # rclpy's Parameter.Type name, lower case


STRING_ARRAY = UnsetArray("string_array")


@dataclass(frozen=True)
class ParameterSpec:
    name: str
    default: Any            # its type is the parameter's type; an UnsetArray for an array without default
    description: str
    live: bool = False      # applied while the node runs; otherwise read-only
    check: Check | None = None

    @property
    def type_name(self) -> str:
        if isinstance(self.default, UnsetArray):
            return self.default.type_name
        return {bool: "bool", int: "integer", float: "double", str: "string"}.get(type(self.default), "array")

    @property
    def value_default(self) -> Any:
        """The value a node has when nothing sets it: rclpy leaves an unset array None."""
        if isinstance(self.default, UnsetArray):
            return None
        return list(self.default) if isinstance(self.default, list) else self.default


_SPEC = "ddpg_ros.parameter_spec"  # the metadata key of a field's spec


def parameter(default: Any, description: str, *, live: bool = False, check: Check | None = None) -> Any:
    """A field of a NodeParameterSet: no dataclass default, so a node's values are all given
    (declared), and a test's come from `defaults`."""
    return dataclasses.field(metadata={_SPEC: ParameterSpec("", default, description, live, check)})


class NodeParameterSet:
    """The base of a node's parameters class (a frozen dataclass of `parameter` fields)."""

    @classmethod
    def specs(cls) -> tuple[ParameterSpec, ...]:
        return _specs(cls)

    @classmethod
    def defaults(cls, **changes: Any) -> Self:
        """Every parameter at its default but `changes` (a TypeError names an unknown one)."""
        return cls(**{**{spec.name: spec.value_default for spec in cls.specs()}, **changes})


@cache
def _specs(params_class: type) -> tuple[ParameterSpec, ...]:
    return tuple(dataclasses.replace(field.metadata[_SPEC], name=field.name)
                 for field in dataclasses.fields(params_class))


def _shown(value) -> str:
    """A refused value as a reason quotes it: one line, at most 80 characters."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def one_of(*choices: str) -> Check:
    return lambda v: None if v in choices else f"must be one of {', '.join(choices)}, got {_shown(v)}"


def finite(v) -> str | None:
    """A number that is not NaN or infinite (the other checks of numbers start here)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return f"must be a number, got {_shown(v)}"
    return None if math.isfinite(v) else f"must be a finite number, got {v}"


def at_least(low: float, at_most: float | None = None) -> Check:
    """A finite number >= `low` (and <= `at_most`)."""
    def check(v) -> str | None:
        if finite(v):
            return finite(v)
        if not v >= low:
            return f"must be >= {low:g}, got {v:g}"
        return f"must be <= {at_most:g}, got {v:g}" if at_most is not None and v > at_most else None
    return check


def above(low: float, at_most: float | None = None) -> Check:
    """A finite number > `low` (and <= `at_most`)."""
    def check(v) -> str | None:
        if finite(v):
            return finite(v)
        if not v > low:
            return f"must be > {low:g}, got {v:g}"
        return f"must be <= {at_most:g}, got {v:g}" if at_most is not None and v > at_most else None
    return check


positive = above(0.0)


def every(each: Check) -> Check:
    """An array whose every value passes `each`."""
    def check(values) -> str | None:
        for index, value in enumerate(values):
            reason = each(value)
            if reason:
                return f"{reason} (value {index})"
        return None
    return check


def user_path_text(v) -> str | None:
    """A path someone else set: '' (none), or text with no NUL whose `~user` has a home (pathlib
    raises RuntimeError for one that has none; os calls raise ValueError for a NUL)."""
    if not isinstance(v, str):
        return f"must be a path, got {_shown(v)}"
    if "\0" in v:
        return f"must not hold a NUL character, got {_shown(v)}"
    try:
        user_path(v, "")
    except UserFileError:
        return f"names a user with no home folder: {_shown(v)}"
    return None


def user_file_path(v) -> str | None:
    """`user_path_text`, and a regular file where the path exists: reading /dev/zero never ends, a
    FIFO blocks the reader, a folder is no file. (One not there yet is its reader's to report.)"""
    reason = user_path_text(v)
    if reason or not v:
        return reason
    try:
        mode = os.stat(user_path(v, "")).st_mode
    except OSError:
        return None
    return None if stat.S_ISREG(mode) else f"must name a regular file, got {_shown(v)}"


def usage(prog: str, summary: str, specs: tuple[ParameterSpec, ...]) -> str:
    """What `EXE --help` prints: how to pass parameters, and each one."""
    width = max(len(s.name) for s in specs)
    lines = [f"usage: {prog} [--help] [--ros-args -p NAME:=VALUE ... --params-file FILE -r __ns:=/NS]",
             "", summary, "",
             "parameters ([live]: `ros2 param set` applies it while running; the others are read-only):"]
    for s in specs:
        default = "" if isinstance(s.default, UnsetArray) else f" = {s.default!r}"
        lines.append(f"  {s.name:<{width}}  {s.type_name}{default}{'  [live]' if s.live else ''}")
        lines.append(f"  {'':<{width}}  {s.description}")
    return "\n".join(lines)
