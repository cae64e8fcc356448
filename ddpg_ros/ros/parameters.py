"""A node's ROS parameters as users of ROS 2 nodes expect them.

Each node lists its parameters once, as `ParameterSpec`s: name, default, description,
whether it is applied while running (`live`) and what values it accepts (`check`).
`parameters_class` makes that list one frozen dataclass, the node's typed parameters (as
ros2_controllers' generate_parameter_library makes a `params_` struct of a YAML file), read as
`node.params.rate_hz`. From the class `NodeParameters`
- declares them, read-only unless live, so `ros2 param set` on env_id answers "failed"
  with the reason instead of "successful" and nothing;
- takes an integer where a float is expected (`-p rate_hz:=50`, `rate_hz: 50` in a params
  file or a launch file, `ros2 param set ... rate_hz 50`), as the YAML and the command line
  type it, and turns any other wrong type into one line (ConfigError, exit 2) at start-up;
- checks every start-up value and every live change, refusing a bad one with its reason;
- hands accepted live changes to the node's `apply`, as a new instance, on the node's own
  thread (the parameter services run in its slack time); `apply` may still refuse it, else
  the new instance replaces the current one whole;
and `usage` prints the list for `--help`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.parameter import Parameter

from ddpg_ros.errors import ConfigError

Check = Callable[[Any], "str | None"]  # why a value is refused, or None


@dataclass(frozen=True)
class ParameterSpec:
    name: str
    default: Any            # its type is the parameter's type; a Parameter.Type for an array without default
    description: str
    live: bool = False      # applied while the node runs; otherwise read-only
    check: Check | None = None

    @property
    def type_name(self) -> str:
        if isinstance(self.default, Parameter.Type):
            return self.default.name.lower()
        return {bool: "bool", int: "integer", float: "double", str: "string"}.get(type(self.default), "array")

    @property
    def python_type(self) -> type:
        """The type of its value: an array parameter's is a list (None where it has no default)."""
        if isinstance(self.default, (bool, int, float, str)):
            return type(self.default)
        return list


def parameters_class(class_name: str, specs: tuple[ParameterSpec, ...]) -> type:
    """A frozen dataclass with one field per spec, in their order; `SPECS` holds the specs."""
    fields = [(spec.name, spec.python_type) for spec in specs]
    return dataclasses.make_dataclass(class_name, fields, frozen=True, namespace={"SPECS": specs})


def one_of(*choices: str) -> Check:
    return lambda v: None if v in choices else f"must be one of {', '.join(choices)}, got {v!r}"


def at_least(low: float) -> Check:
    return lambda v: None if v >= low else f"must be >= {low:g}, got {v:g}"


def positive(v) -> str | None:
    return None if v > 0 else f"must be > 0, got {v:g}"


def usage(prog: str, summary: str, specs: tuple[ParameterSpec, ...]) -> str:
    """What `EXE --help` prints: how to pass parameters, and each one."""
    width = max(len(s.name) for s in specs)
    lines = [f"usage: {prog} [--help] [--ros-args -p NAME:=VALUE ... --params-file FILE -r __ns:=/NS]",
             "", summary, "",
             "parameters ([live]: `ros2 param set` applies it while running; the others are read-only):"]
    for s in specs:
        default = "" if isinstance(s.default, Parameter.Type) else f" = {s.default!r}"
        lines.append(f"  {s.name:<{width}}  {s.type_name}{default}{'  [live]' if s.live else ''}")
        lines.append(f"  {'':<{width}}  {s.description}")
    return "\n".join(lines)


def _as_declared_type(spec: ParameterSpec, given: Parameter) -> Parameter:
    """An integer given for a double parameter, as that double; anything else as given."""
    if isinstance(spec.default, float) and given.type_ == Parameter.Type.INTEGER:
        return Parameter(given.name, Parameter.Type.DOUBLE, float(given.value))
    return given


class NodeParameters:
    """Declares the parameters of `params_class` (a `parameters_class`) on `node` and keeps their
    current values as one instance of it (`current`)."""

    def __init__(self, node, params_class: type, apply: Callable[[Any], str | None] | None = None):
        self.node = node
        self.specs = {s.name: s for s in params_class.SPECS}
        self.apply = apply
        values = {spec.name: self._declare(spec) for spec in params_class.SPECS}
        for name, value in values.items():
            reason = self._refusal(name, value)
            if reason:
                raise ConfigError(f"{name} {reason}")
        self.current = params_class(**values)
        # Registered after declaring: rclpy also calls on-set callbacks for each declaration.
        node.add_pre_set_parameters_callback(self._as_declared_types)
        node.add_on_set_parameters_callback(self._on_set)

    def _declare(self, spec: ParameterSpec):
        descriptor = ParameterDescriptor(description=spec.description, read_only=not spec.live)
        overrides = self.node._parameter_overrides  # rclpy's -p / --params-file values, by name
        given = overrides.get(spec.name)
        if given is not None:
            overrides[spec.name] = _as_declared_type(spec, given)
        try:
            return self.node.declare_parameter(spec.name, spec.default, descriptor).value
        except (InvalidParameterTypeException, InvalidParameterValueException):
            value = given.value if given is not None else None
            article = "an" if spec.type_name[0] in "aeiou" else "a"
            raise ConfigError(f"{spec.name} must be {article} {spec.type_name}, got {value!r}") from None

    def _refusal(self, name: str, value) -> str | None:
        check = self.specs[name].check
        return check(value) if check is not None and value is not None else None

    def _as_declared_types(self, params: list[Parameter]) -> list[Parameter]:
        """Live changes as `_as_declared_type` makes them (`ros2 param set ... rate_hz 50`)."""
        return [_as_declared_type(self.specs[p.name], p) if p.name in self.specs else p for p in params]

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in params if p.name in self.specs}
        for name, value in changes.items():
            reason = self._refusal(name, value)
            if reason:
                return self._refuse(f"{name} {reason}")
        if not changes:
            return SetParametersResult(successful=True)
        new = dataclasses.replace(self.current, **changes)
        reason = self.apply(new) if self.apply is not None else None
        if reason:
            return self._refuse(reason)
        for name, value in changes.items():
            if value != getattr(self.current, name):
                self.node.get_logger().info(f"parameter {name}: {getattr(self.current, name)!r} -> {value!r}")
        self.current = new
        return SetParametersResult(successful=True)

    def _refuse(self, reason: str) -> SetParametersResult:
        self.node.get_logger().warning(f"parameter change refused: {reason}")
        return SetParametersResult(successful=False, reason=reason)
