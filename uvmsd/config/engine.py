"""A small declarative YAML engine: frozen dataclasses are the schema.

A section is a frozen, keyword-only dataclass deriving from :class:`Section`. Its field type
hints say what a key holds (``float``, ``int``, ``bool``, ``str``, ``Literal[...]``,
``np.ndarray``, ``X | None``, ``tuple[X, ...]`` or another section) and ``param``/``array``
metadata says the rest (unit, doc, bounds, shape, a value check). Cross-field rules live in a
section's ``validate`` method. The engine walks the composed YAML node tree (so every value has a
line), collects every problem as one line ``FILE:LINE: key.path: expected <form>, found <what>``
and raises :class:`~uvmsd.errors.ConfigError` with all of them at the end. A file may be an
overlay of another (``extends: FILE``, see :func:`parse_yaml`): the two node trees are merged
before the walk, each node keeping the file it came from, so a problem still names the file and
line where its key was written.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import os
import types
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Literal, NamedTuple, TypeVar, Union, get_args, get_origin, get_type_hints

import numpy as np
import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from uvmsd.errors import ConfigError

T = TypeVar("T")
# A value check: None when the value is fine, else (expected, found).
Check = Callable[[Any], "tuple[str, str] | None"]

_BAD = object()  # a value that failed to parse; its problems are already recorded
_TAG = "tag:yaml.org,2002:"
_CONSTRUCT = yaml.constructor.SafeConstructor()


class Issue(NamedTuple):
    """A cross-field problem found by ``Section.validate``.

    ``at`` is the key path relative to the section (``("joints", 2, "bus")``); the engine turns
    it into a dotted path and the line of the deepest node that exists.
    """

    at: tuple[str | int, ...]
    expected: str
    found: str


class Section:
    """Base of every config section: coerces array fields to read-only float64 arrays.

    Subclasses are ``@section`` dataclasses; they may override :meth:`validate`.
    """

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            shape = f.metadata.get("shape")
            value = getattr(self, f.name)
            if shape is not None and value is not None:
                object.__setattr__(self, f.name, as_array(value, shape))

    def validate(self) -> Iterator[Issue]:
        """Yield cross-field problems; runs once every field has the right type and bounds."""
        return iter(())

    def fits(self, against: Any) -> Iterator[Issue]:
        """Yield the problems of this section against another file's contents (``against`` of
        :func:`parse_yaml`: for scenarios and missions, the Config they run with: joint counts
        and limits). Runs after :meth:`validate`, only when ``against`` is given."""
        return iter(())


section = dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
"""Decorator for a config section (frozen, keyword-only, identity equality: arrays inside)."""


def as_array(value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """A read-only float64 copy of ``value`` with ``shape``; n numbers fill an n x n diagonal."""
    a = np.array(value, dtype=float)
    if len(shape) == 2 and a.shape == shape[:1]:
        a = np.diag(a)
    a = a.reshape(shape)
    a.setflags(write=False)
    return a


def param(
    default: Any = dataclasses.MISSING,
    *,
    factory: Callable[[], Any] | None = None,
    doc: str = "",
    unit: str = "",
    form: str | None = None,
    check: Check | None = None,
    **rules: Any,
) -> Any:
    """A section field. No default and no ``factory`` = a required key.

    ``rules`` are bounds for numbers (``gt``, ``ge``, ``lt``, ``le``) and ``min_items`` for lists;
    ``form`` overrides the generated "expected" text; ``check`` runs on the parsed value.
    """
    meta = {"doc": doc, "unit": unit, "form": form, "check": check, **rules}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def array(
    *shape: int,
    default: float | tuple[float, ...] | None = None,
    diagonal: bool = False,
    **kwargs: Any,
) -> Any:
    """An ``np.ndarray`` field of fixed ``shape``; ``default`` fills it by broadcasting.

    ``default=None`` makes the key required.

    With ``diagonal`` a square matrix may also be written as its n diagonal numbers.
    Bounds in ``kwargs`` (``ge``...) apply to every element.
    """
    factory = None if default is None else (lambda: as_array(np.full(shape, default), shape))
    return param(factory=factory, shape=tuple(shape), diagonal=diagonal, **kwargs)


# ---------------------------------------------------------------- parsing


def shipped_names(folder: Path) -> list[str]:
    """The stems of the YAML files shipped in ``folder`` (scenarios, missions)."""
    return sorted(p.stem for p in folder.glob("*.yaml"))


def read_text(path: str | os.PathLike[str], what: str = "a readable UTF-8 YAML file") -> str:
    """The text of ``path``; ConfigError ``PATH:1: expected <what>, found <reason>`` when it
    cannot be read (missing, a directory, not UTF-8)."""
    try:
        with open(path, encoding="utf-8") as f:
            return f.read()
    except (OSError, UnicodeDecodeError) as e:
        reason = getattr(e, "strerror", None) or str(e)
        raise ConfigError([f"{os.fspath(path)}:1: expected {what}, found {reason}"]) from None


def load_named(cls: type[T], folder: Path, name_or_path: str, what: str,
               against: Any = None) -> T:
    """Parse section ``cls`` from a file shipped in ``folder`` by name, or from a path; its
    ``name`` field (not a YAML key) becomes the file's stem. ``against``: see
    :func:`parse_yaml`."""
    path = Path(name_or_path)
    if not path.suffix:
        path = folder / f"{name_or_path}.yaml"
    if not path.exists():
        known = ", ".join(shipped_names(folder)) or "none"
        raise ConfigError([f"{path}: no such {what} (shipped: {known})"])
    value = parse_yaml(cls, read_text(path), str(path), against)
    object.__setattr__(value, "name", path.stem)
    return value


def parse_yaml(cls: type[T], text: str, filename: str, against: Any = None) -> T:
    """Parse ``text`` (YAML) into section ``cls``; raise ConfigError listing every problem.

    The file may name another one to build on with a top-level ``extends: FILE`` (relative to
    the directory of ``filename``, or absolute; the base may extend another in turn). The file
    is then laid over its base: a mapping written in both (a section such as ``loop`` or
    ``backend.mavlink``) is merged key by key, recursively; anything else written in the file
    (a number, a string, null, a list such as ``backend.can.buses`` or ``manipulator.links``)
    replaces the base's value whole. A key cannot be removed, only given another value. Every
    problem still names the file and line where its key was written, in the file or in a base.

    ``against`` (e.g. the :class:`~uvmsd.config.Config` a scenario will run with) is passed to
    every section's :meth:`Section.fits`, so a file written for a plant is checked against it.
    """
    ctx = _Ctx(filename, against)
    try:
        root = _resolve(_compose(text, filename), filename, (), ctx)
        # a base that cannot be used is the one problem: the rest would be judged without it
        value = _section(cls, root, "", ctx, _line(root)) if not ctx.problems else _BAD
    except RecursionError:
        raise ConfigError([f"{filename}:1: expected valid YAML, found nesting too deep"]) from None
    if ctx.problems:
        raise ConfigError([text for _, text in sorted(ctx.problems, key=lambda p: p[0])])
    return value


EXTENDS = "extends"
"""The top-level key naming the file a file builds on (see :func:`parse_yaml`)."""


def _compose(text: str, filename: str) -> MappingNode | Node:
    """The YAML node tree of ``text`` (an empty mapping for an empty file), its marks naming
    ``filename``; a syntax error is a ConfigError with its line."""
    loader = None
    try:
        loader = yaml.SafeLoader(text)  # checks the characters already
        loader.name = filename  # the marks of every node carry it: problems name their file
        root = loader.get_single_node()
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
        if mark is not None:
            line = mark.line + 1
        else:  # a ReaderError (bad character) only knows its offset
            line = text.count("\n", 0, getattr(e, "position", 0)) + 1
        what = getattr(e, "problem", None) or str(e).splitlines()[0]
        message = f"{filename}:{line}: expected valid YAML, found a syntax error ({what})"
        raise ConfigError([message]) from None
    finally:
        if loader is not None:
            loader.dispose()
    return MappingNode(_TAG + "map", []) if root is None else root


def _resolve(root: Node, filename: str, chain: tuple[str, ...], ctx: _Ctx) -> Node:
    """``root`` laid over the file its ``extends`` names (recursively); ``chain`` holds the
    real paths of the files extending this one (a cycle is a problem, not a recursion)."""
    if not isinstance(root, MappingNode):
        return root
    hits = [(k, v) for k, v in root.value if _scalar_tag(k) == "str" and k.value == EXTENDS]
    if not hits:
        return root
    own = MappingNode(root.tag, [(k, v) for k, v in root.value if (k, v) not in hits],
                      root.start_mark, root.end_mark, root.flow_style)
    key, value = hits[0]
    if len(hits) > 1:
        again = f"a repeat (first on line {_line(key).line})"
        ctx.expected(_line(hits[1][0]), EXTENDS, "each key once", again)
        return own
    if _scalar_tag(value) != "str" or not value.value:
        ctx.expected(_line(value), EXTENDS, "a file name (relative to this file)", _describe(value))
        return own
    base = os.path.normpath(os.path.join(os.path.dirname(filename), value.value))
    chain = (*chain, os.path.realpath(filename))
    if os.path.realpath(base) in chain:
        files = [*chain[chain.index(os.path.realpath(base)):], os.path.realpath(base)]
        cycle = " -> ".join(os.path.relpath(f) for f in files)
        ctx.expected(_line(value), EXTENDS, "a file that does not extend itself",
                     f"a cycle ({cycle})")
        return own
    try:
        text = read_text(base)
    except ConfigError as e:
        reason = e.problems[0].split(", found ", 1)[-1]
        ctx.expected(_line(value), EXTENDS, "a readable UTF-8 YAML file", f"{reason} ({base})")
        return own
    ctx.files.append(base)
    below = _resolve(_compose(text, base), base, chain, ctx)
    if not isinstance(below, MappingNode):
        ctx.expected(_line(below), "", f"a mapping (the base of {filename})", _describe(below))
        return own
    return _merge(below, own)


def _merge(base: Node, over: Node) -> Node:
    """``over`` laid over ``base``: two mappings merge key by key (each key located where
    ``over`` wrote it), anything else is ``over``. A key ``over`` repeats stays repeated, so
    the repeat is still reported."""
    if not (isinstance(base, MappingNode) and isinstance(over, MappingNode)):
        return over
    entries = list(base.value)
    index: dict[str, int] = {}
    for i, (k, _) in enumerate(entries):
        if _scalar_tag(k) == "str":
            index.setdefault(k.value, i)
    for k, v in over.value:
        i = index.pop(k.value, None) if _scalar_tag(k) == "str" else None
        if i is None:
            entries.append((k, v))
        else:
            entries[i] = (k, _merge(entries[i][1], v))
    return MappingNode(over.tag, entries, over.start_mark, over.end_mark, over.flow_style)


class Where(NamedTuple):
    """Where a node was written: file and 1-based line."""

    file: str
    line: int


class _Ctx:
    def __init__(self, filename: str, against: Any = None):
        self.filename = filename
        self.files = [filename]  # the file, then the bases it extends, in order
        self.against = against
        self.problems: list[tuple[tuple[int, int], str]] = []

    def add(self, where: Where, path: str, message: str) -> None:
        file = where.file or self.filename
        rank = self.files.index(file) if file in self.files else len(self.files)
        text = f"{file}:{where.line}: {path or '(top level)'}: {message}"
        self.problems.append(((rank, where.line), text))

    def expected(self, where: Where, path: str, expected: str, found: str) -> object:
        self.add(where, path, f"expected {expected}, found {found}")
        return _BAD


def _line(node: Node) -> Where:
    mark = node.start_mark
    return Where("", 1) if mark is None else Where(mark.name, mark.line + 1)


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return get_type_hints(cls)


def _yaml_fields(cls: type) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(cls) if f.metadata.get("yaml", True)}


def _section(cls: type, node: Node, path: str, ctx: _Ctx, line: Where) -> Any:
    if not isinstance(node, MappingNode):
        return ctx.expected(_line(node), path, "a mapping", _describe(node))
    fields, hints = _yaml_fields(cls), _hints(cls)
    values: dict[str, Any] = {}
    seen: dict[str, Where] = {}
    ok = True
    for key_node, value_node in node.value:
        key = str(key_node.value) if isinstance(key_node, ScalarNode) else _describe(key_node)
        kpath, kline = _join(path, _clip(key)), _line(key_node)
        if key in seen:
            again = f"a repeat (first on line {seen[key].line})"
            ctx.expected(kline, kpath, "each key once", again)
            ok = False
            continue
        seen[key] = kline
        if key not in fields:
            ctx.add(kline, kpath, f"unknown key (expected one of: {', '.join(fields)})")
            ok = False
            continue
        value = _value(hints[key], fields[key].metadata, value_node, kpath, ctx, kline)
        ok = ok and value is not _BAD
        values[key] = value
    for name, f in fields.items():
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        if name not in values and required:
            form = _form(hints[name], f.metadata)
            ctx.expected(line, _join(path, name), form, "nothing (required key is missing)")
            ok = False
    if not ok:
        return _BAD
    try:
        obj = cls(**values)
    except ValueError as exc:  # a plain dataclass that checks itself: "key: expected .."
        key, _, rest = str(exc).partition(": ")
        at = (key,) if key in fields else ()
        ctx.add(_locate(node, at, line), _join_all(path, at), rest if at else str(exc))
        return _BAD
    validate = getattr(obj, "validate", None)
    issues = list(validate()) if validate else []  # well-typed: parents can still cross-check
    fits = getattr(obj, "fits", None)
    if fits is not None and ctx.against is not None:
        issues += fits(ctx.against)
    for issue in issues:
        ctx.expected(_locate(node, issue.at, line), _join_all(path, issue.at), *issue[1:])
    return obj


def _join_all(path: str, at: tuple[str | int, ...]) -> str:
    for key in at:
        path = _join(path, key)
    return path


def _locate(node: Node, at: tuple[str | int, ...], line: Where) -> Where:
    """Line of the deepest node on ``at`` below ``node`` that exists in the file."""
    for key in at:
        if isinstance(node, MappingNode) and isinstance(key, str):
            hit = [(k, v) for k, v in node.value if getattr(k, "value", None) == key]
            if not hit:
                break
            line, node = _line(hit[0][0]), hit[0][1]
        elif isinstance(node, SequenceNode) and isinstance(key, int) and key < len(node.value):
            node = node.value[key]
            line = _line(node)
        else:
            break
    return line


def _value(tp: Any, meta: Any, node: Node, path: str, ctx: _Ctx, line: Where) -> Any:
    value = _parse(tp, meta, node, path, ctx, line)
    check = meta.get("check")
    if value is not _BAD and value is not None and check is not None:
        problem = check(value)
        if problem is not None:  # recorded; the value is well-typed, so keep it
            ctx.expected(_line(node), path, *problem)
    return value


def _parse(tp: Any, meta: Any, node: Node, path: str, ctx: _Ctx, line: Where) -> Any:
    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return _section(tp, node, path, ctx, line)
    if origin in (Union, types.UnionType):
        if _scalar_tag(node) == "null":
            return None
        (inner,) = [a for a in get_args(tp) if a is not type(None)]
        return _parse(inner, meta, node, path, ctx, line)
    if origin is tuple:
        return _list(get_args(tp)[0], meta, node, path, ctx)
    if origin is dict:
        return _mapping(get_args(tp)[1], meta, node, path, ctx)
    if tp is np.ndarray:
        return _array(meta, node, path, ctx)
    if tp in (float, int):
        return _number(tp, meta, node, path, ctx)
    if origin is Literal or tp in (str, bool):
        choices = get_args(tp) if origin is Literal else ()
        want = type(choices[0]) if choices else tp
        value = _scalar(node)
        if type(value) is not want or (choices and value not in choices):
            return ctx.expected(_line(node), path, _form(tp, meta), _describe(node))
        return value
    raise TypeError(f"{path}: unsupported field type {tp!r}")  # a schema bug, not a user error


def _list(elem: Any, meta: Any, node: Node, path: str, ctx: _Ctx) -> Any:
    min_items = meta.get("min_items", 0)
    if not isinstance(node, SequenceNode) or len(node.value) < min_items:
        return ctx.expected(_line(node), path, _form(tuple[elem, ...], meta), _describe(node))
    items = [
        _value(elem, {}, item, _join(path, i), ctx, _line(item))
        for i, item in enumerate(node.value)
    ]
    return _BAD if any(v is _BAD for v in items) else tuple(items)


def _mapping(elem: Any, meta: Any, node: Node, path: str, ctx: _Ctx) -> Any:
    """``dict[str, X]``: a mapping of names (plain scalars, each once) to values of ``X``."""
    if not isinstance(node, MappingNode):
        return ctx.expected(_line(node), path, "a mapping of names", _describe(node))
    out: dict[str, Any] = {}
    ok = True
    for key_node, value_node in node.value:
        if _scalar_tag(key_node) != "str" or key_node.value in out:
            ctx.expected(_line(key_node), path, "a mapping of names, each once",
                         _describe(key_node))
            ok = False
            continue
        value = _value(elem, {}, value_node, _join(path, key_node.value), ctx,
                       _line(key_node))
        ok = ok and value is not _BAD
        out[key_node.value] = value
    return out if ok else _BAD


def _array(meta: Any, node: Node, path: str, ctx: _Ctx) -> Any:
    shape = meta["shape"]
    rows = node.value if isinstance(node, SequenceNode) else None
    flat = rows is not None and len(rows) == shape[0] and all(_scalar_tag(r) for r in rows)
    if flat and (len(shape) == 1 or meta.get("diagonal")):
        cells = [(r, _join(path, i)) for i, r in enumerate(rows)]
    elif (
        len(shape) == 2
        and rows is not None
        and len(rows) == shape[0]
        and all(isinstance(r, SequenceNode) and len(r.value) == shape[1] for r in rows)
    ):
        cells = [
            (c, _join(_join(path, i), j)) for i, r in enumerate(rows) for j, c in enumerate(r.value)
        ]
    else:
        return ctx.expected(_line(node), path, _form(np.ndarray, meta), _describe(node))
    element = {k: v for k, v in meta.items() if k in _BOUND_OPS or k == "unit"}
    numbers = [_number(float, element, c, p, ctx) for c, p in cells]
    if any(x is _BAD for x in numbers):
        return _BAD
    return as_array(numbers, shape)


def _number(tp: type, meta: Any, node: Node, path: str, ctx: _Ctx) -> Any:
    tag, value = _scalar_tag(node), _scalar(node)
    if tp is float and tag == "str" and node.style is None:  # plain 1e-4 is a string in YAML 1.1
        with contextlib.suppress(ValueError):
            value, tag = float(value), "float"
    if value is None or tag not in ("int", "float") or (tp is int and tag != "int"):
        return ctx.expected(_line(node), path, _form(tp, meta), _describe(node))
    try:
        x = tp(value)
    except OverflowError:
        x = math.inf
    if not math.isfinite(x):
        return ctx.expected(_line(node), path, "a finite number", _clip(node.value))
    if not all(_BOUND_OPS[op](x, meta[op]) for op in _BOUND_OPS if op in meta):
        return ctx.expected(_line(node), path, _form(tp, meta), _clip(node.value))
    return x


_BOUND_OPS: dict[str, Callable[[float, float], bool]] = {
    "gt": lambda x, b: x > b,
    "ge": lambda x, b: x >= b,
    "lt": lambda x, b: x < b,
    "le": lambda x, b: x <= b,
}
_NOUN = {float: ("a number", "numbers"), int: ("an integer", "integers")}


def _bounds(meta: Any) -> str:
    lo = ("ge", "[") if "ge" in meta else ("gt", "(") if "gt" in meta else None
    hi = ("le", "]") if "le" in meta else ("lt", ")") if "lt" in meta else None
    if lo and hi:
        return f"in {lo[1]}{meta[lo[0]]:g}, {meta[hi[0]]:g}{hi[1]}"
    symbols = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
    op = (lo or hi or (None,))[0]
    return f"{symbols[op]} {meta[op]:g}" if op else ""


def _form(tp: Any, meta: Any) -> str:
    """The "expected" text of a field: its ``form`` or one generated from the type."""
    form = meta.get("form")
    if form is None:
        form = _generated_form(tp, meta)
    unit = meta.get("unit")
    return f"{form} ({unit})" if unit else form


def _generated_form(tp: Any, meta: Any) -> str:
    origin, bounds = get_origin(tp), _bounds(meta)
    if tp in _NOUN:
        return f"{_NOUN[tp][0]} {bounds}".rstrip()
    if tp is np.ndarray:
        shape = meta["shape"]
        numbers = f"{shape[0]} {_NOUN[float][1]} {bounds}".rstrip()
        if len(shape) == 1:
            return numbers
        matrix = f"a {shape[0]}x{shape[1]} matrix"
        return f"{numbers} or {matrix}" if meta.get("diagonal") else matrix
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if origin is Literal:
        return "one of: " + ", ".join(str(a) for a in get_args(tp))
    if origin in (Union, types.UnionType):
        inner = [a for a in get_args(tp) if a is not type(None)][0]
        return f"{_generated_form(inner, meta)} or null"
    if origin is dict:
        return "a mapping of names"
    if origin is tuple:
        n = meta.get("min_items", 0)
        return f"a list of at least {n} item{'s' * (n != 1)}" if n else "a list"
    return "a mapping"


# ---------------------------------------------------------------- YAML nodes


def _scalar_tag(node: Node) -> str | None:
    """Short core tag (``int``, ``float``, ``str``...) of a scalar node, else None."""
    if not isinstance(node, ScalarNode):
        return None
    return node.tag[len(_TAG) :] if node.tag.startswith(_TAG) else node.tag


def _scalar(node: Node) -> Any:
    """The Python value of a core-schema scalar; None for anything else."""
    tag = _scalar_tag(node)
    if tag == "str":
        return node.value
    if tag in ("null", "bool", "int", "float"):
        try:
            return getattr(_CONSTRUCT, f"construct_yaml_{tag}")(node)
        except (ValueError, KeyError, yaml.YAMLError):  # e.g. `!!int abc`
            return None
    return None


def _is_number(node: Node) -> bool:
    tag = _scalar_tag(node)
    if tag == "str" and node.style is None:
        try:
            float(node.value)
        except ValueError:
            return False
        return True
    return tag in ("int", "float")


def _describe(node: Node) -> str:
    """What a node holds, for the "found" part of a problem (``2 numbers``, ``a string 'x'``)."""
    if isinstance(node, MappingNode):
        return "an empty mapping" if not node.value else "a mapping"
    if isinstance(node, SequenceNode):
        items = node.value
        if not items:
            return "an empty list"
        if all(_is_number(i) for i in items):
            return f"{len(items)} number{'s' * (len(items) != 1)}"
        rows = [i.value for i in items if isinstance(i, SequenceNode)]
        numeric = len(rows) == len(items) and all(_is_number(c) for r in rows for c in r)
        if numeric and len({len(r) for r in rows}) == 1:
            return f"a {len(rows)}x{len(rows[0])} matrix"
        return f"a list of {len(items)} item{'s' * (len(items) != 1)}"
    tag = _scalar_tag(node)
    if tag == "null":
        return "null"
    if tag == "str":
        return f"a string {_clip(node.value, quote=True)}"
    noun = {"bool": "a boolean", "int": "an integer", "float": "a number"}.get(tag, f"a {tag}")
    return f"{noun} {_clip(node.value)}"


def _clip(text: str, limit: int = 40, quote: bool = False) -> str:
    """Source text short enough, and on one line, for a problem message."""
    text = text if len(text) <= limit else text[: limit - 3] + "..."
    return repr(text) if quote or not text.isprintable() else text
