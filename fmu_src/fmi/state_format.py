"""Serialised FMU states as data, never code (fmi2SerializeFMUstate / fmi2DeSerializeFMUstate).

A serialised state is a file users keep and share (a saved operating point, a checkpoint of a
long study), so the bytes a host hands in are untrusted: reading them must not be able to run
anything. This format can describe only data: JSON (UTF-8) for the structure, numbers and
strings, and numeric numpy arrays as raw little-endian bytes (base64). Objects of the project's
own state classes are rebuilt without calling any of their code (``object.__new__`` and
``object.__setattr__``): the dataclasses defined in ``fmu_src`` or ``controller`` (for
instance ``HoppingParameters``), and the plain classes an FMU names in ``fmu_state_classes``
(the plant's ``TransportDelay``), only if their module is already imported. Decoding never
imports a module, calls a constructor other than those of the built-in containers, or
evaluates anything.

Layout (all integers little-endian)::

    magic      8 bytes   b"TFNSTATE"
    version    uint32    FORMAT_VERSION
    length     uint64    length of the body in bytes
    body       length    UTF-8 JSON: {"model": name, "guid": guid or null, "attributes": {...}}
    checksum   32 bytes  SHA-256 of everything before it

The checksum detects corruption (a truncated copy, a flipped bit), not tampering: whoever can
write the file can recompute it. Tampering is met by what the reader checks: the structure is
data only, and :func:`decode` rebuilds only allowed types; the FMU then checks the model name,
the GUID, the attribute names and the variables' types and ranges before it sets anything
(``fmu_src.fmi.slave.SafeSlave._set_fmu_state``).

Values are encoded so that a decoded state equals the encoded one bit for bit (floats through
``repr``, which round-trips every float64; non-finite floats and arrays as their bytes), except
that object identity is not kept: :func:`encode` refuses a mutable object reachable twice (a
shared list, a cycle), so that restoring a state cannot silently split what was shared.

This module needs only the standard library (numpy is imported only for a state that has
arrays), like the rest of :mod:`fmu_src.fmi`.
"""

from __future__ import annotations

import base64
import dataclasses
import enum
import hashlib
import inspect
import json
import math
import struct
import sys
from collections import deque
from collections.abc import Iterable
from types import MemberDescriptorType
from typing import Any

MAGIC = b"TFNSTATE"
FORMAT_VERSION = 1
_HEADER = struct.Struct("<8sIQ")
_CHECKSUM_SIZE = 32

#: Packages whose classes a state may hold (their modules must already be imported).
STATE_PACKAGES = ("fmu_src", "controller")

#: Largest serialised state read (bytes): far above the project's (tens of kB), far below harm.
MAX_STATE_BYTES = 64 * 1024 * 1024
#: Deepest nesting read (the project's states nest about 8 deep).
MAX_DEPTH = 64
#: numpy dtypes an array in a state may have (little-endian or byte-order free).
ARRAY_DTYPES = frozenset({"|b1", "|i1", "|u1", "<i2", "<u2", "<i4", "<u4", "<i8", "<u8",
                          "<f4", "<f8"})

_NON_FINITE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


class StateFormatError(ValueError):
    """The bytes are not a readable state of this format; the message says which check failed."""


# ----------------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------------

def encode(model: str, guid: str | None, attributes: dict[str, Any],
           classes: Iterable[str] = ()) -> bytes:
    """The serialised form of ``attributes`` (attribute name -> value) of model ``model``;
    ``classes``: the plain (not dataclass) state classes its values may hold, as
    ``module:qualname``.

    Raises ``TypeError`` naming the attribute path of a value this format cannot hold.
    """
    context = _Encoding(frozenset(classes))
    body = {"model": model, "guid": guid,
            "attributes": {name: _encode(value, name, context)
                           for name, value in attributes.items()}}
    text = json.dumps(body, allow_nan=False, separators=(",", ":")).encode("utf-8")
    head = _HEADER.pack(MAGIC, FORMAT_VERSION, len(text)) + text
    return head + hashlib.sha256(head).digest()


def _class_path(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def _is_project_class(cls: type) -> bool:
    return cls.__module__.split(".")[0] in STATE_PACKAGES and "<locals>" not in cls.__qualname__


def _is_state_class(cls: type, classes: frozenset[str]) -> bool:
    """A class whose instances a state may hold: a project dataclass or a named plain class."""
    return _is_project_class(cls) and (dataclasses.is_dataclass(cls) or _class_path(cls) in classes)


@dataclasses.dataclass
class _Encoding:
    classes: frozenset[str]
    seen: set[int] = dataclasses.field(default_factory=set)

    def once(self, value: Any, path: str) -> None:
        """A mutable object may be reached once: twice would be shared (or a cycle) in the
        instance and two objects after a restore."""
        if id(value) in self.seen:
            raise TypeError(f"{path}: a {type(value).__name__} reachable twice (shared or a cycle) "
                            "cannot be serialised as data")
        self.seen.add(id(value))


def _is_frozen(value: Any) -> bool:
    params = getattr(type(value), "__dataclass_params__", None)
    return params is not None and params.frozen


def _encode(value: Any, path: str, context: _Encoding) -> Any:
    kind = type(value)
    if value is None or kind in (bool, int, str):
        return value
    if kind is float:
        if math.isfinite(value):
            return value
        return {"$float": "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")}
    if kind is list:
        context.once(value, path)
        return [_encode(item, f"{path}[{i}]", context) for i, item in enumerate(value)]
    if kind is tuple:
        return {"$tuple": [_encode(item, f"{path}[{i}]", context) for i, item in enumerate(value)]}
    if kind in (set, frozenset):
        if kind is set:
            context.once(value, path)
        items = [_encode(item, f"{path}{{}}", context) for item in value]
        return {"$set": sorted(items, key=lambda item: json.dumps(item, sort_keys=True)),
                "frozen": kind is frozenset}
    if kind is deque:
        context.once(value, path)
        return {"$deque": [_encode(item, f"{path}[{i}]", context) for i, item in enumerate(value)],
                "maxlen": value.maxlen}
    if kind is dict:
        context.once(value, path)
        return {"$dict": [[_encode(k, f"{path} key", context), _encode(v, f"{path}[{k!r}]", context)]
                          for k, v in value.items()]}
    if kind.__module__ == "numpy":
        return _encode_numpy(value, path, context)
    if isinstance(value, enum.Enum) and _is_project_class(kind):
        return {"$enum": _class_path(kind), "name": value.name}
    if _is_state_class(kind, context.classes):
        if not _is_frozen(value):
            context.once(value, path)
        return {"$object": _class_path(kind),
                "attributes": {name: _encode(item, f"{path}.{name}", context)
                               for name, item in _object_attributes(value).items()}}
    raise TypeError(f"{path}: a {kind.__module__}.{kind.__qualname__} cannot be serialised as data "
                    "(a project class that is no dataclass must be named in the FMU's "
                    "fmu_state_classes)")


def _encode_numpy(value: Any, path: str, context: _Encoding) -> Any:
    import numpy as np

    if isinstance(value, np.ndarray):
        context.once(value, path)
        array = _little_endian(value, path)
        return {"$ndarray": array.dtype.str, "shape": list(array.shape),
                "data": base64.b64encode(np.ascontiguousarray(array).tobytes()).decode("ascii")}
    if isinstance(value, np.generic):
        array = _little_endian(np.asarray(value), path)
        return {"$scalar": array.dtype.str, "data": base64.b64encode(array.tobytes()).decode("ascii")}
    raise TypeError(f"{path}: a numpy {type(value).__qualname__} cannot be serialised as data")


def _little_endian(array: Any, path: str) -> Any:
    dtype = array.dtype.newbyteorder("<") if array.dtype.byteorder == ">" else array.dtype
    if dtype.str not in ARRAY_DTYPES:
        raise TypeError(f"{path}: a numpy array of dtype {array.dtype} cannot be serialised as data "
                        f"(allowed: {', '.join(sorted(ARRAY_DTYPES))})")
    return array.astype(dtype, copy=False)


def _object_attributes(value: Any) -> dict[str, Any]:
    """Instance attributes from ``__dict__`` and every ``__slots__`` entry that is set."""
    attributes = dict(getattr(value, "__dict__", {}))
    for cls in type(value).__mro__:
        for name in cls.__dict__.get("__slots__", ()):
            if name not in ("__dict__", "__weakref__") and hasattr(value, name):
                attributes[name] = getattr(value, name)
    return attributes


# ----------------------------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------------------------

def decode(data: bytes, classes: Iterable[str] = (), model: str | None = None,
           guid: str | None = None) -> tuple[str, str | None, dict[str, Any]]:
    """``(model, guid, attributes)`` of a serialised state; ``classes``: the plain (not
    dataclass) state classes it may hold, as ``module:qualname``. With ``model`` (``guid``),
    a state of another model (another build, where both GUIDs are known) is refused before
    any value is read.

    Raises :class:`StateFormatError` naming the check that failed: size, magic, version,
    length, checksum, JSON, or the type at an attribute path. Builds new objects only: nothing
    of the caller's is touched.
    """
    data = bytes(data)
    if len(data) > MAX_STATE_BYTES:
        raise StateFormatError(f"size: {len(data)} bytes is more than the {MAX_STATE_BYTES} a "
                               "state may have")
    if len(data) < _HEADER.size + _CHECKSUM_SIZE:
        raise StateFormatError(f"size: {len(data)} bytes is too short for a serialised state")
    magic, version, length = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise StateFormatError("magic: the bytes are not a serialised state of this project's FMUs")
    if version != FORMAT_VERSION:
        raise StateFormatError(f"version: format version {version}, this FMU reads version "
                               f"{FORMAT_VERSION}")
    if _HEADER.size + length + _CHECKSUM_SIZE != len(data):
        raise StateFormatError(f"length: the header says {length} body bytes, the state has "
                               f"{len(data) - _HEADER.size - _CHECKSUM_SIZE} (truncated or extended)")
    if hashlib.sha256(data[:-_CHECKSUM_SIZE]).digest() != data[-_CHECKSUM_SIZE:]:
        raise StateFormatError("checksum: the SHA-256 does not match (the state is corrupted)")
    try:
        body = json.loads(data[_HEADER.size:-_CHECKSUM_SIZE].decode("utf-8"),
                          parse_constant=_refuse_constant)
    except (ValueError, RecursionError) as exc:
        raise StateFormatError(f"JSON: the body cannot be read ({type(exc).__name__}: {exc})") from None
    if not (isinstance(body, dict) and set(body) == {"model", "guid", "attributes"}
            and isinstance(body["model"], str) and isinstance(body["guid"], (str, type(None)))
            and isinstance(body["attributes"], dict)):
        raise StateFormatError("structure: the body is not {model, guid, attributes}")
    if model is not None and body["model"] != model:
        raise StateFormatError(f"model: the state is of {body['model']}, this FMU is {model}")
    if None not in (guid, body["guid"]) and body["guid"] != guid:
        raise StateFormatError(f"GUID: the state is of the FMU build {body['guid']}, this FMU is "
                               f"{guid}")
    context = _Decoding(frozenset(classes))
    attributes = {name: context.value(value, name, 1) for name, value in body["attributes"].items()}
    return body["model"], body["guid"], attributes


def _refuse_constant(name: str) -> None:
    raise ValueError(f"{name} is not allowed (non-finite floats are tagged)")


def _fail(path: str, message: str) -> StateFormatError:
    return StateFormatError(f"type at {path}: {message}")


def _tagged(value: dict[str, Any], path: str, keys: set[str]) -> None:
    if set(value) != keys:
        raise _fail(path, f"a tagged value needs the keys {sorted(keys)}, it has {sorted(value)}")


def _list(value: Any, path: str) -> list[Any]:
    if type(value) is not list:
        raise _fail(path, "expected a JSON array")
    return value


def _decode_array(value: dict[str, Any], path: str, tag: str) -> Any:
    import numpy as np

    keys = {"$ndarray", "shape", "data"} if tag == "$ndarray" else {"$scalar", "data"}
    _tagged(value, path, keys)
    dtype_text, data = value[tag], value["data"]
    if dtype_text not in ARRAY_DTYPES or type(data) is not str:
        raise _fail(path, f"an array needs a dtype of {sorted(ARRAY_DTYPES)} and base64 data")
    shape = value.get("shape", [])
    if not (type(shape) is list and len(shape) <= 8
            and all(type(n) is int and 0 <= n <= 1 << 32 for n in shape)):
        raise _fail(path, "an array's shape must be at most 8 non-negative integers")
    try:
        raw = base64.b64decode(data.encode("ascii"), validate=True)
    except ValueError as exc:
        raise _fail(path, f"an array's data is not base64 ({exc})") from None
    dtype = np.dtype(dtype_text)
    count = math.prod(shape)
    if len(raw) != count * dtype.itemsize:
        raise _fail(path, f"an array of shape {tuple(shape)} and dtype {dtype_text} needs "
                    f"{count * dtype.itemsize} bytes, the data has {len(raw)}")
    array = np.frombuffer(raw, dtype=dtype).reshape(shape).copy()   # writable, owns its memory
    if dtype.byteorder == "<" and sys.byteorder == "big":
        array = array.astype(dtype.newbyteorder("="))
    return array if tag == "$ndarray" else array[()]


def _state_class(text: Any, path: str) -> type:
    """The class named ``module:qualname``, only from an already imported module of the
    project's state packages; nothing is imported."""
    if type(text) is not str or text.count(":") != 1:
        raise _fail(path, "a class must be named module:qualname")
    module_name, qualname = text.split(":")
    if module_name.split(".")[0] not in STATE_PACKAGES:
        raise _fail(path, f"class {text} is not of the project's state packages "
                    f"({', '.join(STATE_PACKAGES)})")
    module = sys.modules.get(module_name)
    if module is None:
        raise _fail(path, f"class {text}: module {module_name} is not loaded")
    target: Any = module
    for part in qualname.split("."):
        if not part.isidentifier() or part.startswith("__"):
            raise _fail(path, f"class {text}: {part!r} is not a class name")
        target = vars(target).get(part) if isinstance(target, type) or target is module else None
        if target is None:
            raise _fail(path, f"class {text} does not exist")
    if not (isinstance(target, type) and target.__module__ == module_name
            and target.__qualname__ == qualname):
        raise _fail(path, f"{text} is not a class defined there")
    return target


@dataclasses.dataclass
class _Decoding:
    classes: frozenset[str]

    def value(self, value: Any, path: str, depth: int) -> Any:
        if depth > MAX_DEPTH:
            raise _fail(path, f"nested more than {MAX_DEPTH} deep")
        if value is None or type(value) in (bool, int, float, str):
            return value
        if type(value) is list:
            return [self.value(item, f"{path}[{i}]", depth + 1) for i, item in enumerate(value)]
        if type(value) is not dict or len(value) == 0:
            raise _fail(path, f"unexpected JSON {type(value).__name__}")
        tag = next(iter(value))
        if tag == "$float":
            _tagged(value, path, {"$float"})
            if value["$float"] not in _NON_FINITE:
                raise _fail(path, f"$float must be one of {sorted(_NON_FINITE)}")
            return _NON_FINITE[value["$float"]]
        if tag == "$tuple":
            _tagged(value, path, {"$tuple"})
            return tuple(self.value(item, f"{path}[{i}]", depth + 1)
                         for i, item in enumerate(_list(value["$tuple"], path)))
        if tag == "$set":
            _tagged(value, path, {"$set", "frozen"})
            items = [self.value(item, f"{path}{{}}", depth + 1) for item in _list(value["$set"], path)]
            try:
                return frozenset(items) if value["frozen"] is True else set(items)
            except TypeError as exc:
                raise _fail(path, f"a set of unhashable items ({exc})") from None
        if tag == "$deque":
            _tagged(value, path, {"$deque", "maxlen"})
            maxlen = value["maxlen"]
            if not (maxlen is None or (type(maxlen) is int and maxlen >= 0)):
                raise _fail(path, "a deque's maxlen must be null or a non-negative integer")
            return deque((self.value(item, f"{path}[{i}]", depth + 1)
                          for i, item in enumerate(_list(value["$deque"], path))), maxlen)
        if tag == "$dict":
            _tagged(value, path, {"$dict"})
            result = {}
            for i, pair in enumerate(_list(value["$dict"], path)):
                if not (type(pair) is list and len(pair) == 2):
                    raise _fail(f"{path}[{i}]", "a dict item must be a [key, value] pair")
                key = self.value(pair[0], f"{path} key {i}", depth + 1)
                try:
                    result[key] = self.value(pair[1], f"{path}[{key!r}]", depth + 1)
                except TypeError as exc:
                    raise _fail(path, f"an unhashable dict key ({exc})") from None
            return result
        if tag in ("$ndarray", "$scalar"):
            return _decode_array(value, path, tag)
        if tag == "$enum":
            _tagged(value, path, {"$enum", "name"})
            cls = _state_class(value["$enum"], path)
            if not (issubclass(cls, enum.Enum) and type(value["name"]) is str
                    and value["name"] in cls.__members__):
                raise _fail(path, f"{value['name']!r} is not a member of {value['$enum']}")
            return cls.__members__[value["name"]]
        if tag == "$object":
            _tagged(value, path, {"$object", "attributes"})
            return self.object(value, path, depth)
        raise _fail(path, f"unknown tag {tag!r}")

    def object(self, value: dict[str, Any], path: str, depth: int) -> Any:
        cls = _state_class(value["$object"], path)
        if (not _is_state_class(cls, self.classes) or issubclass(cls, (enum.Enum, BaseException))
                or cls.__new__ is not object.__new__):
            raise _fail(path, f"{value['$object']} is not a state class of this FMU (a project "
                        "dataclass or a class the FMU names in fmu_state_classes)")
        attributes = value["attributes"]
        if type(attributes) is not dict:
            raise _fail(path, "an object's attributes must be a JSON object")
        for name in attributes:
            if not name.isidentifier() or name.startswith("__"):
                raise _fail(path, f"{name!r} is not an attribute name")
            # setting a property or another data descriptor would run the class's code
            descriptor = inspect.getattr_static(cls, name, None)
            if hasattr(type(descriptor), "__set__") and not isinstance(descriptor, MemberDescriptorType):
                raise _fail(path, f"{value['$object']}.{name} is not a plain attribute")
        if dataclasses.is_dataclass(cls):
            fields = {field.name for field in dataclasses.fields(cls)}
            if not fields <= set(attributes):
                raise _fail(path, f"{value['$object']} needs the fields {sorted(fields)}, the state has "
                            f"{sorted(attributes)}")
        instance = object.__new__(cls)
        for name, item in attributes.items():
            object.__setattr__(instance, name, self.value(item, f"{path}.{name}", depth + 1))
        return instance
