"""The nodes' parameter classes (ddpg_ros.parameter_spec, no rclpy): each field's annotation is the
type its spec declares, and `defaults` gives every default."""

from __future__ import annotations

import dataclasses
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
