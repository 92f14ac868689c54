"""Parameter declaration with descriptors, and validated run-time changes.

Every node parameter is a :class:`ParamSpec` (name, default, description, numeric range or
allowed values, read-only flag). :func:`declare` declares them with a
``ParameterDescriptor`` so ``ros2 param describe`` shows the description and range, and
values come from the parameters file or ``--ros-args -p name:=value`` as usual.
:class:`ParamWatcher` validates proposed changes (range/choices plus a node-specific check
that sees the whole candidate configuration) in an on-set callback, returning a
``SetParametersResult`` with the reason on rejection, and applies accepted changes in a
post-set callback.

ROS parameters are statically typed. At start-up, an integer given for a double parameter
(``-p trial_timeout:=30``) is read as that double, with a warning; any other wrong type, or
a value out of range, is a :class:`ParameterError` naming the parameter, which
``runtime.run_node`` reports in one line (exit code 2) instead of a traceback.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

if TYPE_CHECKING:
    from ros2_pilco.core.config.scenario import Scenario
    from ros2_pilco.core.robot.limits import ActuatorLimit

Values = dict[str, Any]


class ParameterError(ValueError):
    """A start-up parameter value the node cannot use (wrong type, out of range, not a choice)."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: ``default`` fixes the type (bool, int, float, str or a non-empty list).

    ``array_type``: for list parameters whose default may be empty (``"int"`` / ``"double"`` /
    ``"string"``). ``low``/``high``: inclusive numeric range (both or neither).
    ``choices``: allowed string values. ``read_only``: only settable at start-up.
    ``quiet``: a change is logged at debug level (a value another node sets at every trial).
    """

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = False
    array_type: str | None = None
    quiet: bool = False

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(name=self.name, description=self.description, read_only=self.read_only)
        if (self.low is None) != (self.high is None):
            raise ValueError(f"parameter {self.name}: give both low and high or neither")
        if self.low is not None:
            if isinstance(self.default, bool) or not isinstance(self.default, (int, float)):
                raise ValueError(f"parameter {self.name}: a range needs a numeric default")
            if isinstance(self.default, int):
                d.integer_range = [IntegerRange(from_value=int(self.low), to_value=int(self.high), step=1)]
            else:
                d.floating_point_range = [FloatingPointRange(from_value=float(self.low),
                                                             to_value=float(self.high), step=0.0)]
        if self.choices:
            d.additional_constraints = "one of: " + ", ".join(self.choices)
        return d

    def check(self, value: Any) -> str | None:
        """Reason why ``value`` is not acceptable, or None (ranges are checked by rclpy too)."""
        if self.choices and value not in self.choices:
            return f"{self.name} must be one of {', '.join(self.choices)}; got {value!r}"
        if self.low is not None and not (self.low <= value <= self.high):  # type: ignore[operator]
            return f"{self.name} must lie in [{self.low}, {self.high}]; got {value!r}"
        return None


_ARRAY_TYPES = {"int": Parameter.Type.INTEGER_ARRAY, "double": Parameter.Type.DOUBLE_ARRAY,
                "string": Parameter.Type.STRING_ARRAY}


def declare(node: Node, specs: Sequence[ParamSpec]) -> Values:
    """Declare ``specs`` on ``node``; return the effective values (overrides applied).

    Raises :class:`ParameterError` for a start-up value of the wrong type (an integer for a
    double is read as the double, see :func:`_declare_one`), out of range or not one of its choices.
    """
    values: Values = {}
    for spec in specs:
        typed = spec.array_type is not None and not spec.default
        value = _plain(_declare_one(node, spec, _ARRAY_TYPES[spec.array_type] if typed else spec.default).value)
        reason = spec.check(value)
        if reason is not None:
            raise ParameterError(f"{node.get_fully_qualified_name()}: {reason}")
        values[spec.name] = value
    return values


def declare_scenario(node: Node) -> "Scenario":
    """Declare the read-only ``scenario`` parameter (a name or YAML path) and load it; a missing
    or invalid file is a :class:`ParameterError` with the loader's message."""
    from ros2_pilco.core.config.scenario import load_scenario

    name = declare(node, [ParamSpec("scenario", "cartpole", "scenario name or YAML path (read-only)",
                                    read_only=True)])["scenario"]
    try:
        return load_scenario(name)
    except (OSError, ValueError) as exc:
        raise ParameterError(f"{node.get_fully_qualified_name()}: parameter scenario {name!r}: {exc}") from None


def declare_max_effort(node: Node, scn: "Scenario") -> "ActuatorLimit":
    """Declare the read-only ``max_effort`` parameter (default: the scenario's
    ``plant.max_effort``; a start-up value may only tighten it) and return the limit."""
    from ros2_pilco.core.robot.limits import ActuatorLimit

    spec = ParamSpec("max_effort", [float(v) for v in scn.plant.max_effort], "hard actuator limit per control: "
                     "|u_k| <= max_effort[k] (read-only; default the scenario's plant.max_effort, a start-up "
                     "value may only tighten it)", read_only=True)
    given = declare(node, [spec])["max_effort"]
    try:
        return ActuatorLimit.at_start_up(scn.plant.max_effort, given)
    except ValueError as exc:
        raise ParameterError(f"{node.get_fully_qualified_name()}: parameter max_effort: {exc}") from None


_AS_DOUBLE = {Parameter.Type.INTEGER: Parameter.Type.DOUBLE, Parameter.Type.INTEGER_ARRAY: Parameter.Type.DOUBLE_ARRAY}


def _declare_one(node: Node, spec: ParamSpec, default: Any) -> Parameter:
    """Declare one parameter; an integer override of a double one is read as a double."""
    where = f"{node.get_fully_qualified_name()}: parameter {spec.name}"
    try:
        try:
            return node.declare_parameter(spec.name, default, spec.descriptor())
        except InvalidParameterTypeException:
            _override_integer_as_double(node, spec.name, default, where)
            return node.declare_parameter(spec.name, default, spec.descriptor())
    except InvalidParameterValueException as exc:
        raise ParameterError(f"{where}: {exc}") from None


def _override_integer_as_double(node: Node, name: str, default: Any, where: str) -> None:
    """Replace an integer (array) override of the double (array) parameter ``name`` by its
    double value, with a warning; any other type mismatch is a :class:`ParameterError`."""
    # rclpy keeps the -p / parameters-file values in _parameter_overrides (no public accessor)
    overrides = getattr(node, "_parameter_overrides", None)
    given = overrides.get(name) if isinstance(overrides, dict) else None
    wanted = default if isinstance(default, Parameter.Type) else Parameter.Type.from_parameter_value(default)
    if given is None or _AS_DOUBLE.get(given.type_) != wanted:
        shown = "?" if given is None else f"{given.value!r} ({given.type_.name.lower()})"
        raise ParameterError(f"{where} must be of type {wanted.name.lower()}; got {shown}")
    as_double = [float(v) for v in given.value] if wanted == Parameter.Type.DOUBLE_ARRAY else float(given.value)
    overrides[name] = Parameter(name, wanted, as_double)
    node.get_logger().warning(f"parameter {name}: integer {given.value!r} read as {as_double!r} "
                              f"(a double parameter; write {as_double!r})")


def _plain(value: Any) -> Any:
    if value is None:
        return []
    if isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
        return list(value)
    return value


class ParamWatcher:
    """Validate and apply run-time parameter changes for a set of specs.

    ``validate(candidate, changed)`` sees the full candidate configuration (current values
    with the proposed changes) and the names being changed; it raises ValueError to reject.
    ``apply(values, changed)`` runs after rclpy stored the new values.
    """

    def __init__(self, node: Node, specs: Sequence[ParamSpec], values: Mapping[str, Any],
                 validate: Callable[[Values, set[str]], None] | None = None,
                 apply: Callable[[Values, set[str]], None] | None = None) -> None:
        self._node = node
        self._specs = {s.name: s for s in specs}
        self.values: Values = dict(values)
        self._validate = validate
        self._apply = apply
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        mine = [p for p in params if p.name in self._specs]
        if not mine:
            return SetParametersResult(successful=True)
        candidate = dict(self.values)
        for p in mine:
            value = _plain(p.value)
            reason = self._specs[p.name].check(value)
            if reason is not None:
                return self._reject(reason)
            candidate[p.name] = value
        if self._validate is not None:
            try:
                self._validate(candidate, {p.name for p in mine})
            except ValueError as e:
                return self._reject(str(e))
        return SetParametersResult(successful=True)

    def _reject(self, reason: str) -> SetParametersResult:
        self._node.get_logger().warning(f"parameter change rejected: {reason}")
        return SetParametersResult(successful=False, reason=reason)

    def _post_set(self, params: list[Parameter]) -> None:
        mine = [p for p in params if p.name in self._specs]
        if not mine:
            return
        changed = set()
        for p in mine:
            self.values[p.name] = _plain(p.value)
            changed.add(p.name)
        text = "parameters changed: " + ", ".join(f"{n}={self.values[n]!r}" for n in sorted(changed))
        if all(self._specs[n].quiet for n in changed):
            self._node.get_logger().debug(text)
        else:
            self._node.get_logger().info(text)
        if self._apply is not None:
            try:
                self._apply(dict(self.values), changed)
            except Exception as e:  # noqa: BLE001 - validated already; never crash the node
                self._node.get_logger().error(f"applying {sorted(changed)} failed: {e}")
