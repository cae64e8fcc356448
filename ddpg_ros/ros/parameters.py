"""A node's ROS parameters declared as users of ROS 2 nodes expect them.

Each node writes its parameters once, as a `NodeParameterSet` (ddpg_ros.parameter_spec: name,
default, description, whether it is applied while running (`live`) and what values it accepts
(`check`), without rclpy). From that class `NodeParameters`
- declares them, read-only unless live, so `ros2 param set` on env_id answers "failed"
  with the reason instead of "successful" and nothing;
- takes an integer where a float is expected (`-p rate_hz:=50`, `rate_hz: 50` in a params
  file or a launch file, `ros2 param set ... rate_hz 50`), as the YAML and the command line
  type it, and turns any other wrong type into one line (ConfigError, exit 2) at start-up;
- checks every start-up value and every live change, refusing a bad one with its reason;
- hands accepted live changes to the node's `apply`, as a new instance, on the node's own
  thread (the parameter services run in its slack time); `apply` may still refuse it, else
  the new instance replaces the current one whole;
- turns whatever a check or `apply` still raises into a refusal with its reason: anyone on the
  domain can call the parameter services, and an exception there would end the node's spin.
Each refusal is one logged line and is counted (`refused`, in the nodes' statistics).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.parameter import Parameter

from ddpg_ros.errors import ConfigError
from ddpg_ros.parameter_spec import NodeParameterSet, ParameterSpec, UnsetArray


def _declared_default(spec: ParameterSpec) -> Any:
    """The default as rclpy declares it: an array without one by its Parameter.Type."""
    if isinstance(spec.default, UnsetArray):
        return Parameter.Type[spec.default.type_name.upper()]
    return spec.default


def _as_declared_type(spec: ParameterSpec, given: Parameter) -> Parameter:
    """An integer given for a double parameter, as that double; anything else as given."""
    if isinstance(spec.default, float) and given.type_ == Parameter.Type.INTEGER:
        return Parameter(given.name, Parameter.Type.DOUBLE, float(given.value))
    return given


class NodeParameters:
    """Declares the parameters of `params_class` on `node` and keeps their current values as one
    instance of it (`current`)."""

    def __init__(self, node, params_class: type[NodeParameterSet],
                 apply: Callable[[Any], str | None] | None = None):
        self.node = node
        self.specs = {s.name: s for s in params_class.specs()}
        self.apply = apply
        self.refused = 0  # live changes refused (the set-parameters result carries each reason)
        values = {spec.name: self._declare(spec) for spec in params_class.specs()}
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
            return self.node.declare_parameter(spec.name, _declared_default(spec), descriptor).value
        except (InvalidParameterTypeException, InvalidParameterValueException):
            value = given.value if given is not None else None
            article = "an" if spec.type_name[0] in "aeiou" else "a"
            raise ConfigError(f"{spec.name} must be {article} {spec.type_name}, got {value!r}") from None

    def _refusal(self, name: str, value) -> str | None:
        check = self.specs[name].check
        if check is None or value is None:
            return None
        try:
            return check(value)
        except Exception as exc:  # a check that cannot judge a value refuses it
            return f"cannot be checked: {_one_line(exc)}"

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
        try:
            reason = self.apply(new) if self.apply is not None else None
        except Exception as exc:  # the change is not taken; the node goes on with what it had
            reason = f"{', '.join(changes)} not applied: {_one_line(exc)}"
        if reason:
            return self._refuse(reason)
        for name, value in changes.items():
            if value != getattr(self.current, name):
                self.node.get_logger().info(f"parameter {name}: {getattr(self.current, name)!r} -> {value!r}")
        self.current = new
        return SetParametersResult(successful=True)

    def _refuse(self, reason: str) -> SetParametersResult:
        reason = " ".join(reason.split())  # one line, in the log and in the result
        self.refused += 1
        self.node.get_logger().warning(f"parameter change refused: {reason}")
        return SetParametersResult(successful=False, reason=reason)


def _one_line(exc: Exception) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:300]
