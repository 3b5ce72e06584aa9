"""JSON encoding, JSON Schema and strict decoding of every bus message.

A message on the wire is one JSON object: the dataclass's fields plus `"type"` (the class name) and `"version"`
(the class's `VERSION`). Decoding checks everything a malformed peer could get wrong (JSON syntax, type name,
version, missing or unknown fields, field types, NaN or infinite numbers) and raises `MessageError` naming the
message type and the field; `Decoder` turns those into counted, logged rejections so a bad message never takes
a process down. The codec is driven by the dataclasses' type hints, so a new message needs no codec code.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import json
import logging
import math
import types
import typing
from collections import Counter
from collections.abc import Callable
from typing import Any, ClassVar, Protocol, TypeVar, get_args, get_origin, get_type_hints

from messages.limits import max_bytes as type_max_bytes

_log = logging.getLogger(__name__)


class MessageError(ValueError):
    """A message that cannot be decoded.

    Attributes:
        type_name: the message type expected.
        field: dotted path of the offending field ("" for the whole message).
        reason: what was wrong.
    """

    def __init__(self, type_name: str, field: str, reason: str) -> None:
        self.type_name = type_name
        self.field = field
        self.reason = reason
        where = f" field {field!r}" if field else ""
        super().__init__(f"{type_name}{where}: {reason}")


class Versioned(Protocol):
    """A message dataclass: frozen, with a class-level wire version."""

    VERSION: ClassVar[int]
    __dataclass_fields__: ClassVar[dict[str, Any]]


M = TypeVar("M", bound=Versioned)


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    # Resolving annotations costs ~0.3 ms a class; every decode needs them, so once per class.
    return get_type_hints(cls)


@functools.cache
def _fields(cls: type) -> tuple[dataclasses.Field[Any], ...]:
    return dataclasses.fields(cls)


# JSON's own scalars pass through unchanged; tested by exact type so enums (str or int subclasses) still convert.
_PLAIN_TYPES = frozenset({str, int, float, bool, type(None)})


@functools.cache
def _field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in _fields(cls))


def _to_plain(value: Any) -> Any:
    # Hot path (every published message, 100 tracker frames a sim second): scalars first, then dataclasses by
    # their cached field names; `dataclasses.fields()` per call cost most of an encode. Same output as before.
    if type(value) in _PLAIN_TYPES:
        return value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {name: _to_plain(getattr(value, name)) for name in _field_names(type(value))}
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, tuple | list):
        return [_to_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _to_plain(v) for k, v in value.items()}
    return value


def to_dict(message: Versioned) -> dict[str, Any]:
    """The wire object of `message` (plain JSON types)."""
    out: dict[str, Any] = {"type": type(message).__name__, "version": type(message).VERSION}
    out.update(_to_plain(message))
    return out


def encode(message: Versioned) -> bytes:
    """`message` as compact UTF-8 JSON (NaN and infinities are refused, as the decoder would refuse them)."""
    return json.dumps(to_dict(message), separators=(",", ":"), allow_nan=False).encode()


def _fail(cls: type, path: str, reason: str) -> MessageError:
    return MessageError(cls.__name__, path, reason)


def _check_bool(raw: Any) -> str | None:
    return None if isinstance(raw, bool) else "expected a boolean"


def _check_int(raw: Any) -> str | None:
    return None if isinstance(raw, int) and not isinstance(raw, bool) else "expected an integer"


def _check_float(raw: Any) -> str | None:
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        return "expected a number"
    return None if math.isfinite(raw) else "expected a finite number"


def _check_str(raw: Any) -> str | None:
    return None if isinstance(raw, str) else "expected a string"


_SCALARS: dict[Any, tuple[Callable[[Any], str | None], Callable[[Any], Any], dict[str, Any]]] = {
    bool: (_check_bool, bool, {"type": "boolean"}),
    int: (_check_int, int, {"type": "integer"}),
    float: (_check_float, float, {"type": "number"}),
    str: (_check_str, str, {"type": "string"}),
}


def _is_union(hint: Any) -> bool:
    return get_origin(hint) is typing.Union or isinstance(hint, types.UnionType)


def _convert_union(root: type, path: str, hint: Any, raw: Any) -> Any:
    args = get_args(hint)
    if raw is None and type(None) in args:
        return None
    errors = []
    for arg in args:
        if arg is type(None):
            continue
        try:
            return _convert(root, path, arg, raw)
        except MessageError as err:
            errors.append(err.reason)
    raise _fail(root, path, " or ".join(errors))


def _convert_tuple(root: type, path: str, hint: Any, raw: Any) -> tuple[Any, ...]:
    if not isinstance(raw, list):
        raise _fail(root, path, f"expected an array, got {type(raw).__name__}")
    args = get_args(hint)
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_convert(root, f"{path}[{i}]", args[0], v) for i, v in enumerate(raw))
    if len(raw) != len(args):
        raise _fail(root, path, f"expected {len(args)} items, got {len(raw)}")
    return tuple(_convert(root, f"{path}[{i}]", a, v) for i, (a, v) in enumerate(zip(args, raw, strict=True)))


def _convert(root: type, path: str, hint: Any, raw: Any) -> Any:
    if hint is Any:
        return raw
    if hint in _SCALARS:
        check, cast, _ = _SCALARS[hint]
        problem = check(raw)
        if problem is not None:
            raise _fail(root, path, f"{problem}, got {raw!r}")
        return cast(raw)
    if _is_union(hint):
        return _convert_union(root, path, hint, raw)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        try:
            return hint(raw)
        except ValueError:
            allowed = ", ".join(repr(m.value) for m in hint)
            raise _fail(root, path, f"expected one of {allowed}, got {raw!r}") from None
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return _build(root, path, hint, raw)
    return _convert_container(root, path, hint, raw)


def _convert_container(root: type, path: str, hint: Any, raw: Any) -> Any:
    origin = get_origin(hint)
    if origin is typing.Literal:
        if raw not in get_args(hint):
            allowed = ", ".join(repr(a) for a in get_args(hint))
            raise _fail(root, path, f"expected one of {allowed}, got {raw!r}")
        return raw
    if origin is tuple:
        return _convert_tuple(root, path, hint, raw)
    if origin is dict:
        if not isinstance(raw, dict):
            raise _fail(root, path, f"expected an object, got {type(raw).__name__}")
        value_hint = get_args(hint)[1]
        return {k: _convert(root, f"{path}.{k}", value_hint, v) for k, v in raw.items()}
    msg = f"no codec for type {hint!r}"
    raise TypeError(msg)


def _build(root: type, prefix: str, cls: type, raw: Any) -> Any:
    if not isinstance(raw, dict):
        raise _fail(root, prefix, f"expected an object, got {type(raw).__name__}")
    hints = _hints(cls)
    fields = {f.name: f for f in _fields(cls)}
    unknown = sorted(set(raw) - set(fields) - ({"type", "version"} if cls is root else set()))
    if unknown:
        raise _fail(root, prefix, f"unknown field(s) {', '.join(unknown)}")
    values = {}
    for name, f in fields.items():
        path = f"{prefix}.{name}" if prefix else name
        if name not in raw:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise _fail(root, path, "missing")
            continue
        values[name] = _convert(root, path, hints[name], raw[name])
    try:
        return cls(**values)
    except (TypeError, ValueError) as err:  # a dataclass's own __post_init__ validation
        raise _fail(root, prefix, str(err)) from err


def build(cls: type[Any], raw: Any) -> Any:
    """Any dataclass from its plain-JSON form (no type or version envelope), checked field by field.

    Raises:
        MessageError: a field is missing, unknown or of the wrong type.
    """
    return _build(cls, "", cls, raw)


def from_dict(cls: type[M], raw: Any) -> M:
    """Build a `cls` from its wire object, checking type name, version and every field.

    Raises:
        MessageError: the object is not a valid `cls` of this version.
    """
    if not isinstance(raw, dict):
        raise _fail(cls, "", f"expected a JSON object, got {type(raw).__name__}")
    if raw.get("type") != cls.__name__:
        raise _fail(cls, "type", f"expected {cls.__name__!r}, got {raw.get('type')!r}")
    if raw.get("version") != cls.VERSION and raw.get("version") not in getattr(cls, "READS", ()):
        raise _fail(cls, "version", f"expected {cls.VERSION}, got {raw.get('version')!r}")
    fast = _fast_build(cls, raw, _ENVELOPE)
    if fast is not _SLOW:
        done: M = fast
        return done
    built: M = _build(cls, "", cls, raw)
    return built


# -- the fast path of decoding ---------------------------------------------------------------------------------
# Each subscriber decodes 100 tracker frames a sim second; the checked walk above (paths formatted for every
# field, hints looked up per value) cost a daemon a third of its CPU. `_fast_build` accepts only what that walk
# accepts, with the same values, and hands anything else (every malformed message included) back to it by
# returning `_SLOW`, so the errors, their paths and the accept/reject decisions are exactly the walk's.

_SLOW: Any = object()
_ENVELOPE = frozenset({"type", "version"})
_NO_ENVELOPE: frozenset[str] = frozenset()
# Field kinds of a plan: exact JSON scalar types, an enum, a nested dataclass, a variable tuple of dataclasses.
_K_STR, _K_INT, _K_FLOAT, _K_BOOL, _K_ENUM, _K_CLASS, _K_CLASSES = range(7)
_SCALAR_KINDS = {str: _K_STR, int: _K_INT, float: _K_FLOAT, bool: _K_BOOL}
_Plan = tuple[frozenset[str], tuple[tuple[str, int, Any, bool], ...]]


def _kind(hint: Any) -> tuple[int, Any] | None:
    if hint in _SCALAR_KINDS:
        return _SCALAR_KINDS[hint], None
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        return _K_ENUM, hint
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return _K_CLASS, hint
    if get_origin(hint) is tuple:
        args = get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis and isinstance(args[0], type) and dataclasses.is_dataclass(args[0]):
            return _K_CLASSES, args[0]
    return None


@functools.cache
def _plan(cls: type) -> _Plan | None:
    """(field names, [(name, kind, class, required)]) of `cls`, or None when a field needs the checked walk."""
    hints = _hints(cls)
    steps = []
    for f in _fields(cls):
        kind = _kind(hints[f.name])
        if kind is None:
            return None
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        steps.append((f.name, kind[0], kind[1], required))
    return frozenset(_field_names(cls)), tuple(steps)


def _fast_build(cls: type, raw: Any, envelope: frozenset[str]) -> Any:  # noqa: PLR0911 (one bail-out per check)
    """`cls` from `raw` when it is plainly valid (exact types, finite floats), else `_SLOW`."""
    if type(raw) is not dict:
        return _SLOW
    plan = _plan(cls)
    if plan is None:
        return _SLOW
    names, steps = plan
    for key in raw:
        if key not in names and key not in envelope:
            return _SLOW
    values: dict[str, Any] = {}
    for name, kind, sub, required in steps:
        if name not in raw:
            if required:
                return _SLOW
            continue
        v = raw[name]
        t = type(v)
        if kind == _K_FLOAT:
            # An int in a float field (and its float() overflow) is left to the walk, which casts and checks it.
            if t is not float or not math.isfinite(v):
                return _SLOW
        elif kind == _K_STR:
            if t is not str:
                return _SLOW
        elif kind == _K_INT:
            if t is not int:
                return _SLOW
        elif kind == _K_BOOL:
            if t is not bool:
                return _SLOW
        elif kind == _K_ENUM:
            if t is not str and t is not int:
                return _SLOW
            try:
                v = sub(v)
            except Exception:  # whatever the enum refuses, the walk reports
                return _SLOW
        elif kind == _K_CLASS:
            v = _fast_build(sub, v, _NO_ENVELOPE)
            if v is _SLOW:
                return _SLOW
        else:  # _K_CLASSES
            if t is not list:
                return _SLOW
            items = []
            for item in v:
                built = _fast_build(sub, item, _NO_ENVELOPE)
                if built is _SLOW:
                    return _SLOW
                items.append(built)
            v = tuple(items)
        values[name] = v
    try:
        return cls(**values)
    except (TypeError, ValueError):  # a __post_init__ refusal: the walk raises it as a MessageError
        return _SLOW


def _reject_constant(name: str) -> float:
    msg = f"non-finite number {name}"
    raise ValueError(msg)


# One decoder for every message: `json.loads(..., parse_constant=...)` built a new JSONDecoder per call.
_JSON = json.JSONDecoder(parse_constant=_reject_constant)


def _loads(data: bytes | str) -> Any:
    # What `json.loads` does, minus its per-call set-up, for the bus's case: UTF-8 bytes of an object (a `{` not
    # followed by a NUL, so `json.detect_encoding` would say UTF-8). Anything else takes `json.loads` itself.
    if type(data) is bytes and data[:1] == b"{" and (len(data) < 2 or data[1] != 0):
        return _JSON.decode(data.decode("utf-8", "surrogatepass"))
    return json.loads(data, parse_constant=_reject_constant)


def decode(cls: type[M], data: bytes | str) -> M:
    """Parse and check one message of type `cls`.

    Raises:
        MessageError: malformed JSON, wrong type or version, or a bad field.
    """
    try:
        raw = _loads(data)
    except (ValueError, UnicodeDecodeError) as err:
        raise _fail(cls, "", f"not valid JSON ({err})") from None
    except RecursionError:
        # json parses nested arrays recursively: `[` × 100 000 exhausts the stack before it fails.
        raise _fail(cls, "", "not valid JSON (arrays or objects nested too deeply)") from None
    return from_dict(cls, raw)


MAX_MESSAGE_BYTES = 1 << 20
"""The largest payload a subscriber decodes: the biggest message Tandem sends (a plan) is a few kB."""


class Decoder:
    """Decodes messages of one type and counts (and logs) the ones it rejects instead of raising.

    Attributes:
        rejected: rejections by reason class (`size`, `json`, `type`, `version`, `field`).
        accepted: messages decoded.
        max_bytes: a larger payload is rejected unread (`size`).
    """

    def __init__(
        self, cls: type[M], on_reject: Callable[[MessageError], None] | None = None, max_bytes: int | None = None
    ) -> None:
        """`max_bytes`: the type's cap (`messages.limits`) by default, never more than `MAX_MESSAGE_BYTES`."""
        self.cls: type[Any] = cls
        self.on_reject = on_reject
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self.max_bytes = min(MAX_MESSAGE_BYTES, type_max_bytes(cls.__name__) if max_bytes is None else max_bytes)

    def __call__(self, data: bytes | str) -> Any | None:
        """The decoded message, or None (counted and logged) when it is malformed."""
        try:
            if len(data) > self.max_bytes:
                # Refused unread: a flood of huge payloads must cost a length check each, not a parse.
                oversize = _fail(self.cls, "", f"{len(data)} bytes, more than the {self.max_bytes} a message may have")
                raise oversize
            message = decode(self.cls, data)
        except MessageError as err:
            if len(data) > self.max_bytes:
                kind = "size"
            elif "not valid JSON" in err.reason:
                kind = "json"
            else:
                kind = err.field if err.field in {"type", "version"} else "field"
            self.rejected[kind] += 1
            # Log the first of each kind loudly, the rest quietly: a flooding peer must not flood the log.
            level = logging.WARNING if self.rejected[kind] == 1 else logging.DEBUG
            _log.log(level, "rejected message (%s #%d): %s", kind, self.rejected[kind], err)
            if self.on_reject is not None:
                self.on_reject(err)
            return None
        self.accepted += 1
        return message


def _schema_of(hint: Any, defs: dict[str, Any]) -> dict[str, Any]:
    origin = get_origin(hint)
    if hint is Any:
        schema: dict[str, Any] = {}
    elif hint in _SCALARS:
        schema = dict(_SCALARS[hint][2])
    elif hint is type(None):
        schema = {"type": "null"}
    elif _is_union(hint):
        schema = {"anyOf": [_schema_of(a, defs) for a in get_args(hint)]}
    elif isinstance(hint, type) and issubclass(hint, enum.Enum):
        schema = {"enum": [m.value for m in hint]}
    elif isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if hint.__name__ not in defs:
            defs[hint.__name__] = {}  # placeholder against recursion
            defs[hint.__name__] = _object_schema(hint, defs)
        schema = {"$ref": f"#/$defs/{hint.__name__}"}
    elif origin is tuple:
        args = get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            schema = {"type": "array", "items": _schema_of(args[0], defs)}
        else:
            items = [_schema_of(a, defs) for a in args]
            schema = {"type": "array", "prefixItems": items, "minItems": len(items), "maxItems": len(items)}
    elif origin is dict:
        schema = {"type": "object", "additionalProperties": _schema_of(get_args(hint)[1], defs)}
    elif origin is typing.Literal:
        schema = {"enum": list(get_args(hint))}
    else:
        msg = f"no schema for type {hint!r}"
        raise TypeError(msg)
    return schema


def _object_schema(cls: type, defs: dict[str, Any]) -> dict[str, Any]:
    hints = _hints(cls)
    props = {f.name: _schema_of(hints[f.name], defs) for f in dataclasses.fields(cls)}
    required = [
        f.name
        for f in dataclasses.fields(cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    doc = (cls.__doc__ or "").strip().splitlines()
    out: dict[str, Any] = {"type": "object", "properties": props, "required": required, "additionalProperties": False}
    if doc:
        out["description"] = doc[0]
    return out


def json_schema(cls: type[Versioned]) -> dict[str, Any]:
    """The JSON Schema (2020-12) of `cls`'s wire object, with `type` and `version` pinned."""
    defs: dict[str, Any] = {}
    body = _object_schema(cls, defs)
    body["properties"] = {
        "type": {"const": cls.__name__},
        "version": {"const": cls.VERSION},
        **body["properties"],
    }
    body["required"] = ["type", "version", *body["required"]]
    schema: dict[str, Any] = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": cls.__name__}
    schema.update(body)
    if defs:
        schema["$defs"] = defs
    return schema
