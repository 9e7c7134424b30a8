"""A pipeline's default config as a commented YAML file, written from the config dataclasses.

One section per stage, in graph order; nested dataclasses are nested maps. Each key carries
the first sentence of its field's docstring (the string literal right under the field) as a
comment, and each stage its ``description``. ``check_file`` tells whether the file on disk is
what the dataclasses give now, ``write_file`` rewrites it.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import itertools
import json
import re
import textwrap
from collections.abc import Mapping
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from .artifacts import atomic_write_bytes
from .config import to_dict

if TYPE_CHECKING:
    from .graph import Graph

__all__ = ["check_file", "defaults_yaml", "field_docs", "one_line", "write_file", "yaml_scalar"]

WIDTH = 100
"""Longest line the file aims at; comments are cut to fit."""
COMMENT_COLUMN = 30
"""Column where the comments start, when the key and value leave room."""
INDENT = "  "


@cache
def _own_field_docs(cls: type) -> dict[str, str]:
    """Docstrings of the fields ``cls`` itself declares (not its bases)."""
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):  # defined where no source can be read
        return {}
    body = ast.parse(source).body[0].body
    docs = {}
    for node, after in itertools.pairwise(body):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            docs[node.target.id] = inspect.cleandoc(after.value.value)
    return docs


def field_docs(cls: type) -> dict[str, str]:
    """Field name -> its docstring, for a dataclass and the dataclasses it derives from."""
    docs: dict[str, str] = {}
    for base in reversed(cls.__mro__):
        if dataclasses.is_dataclass(base):
            docs.update(_own_field_docs(base))
    return docs


def _balanced(text: str) -> bool:
    return text.count("(") == text.count(")") and text.count("[") == text.count("]")


def one_line(doc: str, width: int) -> str:
    """The first sentence of ``doc`` on one line, at most ``width`` characters: cut at the
    last ``;`` or ``:`` (else ``,``) that fits and keeps most of the width, else at a word,
    with "...".
    A sentence ends at a full stop before a capital, a parenthesis or the end ("Eq. 2" and
    "..." go on); RST literals lose their double backticks."""
    text = " ".join(doc.split("\n\n", 1)[0].split()).replace("``", "")
    match = re.search(r"(?<!\be\.g)(?<!\bi\.e)(?<!\.)\.(?=\s+[A-Z(]|$)", text)
    if match:
        text = text[:match.start()]
    if len(text) <= width:
        return text
    cuts = [m.start() for m in re.finditer(r"[;:,](?=\s)", text) if m.start() <= width]
    cuts = [c for c in cuts if _balanced(text[:c]) and c >= width * 3 // 5]
    strong = [c for c in cuts if text[c] in ";:"]
    if strong or cuts:
        return text[:(strong or cuts)[-1]]
    words = text[:width - 3].rsplit(" ", 1)[0]
    return words.rstrip(",;:") + "..."


_PLAIN = re.compile(r"[A-Za-z_/.][\w./-]*")


def yaml_scalar(value: Any) -> str:
    """A YAML scalar that reads back as ``value``: strings YAML would read as something else
    ("", "yes", "null", "1e3", "a: b") are double-quoted."""
    if isinstance(value, str):
        if _PLAIN.fullmatch(value) and yaml.safe_load(value) == value:
            return value
        return json.dumps(value)  # a JSON string is a double-quoted YAML string
    if value is None or isinstance(value, bool | int | float):
        return yaml.safe_dump(value).removesuffix("\n").removesuffix("\n...")
    raise TypeError(f"no YAML scalar for {type(value).__name__} {value!r}")


def _flow(value: Any) -> str:
    """``value`` (plain data) in YAML flow style, on one line."""
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{yaml_scalar(k)}: {_flow(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_flow(v) for v in value) + "]"
    return yaml_scalar(value)


def _line(depth: int, key: str, value: str, comment: str) -> str:
    """One ``key: value`` line at ``depth``, its comment aligned and cut to the width."""
    text = f"{INDENT * depth}{key}:" + (f" {value}" if value else "")
    start = max(COMMENT_COLUMN, len(text) + 2)
    room = WIDTH - start - 2
    if not comment or room < 12:
        return text
    return f"{text.ljust(start)}# {one_line(comment, room)}"


def _mapping(value: Mapping, depth: int) -> list[str]:
    """One line per key of a mapping at ``depth``: its value in flow style where that fits
    the width, else the value's own keys on lines below."""
    lines = []
    for k, v in value.items():
        line = _line(depth, yaml_scalar(k), _flow(v), "")
        if isinstance(v, Mapping) and v and len(line) > WIDTH:
            lines += [_line(depth, yaml_scalar(k), "", "")] + _mapping(v, depth + 1)
        else:
            lines.append(line)
    return lines


def _section(cfg: Any, depth: int) -> list[str]:
    """The lines of a config dataclass's fields, one level under its key."""
    docs = field_docs(type(cfg))
    lines = []
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        doc = docs.get(f.name, "")
        if dataclasses.is_dataclass(value):
            lines.append(_line(depth, f.name, "", doc))
            lines += _section(value, depth + 1)
        elif isinstance(value, Mapping) and value:
            lines.append(_line(depth, f.name, "", doc))
            lines += _mapping(to_dict(value), depth + 1)
        else:
            lines.append(_line(depth, f.name, _flow(to_dict(value)), doc))
    return lines


def defaults_yaml(graph: Graph, header: str) -> str:
    """The commented YAML of every stage's default config; ``header`` goes on top as comments.

    Raises:
        ValueError: the text would not load back to the defaults (a value YAML misreads).
    """
    parts = ["".join(f"# {line}".rstrip() + "\n" for line in header.strip("\n").splitlines())]
    for stage in graph.stages:
        lines = [_line(0, stage.name, "", stage.description), *_section(stage.config_cls(), 1)]
        parts.append("\n".join(lines) + "\n")
    text = "\n".join(parts)
    loaded = yaml.safe_load(text)
    for stage in graph.stages:
        if loaded.get(stage.name) != to_dict(stage.config_cls()):
            raise ValueError(f"the YAML of stage {stage.name!r} does not load back to its "
                             f"defaults: {loaded.get(stage.name)!r}")
    return text


def check_file(path: Path, text: str) -> bool:
    """Whether the file at ``path`` holds exactly ``text``."""
    path = Path(path)
    return path.is_file() and path.read_bytes() == text.encode("utf-8")


def write_file(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` (UTF-8, ``\\n`` line ends), atomically."""
    atomic_write_bytes(Path(path), text.encode("utf-8"))
