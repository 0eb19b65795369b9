"""Trained models as data: the stored-model format and the registry of stored kinds.

A session saves what its calibration trials trained (decoders, compensators, calibration
recordings, reference forces) with the session, and a resumed session loads them again. They
are stored as *data*: parameters in JSON and arrays in numpy's ``.npy`` layout, never as Python
pickles. Unpickling runs whatever code the stored bytes name (a replaced blob would run an
attacker's ``__reduce__``), and a pickle refers to private class layouts that change between
library releases. Loading a stored model here reads JSON and ``.npy`` arrays only
(``np.load(..., allow_pickle=False)``), looks its kind up in a registry written in code (never
a class path read from the blob) and refuses anything it does not recognise.

Format, version 1
-----------------
One blob (the ``blob`` column of the store's ``models`` table)::

    magic     8 bytes     b"\\x89HLMODEL"
    format    uint16 LE   FORMAT_VERSION
    length    uint32 LE   byte length of the header
    header    UTF-8 JSON  (below)
    arrays    ZIP of .npy members (numpy's .npz layout), written with allow_pickle=False

The header::

    {"format": 1,
     "written_by": {"handlab": "0.1.0", "numpy": "2.4.6", "scikit-learn": "1.9.1"},
     "model": NODE}

    NODE = {"kind": "elm-classifier",      # a registered kind
            "version": 1,                  # that kind's layout version
            "params": {...},               # JSON: hyper-parameters and fitted scalars
            "arrays": {"biases_": "a3"},   # array name -> member of the ZIP
            "children": {"0": NODE}}       # nested models (the steps of a pipeline)

A model with parts (a scikit-learn ``Pipeline``) is a tree of nodes; every array of every node
is one ZIP member. The same model always gives the same bytes (sorted JSON, fixed ZIP
timestamps).

Kinds and the registry
----------------------
Each stored kind is a :class:`Codec`: its name, its layout version, the parameters and arrays
it stores (names, JSON types, array dtypes and shapes), an encoder and a decoder. The codecs of
handlab's own kinds live in :mod:`handlab.models.stored_kinds` (which also says how
scikit-learn estimators are stored, and why not with skops); :func:`register_codec` adds more.
:func:`encode_model` picks the codec by the exact type of the object (a class listed by the
codec), or, for plain data that its type cannot tell apart (a dict of arrays), by the
``data_kind`` the caller names. :func:`decode_model` picks it by the kind named in the header.

Evolution: a codec that changes its layout raises its ``version`` and keeps reading the older
versions it was written with; a blob of a *newer* kind version or format version than this
handlab knows is refused with a message naming the version that wrote it. A blob that starts
like a pickle (the format of earlier handlab releases) is recognised and refused without being
unpickled.

Loading refuses, with a :class:`~handlab.models.errors.ModelError` naming the model and what is
wrong: an unknown magic, a truncated or damaged blob, a newer format, an unknown kind, a newer
kind version, missing or unexpected parameters, parameters of the wrong JSON type, missing or
unexpected arrays, arrays of the wrong dtype or shape, object arrays and ZIP members that are
not ``.npy`` arrays.
"""

from __future__ import annotations

import functools
import io
import json
import logging
import struct
import sys
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

import numpy as np

from .errors import ModelError

__all__ = [
    "FORMAT_VERSION",
    "MAGIC",
    "ArraySpec",
    "Codec",
    "DecodeContext",
    "Stored",
    "codec_kinds",
    "decode_model",
    "encode_model",
    "is_pickle_blob",
    "read_model_header",
    "register_codec",
]

logger = logging.getLogger(__name__)

#: First bytes of every stored model (the high first byte tells it from text and from pickles).
MAGIC = b"\x89HLMODEL"
#: Version of the blob layout written by this handlab; older versions remain readable.
FORMAT_VERSION = 1

_PREFIX = struct.Struct("<HI")            # format version, header length
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)           # fixed member timestamps: same model, same bytes
_NODE_KEYS = {"kind", "version", "params", "arrays", "children"}
_HEADER_KEYS = {"format", "written_by", "model"}

#: Names of the JSON types a parameter may have, for the specs of :class:`Codec`.
_JSON_TYPES: dict[str, tuple[type, ...]] = {
    "int": (int,), "float": (float, int), "str": (str,), "bool": (bool,), "null": (type(None),),
    "list": (list,), "dict": (dict,),
}
#: Array dtypes a codec may ask for; "str" is any fixed-width unicode dtype.
_DTYPES = ("float64", "float32", "int64", "int32", "bool", "str")


# --------------------------------------------------------------------------- codecs


@dataclass(frozen=True)
class ArraySpec:
    """The dtype and shape an array of a stored kind must have.

    Parameters
    ----------
    shape : tuple of (int, str or None)
        One entry per axis: an int is that exact size; a str names a size that must be the
        same wherever the name appears in the node's arrays (e.g. ``"n_channels"``); None is
        any size.
    dtypes : tuple of str, default ("float64",)
        Allowed dtypes among ``float64, float32, int64, int32, bool, str`` (``str``: numpy's
        fixed-width unicode). Object arrays are never allowed.
    optional : bool, default False
        The array may be absent (an attribute that is None).
    """

    shape: tuple[int | str | None, ...]
    dtypes: tuple[str, ...] = ("float64",)
    optional: bool = False


@dataclass
class Stored:
    """One model as data: what an encoder returns and a decoder receives.

    Attributes
    ----------
    params : dict
        JSON-compatible values (numpy scalars and tuples are converted on encoding).
    arrays : dict of str to ndarray
        The arrays by name; an encoder may give None for an optional array that is absent.
    children : dict of str to object
        Nested models: the objects themselves on encoding, the decoded objects on decoding.
    version : int
        The layout version the node was written with (set on decoding).
    """

    params: dict[str, Any]
    arrays: dict[str, Any] = field(default_factory=dict)
    children: dict[str, Any] = field(default_factory=dict)
    version: int = 0


@dataclass(frozen=True)
class DecodeContext:
    """What a decoder knows besides the node: the model's name and who wrote the blob."""

    name: str
    kind: str
    written_by: Mapping[str, str]

    def error(self, message: str) -> ModelError:
        """A :class:`ModelError` naming the model and its kind."""
        return ModelError(f"{self.name} (kind {self.kind!r}): {message}")


@dataclass(frozen=True)
class Codec:
    """A registered stored kind.

    Parameters
    ----------
    kind : str
        The name written in the header (e.g. ``"elm-classifier"``).
    version : int
        Layout version written now; the decoder is given the version a blob was written with.
    encode : callable
        ``encode(obj) -> Stored``.
    decode : callable
        ``decode(stored, context) -> object``; called only after the parameters, arrays and
        children have passed the specs below.
    params : mapping or callable
        Parameter name -> allowed JSON type names (``"int"``, ``"float"``, ``"str"``,
        ``"bool"``, ``"null"``, ``"list"``, ``"dict"``), or ``f(version)`` returning that
        mapping. A blob must hold exactly these parameters.
    arrays : mapping or callable
        Array name -> :class:`ArraySpec`, or ``f(params)`` returning that mapping (shapes that
        depend on parameters, arrays per pattern).
    types : tuple of str
        The classes this codec stores, as ``"module:QualName"``, matched against the exact
        type of the object being stored (a subclass needs its own codec). Empty for a
        plain-data kind, chosen by the ``data_kind`` given to :func:`encode_model`.
    children : callable, optional
        ``f(params) -> tuple of names`` of the nested models a node must have; none by
        default.
    """

    kind: str
    version: int
    encode: Callable[[Any], Stored]
    decode: Callable[[Stored, DecodeContext], Any]
    params: Mapping[str, tuple[str, ...]] | Callable[[int], Mapping[str, tuple[str, ...]]]
    arrays: Mapping[str, ArraySpec] | Callable[[dict[str, Any]], Mapping[str, ArraySpec]] = (
        field(default_factory=dict))
    types: tuple[str, ...] = ()
    children: Callable[[dict[str, Any]], tuple[str, ...]] | None = None

    def param_spec(self, version: int) -> Mapping[str, tuple[str, ...]]:
        return self.params(version) if callable(self.params) else self.params

    def array_spec(self, params: dict[str, Any]) -> Mapping[str, ArraySpec]:
        return self.arrays(params) if callable(self.arrays) else self.arrays

    def child_names(self, params: dict[str, Any]) -> tuple[str, ...]:
        return () if self.children is None else tuple(self.children(params))


_REGISTRY: dict[str, Codec] = {}


def register_codec(codec: Codec) -> Codec:
    """Add a stored kind to the registry (once per kind name); return it.

    Raises
    ------
    ModelError
        A kind of that name is already registered, the version is not an integer >= 1, or an
        array spec names an unknown dtype.
    """
    if codec.kind in _REGISTRY:
        raise ModelError(f"stored kind {codec.kind!r} is already registered")
    if isinstance(codec.version, bool) or not isinstance(codec.version, int) or codec.version < 1:
        raise ModelError(f"stored kind {codec.kind!r}: version must be an integer >= 1, got "
                         f"{codec.version!r}")
    for name, types in (codec.params.items() if not callable(codec.params) else ()):
        unknown = [t for t in types if t not in _JSON_TYPES]
        if unknown:
            raise ModelError(f"stored kind {codec.kind!r}: parameter {name!r} names unknown "
                             f"JSON type(s) {unknown}; known: {sorted(_JSON_TYPES)}")
    for name, spec in (codec.arrays.items() if not callable(codec.arrays) else ()):
        unknown = [d for d in spec.dtypes if d not in _DTYPES]
        if unknown:
            raise ModelError(f"stored kind {codec.kind!r}: array {name!r} names unknown "
                             f"dtype(s) {unknown}; known: {list(_DTYPES)}")
    _REGISTRY[codec.kind] = codec
    return codec


def _registry() -> dict[str, Codec]:
    from . import stored_kinds  # noqa: F401 - registers handlab's own kinds on first use

    return _REGISTRY


def codec_kinds() -> list[str]:
    """Names of every registered stored kind, sorted."""
    return sorted(_registry())


def _codec_for(obj: Any, data_kind: str | None, name: str) -> Codec:
    """The codec of ``obj``: by its exact type, else by ``data_kind`` for plain data.

    A codec's classes are looked up in ``sys.modules`` only: an object of a class exists only
    once the class's module is imported, so storing a model never imports anything.
    """
    registry = _registry()
    cls = type(obj)
    for codec in registry.values():
        for path in codec.types:
            module, _, qualname = path.partition(":")
            mod = sys.modules.get(module)
            if mod is not None and getattr(mod, qualname, None) is cls:
                return codec
    if data_kind is not None and data_kind in registry and not registry[data_kind].types:
        return registry[data_kind]
    stored = sorted(f"{c.kind} ({', '.join(p.split(':')[1] for p in c.types) or 'data'})"
                    for c in registry.values())
    why = ("no stored kind is registered for it" if data_kind is None else
           f"no stored kind is registered for its type and {data_kind!r} is not a data kind")
    as_data = "" if data_kind is None else f" as data kind {data_kind!r}"
    raise ModelError(f"{name}: a {cls.__module__}.{cls.__qualname__} cannot be stored{as_data}: "
                     f"{why}; stored kinds: {', '.join(stored)}")


# --------------------------------------------------------------------------- encoding


def _jsonable(value: Any, where: str, name: str) -> Any:
    """``value`` as plain JSON types (numpy scalars to Python, tuples to lists), or raise."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)) and not isinstance(value, np.bool_):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, f"{where}[{i}]", name) for i, v in enumerate(value)]
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ModelError(f"{name}: parameter {where} has key {k!r}; stored parameters "
                                 "take string keys only")
            out[k] = _jsonable(v, f"{where}.{k}", name)
        return out
    raise ModelError(f"{name}: parameter {where} is a {type(value).__module__}."
                     f"{type(value).__qualname__} ({value!r}); a stored model holds JSON values "
                     "only (numbers, strings, booleans, None, lists, dicts) and numpy arrays"
                     + ("; pass random_state as an int or None" if "random_state" in where
                        else ""))


def _encode_node(obj: Any, data_kind: str | None, members: dict[str, np.ndarray],
                 name: str) -> dict[str, Any]:
    codec = _codec_for(obj, data_kind, name)
    if getattr(obj, "feature_names_in_", None) is not None:
        raise ModelError(f"{name}: the {codec.kind} was fitted on a table with column names; "
                         "column names are not stored: fit it on a numpy array")
    context = DecodeContext(name, codec.kind, {})
    try:
        stored = codec.encode(obj)
    except ModelError as exc:
        raise context.error(str(exc)) from exc
    params = {k: _jsonable(v, k, name) for k, v in stored.params.items()}
    _check_params(params, codec.param_spec(codec.version), context)
    arrays: dict[str, np.ndarray] = {}
    for key, value in stored.arrays.items():
        if value is None:
            continue
        arr = np.asarray(value)
        if arr.dtype.hasobject:
            raise context.error(f"array {key!r} holds Python objects (dtype {arr.dtype}); "
                                "a stored model holds numeric, boolean and string arrays only")
        arrays[key] = arr
    _check_arrays(arrays, codec.array_spec(params), context)
    node: dict[str, Any] = {"kind": codec.kind, "version": codec.version, "params": params,
                            "arrays": {}, "children": {}}
    for key, arr in arrays.items():
        member = f"a{len(members)}"
        members[member] = arr
        node["arrays"][key] = member
    expected = codec.child_names(params)
    if sorted(stored.children) != sorted(expected):
        raise context.error(f"the encoder gave parts {sorted(stored.children)}, expected "
                            f"{sorted(expected)}")
    for key in expected:
        node["children"][key] = _encode_node(stored.children[key], None, members,
                                             f"{name}, part {key!r}")
    return node


#: Deflate level of a model's arrays. A session saves its models on the control thread's
#: process between trials; level 1 deflates the arrays of a fitted decoder several times
#: faster than the default 6 for a few percent more bytes.
_ZIP_LEVEL = 1


def _write_zip(members: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for member, arr in members.items():
            info = zipfile.ZipInfo(member + ".npy", date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            npy = io.BytesIO()
            np.lib.format.write_array(npy, arr, allow_pickle=False)
            zf.writestr(info, npy.getbuffer(), compresslevel=_ZIP_LEVEL)
    return buf.getvalue()


@functools.lru_cache(maxsize=1)
def _written_by() -> dict[str, str]:
    out = {}
    for package in ("handlab", "numpy", "scikit-learn"):
        try:
            out[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            out[package] = "unknown"
    return out


def encode_model(obj: Any, *, data_kind: str | None = None, name: str = "model") -> bytes:
    """Store a trained model (or calibration data) as one blob of the format above.

    Parameters
    ----------
    obj : object
        A fitted model of a registered kind (see :func:`codec_kinds`), a float, or plain
        data of a registered data kind.
    data_kind : str, optional
        The stored kind of plain data whose type does not tell it (a dict of arrays, such as a
        calibration recording); ignored when the type of ``obj`` has a codec.
    name : str, default "model"
        How messages name the model (e.g. ``"model 'decoder'"``).

    Returns
    -------
    bytes

    Raises
    ------
    ModelError
        No stored kind for the object, a parameter that is not JSON (e.g. a ``RandomState`` as
        ``random_state``), an object array, or data that do not have the kind's layout.
    """
    members: dict[str, np.ndarray] = {}
    root = _encode_node(obj, data_kind, members, name)
    header = json.dumps({"format": FORMAT_VERSION, "written_by": _written_by(), "model": root},
                        sort_keys=True, separators=(",", ":")).encode("utf-8")
    return MAGIC + _PREFIX.pack(FORMAT_VERSION, len(header)) + header + _write_zip(members)


# --------------------------------------------------------------------------- decoding


def is_pickle_blob(blob: bytes) -> bool:
    """Whether ``blob`` starts like a Python pickle of protocol 2 to 5 (the model format of
    earlier handlab releases). Only the first two bytes are looked at."""
    return len(blob) >= 2 and blob[0] == 0x80 and 2 <= blob[1] <= 5


def _split(blob: Any, name: str) -> tuple[dict[str, Any], bytes]:
    """The header (parsed, checked) and the ZIP part of a blob."""
    if not isinstance(blob, (bytes, bytearray, memoryview)):
        raise ModelError(f"{name}: expected the stored model as bytes, got a "
                         f"{type(blob).__name__}")
    blob = bytes(blob)
    if is_pickle_blob(blob):
        raise ModelError(f"{name} was stored as a Python pickle, the model format of earlier "
                         "handlab releases; handlab no longer loads pickles, because "
                         "unpickling runs whatever code the stored bytes name. The model has "
                         "to be fitted again")
    if not blob.startswith(MAGIC):
        raise ModelError(f"{name} is not a stored handlab model: it starts with {blob[:8]!r}, "
                         f"expected {MAGIC!r}")
    start = len(MAGIC) + _PREFIX.size
    if len(blob) < start:
        raise ModelError(f"{name}: the stored model is truncated ({len(blob)} bytes, its "
                         f"header alone takes {start})")
    version, length = _PREFIX.unpack_from(blob, len(MAGIC))
    text = blob[start:start + length]
    if version > FORMAT_VERSION:
        written = ""
        try:
            written = f" by handlab {json.loads(text)['written_by']['handlab']}"
        except (ValueError, KeyError, TypeError):
            pass
        raise ModelError(f"{name} was written in model format {version}{written}; this handlab "
                         f"({_written_by()['handlab']}) reads format {FORMAT_VERSION} and "
                         "earlier: upgrade handlab to load it")
    if version < 1:
        raise ModelError(f"{name}: model format {version} does not exist; expected 1 to "
                         f"{FORMAT_VERSION}")
    if len(text) != length:
        raise ModelError(f"{name}: the stored model is truncated (its header should take "
                         f"{length} bytes, {len(text)} are left)")
    try:
        header = json.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise ModelError(f"{name}: the stored model's header is not valid JSON ({exc})") from None
    if not isinstance(header, dict) or set(header) != _HEADER_KEYS:
        keys = sorted(header) if isinstance(header, dict) else type(header).__name__
        raise ModelError(f"{name}: the stored model's header has {keys}, expected the keys "
                         f"{sorted(_HEADER_KEYS)}")
    if header["format"] != version:
        raise ModelError(f"{name}: the header says format {header['format']!r} but the blob "
                         f"starts as format {version}")
    written_by = header["written_by"]
    if not (isinstance(written_by, dict)
            and all(isinstance(k, str) and isinstance(v, str) for k, v in written_by.items())):
        raise ModelError(f"{name}: 'written_by' of the header must map package names to "
                         f"versions, got {written_by!r}")
    return header, blob[start + length:]


def _read_zip(data: bytes, name: str) -> dict[str, np.ndarray]:
    if not data:
        return {}
    if not data.startswith(b"PK"):
        raise ModelError(f"{name}: the arrays of the stored model are not a ZIP of .npy "
                         f"members (they start with {data[:4]!r})")
    out: dict[str, np.ndarray] = {}
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            for member in npz.files:
                try:
                    arr = npz[member]
                except ValueError as exc:  # object arrays need pickles: refused
                    raise ModelError(f"{name}: array member {member!r} cannot be loaded "
                                     f"without pickles ({exc}); refused") from None
                if not isinstance(arr, np.ndarray):
                    raise ModelError(f"{name}: ZIP member {member!r} is not a .npy array")
                out[member] = arr
    except ModelError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise ModelError(f"{name}: the arrays of the stored model are damaged "
                         f"({type(exc).__name__}: {exc})") from None
    return out


def _type_names(value: Any) -> str:
    if isinstance(value, bool):
        return "bool"
    for token, types in _JSON_TYPES.items():
        if token != "bool" and isinstance(value, types):
            return token
    return type(value).__name__


def _check_params(params: Any, spec: Mapping[str, tuple[str, ...]],
                  context: DecodeContext) -> None:
    if not isinstance(params, dict):
        raise context.error(f"'params' must be a JSON object, got {params!r}")
    missing = sorted(set(spec) - set(params))
    extra = sorted(set(params) - set(spec))
    if missing or extra:
        parts = ([f"lacks parameter(s) {missing}"] if missing else []) + (
            [f"has unexpected parameter(s) {extra}"] if extra else [])
        raise context.error(f"{' and '.join(parts)}; expected {sorted(spec)}")
    for key, types in spec.items():
        value = params[key]
        ok = any((isinstance(value, bool) if t == "bool" else
                  not isinstance(value, bool) and isinstance(value, _JSON_TYPES[t]))
                 for t in types)
        if not ok:
            raise context.error(f"parameter {key!r} is {value!r} ({_type_names(value)}), "
                                f"expected {' or '.join(types)}")


def _dtype_ok(dtype: np.dtype, allowed: tuple[str, ...]) -> bool:
    return any((dtype.kind == "U") if d == "str" else dtype == np.dtype(d) for d in allowed)


def _check_arrays(arrays: Mapping[str, np.ndarray], spec: Mapping[str, ArraySpec],
                  context: DecodeContext) -> None:
    missing = sorted(k for k, s in spec.items() if not s.optional and k not in arrays)
    if missing:
        raise context.error(f"array(s) {missing} are missing; expected "
                            f"{sorted(k for k, s in spec.items() if not s.optional)}")
    extra = sorted(set(arrays) - set(spec))
    if extra:
        raise context.error(f"has unexpected array(s) {extra}; expected {sorted(spec)}")
    sizes: dict[str, tuple[int, str]] = {}
    for key, s in spec.items():
        if key not in arrays:
            continue
        arr = arrays[key]
        if not _dtype_ok(arr.dtype, s.dtypes):
            raise context.error(f"array {key!r} has dtype {arr.dtype}, expected "
                                f"{' or '.join(s.dtypes)}")
        want = tuple("n" if d is None else d for d in s.shape)
        if arr.ndim != len(s.shape):
            raise context.error(f"array {key!r} has shape {arr.shape}, expected "
                                f"{len(s.shape)} dimension(s) {want}")
        for axis, (size, dim) in enumerate(zip(arr.shape, s.shape)):
            if isinstance(dim, int) and size != dim:
                raise context.error(f"array {key!r} has shape {arr.shape}, expected {want}")
            if isinstance(dim, str):
                if dim in sizes and sizes[dim][0] != size:
                    first, where = sizes[dim]
                    raise context.error(f"array {key!r} has shape {arr.shape}, expected {dim} = "
                                        f"{first} on axis {axis} as in array {where!r}")
                sizes.setdefault(dim, (size, key))


def _decode_node(node: Any, members: dict[str, np.ndarray], used: set[str], name: str,
                 written_by: Mapping[str, str]) -> Any:
    if not isinstance(node, dict) or set(node) != _NODE_KEYS:
        keys = sorted(node) if isinstance(node, dict) else type(node).__name__
        raise ModelError(f"{name}: a model node has {keys}, expected the keys "
                         f"{sorted(_NODE_KEYS)}")
    kind, version = node["kind"], node["version"]
    registry = _registry()
    if not isinstance(kind, str) or kind not in registry:
        raise ModelError(f"{name}: unknown model kind {kind!r}; this handlab "
                         f"({_written_by()['handlab']}) stores {', '.join(sorted(registry))}")
    codec = registry[kind]
    context = DecodeContext(name, kind, written_by)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise context.error(f"layout version {version!r} is not an integer >= 1")
    if version > codec.version:
        raise context.error(f"layout version {version} was written by handlab "
                            f"{written_by.get('handlab', 'unknown')}; this handlab "
                            f"({_written_by()['handlab']}) reads versions up to "
                            f"{codec.version}: upgrade handlab to load it")
    params = node["params"]
    _check_params(params, codec.param_spec(version), context)
    refs = node["arrays"]
    if not isinstance(refs, dict) or not all(isinstance(v, str) for v in refs.values()):
        raise context.error(f"'arrays' must map array names to ZIP members, got {refs!r}")
    arrays: dict[str, np.ndarray] = {}
    for key, member in refs.items():
        if member not in members:
            raise context.error(f"array {key!r} (ZIP member {member!r}) is missing from the "
                                "stored arrays")
        if member in used:
            raise context.error(f"array {key!r} reuses ZIP member {member!r}")
        used.add(member)
        arrays[key] = members[member]
    _check_arrays(arrays, codec.array_spec(params), context)
    children = node["children"]
    expected = codec.child_names(params)
    if not isinstance(children, dict) or sorted(children) != sorted(expected):
        found = sorted(children) if isinstance(children, dict) else children
        raise context.error(f"has parts {found!r}, expected {sorted(expected)}")
    decoded = {key: _decode_node(children[key], members, used, f"{name}, part {key!r}",
                                 written_by) for key in expected}
    try:
        return codec.decode(Stored(params, arrays, decoded, version), context)
    except ModelError as exc:
        if str(exc).startswith(name):
            raise
        raise context.error(f"cannot be rebuilt: {exc} (written by {_versions(written_by)}; "
                            f"this is {_versions(_written_by())})") from exc
    except (ValueError, TypeError, KeyError, IndexError, AttributeError) as exc:
        raise context.error(f"cannot be rebuilt ({type(exc).__name__}: {exc}; written by "
                            f"{_versions(written_by)}; this is {_versions(_written_by())})"
                            ) from exc


def _versions(versions: Mapping[str, str]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(versions.items()))


def read_model_header(blob: bytes, *, name: str = "model") -> dict[str, Any]:
    """What a stored model says about itself, without decoding its arrays.

    Returns
    -------
    dict
        ``format`` (int), ``kind`` and ``version`` of the top node, ``written_by`` (package
        name -> version).

    Raises
    ------
    ModelError
        As :func:`decode_model` for the parts it reads.
    """
    header, _ = _split(blob, name)
    model = header["model"]
    if not isinstance(model, dict):
        raise ModelError(f"{name}: the header's 'model' is not a JSON object")
    return {"format": header["format"], "kind": model.get("kind"),
            "version": model.get("version"), "written_by": dict(header["written_by"])}


def decode_model(blob: bytes, *, name: str = "model") -> Any:
    """Load a model stored by :func:`encode_model`. Runs no code from the blob.

    Parameters
    ----------
    blob : bytes
    name : str, default "model"
        How messages name the model, e.g. ``"model 'decoder' of subject 'sim-01' in session
        'pilot'"``.

    Returns
    -------
    object
        The model, as the class its kind's codec builds; it predicts what the saved model
        predicted.

    Raises
    ------
    ModelError
        Anything the blob holds that this handlab does not recognise (see the module notes),
        including a pickle of an earlier handlab release, which is never unpickled.
    """
    header, data = _split(blob, name)
    members = _read_zip(data, name)
    used: set[str] = set()
    model = _decode_node(header["model"], members, used, name, header["written_by"])
    unused = sorted(set(members) - used)
    if unused:
        raise ModelError(f"{name}: the stored arrays hold member(s) {unused} that no part of "
                         "the model refers to")
    return model
