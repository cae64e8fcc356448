"""The nodes' parameter classes (ddpg_ros.parameter_spec, no rclpy): each field's annotation is the
type its spec declares, and `defaults` gives every default."""

from __future__ import annotations

import dataclasses
import math
import typing

import pytest

from ddpg_ros.parameter_spec import UnsetArray
from policy_node.parameters import PolicyParameters
from recorder.parameters import RecorderParameters
from sim_node.parameters import SimParameters

CLASSES = (SimParameters, PolicyParameters, RecorderParameters)


def _declared_type(default) -> object:
    """The annotation a field of this default must carry: what rclpy gives its value."""
    if isinstance(default, UnsetArray):
        return list[str] | None if default.type_name == "string_array" else None
    if isinstance(default, list):
        return list[type(default[0])]
    return type(default)


@pytest.mark.parametrize("params_class", CLASSES, ids=lambda c: c.__name__)
def test_each_field_is_annotated_with_its_parameters_type(params_class):
    hints = typing.get_type_hints(params_class)
    specs = params_class.specs()
    assert [spec.name for spec in specs] == [field.name for field in dataclasses.fields(params_class)]
    wrong = [f"{spec.name}: {hints[spec.name]} for a default of {spec.default!r}" for spec in specs
             if hints[spec.name] != _declared_type(spec.default)]
    assert not wrong, "annotations that disagree with their defaults:\n" + "\n".join(wrong)


@pytest.mark.parametrize("params_class", CLASSES, ids=lambda c: c.__name__)
def test_defaults_are_the_specs_defaults_with_changes(params_class):
    defaults = params_class.defaults()
    for spec in params_class.specs():
        expected = None if isinstance(spec.default, UnsetArray) else spec.default
        assert getattr(defaults, spec.name) == expected, spec.name
    first = params_class.specs()[0].name
    assert getattr(params_class.defaults(**{first: "x"}), first) == "x"
    with pytest.raises(TypeError):
        params_class.defaults(no_such_parameter=1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(defaults, first, "y")


def _numeric_specs():
    return [(c.__name__, spec) for c in CLASSES for spec in c.specs()
            if type(spec.default) in (int, float) or (isinstance(spec.default, list) and spec.name != "namespaces"
                                                       and spec.default and type(spec.default[0]) is float)]


@pytest.mark.parametrize("owner, spec", _numeric_specs(), ids=lambda x: x if isinstance(x, str) else x.name)
def test_every_number_parameter_refuses_what_is_not_a_finite_number(owner, spec):
    """Anyone on the domain can set a live parameter: NaN, inf and text are refused with a reason."""
    assert spec.check is not None, f"{owner}.{spec.name} has no check"
    wrap = (lambda v: [v]) if isinstance(spec.default, list) else (lambda v: v)
    for value in (math.nan, math.inf, -math.inf, "1.0", True):
        reason = spec.check(wrap(value))
        assert reason and "\n" not in reason, (spec.name, value)
    assert spec.check(wrap(spec.default[0] if isinstance(spec.default, list) else spec.default)) is None


@pytest.mark.parametrize("name", ["rate_hz", "action_timeout", "obs_noise", "inject_delay_ms", "diagnostics_period",
                                  "housekeeping_period", "stats_window"])
def test_sim_node_bounds_what_a_huge_value_breaks(name):
    check = {s.name: s.check for s in SimParameters.specs()}[name]
    assert "must be <=" in check(10**300 if name == "stats_window" else 1e300)


@pytest.mark.parametrize("params_class, name, value, reason", [
    (PolicyParameters, "exploration_sigma", 1e300, "must be <= 10"),
    (PolicyParameters, "ou_theta", 3.0, "must be <= 2"),
    (PolicyParameters, "watch_period", math.inf, "must be a finite number"),
    (PolicyParameters, "seed", -1, "must be >= 0"),
    (PolicyParameters, "checkpoint", "~nosuchuser_ddpg/actor.safetensors", "names a user with no home folder"),
    (PolicyParameters, "checkpoint", "/tmp/a\0b", "must not hold a NUL character"),
    (PolicyParameters, "exploration", "x" * 10000, "got 'xxxxxxx"),
    (PolicyParameters, "interface", "/dev/zero", "must name a regular file, got '/dev/zero'"),
    (PolicyParameters, "interface", "/", "must name a regular file"),
    (RecorderParameters, "qos_depth", 2**31, "must be <= 1e+06"),
    (RecorderParameters, "flush_period", 1e300, "must be <= 3600"),
    (RecorderParameters, "output", "~nosuchuser_ddpg/bag", "names a user with no home folder"),
    (SimParameters, "env_id", "~nosuchuser_ddpg/task.yaml", "names a user with no home folder"),
    (SimParameters, "obs_noise_scale", [1.0, -1.0], "must be >= 0, got -1 (value 1)"),
    (SimParameters, "drop_rate", math.nan, "must be a finite number"),
])
def test_hostile_values_are_refused_with_their_reason(params_class, name, value, reason):
    got = {s.name: s.check for s in params_class.specs()}[name](value)
    assert got and reason in got and len(got) < 200, got


def test_ordinary_values_pass():
    checks = {s.name: s.check for s in SimParameters.specs()}
    assert checks["env_id"]("Pendulum-v1") is None and checks["env_id"]("~/task.yaml") is None
    assert checks["rate_hz"](100_000.0) is None and checks["inject_delay_ms"](10_000) is None
    assert checks["obs_noise_scale"]([0.0, 1e9]) is None


def test_a_task_file_must_be_a_regular_file_where_it_exists(tmp_path):
    import os

    check = {s.name: s.check for s in SimParameters.specs()}["env_id"]
    os.mkfifo(tmp_path / "task.yaml")
    assert "must name a regular file" in check(str(tmp_path / "task.yaml"))  # a reader would block on it
    (tmp_path / "folder.yaml").mkdir()
    assert "must name a regular file" in check(str(tmp_path / "folder.yaml"))
    (tmp_path / "real.yaml").write_text("{}")
    assert check(str(tmp_path / "real.yaml")) is None and check(str(tmp_path / "not_yet.yaml")) is None
