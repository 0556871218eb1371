"""The schema of a study file: its sections as pydantic models, and their errors as StudyError.

Each section of a study file is a frozen pydantic model; a section with kinds (actuator,
controller, trajectory, plant) is a union of one model per kind, told apart by its ``kind`` key
(which defaults to the section's first kind). A table of named values (gains, options, sensor
channels, ...) is a :class:`Table`: a frozen model that also reads like a read-only dict of the
keys it was given.

Validation errors come back as one :class:`~adaptive_ctrl.exceptions.StudyError` that starts
with the dotted key path (``controller.gains.K_s: ...``), says what was wrong and what is
allowed. :func:`study_json_schema` is the JSON Schema of a study file.
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Callable, Iterator, Mapping
from typing import Annotated, Any, ClassVar, Literal, NoReturn, get_args, get_origin

import numpy as np
from pydantic import (
    AfterValidator,
    AllowInfNan,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PlainValidator,
    Strict,
    TypeAdapter,
    ValidationError,
    WithJsonSchema,
    model_validator,
)
from pydantic_core import PydanticCustomError

from ..exceptions import StudyError

FORMAT = "adaptive_ctrl.Study/1"

# ---------------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------------


def _refuse(message: str, at: str = "") -> NoReturn:
    """Raise a validation error; ``at`` is a key path below the value being checked."""
    raise PydanticCustomError("study", "{message}", {"message": message, "at": at})


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def _number_text(value: Any) -> str:
    try:
        return str(float(value))
    except (TypeError, ValueError, OverflowError):
        return repr(value)


def _allowed(expected: str) -> str:
    """``"'a', 'b' or 'c'"`` (pydantic's context) as ``"a, b, c"``."""
    return ", ".join(re.findall(r"'([^']*)'", expected))


def _join(path: str, key: str) -> str:
    if not key:
        return path
    if not path:
        return key
    return path + key if key.startswith("[") else f"{path}.{key}"


class _Place:
    """Where a loc tuple points: its dotted path, and the model it ends at (or ``None``).

    ``context`` names the table for a message: the kind it belongs to (``controller kind
    'pd_gravity'``) or what it is (``a sensor channel``).
    """

    def __init__(self, model: type[BaseModel], loc: tuple[Any, ...], path: str) -> None:
        self.path = path
        self.context = ""
        current: type[BaseModel] | None = model
        items = list(loc)
        while items:
            item = items.pop(0)
            if isinstance(item, int):
                self.path = f"{self.path}[{item}]"
                current = None
                continue
            key = str(item)
            fields = current.model_fields if current is not None else {}
            if current is None or key not in fields:
                self.path = _join(self.path, key)
                current = None
                continue
            self.path = _join(self.path, key)
            members = _models_of(fields[key].annotation)
            current = members[0] if len(members) == 1 else None
            if items and isinstance(items[0], str):
                chosen = [m for m in members if _kind_of(m) == items[0]]
                if chosen:  # a discriminated union puts the kind in the loc
                    current = chosen[0]
                    self.context = f"{self.path} kind {items.pop(0)!r}"
            what = getattr(current, "what", "") if current is not None else ""
            if what:
                self.context = str(what)
        if current is not None and not items:
            self.last: type[BaseModel] | None = current
        else:
            self.last = None

    def label(self, path: str) -> str:
        return f"{path} ({self.context})" if self.context else path


def _models_of(annotation: Any) -> list[type[BaseModel]]:
    """The model classes an annotation allows (through Annotated, unions and Optional)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    out: list[type[BaseModel]] = []
    for arg in get_args(annotation) if get_origin(annotation) is not None else ():
        out.extend(_models_of(arg))
    return out


def _kind_of(model: type[BaseModel]) -> str | None:
    field = model.model_fields.get("kind")
    if field is None:
        return None
    args = get_args(field.annotation)
    return str(args[0]) if args else None


def _keys(model: type[BaseModel]) -> list[str]:
    return [k for k in model.model_fields if k != "format"]


def _describe(error: Mapping[str, Any], model: type[BaseModel], path: str) -> tuple[str, str]:
    """(key path, message) of one pydantic error."""
    loc = tuple(error["loc"])
    kind = error["type"]
    ctx = error.get("ctx") or {}
    value = error.get("input")
    if kind == "extra_forbidden":
        place = _Place(model, loc[:-1], path)
        where = _Place(model, loc, path).path
        if place.last is None:
            return where, "unknown key."
        if place.last is model and not path:
            keys = ", ".join(sorted(_keys(model)))
            return where, f"unknown key; the keys of a study are: {keys}."
        keys = ", ".join(sorted(_keys(place.last))) or "none"
        label = place.label(place.path)
        return where, f"unknown key; the keys allowed in {label} are: {keys}."
    place = _Place(model, loc, path)
    where = place.path
    if kind == "missing":
        parent = _Place(model, loc[:-1], path)
        label = parent.label(parent.path)
        return where, f"missing; {label} needs: {{needs}}."
    if kind == "study":
        return _join(where, ctx.get("at", "")), str(ctx["message"])
    if kind == "union_tag_invalid":
        allowed = _allowed(str(ctx.get("expected_tags", "")))
        return _join(where, "kind"), f"unknown value {ctx.get('tag')!r}; allowed values: {allowed}."
    if kind == "literal_error":
        allowed = _allowed(str(ctx.get("expected", "")))
        return where, f"unknown value {value!r}; allowed values: {allowed}."
    if kind in ("float_type", "float_parsing"):
        return where, f"expected a number, got {value!r}."
    if kind == "finite_number":
        return where, f"expected a finite number, got {_number_text(value)}."
    if kind in ("int_type", "int_parsing", "int_from_float"):
        return where, f"expected an integer, got {value!r}."
    if kind == "greater_than":
        bound = ctx.get("gt")
        if bound == 0:
            return where, f"must be positive, got {_number_text(value)}."
        return where, f"must be above {bound}, got {_number_text(value)}."
    if kind == "greater_than_equal":
        bound = ctx.get("ge")
        if isinstance(value, int) or bound != 0:
            return where, f"must be at least {bound}, got {value}."
        return where, f"must be non-negative, got {_number_text(value)}."
    if kind == "less_than":
        return where, f"must be below {ctx.get('lt')}, got {_number_text(value)}."
    if kind in ("bool_type", "bool_parsing"):
        return where, f"expected true or false, got {value!r}."
    if kind == "string_type":
        return where, f"expected a string, got {value!r}."
    if kind in ("model_type", "model_attributes_type", "dict_type", "union_tag_not_found"):
        return where, f"expected a table, got {value!r}."
    if kind == "value_error" and isinstance(ctx.get("error"), StudyError):
        return "", str(ctx["error"])
    return where, str(error.get("msg", "invalid value"))


def study_error(
    err: ValidationError, model: type[BaseModel], loc: tuple[Any, ...] = (), path: str = ""
) -> StudyError:
    """One StudyError for a pydantic ValidationError: the first problem, by its key path.

    Args:
        err: the error.
        model: the model whose fields the error's loc tuples start from.
        loc: a loc prefix (the section and kind of a section validated on its own).
        path: the key path of ``model`` itself (``""`` for a whole study).
    """
    problems = []
    for error in err.errors(include_url=False):
        error = {**error, "loc": (*loc, *error["loc"])}
        problems.append((error, *_describe(error, model, path)))
    first, where, message = problems[0]
    if "{needs}" in message:  # name every missing key of the same table, as the file reads
        parent = where.rpartition(".")[0]
        needs = [
            str(e["loc"][-1])
            for e, w, _ in problems
            if e["type"] == "missing" and w.rpartition(".")[0] == parent
        ]
        message = message.replace("{needs}", ", ".join(dict.fromkeys(needs)))
        problems = [p for p in problems if p[0]["type"] != "missing" or p[0] is first]
    text = f"{where}: {message}" if where else message
    others = [w for _, w, _ in problems[1:] if w and w != where]
    if others:
        more = ", ".join(dict.fromkeys(others))
        text += f" (further problems at: {more})"
    return StudyError(text)


# ---------------------------------------------------------------------------------------------
# Values
# ---------------------------------------------------------------------------------------------


def _as_float(value: Any) -> Any:
    if _is_number(value):
        try:
            return float(value)
        except OverflowError:
            _refuse(f"expected a finite number, got {value!r}.")
    return value


def _as_int(value: Any) -> Any:
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating) and float(value).is_integer():
        return int(value)
    return value


def _as_bool(value: Any) -> Any:
    return bool(value) if isinstance(value, np.bool_) else value


def _not_nan(value: float) -> float:
    if math.isnan(value):
        _refuse(f"expected a finite number, got {value}.")
    return value


Float = Annotated[float, BeforeValidator(_as_float), Strict(), AllowInfNan(False)]
Positive = Annotated[Float, Field(gt=0)]
NonNegative = Annotated[Float, Field(ge=0)]
Fraction = Annotated[Float, Field(ge=0, lt=0.5)]
Time = Annotated[float, BeforeValidator(_as_float), Strict(), AfterValidator(_not_nan)]
Int = Annotated[int, BeforeValidator(_as_int), Strict()]
Bool = Annotated[bool, BeforeValidator(_as_bool), Strict()]
Str = Annotated[str, Strict()]


def _element(value: Any, at: str, *, positive: bool = False, nonnegative: bool = False) -> float:
    if not _is_number(value):
        _refuse(f"expected a number, got {value!r}.", at)
    try:
        x = float(value)
    except OverflowError:
        _refuse(f"expected a finite number, got {value!r}.", at)
    if not math.isfinite(x):
        _refuse(f"expected a finite number, got {x}.", at)
    if positive and not x > 0.0:
        _refuse(f"must be positive, got {x}.", at)
    if nonnegative and not x >= 0.0:
        _refuse(f"must be non-negative, got {x}.", at)
    return x


def _array_check(
    *, max_ndim: int = 2, positive: bool = False, nonnegative: bool = False, scalar: bool = True
) -> Callable[[Any], Any]:
    """A scalar, a vector or (max_ndim 2) a matrix of finite numbers, as float or tuples.

    ``positive`` / ``nonnegative`` apply to scalars and vectors (a gain's diagonal); a matrix is
    checked when the study is built (positive definiteness needs the arm's sizes).
    """
    sign = {"positive": positive, "nonnegative": nonnegative}

    def check(value: Any) -> Any:
        if isinstance(value, np.ndarray):
            value = value.tolist()
        if _is_number(value) and scalar:
            return _element(value, "", **sign)
        if not isinstance(value, list | tuple) or not value:
            if not scalar:
                _refuse(f"expected a list of numbers, got {value!r}.")
            matrix = " (or a matrix)" if max_ndim > 1 else ""
            _refuse(f"expected a number or a non-empty list{matrix}, got {value!r}.")
        if all(_is_number(v) for v in value):
            return tuple(_element(v, f"[{i}]", **sign) for i, v in enumerate(value))
        if max_ndim < 2:
            what = "a list of numbers" if not scalar else "a number or a list of numbers"
            _refuse(f"expected {what}, got {value!r}.")
        rows = []
        for i, row in enumerate(value):
            if isinstance(row, np.ndarray):
                row = row.tolist()
            if not isinstance(row, list | tuple) or not all(_is_number(v) for v in row):
                _refuse(f"a matrix must be a list of rows of numbers; row {i} is {row!r}.")
            rows.append(tuple(_element(v, f"[{i}][{j}]") for j, v in enumerate(row)))
        if len({len(r) for r in rows}) != 1:
            _refuse("the rows of a matrix must all have the same length.")
        return tuple(rows)

    return check


def _array_schema(
    *, max_ndim: int = 2, positive: bool = False, nonnegative: bool = False, scalar: bool = True
) -> dict[str, Any]:
    number: dict[str, Any] = {"type": "number"}
    if positive:
        number["exclusiveMinimum"] = 0
    if nonnegative:
        number["minimum"] = 0
    options: list[dict[str, Any]] = [number] if scalar else []
    options.append({"type": "array", "items": number, "minItems": 1})
    if max_ndim > 1:
        row = {"type": "array", "items": {"type": "number"}, "minItems": 1}
        options.append({"type": "array", "items": row, "minItems": 1})
    return options[0] if len(options) == 1 else {"anyOf": options}


def _array_type(**options: Any) -> Any:
    return (PlainValidator(_array_check(**options)), WithJsonSchema(_array_schema(**options)))


#: A scalar, a diagonal (vector) or a matrix.
Array = Annotated[Any, *_array_type()]
#: A positive scalar, a positive diagonal or a matrix (a gain).
Gain = Annotated[Any, *_array_type(positive=True)]
#: A scalar or one value per joint.
PerJoint = Annotated[Any, *_array_type(max_ndim=1)]
PositivePerJoint = Annotated[Any, *_array_type(max_ndim=1, positive=True)]
NonNegativePerJoint = Annotated[Any, *_array_type(max_ndim=1, nonnegative=True)]
#: A list of numbers.
Vector = Annotated[tuple[float, ...], *_array_type(max_ndim=1, scalar=False)]


def _names_or_keyword(keywords: tuple[str, ...]) -> Any:
    def check(value: Any) -> Any:
        if isinstance(value, str):
            if value not in keywords:
                _refuse(
                    f"unknown value {value!r}; allowed values: {', '.join(keywords)}, or a list "
                    "of parameter names such as ['link1.mass']."
                )
            return value
        if isinstance(value, list | tuple) and value and all(isinstance(v, str) for v in value):
            return tuple(value)
        _refuse(f"expected one of {', '.join(keywords)} or a list of names, got {value!r}.")

    schema = {
        "anyOf": [
            {"enum": list(keywords)},
            {"type": "array", "items": {"type": "string"}, "minItems": 1},
        ]
    }
    return (PlainValidator(check), WithJsonSchema(schema))


Adapted = Annotated[Any, *_names_or_keyword(("all", "masses", "inertias", "armature"))]
Indices = Annotated[Any, *_names_or_keyword(("masses", "all", "identifiable"))]


def _windows(value: Any) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, list | tuple):
        _refuse(f"expected a list of [t0, t1] pairs, got {value!r}.")
    out = []
    for i, pair in enumerate(value):
        if not isinstance(pair, list | tuple) or len(pair) != 2:
            _refuse(f"expected a pair [t0, t1], got {pair!r}.", f"[{i}]")
        t0 = _element(pair[0], f"[{i}][0]", nonnegative=True)
        t1 = _element(pair[1], f"[{i}][1]", nonnegative=True)
        if not t0 < t1:
            _refuse(f"needs t0 < t1, got [{t0}, {t1}].", f"[{i}]")
        out.append((t0, t1))
    return tuple(out)


Windows = Annotated[
    tuple[tuple[float, float], ...],
    PlainValidator(_windows),
    WithJsonSchema(
        {
            "type": "array",
            "items": {
                "type": "array",
                "items": {"type": "number", "minimum": 0},
                "minItems": 2,
                "maxItems": 2,
            },
        }
    ),
]


def _nothing(message: str) -> Any:
    """A key that this kind refuses, with the reason."""

    def check(value: Any) -> None:
        if value is not None:
            _refuse(message)

    return Annotated[None, PlainValidator(check), WithJsonSchema({"not": {}})]


# ---------------------------------------------------------------------------------------------
# Models
# ---------------------------------------------------------------------------------------------


def plain(value: Any) -> Any:
    """Lists for tuples, dicts for tables, recursively (for TOML, JSON and the constructors)."""
    if isinstance(value, Mapping):  # a Table too
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    return value


class _Model(BaseModel):
    """A frozen model whose errors are StudyErrors and whose fields cannot be set."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as err:
            raise type(self)._error(err) from None

    # Nested models are validated by pydantic-core, not through this __init__ (whose errors
    # would then be placed relative to the nested table).
    __init__.__pydantic_base_init__ = True  # type: ignore[attr-defined]

    @classmethod
    def _error(cls, err: ValidationError) -> StudyError:
        return study_error(err, cls)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(
            f"a study is read-only: cannot set {name!r}; use Study.with_values(...) instead."
        )

    def __delattr__(self, name: str) -> None:
        raise AttributeError(f"a study is read-only: cannot delete {name!r}.")


class Table(_Model):
    """A table of named values that reads like a read-only dict of the keys it was given.

    ``table["K_s"]``, ``table.get("K_s")``, ``dict(table)`` and ``table == {"K_s": 5.0}`` work
    as for a dict; a key that was not given (``None``) is absent.
    """

    #: How an error names a table of this kind ("a sensor channel").
    what: ClassVar[str] = ""

    def keys(self) -> list[str]:
        """The keys given."""
        named = [k for k in type(self).model_fields if getattr(self, k) is not None]
        return named + list(self.__pydantic_extra__ or {})

    def __getitem__(self, key: str) -> Any:
        extra = self.__pydantic_extra__ or {}
        if key in extra:
            return extra[key]
        if key not in type(self).model_fields or getattr(self, key) is None:
            raise KeyError(key)
        return getattr(self, key)

    def get(self, key: str, default: Any = None) -> Any:
        """The value of ``key``, or ``default`` if it was not given."""
        try:
            return self[key]
        except KeyError:
            return default

    def items(self) -> list[tuple[str, Any]]:
        """(key, value) pairs of the keys given."""
        return [(k, self[k]) for k in self.keys()]

    def values(self) -> list[Any]:
        """The values of the keys given."""
        return [self[k] for k in self.keys()]

    def __iter__(self) -> Iterator[str]:  # type: ignore[override]
        return iter(self.keys())

    def __len__(self) -> int:
        return len(self.keys())

    def __contains__(self, key: object) -> bool:
        return key in self.keys()

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Mapping):
            return dict(self.items()) == dict(other.items())
        return NotImplemented

    def __hash__(self) -> int:
        return hash(tuple(sorted(self.items())))

    def __setitem__(self, key: str, value: Any) -> NoReturn:
        raise TypeError("a study's tables are read-only: use Study.with_values(...) instead.")

    def update(self, *args: Any, **kwargs: Any) -> NoReturn:
        """Refused: a study's tables are read-only."""
        raise TypeError("a study's tables are read-only: use Study.with_values(...) instead.")

    def to_dict(self) -> dict[str, Any]:
        """The table as plain values."""
        return {k: plain(v) for k, v in self.items()}

    def __repr__(self) -> str:
        return repr(self.to_dict())


Mapping.register(Table)


class _Empty(Table):
    """No keys."""


class Section(_Model):
    """A section of a study file (``section`` is its key)."""

    section: ClassVar[str] = ""

    @classmethod
    def _error(cls, err: ValidationError) -> StudyError:
        return study_error(err, _ROOT[0], loc=cls._loc())

    @classmethod
    def _loc(cls) -> tuple[str, ...]:
        kind = _kind_of(cls)
        return (cls.section,) if kind is None else (cls.section, kind)

    @classmethod
    def from_dict(cls, d: Any, path: str | None = None) -> Any:
        """Check and build the section (see :meth:`Study.from_dict`)."""
        try:
            return cls._adapter().validate_python(d)
        except ValidationError as err:
            raise study_error(err, _ROOT[0], loc=(cls.section,)) from None

    @classmethod
    def _adapter(cls) -> TypeAdapter[Any]:
        return TypeAdapter(cls)

    def to_dict(self) -> dict[str, Any]:
        """The section as plain values (keys left at ``None`` are omitted)."""
        out = {}
        for name in type(self).model_fields:
            value = getattr(self, name)
            if value is not None:
                out[name] = plain(value)
        return out


class KindSection(Section):
    """A section with kinds: ``Spec(kind=..., ...)`` builds the model of that kind.

    ``kinds`` is the union of the section's models (an annotated union discriminated by
    ``kind``), set once they are defined; its first member is the default kind.
    """

    kind: str
    kinds: ClassVar[Any] = None
    is_section: ClassVar[bool] = False

    def __new__(cls, *args: Any, **data: Any) -> Any:
        """``Section(kind=..., ...)`` on the section's base builds the model of that kind."""
        if cls.__dict__.get("is_section", False):
            return cls.from_dict(data)
        return super().__new__(cls)

    @classmethod
    def _adapter(cls) -> TypeAdapter[Any]:
        adapter = cls.__dict__.get("_kinds_adapter")
        if adapter is None:
            adapter = TypeAdapter(cls.kinds)
            type.__setattr__(cls, "_kinds_adapter", adapter)
        return adapter


def _default_kind(kind: str) -> Callable[[Any], Any]:
    """Fill in a section's default kind, so that ``kind`` may be left out of a file."""

    def fill(value: Any) -> Any:
        if isinstance(value, Mapping) and not isinstance(value, Table) and "kind" not in value:
            return {**value, "kind": kind}
        return value

    return fill


#: The model of a whole study (set by the module that defines it), where error paths start.
_ROOT: list[type[BaseModel]] = []


# ---------------------------------------------------------------------------------------------
# robot
# ---------------------------------------------------------------------------------------------


class LockedJoints(Table):
    """Joints locked at given values: joint name = value [rad or m]."""

    model_config = ConfigDict(extra="allow")
    __pydantic_extra__: dict[str, Float] = Field(init=False)


def _locked(value: Any) -> Any:
    if isinstance(value, Mapping):
        return LockedJoints(**{str(k): _element(v, str(k)) for k, v in value.items()})
    if isinstance(value, list | tuple) and all(isinstance(v, str) for v in value):
        return tuple(value)
    _refuse(f"expected a list of joint names or a table name = value, got {value!r}.")


def _gravity(value: Any) -> tuple[float, ...]:
    g = _array_check(max_ndim=1, scalar=False)(value)
    if len(g) != 3:
        _refuse(f"expected 3 numbers [m/s^2], got {len(g)}.")
    return tuple(g)


Locked = Annotated[
    Any,
    PlainValidator(_locked),
    WithJsonSchema(
        {
            "anyOf": [
                {"type": "array", "items": {"type": "string"}},
                {"type": "object", "additionalProperties": {"type": "number"}},
            ]
        }
    ),
]
Gravity = Annotated[
    tuple[float, ...],
    PlainValidator(_gravity),
    WithJsonSchema({"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}),
]


class RobotSpec(Section):
    """Which arm: the arguments of :func:`~adaptive_ctrl.model.load_arm`.

    Attributes:
        source: a bundled name (``"paper_2dof"``), an example-robot-data name (``"panda"``) or
            a URDF path.
        locked_joints: joint names to lock (at 0 or the nearest limit), or a table name ->
            value [rad or m]; ``None`` for the robot's default.
        gravity: gravity in the world frame (3,) [m/s^2]; ``None`` for the robot's own.
        armature: rotor inertia per joint [kg m^2], a scalar or (n,); ``None`` keeps the
            model's.
        lock_gripper: also lock every gripper (each chain of mimic joints and the joints of the
            bodies it carries).
        tip: the link at the end of the one chain of a tree to keep (every other joint is
            locked); ``None`` for the whole tree.
        repair_inertia: move the bodies within this relative distance of the physical inertias
            into them (e.g. 0.01); ``None`` moves none.
    """

    section: ClassVar[str] = "robot"

    source: Str = "paper_2dof"
    locked_joints: Locked = None
    gravity: Gravity | None = None
    armature: NonNegativePerJoint = None
    lock_gripper: Bool = False
    tip: Str | None = None
    repair_inertia: NonNegative | None = None

    def load_options(self) -> dict[str, Any]:
        """The arguments of :func:`~adaptive_ctrl.model.load_arm` that pick joints and repair."""
        return {
            "locked_joints": plain(self.locked_joints),
            "lock_gripper": self.lock_gripper,
            "tip": self.tip,
            "repair_inertia": self.repair_inertia,
        }


# ---------------------------------------------------------------------------------------------
# actuator
# ---------------------------------------------------------------------------------------------


def _checked() -> Any:
    """A table field that is checked also when left out (its keys may be required)."""
    return Field(default_factory=dict, validate_default=True)


class _ParametersSection(KindSection):
    """A section ``{kind, parameters}``: the kind and a table of its parameters."""

    parameters: Table = Field(default_factory=_Empty)

    def to_dict(self) -> dict[str, Any]:
        """The section as plain values (no ``parameters`` if there are none)."""
        out: dict[str, Any] = {"kind": self.kind}
        if self.parameters:
            out["parameters"] = self.parameters.to_dict()
        return out


class ActuatorSpec(_ParametersSection):
    """The true actuator (the controller believes the same one).

    Attributes:
        kind: ``"paper"`` (A = -20 pi I, D = 100 I), ``"dc_motor"`` (parameters gear_ratio,
            torque_constant, back_emf_constant, resistance, inductance, voltage_limit),
            ``"torque_source"`` (bandwidth, u_max) or ``"matrix"`` (A, D, h, h_velocity, u_max).
        parameters: the parameters of that kind.
    """

    section: ClassVar[str] = "actuator"
    is_section: ClassVar[bool] = True


class PaperActuatorSpec(ActuatorSpec):
    """The paper's actuator, A = -20 pi I, D = 100 I."""

    kind: Literal["paper"] = "paper"
    parameters: _Empty = _checked()


class DCMotorParameters(Table):
    """A DC motor behind a gear per joint (:meth:`~adaptive_ctrl.model.Actuator.dc_motor`)."""

    gear_ratio: PositivePerJoint
    torque_constant: PositivePerJoint
    back_emf_constant: PositivePerJoint
    resistance: PositivePerJoint
    inductance: PositivePerJoint
    voltage_limit: PositivePerJoint = None


class DCMotorSpec(ActuatorSpec):
    """DC motors (see :class:`DCMotorParameters`)."""

    kind: Literal["dc_motor"]
    parameters: DCMotorParameters = _checked()


class TorqueSourceParameters(Table):
    """A first-order torque source of a bandwidth [rad/s], with an optional input limit."""

    bandwidth: Positive
    u_max: PositivePerJoint = None


class TorqueSourceSpec(ActuatorSpec):
    """Torque sources (see :class:`TorqueSourceParameters`)."""

    kind: Literal["torque_source"]
    parameters: TorqueSourceParameters = _checked()


class MatrixParameters(Table):
    """tau_dot = A tau + D u + h (+ h_velocity q_dot), A and D scalars, diagonals or matrices."""

    A: Array
    D: Array
    h: PerJoint = None
    h_velocity: Array = None
    u_max: PositivePerJoint = None


class MatrixActuatorSpec(ActuatorSpec):
    """Any linear actuator (see :class:`MatrixParameters`)."""

    kind: Literal["matrix"]
    parameters: MatrixParameters = _checked()


Actuators = Annotated[
    PaperActuatorSpec | DCMotorSpec | TorqueSourceSpec | MatrixActuatorSpec,
    Field(discriminator="kind"),
    BeforeValidator(_default_kind("paper")),
]
ActuatorSpec.kinds = Actuators


# ---------------------------------------------------------------------------------------------
# controller
# ---------------------------------------------------------------------------------------------

_BACKSTEPPING = ("observer_backstepping", "torque_sensing_backstepping")
_ADAPTS = (*_BACKSTEPPING, "slotine_li")


class BacksteppingGainsTable(Table):
    """The gains of controllers (a) and (b) (:class:`~adaptive_ctrl.control.BacksteppingGains`).

    Each is a positive scalar, a positive diagonal or a matrix.
    """

    K_L: Gain = None
    K_s: Gain = None
    c1: Gain = None
    K_o1: Gain = None
    K_o2: Gain = None
    K_q: Gain = None
    P: Gain = None
    Gamma1: Gain = None
    Gamma2: Gain = None
    Gamma_f: Gain = None
    Gamma_d: Gain = None
    Z: Gain = None


class GainRule(Table):
    """The rates [1/s] of :meth:`~adaptive_ctrl.control.BacksteppingGains.for_arm`."""

    tracking: Positive | None = None
    velocity: Positive | None = None
    torque: Positive | None = None
    observer: Positive | None = None
    position_observer: Positive | None = None
    torque_observer: Positive | None = None
    observer_coupling: Positive | None = None
    adaptation: Positive | None = None
    friction_adaptation: Positive | None = None
    disturbance: Positive | None = None
    torque_coupling: Positive | None = None


class ObserverInitial(Table):
    """Initial estimates of controllers (a) and (b)."""

    q_hat: Vector | None = None
    v_hat: PerJoint = None
    tau_hat: Vector | None = None
    theta_hat: Vector | None = None


class BacksteppingOptions(Table):
    """The options of controllers (a) and (b)."""

    observer: Literal["range", "paper"] | None = None
    friction: Literal["nominal", "adapt", "none"] | None = None
    rho_velocity: Literal["observer", "measured"] | None = None
    gyroscopic: Bool | None = None
    discretization: Literal["semi-implicit", "trapezoidal", "euler"] | None = None
    adaptation: Literal["projected", "gradient", "natural"] | None = None
    natural_gain: Positive | None = None
    bounds: Annotated[Positive, Field(lt=1.0)] | None = None
    total_mass: Positive | None = None


class PDGains(Table):
    """Kp, Kd of computed torque and PD + gravity."""

    Kp: Gain
    Kd: Gain


class SlotineLiGains(Table):
    """K_D, Lambda, Gamma of Slotine-Li."""

    K_D: Gain
    Lambda: Gain
    Gamma: Gain


class ControllerSpec(KindSection):
    """The controller, its gains, believed parameters and initial estimates.

    Attributes:
        kind: ``"observer_backstepping"`` (controller (a)), ``"torque_sensing_backstepping"``
            (controller (b)), ``"computed_torque"``, ``"pd_gravity"`` or ``"slotine_li"``.
        gains: the gains of that kind (backstepping: K_L, K_s, c1, K_o1, K_o2, K_q, P, Gamma1,
            Gamma2, Gamma_f, each a scalar, a diagonal or a matrix, defaults as
            :class:`~adaptive_ctrl.control.BacksteppingGains`; computed torque and PD + gravity:
            Kp, Kd; Slotine-Li: K_D, Lambda, Gamma). A backstepping controller without gains
            takes them from the arm: :meth:`~adaptive_ctrl.control.BacksteppingGains.for_arm` at
            the study's rate, with the bandwidths of ``gain_rule``.
        gain_rule: the bandwidths of ``for_arm`` (tracking, velocity, torque, observer,
            position_observer, torque_observer, observer_coupling, adaptation,
            friction_adaptation); only without ``gains``.
        adapted: the adapted parameters (backstepping, Slotine-Li): ``"masses"``, ``"all"``,
            ``"inertias"``, ``"armature"`` or a list of names.
        theta_nominal: the believed parameters (n_parameters,); default the true ones.
        theta_nominal_scale: a factor on the believed parameters (1.2 for a 20 % mismatch).
        initial: initial estimates (backstepping: q_hat, v_hat, tau_hat, theta_hat; see
            :class:`~adaptive_ctrl.control.ObserverInitialState`).
        options: backstepping options observer, friction, rho_velocity, gyroscopic,
            discretization, adaptation, natural_gain, bounds, total_mass.
    """

    section: ClassVar[str] = "controller"
    is_section: ClassVar[bool] = True
    gains: Table = Field(default_factory=_Empty)
    gain_rule: Table = Field(default_factory=_Empty)
    adapted: Adapted = None
    theta_nominal: Vector | None = None
    theta_nominal_scale: Positive = 1.0
    initial: Table = Field(default_factory=_Empty)
    options: Table = Field(default_factory=_Empty)

    def to_dict(self) -> dict[str, Any]:
        """The section as plain values (empty tables and a scale of 1 are omitted)."""
        out = super().to_dict()
        for key in ("gains", "gain_rule", "initial", "options"):
            if not out.get(key, True):
                del out[key]
        if self.theta_nominal_scale == 1.0:
            del out["theta_nominal_scale"]
        return out


def _no_gain_rule(kind: str) -> Any:
    return _nothing(
        f"controller kind {kind!r} has no gain rule; only {', '.join(_BACKSTEPPING)} do."
    )


def _adapts_nothing(kind: str) -> Any:
    return _nothing(f"controller kind {kind!r} adapts no parameter; only {', '.join(_ADAPTS)} do.")


class _Backstepping(ControllerSpec):
    gains: BacksteppingGainsTable = Field(default_factory=BacksteppingGainsTable)
    gain_rule: GainRule = Field(default_factory=GainRule)
    initial: ObserverInitial = Field(default_factory=ObserverInitial)
    options: BacksteppingOptions = Field(default_factory=BacksteppingOptions)

    @model_validator(mode="after")
    def _gains_or_rule(self) -> _Backstepping:
        if self.gain_rule and self.gains:
            _refuse(
                "give either gains (the matrices) or gain_rule (the bandwidths of "
                "BacksteppingGains.for_arm), not both.",
                "gain_rule",
            )
        return self


class ObserverBacksteppingSpec(_Backstepping):
    """Controller (a): adaptive backstepping with a torque observer, no torque sensor."""

    kind: Literal["observer_backstepping"] = "observer_backstepping"


class TorqueSensingBacksteppingSpec(_Backstepping):
    """Controller (b): adaptive backstepping that reads a torque sensor."""

    kind: Literal["torque_sensing_backstepping"]


class ComputedTorqueSpec(ControllerSpec):
    """Computed torque (gains Kp, Kd)."""

    kind: Literal["computed_torque"]
    gains: PDGains = _checked()
    gain_rule: _no_gain_rule("computed_torque") = None  # type: ignore[valid-type]
    adapted: _adapts_nothing("computed_torque") = None  # type: ignore[valid-type]
    initial: _Empty = Field(default_factory=_Empty)
    options: _Empty = Field(default_factory=_Empty)


class PDGravitySpec(ControllerSpec):
    """PD + gravity (gains Kp, Kd)."""

    kind: Literal["pd_gravity"]
    gains: PDGains = _checked()
    gain_rule: _no_gain_rule("pd_gravity") = None  # type: ignore[valid-type]
    adapted: _adapts_nothing("pd_gravity") = None  # type: ignore[valid-type]
    initial: _Empty = Field(default_factory=_Empty)
    options: _Empty = Field(default_factory=_Empty)


class SlotineLiSpec(ControllerSpec):
    """Slotine-Li (gains K_D, Lambda, Gamma)."""

    kind: Literal["slotine_li"]
    gains: SlotineLiGains = _checked()
    gain_rule: _no_gain_rule("slotine_li") = None  # type: ignore[valid-type]
    initial: _Empty = Field(default_factory=_Empty)
    options: _Empty = Field(default_factory=_Empty)


Controllers = Annotated[
    ObserverBacksteppingSpec
    | TorqueSensingBacksteppingSpec
    | ComputedTorqueSpec
    | PDGravitySpec
    | SlotineLiSpec,
    Field(discriminator="kind"),
    BeforeValidator(_default_kind("observer_backstepping")),
]
ControllerSpec.kinds = Controllers


# ---------------------------------------------------------------------------------------------
# trajectory
# ---------------------------------------------------------------------------------------------


class TrajectorySpec(_ParametersSection):
    """The reference q_d(t).

    Attributes:
        kind: ``"paper"`` (eq. (51)), ``"sinusoids"`` (offset, amplitude, frequency, phase),
            ``"spline"`` (times, waypoints, boundary), ``"random_spline"`` (duration,
            n_waypoints, margin, boundary, seed, lower, upper; the limits default to the arm's,
            the duration to the study's and the seed to the study's), ``"hold"`` (q) or
            ``"fourier"``, an exciting trajectory for identification
            (:func:`~adaptive_ctrl.sim.exciting_trajectory`: harmonics, base_frequency,
            indices, candidates, seed, margin, start_at_rest, velocity_limit,
            acceleration_limit, refine; the seed defaults to the study's).
        parameters: the parameters of that kind.
    """

    section: ClassVar[str] = "trajectory"
    is_section: ClassVar[bool] = True


class PaperTrajectorySpec(TrajectorySpec):
    """The paper's reference, eq. (51) (2 joints)."""

    kind: Literal["paper"] = "paper"
    parameters: _Empty = _checked()


class SinusoidsParameters(Table):
    """q_d = offset + amplitude sin(2 pi frequency t + phase), per joint."""

    offset: PerJoint
    amplitude: Array
    frequency: Array
    phase: Array = None


class SinusoidsSpec(TrajectorySpec):
    """Sinusoids (see :class:`SinusoidsParameters`)."""

    kind: Literal["sinusoids"]
    parameters: SinusoidsParameters = _checked()


class SplineParameters(Table):
    """A cubic spline through waypoints at times [s]."""

    times: Vector
    waypoints: Array
    boundary: Literal["zero", "rest"] | None = None


class SplineSpec(TrajectorySpec):
    """A spline (see :class:`SplineParameters`)."""

    kind: Literal["spline"]
    parameters: SplineParameters = _checked()


class RandomSplineParameters(Table):
    """A seeded random spline within the joint limits (the arm's unless lower, upper)."""

    duration: Positive | None = None
    n_waypoints: Annotated[Int, Field(ge=2)] | None = None
    margin: Fraction | None = None
    boundary: Literal["zero", "rest"] | None = None
    seed: Annotated[Int, Field(ge=0)] | None = None
    lower: PerJoint = None
    upper: PerJoint = None


class RandomSplineSpec(TrajectorySpec):
    """A random spline (see :class:`RandomSplineParameters`)."""

    kind: Literal["random_spline"]
    parameters: RandomSplineParameters = _checked()


class HoldParameters(Table):
    """A constant q_d."""

    q: PerJoint


class HoldSpec(TrajectorySpec):
    """A hold (see :class:`HoldParameters`)."""

    kind: Literal["hold"]
    parameters: HoldParameters = _checked()


class FourierParameters(Table):
    """An exciting Fourier trajectory (:func:`~adaptive_ctrl.sim.exciting_trajectory`)."""

    harmonics: Annotated[Int, Field(ge=2)] | None = None
    base_frequency: Positive | None = None
    indices: Indices = None
    candidates: Annotated[Int, Field(ge=1)] | None = None
    seed: Annotated[Int, Field(ge=0)] | None = None
    margin: Fraction | None = None
    start_at_rest: Bool | None = None
    velocity_limit: PositivePerJoint = None
    acceleration_limit: PositivePerJoint = None
    refine: Annotated[Int, Field(ge=0)] | None = None


class FourierSpec(TrajectorySpec):
    """An exciting trajectory (see :class:`FourierParameters`)."""

    kind: Literal["fourier"]
    parameters: FourierParameters = _checked()


Trajectories = Annotated[
    PaperTrajectorySpec | SinusoidsSpec | SplineSpec | RandomSplineSpec | HoldSpec | FourierSpec,
    Field(discriminator="kind"),
    BeforeValidator(_default_kind("paper")),
]
TrajectorySpec.kinds = Trajectories


# ---------------------------------------------------------------------------------------------
# sensors, initial state
# ---------------------------------------------------------------------------------------------


class Channel(Table):
    """A measurement channel (see :class:`~adaptive_ctrl.sim.Channel`); empty: exact."""

    what: ClassVar[str] = "a sensor channel"

    noise_std: NonNegativePerJoint = None
    variance: NonNegativePerJoint = None
    bias: PerJoint = None
    bias_step: PerJoint = None
    bias_time: Time | None = None
    resolution: PositivePerJoint = None
    delay: Annotated[Int, Field(ge=0)] | None = None

    @model_validator(mode="after")
    def _one_spelling(self) -> Channel:
        if self.noise_std is not None and self.variance is not None:
            _refuse("give noise_std or variance, not both.", "variance")
        return self


class SensorsSpec(Section):
    """The measurement channels (see :class:`~adaptive_ctrl.sim.Channel`).

    Each is a table of noise_std (or variance), bias, bias_step, bias_time, resolution, delay;
    an empty table is an exact channel. ``q`` and ``q_dot`` default to exact; ``tau`` absent
    means no torque sensor (controller (b) needs one).
    """

    section: ClassVar[str] = "sensors"

    q: Channel = Field(default_factory=Channel)
    q_dot: Channel = Field(default_factory=Channel)
    tau: Channel | None = None


class InitialSpec(Section):
    """The plant's initial state; a missing part defaults to q_d(0), q_d_dot(0) or tau = 0."""

    section: ClassVar[str] = "initial"

    q: Vector | None = None
    q_dot: Vector | None = None
    tau: Vector | None = None


# ---------------------------------------------------------------------------------------------
# plant
# ---------------------------------------------------------------------------------------------


class Payload(Table):
    """A mass added to the last body (see :class:`~adaptive_ctrl.sim.Payload`)."""

    what: ClassVar[str] = "a payload"

    mass: Positive
    com: Vector | None = None
    inertia: Array = None
    time: NonNegative | None = None


class PlantSpec(KindSection):
    """What the true plant adds to the arm, by kind.

    ``kind = "pinocchio"`` (the default) is :class:`~adaptive_ctrl.sim.Plant`: the arm's rigid
    body by Pinocchio's ABA and the actuator ODE (:class:`PinocchioPlantSpec`); ``kind =
    "mujoco"`` is :class:`~adaptive_ctrl.sim.MujocoPlant` (:class:`MujocoPlantSpec`, the
    optional extra, digital mode only). Another plant is one more model: a subclass of PlantSpec
    with ``kind: Literal["<name>"]`` and its own keys, added to the union :data:`Plants` (and to
    :meth:`Study.build`); files without ``kind`` stay on Pinocchio.
    """

    section: ClassVar[str] = "plant"
    is_section: ClassVar[bool] = True

    def to_dict(self) -> dict[str, Any]:
        """The section as plain values; the default kind is left out."""
        out = super().to_dict()
        if out.get("kind") == "pinocchio":
            del out["kind"]
        return out


class PinocchioPlantSpec(PlantSpec):
    """The built-in plant (see :class:`~adaptive_ctrl.sim.Plant`).

    Attributes:
        kind: ``"pinocchio"``.
        urdf: the URDF of the true arm, when it differs from the model the controller keeps
            (e.g. a copy written by ``adaptive-ctrl modify-urdf``): the same joints, loaded
            with the robot's locked joints, gravity and armature; ``None``: the robot's own.
        damping: viscous joint damping [N m s/rad], scalar or (n,); ``None``: the URDF's.
        friction: Coulomb joint friction [N m], scalar or (n,); ``None``: the URDF's.
        coulomb_velocity: velocity scale of the smooth Coulomb law [rad/s].
        payload: a table mass, com, inertia, time: a mass added to the last body.
    """

    kind: Literal["pinocchio"] = "pinocchio"
    urdf: Str | None = None
    damping: NonNegativePerJoint = None
    friction: NonNegativePerJoint = None
    coulomb_velocity: Positive | None = None
    payload: Payload | None = None


class TableTop(Table):
    """A table top under the arm's end frame (see :class:`~adaptive_ctrl.sim.Table`)."""

    what: ClassVar[str] = "a table"

    height: Float
    center: Vector | None = None
    half_size: Vector | None = None
    radius: Positive | None = None
    friction: NonNegative | None = None


class MujocoPlantSpec(PlantSpec):
    """MuJoCo as the true plant (see :class:`~adaptive_ctrl.sim.MujocoPlant`).

    Attributes:
        kind: ``"mujoco"``.
        urdf, damping, friction, payload: as for the Pinocchio plant.
        timestep: MuJoCo's step [s]; ``None``: MujocoPlant's default.
        integrator: MuJoCo's integrator.
        actuation: the actuator path: ``"auto"``, ``"filter"`` (MuJoCo's own first-order
            actuator) or ``"ode"`` (the actuator ODE integrated alongside).
        limits: keep the URDF's joint limits.
        meshes: keep the collision meshes.
        table: a table top for the end frame to press on.
    """

    kind: Literal["mujoco"]
    urdf: Str | None = None
    damping: NonNegativePerJoint = None
    friction: NonNegativePerJoint = None
    payload: Payload | None = None
    timestep: Positive | None = None
    integrator: Literal["RK4", "implicitfast", "implicit", "Euler"] | None = None
    actuation: Literal["auto", "filter", "ode"] | None = None
    limits: Bool | None = None
    meshes: Bool | None = None
    table: TableTop | None = None


Plants = Annotated[
    PinocchioPlantSpec | MujocoPlantSpec,
    Field(discriminator="kind"),
    BeforeValidator(_default_kind("pinocchio")),
]
PlantSpec.kinds = Plants


# ---------------------------------------------------------------------------------------------
# uncertainty
# ---------------------------------------------------------------------------------------------


def _scale_range(value: Any) -> tuple[float, float]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple) or len(value) != 2:
        _refuse(f"expected a range [low, high] of two numbers, got {value!r}.")
    return (_element(value[0], "[0]"), _element(value[1], "[1]"))


ScaleRange = Annotated[
    tuple[float, float],
    PlainValidator(_scale_range),
    WithJsonSchema(
        {
            "type": "array",
            "items": {"type": "number", "minimum": 0},
            "minItems": 2,
            "maxItems": 2,
        }
    ),
]


class UncertaintySpec(Section):
    """How the true system may differ from the model (see :class:`~adaptive_ctrl.sim.Uncertainty`).

    Not simulated by a run: ``adaptive-ctrl margins`` explores it. An empty table is the typical
    real arm (the defaults).

    Attributes:
        friction: [low, high] scale of the URDF's damping and Coulomb friction (contains 1).
        bandwidth: [low, high] scale of the actuator's bandwidth (contains 1, low > 0).
        gain: [low, high] scale of the actuator's input gain (contains 1, low > 0).
        delay: the largest delay of q and q_dot [samples].
        resolution: quantisation step of q [rad].
        velocity_noise: noise standard deviation on q_dot [rad/s].
        torque_noise: noise standard deviation on the torque sensor [N m].
        payload: an unknown payload as a fraction of the arm's mass (at the last body's CoM).
    """

    section: ClassVar[str] = "uncertainty"

    friction: ScaleRange = (0.0, 2.0)
    bandwidth: ScaleRange = (0.7, 1.3)
    gain: ScaleRange = (0.8, 1.2)
    delay: Annotated[Int, Field(ge=0)] = 1
    resolution: NonNegative = 2.0 * math.pi / 2**16
    velocity_noise: NonNegative = 0.01
    torque_noise: NonNegative = 0.0
    payload: NonNegative = 0.1

    @model_validator(mode="after")
    def _a_set(self) -> UncertaintySpec:
        try:
            self.to_uncertainty()
        except StudyError as err:
            key, _, message = str(err).partition(": ")
            _refuse(message, key)
        return self

    def to_uncertainty(self) -> Any:
        """The :class:`~adaptive_ctrl.sim.Uncertainty` this table describes."""
        from ..sim.uncertainty import Uncertainty

        return Uncertainty.from_dict(self.to_dict())


# ---------------------------------------------------------------------------------------------
# outputs
# ---------------------------------------------------------------------------------------------


class OutputsSpec(Section):
    """What ``adaptive-ctrl run`` writes, and the metric windows.

    Attributes:
        dir: the output folder (``None``: ``results/<study name>``).
        figures: write the result's figure (PNG and SVG).
        result: write the Result (``result.npz``).
        metrics: write the metrics (``metrics.json``, ``metrics.md``).
        replay: write the meshcat HTML replay (needs the viewer extra).
        windows: metric windows [[t0, t1], ...] [s]; default the whole run and its second half.
    """

    section: ClassVar[str] = "outputs"

    dir: Str | None = None
    figures: Bool = True
    result: Bool = True
    metrics: Bool = True
    replay: Bool = True
    windows: Windows | None = None


# ---------------------------------------------------------------------------------------------
# the study
# ---------------------------------------------------------------------------------------------


def _channel_is_modelled(channel: Table) -> bool:
    """Whether a channel table changes the signal (noise, bias, quantisation or delay)."""
    for key, value in channel.items():
        if key == "bias_time":
            continue
        if key == "resolution" or np.any(np.asarray(value, dtype=float) != 0.0):
            return True
    return False


def _folder_name(value: str) -> str:
    """A study's name names its output folders (``results/<name>``): one plain folder name."""
    bad = [c for c in value if c in "/\\" or ord(c) < 32 or ord(c) == 127]
    if not value.strip() or value in {".", ".."} or bad or value != value.strip():
        found = f" (it has {''.join(dict.fromkeys(bad))!r})" if bad else ""
        _refuse(
            "names the output folder results/<name>, so it must be one folder name: not empty, "
            "not '.' or '..', without '/', '\\', control characters or leading or trailing "
            f"spaces; got {value!r}{found}. Give outputs.dir or --out to write elsewhere."
        )
    return value


#: A study's name (see :func:`_folder_name`).
FolderName = Annotated[str, Strict(), AfterValidator(_folder_name)]


class StudyModel(_Model):
    """The keys of a study file: the top-level scalars and the sections (see ``Study``)."""

    model_config = ConfigDict(title="Study")

    name: FolderName = "study"
    description: Str = ""
    duration: Positive = 10.0
    rate: Positive = 1000.0
    seed: Annotated[Int, Field(ge=0)] = 0
    mode: Literal["digital", "continuous"] = "digital"
    substeps: Annotated[Int, Field(ge=1)] | None = None
    integrator: Literal["rk4", "solve_ivp"] = "rk4"
    max_periods: Annotated[Int, Field(ge=1)] | None = None
    max_state: Positive | None = None
    robot: RobotSpec = Field(default_factory=RobotSpec)
    actuator: Actuators = Field(default_factory=PaperActuatorSpec)
    controller: Controllers = Field(default_factory=ObserverBacksteppingSpec)
    trajectory: Trajectories = Field(default_factory=PaperTrajectorySpec)
    sensors: SensorsSpec = Field(default_factory=SensorsSpec)
    initial: InitialSpec = Field(default_factory=InitialSpec)
    plant: Plants = Field(default_factory=PinocchioPlantSpec)
    outputs: OutputsSpec = Field(default_factory=OutputsSpec)
    uncertainty: UncertaintySpec | None = None

    @model_validator(mode="after")
    def _consistent(self) -> StudyModel:
        """Checks across sections."""
        c = self.controller
        if c.theta_nominal is not None and c.theta_nominal_scale != 1.0:
            _refuse(
                "give theta_nominal or theta_nominal_scale, not both (scale theta_nominal "
                "yourself).",
                "controller.theta_nominal_scale",
            )
        if c.kind == "torque_sensing_backstepping" and self.sensors.tau is None:
            _refuse(
                "controller kind 'torque_sensing_backstepping' reads the joint torque; add a "
                "[sensors.tau] table (an empty one is an exact sensor).",
                "sensors.tau",
            )
        if self.plant.kind == "mujoco" and self.mode == "continuous":
            _refuse(
                "a 'mujoco' plant runs in mode 'digital' only (continuous time integrates the "
                "plant's vector field with the controller's); set mode = \"digital\" or use "
                "plant kind 'pinocchio'.",
                "plant.kind",
            )
        if self.plant.kind == "mujoco" and self.integrator != "rk4":
            _refuse(
                f"{self.integrator!r} applies to plant kind 'pinocchio'; a 'mujoco' plant "
                "integrates itself (choose its method with plant.integrator).",
                "integrator",
            )
        channels = {"q": self.sensors.q, "q_dot": self.sensors.q_dot, "tau": self.sensors.tau}
        if self.mode == "continuous":
            for name, channel in channels.items():
                if channel and _channel_is_modelled(channel):
                    _refuse(
                        "mode 'continuous' uses exact measurements; use mode 'digital' to "
                        "simulate noise, bias, quantisation or delay.",
                        f"sensors.{name}",
                    )
        if 1.0 / self.rate > self.duration:
            _refuse(
                f"one control period (1 / {self.rate} s) is longer than the duration "
                f"({self.duration} s).",
                "rate",
            )
        from ..sim.simulator import MAX_PERIODS

        limit = MAX_PERIODS if self.max_periods is None else self.max_periods
        periods = self.duration * self.rate
        if periods > limit * (1.0 + 1e-12):
            _refuse(
                f"{self.duration:g} s at {self.rate:g} Hz is {periods:.3g} control periods, more "
                f"than max_periods = {limit}; check the rate and the duration, or set "
                f"max_periods = {math.ceil(periods)} at the top of the study to run it.",
                "rate",
            )
        for i, (t0, t1) in enumerate(self.outputs.windows or ()):
            if t1 > self.duration * (1.0 + 1e-12):
                _refuse(
                    f"[{t0:g}, {t1:g}] s ends after the run (duration {self.duration:g} s); a "
                    "metric window lies within [0, duration].",
                    f"outputs.windows[{i}]",
                )
        for name, channel in channels.items():
            delay = channel.get("delay", 0) if channel else 0
            if delay > periods:
                _refuse(
                    f"{float(delay):.6g} samples is longer than the run ({periods:.0f} control "
                    "periods), so the controller would only ever see the first measurement; "
                    "delays count control periods (2 = 2 ms at 1 kHz).",
                    f"sensors.{name}.delay",
                )
        u = self.uncertainty
        if u is not None and u.delay * (1.0 / self.rate) >= self.duration:
            _refuse(
                f"{u.delay} samples ({u.delay / self.rate:g} s at {self.rate:g} Hz) is not "
                f"shorter than the run ({self.duration:g} s); the largest delay to explore "
                "counts control periods and must leave the controller some of the run.",
                "uncertainty.delay",
            )
        return self


_ROOT.append(StudyModel)


#: pydantic's names of numeric bounds, where a validator before the type keeps them from
#: becoming JSON Schema's own keywords (which editors and checkers read).
_BOUNDS = {"gt": "exclusiveMinimum", "ge": "minimum", "lt": "exclusiveMaximum", "le": "maximum"}


def _tidy(node: Any, *, names: bool = False) -> Any:
    """A JSON Schema without pydantic's ``null`` branches and defaults (TOML has no null).

    ``names``: ``node`` maps names to schemas (``properties``, ``$defs``), not keywords.
    """
    if isinstance(node, list):
        return [_tidy(v) for v in node]
    if not isinstance(node, dict):
        return node
    if names:
        return {k: _tidy(v) for k, v in node.items()}
    out = {
        _BOUNDS.get(k, k): _tidy(v, names=k in ("properties", "$defs"))
        for k, v in node.items()
        if not (k == "default" and v is None)
    }
    if "anyOf" in out:
        options = [o for o in out["anyOf"] if o != {"type": "null"}]
        if len(options) == 1:
            del out["anyOf"]
            out = {**options[0], **out}
        else:
            out["anyOf"] = options
    return out


def study_json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a study file, for editors and checkers."""
    schema = _tidy(StudyModel.model_json_schema())
    schema["properties"] = {
        "format": {"const": FORMAT, "description": "the file format (optional)."},
        **schema["properties"],
    }
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "adaptive_ctrl study",
        "description": "A study file of adaptive_ctrl: the whole description of one run.",
        **{k: v for k, v in schema.items() if k not in ("title", "description")},
    }
