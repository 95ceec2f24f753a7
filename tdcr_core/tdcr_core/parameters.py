"""Node parameters declared once: type, default, range and description, checked at load.

Each node has a schema, {name: Param}, next to the plain logic it configures; it is the one
definition of each default (taken from a plain core's dataclass where that core has one), and a
test checks every shipped parameter file against it. The node declares its parameters from it
(`declare`) and reads them back checked (`load`): a value of the wrong type or out of range
raises ValueError with one line naming the parameter, so the node exits non-zero before any
motor moves (tdcr_core.node_main). Every parameter is read once at start, so every one is
read_only: a later `ros2 param set` is refused instead of silently doing nothing.

    SCHEMA = {"rate": Param(10.0, "[Hz] of every topic", low=0.0, low_open=True)}
    values = load(node, SCHEMA)        # {"rate": 10.0}; ValueError: parameter 'rate' must be > 0, got -1.0
"""

import math
from dataclasses import dataclass

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

_TYPE_NAMES = {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}


@dataclass(frozen=True)
class Param:
    """One parameter: default (its type is the parameter's type), description, and the allowed
    values: a range [low, high] (either end open with low_open / high_open, None: unbounded),
    choices, or the length of a list."""

    default: object
    description: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple = ()
    length: int | None = None  # lists: the number of elements

    @property
    def kind(self) -> type:
        """The Python type of the value (list elements for a list)."""
        value = self.default[0] if isinstance(self.default, list) else self.default
        return type(value)

    def allowed(self) -> str:
        """The allowed values in words, e.g. "in (0, 1]", "one of ('sim', 'plc')", "" when any."""
        if self.choices:
            return f"one of {self.choices}"
        if self.low is not None and self.high is not None:
            return f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"
        if self.low is not None:
            return f"{'>' if self.low_open else '>='} {self.low:g}"
        if self.high is not None:
            return f"{'<' if self.high_open else '<='} {self.high:g}"
        return ""

    def descriptor(self, name: str) -> ParameterDescriptor:
        """The rcl_interfaces ParameterDescriptor: description with the allowed values, read_only,
        and an integer or floating-point range where both ends are finite."""
        allowed = self.allowed()
        descriptor = ParameterDescriptor(name=name, read_only=True,
                                         description=self.description + (f" ({allowed})" if allowed else ""))
        finite = self.low is not None and self.high is not None and not isinstance(self.default, list)
        if finite and self.kind is float:
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(self.low),
                                                                  to_value=float(self.high))]
        elif finite and self.kind is int:
            descriptor.integer_range = [IntegerRange(from_value=int(self.low), to_value=int(self.high), step=1)]
        return descriptor

    def check(self, name: str, value):
        """`value` if it fits, else ValueError naming the parameter."""
        values = value if isinstance(self.default, list) else [value]
        if isinstance(self.default, list):
            if not isinstance(value, (list, tuple)):
                raise ValueError(f"parameter {name!r} must be a list, got {value!r}")
            if self.length is not None and len(value) != self.length:
                raise ValueError(f"parameter {name!r} must have {self.length} elements, got {len(value)}")
        for element in values:
            # bool is an int in Python; a ROS parameter is typed, so neither stands in for the other.
            if type(element) is not self.kind and not (self.kind is float and type(element) is int):
                raise ValueError(f"parameter {name!r} must be {_TYPE_NAMES[self.kind]}, got {element!r}")
            if self.choices and element not in self.choices:
                raise ValueError(f"parameter {name!r} must be {self.allowed()}, got {element!r}")
            if self.kind in (int, float) and not self._in_range(element):
                raise ValueError(f"parameter {name!r} must be {self.allowed() or 'finite'}, got {element!r}")
        return [self.kind(v) for v in value] if isinstance(self.default, list) else self.kind(value)

    def _in_range(self, value):
        if not math.isfinite(value):
            return False
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            return False
        return not (self.high is not None and (value > self.high or (self.high_open and value == self.high)))


def check(schema: dict[str, Param], values: dict) -> dict:
    """{name: checked value} for every parameter of `schema` (defaults where `values` has none);
    ValueError naming the first parameter that does not fit, or one `schema` does not know."""
    unknown = sorted(set(values) - set(schema))
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r}; known: {', '.join(schema)}")
    return {name: param.check(name, values.get(name, param.default)) for name, param in schema.items()}


def declare(node, schema: dict[str, Param]) -> None:
    """Declare every parameter of `schema` on `node` (typed by its default, with its descriptor);
    ValueError naming the parameter when ROS refuses the value given (a wrong type, out of range)."""
    from rclpy.exceptions import ParameterException  # here only: the schemas and checks need no rclpy

    for name, param in schema.items():
        try:
            node.declare_parameter(name, param.default, param.descriptor(name))
        except ParameterException as error:
            raise ValueError(f"parameter {name!r} must be {_TYPE_NAMES[param.kind]}"
                             f"{' ' + param.allowed() if param.allowed() else ''} ({error})") from None


def load(node, schema: dict[str, Param]) -> dict:
    """Declare `schema` on `node`, then read every value back checked: {name: value}."""
    declare(node, schema)
    return check(schema, {name: node.get_parameter(name).value for name in schema})
