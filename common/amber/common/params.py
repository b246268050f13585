"""Parameters as files, in the habit of Nav2's params file.

Each service keeps its tunables in typed, frozen msgspec Structs (one field per tunable,
a docstring under each field with its unit, range checks in ``__post_init__`` through
:func:`require`). A node reads them from ``config/<service>.toml`` (``--params FILE``
picks another file), then applies ``--set dotted.key=value`` and its own flags on top::

    params = params_from_args(args, SERVICE, BasePlannerParams, {"navigator.pose_timeout":
                                                                   args.pose_timeout})

Every error names the file and the key (``config/base_planner.toml: navigator.dwa.max_speed:
Expected `float`, got `str```). :func:`dump_toml` writes a Struct's values with each
field's doc as a comment: the shipped files are its output, and a unit test keeps them equal
to the defaults, so the file documents every parameter and changing a default in code
without the file (or the reverse) fails the tests.
"""

from __future__ import annotations

import argparse
import ast
import inspect
import json
import math
import re
import textwrap
import tomllib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, TypeVar

import msgspec

from amber.common.errors import ConfigError

P = TypeVar("P", bound=msgspec.Struct)

CONFIG_DIR = Path("config")
"""Where the nodes look for ``<service>.toml`` by default (relative to the working
directory, like the default map and world paths)."""


class ParamError(ConfigError, ValueError):
    """A parameter is out of its range. A ``ValueError`` too, so msgspec reports the path
    of the offending table when it decodes a file."""

    code = "invalid_params"


def require(ok: bool, field: str, what: str) -> None:
    """Range check for a params Struct's ``__post_init__``.

    Raises:
        ParamError: ``"`field` what"`` unless ``ok``.
    """
    if not ok:
        raise ParamError(f"`{field}` {what}")


_AT_RE = re.compile(r"^(?P<message>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.DOTALL)
_FIELD_RE = re.compile(r"^`(?P<field>[A-Za-z_][A-Za-z0-9_]*)` (?P<rest>.*)$", re.DOTALL)


def _describe(error: msgspec.ValidationError) -> tuple[str, str]:
    """(dotted key, message) of a msgspec validation error."""
    match = _AT_RE.match(str(error))
    assert match is not None  # the pattern matches any string
    message = match.group("message")
    path = (match.group("path") or "").lstrip(".")
    path = re.sub(r"\[(\d+)\]", r".\1", path)
    field = _FIELD_RE.match(message)
    if field is not None:  # a range check of __post_init__ names its field
        path = f"{path}.{field.group('field')}" if path else field.group("field")
        message = field.group("rest")
    unknown = re.match(r"^Object contains unknown field `([^`]+)`$", message)
    if unknown is not None:
        path = f"{path}.{unknown.group(1)}" if path else unknown.group(1)
        message = "unknown parameter (a typo? see the shipped file for every key)"
    return path or "(top level)", message


def _set_dotted(tree: dict[str, Any], key: str, value: Any, source: str) -> None:
    parts = key.split(".")
    node = tree
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"{source}: {key}: `{part}` is a value, not a table")
        node = child
    node[parts[-1]] = value


def convert(
    data: Mapping[str, Any],
    params_type: type[P],
    *,
    source: str,
    overrides: Mapping[str, Any] | None = None,
) -> P:
    """``data`` (a TOML tree) with dotted ``overrides`` applied, as ``params_type``.

    Raises:
        ConfigError: naming ``source`` and the dotted key of the first problem.
    """
    tree = _deep_copy(data)
    for key, value in (overrides or {}).items():
        if value is not None:
            _set_dotted(tree, key, value, source)
    try:
        return msgspec.convert(tree, params_type)
    except msgspec.ValidationError as exc:
        key, message = _describe(exc)
        raise ConfigError(f"{source}: {key}: {message}") from None


def _deep_copy(data: Mapping[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, Mapping) else v for k, v in data.items()}


def read_toml(path: Path) -> dict[str, Any]:
    """The TOML tree of ``path``.

    Raises:
        ConfigError: missing or unreadable file, or a TOML syntax error (with its line).
    """
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"params file {path} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"params file {path} cannot be read: {exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def load_params(
    path: Path | str | None,
    params_type: type[P],
    overrides: Mapping[str, Any] | None = None,
) -> P:
    """``params_type`` from the TOML file ``path`` (its defaults when None), with dotted
    ``overrides`` (None values are ignored) on top.

    Raises:
        ConfigError: naming the file and the dotted key.
    """
    if path is None:
        return convert({}, params_type, source="defaults", overrides=overrides)
    path = Path(path)
    return convert(read_toml(path), params_type, source=str(path), overrides=overrides)


def parse_value(text: str) -> Any:
    """A ``--set`` value as TOML (``0.5``, ``true``, ``[1, 2]``, ``"x"``); bare words stay
    strings."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_sets(items: list[str] | None) -> dict[str, Any]:
    """``["a.b=1", ...]`` → ``{"a.b": 1, ...}``.

    Raises:
        ConfigError: an item without ``=``.
    """
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. dwa.max_speed=0.4")
        out[key.strip()] = parse_value(value.strip())
    return out


def default_params_path(service: str) -> Path:
    """``config/<service>.toml``."""
    return CONFIG_DIR / f"{service}.toml"


def add_params_args(parser: argparse.ArgumentParser, service: str) -> None:
    """``--params FILE`` and ``--set KEY=VALUE`` (repeatable)."""
    parser.add_argument(
        "--params",
        default=None,
        metavar="FILE",
        help=f"params file (TOML; default {default_params_path(service)}, built-in "
        "defaults if it is absent)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one parameter of the params file (dotted key, TOML value); repeatable",
    )


def params_from_args(
    args: argparse.Namespace,
    service: str,
    params_type: type[P],
    flags: Mapping[str, Any] | None = None,
) -> P:
    """The node's params: the file (``--params`` or ``config/<service>.toml`` if present,
    else the built-in defaults), then ``--set``, then the node's own ``flags`` (dotted key
    → value; None means the flag was not given).

    Raises:
        ConfigError: naming the file and the key.
    """
    path: Path | None = Path(args.params) if getattr(args, "params", None) else None
    if path is None and default_params_path(service).is_file():
        path = default_params_path(service)
    overrides = parse_sets(getattr(args, "set", None))
    overrides.update({k: v for k, v in (flags or {}).items() if v is not None})
    return load_params(path, params_type, overrides)


# ---------------------------------------------------------------- documentation


def field_docs(struct_type: type[msgspec.Struct]) -> dict[str, str]:
    """Each field's doc: the string literal under it (attribute docstring), else its entry
    in an ``Attributes:`` section of the class docstring."""
    docs: dict[str, str] = {}
    for klass in reversed(struct_type.__mro__):
        if not (isinstance(klass, type) and issubclass(klass, msgspec.Struct)):
            continue
        if klass is msgspec.Struct:
            continue
        docs.update(_attributes_section(inspect.getdoc(klass) or ""))
        docs.update(_attribute_docstrings(klass))
    return {f: docs[f] for f in struct_type.__struct_fields__ if f in docs}


def _attribute_docstrings(klass: type) -> dict[str, str]:
    try:
        source = textwrap.dedent(inspect.getsource(klass))
    except (OSError, TypeError):
        return {}
    tree = ast.parse(source)
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef))
    out: dict[str, str] = {}
    body = cls.body
    for node, after in zip(body, [*body[1:], None], strict=True):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            out[node.target.id] = inspect.cleandoc(after.value.value)
    return out


def _attributes_section(doc: str) -> dict[str, str]:
    out: dict[str, str] = {}
    lines = doc.splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == "Attributes:")
    except StopIteration:
        return out
    names: list[str] = []
    for line in lines[start + 1 :]:
        if not line.strip():
            break
        entry = re.match(r"^    (?P<names>[A-Za-z_][\w, ]*):\s*(?P<text>.*)$", line)
        if entry is not None:
            names = [n.strip() for n in entry.group("names").split(",")]
            for n in names:
                out[n] = entry.group("text")
        elif line.startswith("        ") and names:
            for n in names:
                out[n] += " " + line.strip()
        else:
            break
    return out


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        if math.isnan(value):
            return "nan"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def _comment(text: str, indent: str = "") -> list[str]:
    return [f"{indent}# {line}".rstrip() for line in textwrap.wrap(text, 86)] if text else []


def _tables(value: msgspec.Struct, prefix: str) -> Iterator[tuple[str, msgspec.Struct]]:
    yield prefix, value
    for name in value.__struct_fields__:
        child = getattr(value, name)
        if isinstance(child, msgspec.Struct):
            yield from _tables(child, f"{prefix}.{name}" if prefix else name)


def dump_toml(params: msgspec.Struct, header: str = "") -> str:
    """``params`` as a TOML document: scalars first, then one table per nested Struct,
    each key under a comment with its doc (``None`` values are written commented out:
    TOML has no null, and leaving the key out keeps the default)."""
    out = _comment(header) + ([""] if header else [])
    for prefix, table in _tables(params, ""):
        docs = field_docs(type(table))
        scalars = [
            n for n in table.__struct_fields__ if not isinstance(getattr(table, n), msgspec.Struct)
        ]
        if prefix:
            out += _comment((inspect.getdoc(type(table)) or "").split("\n\n")[0].replace("\n", " "))
            out.append(f"[{prefix}]")
        for name in scalars:
            out += _comment(docs.get(name, "").replace("\n", " "))
            value = getattr(table, name)
            if value is None:
                out.append(f"# {name} = (unset)")
            else:
                out.append(f"{name} = {_toml_value(value)}")
        out.append("")
    return "\n".join(out).rstrip("\n") + "\n"


def flat_keys(tree: Mapping[str, Any], prefix: str = "") -> set[str]:
    """Dotted keys of the leaves of a TOML tree."""
    keys: set[str] = set()
    for k, v in tree.items():
        key = f"{prefix}.{k}" if prefix else k
        keys |= flat_keys(v, key) if isinstance(v, Mapping) else {key}
    return keys


def struct_keys(params: msgspec.Struct, prefix: str = "") -> set[str]:
    """Dotted keys of every non-None leaf of a params Struct."""
    keys: set[str] = set()
    for name in params.__struct_fields__:
        value = getattr(params, name)
        key = f"{prefix}.{name}" if prefix else name
        if isinstance(value, msgspec.Struct):
            keys |= struct_keys(value, key)
        elif value is not None:
            keys.add(key)
    return keys
