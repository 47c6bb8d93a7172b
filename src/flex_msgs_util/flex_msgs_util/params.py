"""Node parameters declared once: a typed, bounded, described schema per node.

After generate_parameter_library's idea (written here in Python: that library generates C++
and needs a colcon build step): each node lists its parameters as :class:`ParamSpec` rows.
From that one list come

* the ROS parameter descriptors (type, range, read-only, description),
* the validation at start-up and on every ``set_parameters`` (one message style, naming the
  parameter, the expected value and what was given),
* the defaults of ``config/stack.yaml`` (:func:`yaml_section`) and the parameter table of
  the documentation (:func:`markdown_table`).

Nothing here needs a running ROS context; :meth:`ParamSpec.descriptor` imports
``rcl_interfaces`` when called.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

from .errors import ConfigError, _show, check_choice

__all__ = [
    "ConfigError",
    "ParamSpec",
    "check_choice",
    "markdown_table",
    "yaml_section",
]

_KINDS = ("bool", "int", "double", "string", "double[]", "string[]")


def _kind_of(default) -> str:
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, int):
        return "int"
    if isinstance(default, float):
        return "double"
    if isinstance(default, str):
        return "string"
    if isinstance(default, list | tuple):
        if all(isinstance(v, str) for v in default) and default:
            return "string[]"
        return "double[]"
    raise TypeError(f"no parameter type for default {default!r}")


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """One node parameter.

    Parameters
    ----------
    name : str
        Parameter name.
    default : bool, int, float, str or list
        Default value; its type is the parameter's type unless ``kind`` says otherwise.
    description : str
        What it does (one line; the unit goes in ``unit``).
    unit : str
        SI unit of a number, '' for none.
    lo, hi : float, optional
        Inclusive bounds of a number (both or neither).
    choices : tuple of str
        Allowed values of a string.
    read_only : bool
        Fixed at start-up (set from a parameter file or ``-p``, refused at run time).
    kind : str
        'bool', 'int', 'double', 'string', 'double[]' or 'string[]' (default: from
        ``default``).
    length : int, optional
        Required length of an array.
    """

    name: str
    default: object
    description: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    choices: tuple = ()
    read_only: bool = False
    kind: str = ""
    length: int | None = None

    def __post_init__(self):
        kind = self.kind or _kind_of(self.default)
        if kind not in _KINDS:
            raise TypeError(f"parameter {self.name!r}: unknown kind {kind!r}")
        object.__setattr__(self, "kind", kind)
        if (self.lo is None) != (self.hi is None):
            raise TypeError(f"parameter {self.name!r}: give both lo and hi, or neither")
        object.__setattr__(self, "choices", tuple(self.choices))
        object.__setattr__(self, "default", self.check(self.default))

    # ------------------------------------------------------------------ text
    def expected(self) -> str:
        """What a valid value looks like, in words (used in every error message)."""
        unit = f" [{self.unit}]" if self.unit else ""
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.kind in ("int", "double"):
            what = "an integer" if self.kind == "int" else "a number"
            if self.lo is not None:
                return f"{what} in [{self.lo:g}, {self.hi:g}]{unit}"
            return f"{'a finite number' if self.kind == 'double' else what}{unit}"
        if self.kind == "bool":
            return "true or false"
        if self.kind == "string":
            return "a string"
        n = f"{self.length} " if self.length else ""
        return f"a list of {n}{'numbers' if self.kind == 'double[]' else 'strings'}{unit}"

    # ------------------------------------------------------------------ checking
    def check(self, value, where: str = ""):
        """Return ``value`` converted to the parameter's type, or raise ConfigError.

        An integer given for a ``double`` is accepted (YAML writes ``2`` for 2.0); a bool is
        never a number.
        """
        def bad():
            return ConfigError(f"parameter '{self.name}'{where}: expected {self.expected()}; "
                               f"got {_show(value)}")

        k = self.kind
        if k == "bool":
            if not isinstance(value, bool):
                raise bad()
            return value
        if k in ("int", "double"):
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise bad()
            if k == "int":
                if isinstance(value, float) and not value.is_integer():
                    raise bad()
                value = int(value)
            else:
                value = float(value)
                if not math.isfinite(value):
                    raise bad()
            if self.lo is not None and not self.lo <= value <= self.hi:
                raise bad()
            return value
        if k == "string":
            if not isinstance(value, str):
                raise bad()
            if self.choices and value not in self.choices:
                raise bad()
            return value
        if isinstance(value, str) or not isinstance(value, Sequence | tuple):
            try:
                value = list(value)
            except TypeError:
                raise bad() from None
        items = list(value)
        if self.length is not None and len(items) != self.length:
            raise bad()
        if k == "string[]":
            if not all(isinstance(v, str) for v in items):
                raise bad()
            return items
        out = []
        for v in items:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise bad()
            out.append(float(v))
        return out

    # ------------------------------------------------------------------ ROS
    def descriptor(self):
        """The ``rcl_interfaces/ParameterDescriptor`` of this parameter."""
        from rcl_interfaces.msg import (
            FloatingPointRange,
            IntegerRange,
            ParameterDescriptor,
            ParameterType,
        )

        ptype = {"bool": ParameterType.PARAMETER_BOOL,
                 "int": ParameterType.PARAMETER_INTEGER,
                 "double": ParameterType.PARAMETER_DOUBLE,
                 "string": ParameterType.PARAMETER_STRING,
                 "double[]": ParameterType.PARAMETER_DOUBLE_ARRAY,
                 "string[]": ParameterType.PARAMETER_STRING_ARRAY}[self.kind]
        constraints = []
        if self.choices:
            constraints.append("one of " + ", ".join(self.choices))
        if self.length:
            constraints.append(f"{self.length} values")
        d = ParameterDescriptor(name=self.name, type=ptype, read_only=self.read_only,
                                description=self.description + (f" [{self.unit}]"
                                                                 if self.unit else ""),
                                additional_constraints="; ".join(constraints))
        if self.lo is not None and self.kind == "double":
            d.floating_point_range = [FloatingPointRange(
                from_value=float(self.lo), to_value=float(self.hi))]
        elif self.lo is not None and self.kind == "int":
            d.integer_range = [IntegerRange(from_value=int(self.lo), to_value=int(self.hi),
                                            step=1)]
        return d

    def default_yaml(self) -> str:
        """The default as a YAML flow value."""
        return _yaml_value(self.default, self.kind)


def _yaml_value(value, kind) -> str:
    if kind == "bool":
        return "true" if value else "false"
    if kind == "int":
        return str(int(value))
    if kind == "double":
        text = repr(float(value))
        return text if ("." in text or "e" in text or "n" in text) else text + ".0"
    if kind == "string":
        return "'" + str(value).replace("'", "''") + "'"
    inner = ", ".join(_yaml_value(v, kind[:-2]) for v in value)
    return f"[{inner}]"


def yaml_section(node_name: str, specs: Sequence[ParamSpec], skip: Sequence[str] = ()) -> str:
    """A ``--params-file`` section with every default of a node (``/**/<node>:``).

    ``skip``: parameter names left out (set per run by the run script).
    """
    lines = [f"/**/{node_name}:", "  ros__parameters:"]
    for s in specs:
        if s.name in skip:
            continue
        comment = s.description + (f" [{s.unit}]" if s.unit else "")
        if s.read_only:
            comment += " (read-only)"
        lines.append(f"    {s.name}: {s.default_yaml()}  # {comment}")
    return "\n".join(lines)


def markdown_table(node_name: str, specs: Sequence[ParamSpec]) -> str:
    """A Markdown table of a node's parameters (name, type, default, range, description)."""
    rows = [f"#### `{node_name}`", "",
            "| parameter | type | default | allowed | read-only | description |",
            "|---|---|---|---|---|---|"]
    for s in specs:
        allowed = s.expected().replace("|", "\\|")
        desc = s.description + (f" [{s.unit}]" if s.unit else "")
        rows.append(f"| `{s.name}` | {s.kind} | `{s.default_yaml()}` | {allowed} | "
                    f"{'yes' if s.read_only else 'no'} | {desc} |")
    return "\n".join(rows)
