"""Bounded YAML loading for files a person hands to the product (service config, scenarios).

``yaml.safe_load`` constructs no arbitrary objects, but it has no bounds: a 534-byte alias bomb
expands into billions of nodes for whoever walks the result, a 5,001-digit integer or 2,000
nested brackets end in a traceback, ``/dev/zero`` is read until memory runs out, and a key given
twice silently keeps the last value. :func:`load_yaml_file` and :func:`load_yaml_text` are
``safe_load`` with bounds (:class:`YamlLimits`):

- the file must be a regular file of at most ``max_bytes`` (256 KiB; read no further than
  that; the shipped files are under 10 KiB);
- at most ``max_depth`` nested collections;
- at most ``max_nodes`` nodes *with every alias expanded* (counted on the composed graph, in time
  linear in its size, before anything is constructed), and no recursive alias;
- integers of at most ``max_int_chars`` characters;
- a key appears at most once in each mapping, at any depth (``<<`` merges may override);
- every error is one :class:`YamlLoadError` naming the source and, where known, the line; its
  message is at most ``max_message_chars`` long.

This package imports neither ``companion`` nor ``sitl``; both use it (they never import each
other).
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

__all__ = ["YamlLimits", "YamlLoadError", "load_yaml_file", "load_yaml_text", "shorten"]

_MERGE_TAG = "tag:yaml.org,2002:merge"


@dataclass(frozen=True, slots=True)
class YamlLimits:
    """Bounds of one load (see module docstring)."""

    max_bytes: int = 256 * 1024
    max_depth: int = 64
    max_nodes: int = 100_000
    max_int_chars: int = 64
    max_message_chars: int = 2000


class YamlLoadError(ValueError):
    """The text could not be loaded within the bounds; the message names the source."""


def shorten(text: str, limit: int) -> str:
    """``text`` cut to at most ``limit`` characters, saying how much was cut."""
    if len(text) <= limit:
        return text
    note = f" ... ({len(text) - limit} more characters not shown)"
    return text[: max(0, limit - len(note))] + note


def _fail(source: str, limits: YamlLimits, message: str, node: Node | None = None,
          mark: Any = None) -> YamlLoadError:
    """``SOURCE: MESSAGE``; with a mark, ``at line L, column C`` goes where ``message`` has
    ``{at}`` (else after it)."""
    mark = mark if mark is not None else (node.start_mark if node is not None else None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    text = message.replace("{at}", where) if "{at}" in message else message + where
    return YamlLoadError(shorten(f"{source}: {text}", limits.max_message_chars))


class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader with a nesting bound while composing and an integer-length bound."""

    limits: YamlLimits = YamlLimits()
    source: str = "<yaml>"

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: Node | None, index: int) -> Node | None:
        self._depth += 1
        try:
            if self._depth > self.limits.max_depth:
                depth = self.limits.max_depth
                raise _fail(self.source, self.limits,
                            f"nested more than {depth} levels deep{{at}}; allowed: at most {depth}",
                            mark=self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def fetch_flow_collection_start(self, TokenClass: Any) -> None:  # noqa: N803 - PyYAML's
        if self.flow_level >= self.limits.max_depth:  # before the scanner's look-ahead is slow
            depth = self.limits.max_depth
            raise _fail(self.source, self.limits,
                        f"nested more than {depth} levels deep{{at}}; allowed: at most {depth}",
                        mark=self.get_mark())
        super().fetch_flow_collection_start(TokenClass)

    def construct_bounded_int(self, node: ScalarNode) -> int:
        if len(node.value) > self.limits.max_int_chars:
            raise _fail(self.source, self.limits,
                        f"an integer of {len(node.value)} characters{{at}}; allowed: at most "
                        f"{self.limits.max_int_chars}", node)
        return super().construct_yaml_int(node)


_BoundedLoader.add_constructor("tag:yaml.org,2002:int", _BoundedLoader.construct_bounded_int)


def _check_graph(root: Node, source: str, limits: YamlLimits) -> None:
    """Expanded size (aliases counted every time they are used), recursion, duplicate keys."""
    sizes: dict[int, int] = {}
    visiting: set[int] = set()

    def size(node: Node) -> int:
        key = id(node)
        known = sizes.get(key)
        if known is not None:
            return known
        if key in visiting:
            raise _fail(source, limits, "a recursive alias (an anchor used inside itself)", node)
        visiting.add(key)
        total = 1
        if isinstance(node, SequenceNode):
            for child in node.value:
                total += size(child)
                if total > limits.max_nodes:
                    break
        elif isinstance(node, MappingNode):
            _check_duplicates(node, source, limits)
            for k, v in node.value:
                total += size(k) + size(v)
                if total > limits.max_nodes:
                    break
        visiting.discard(key)
        if total > limits.max_nodes:
            raise _fail(
                source, limits,
                f"more than {limits.max_nodes} values once aliases are expanded{{at}} (an alias "
                f"bomb?); "
                f"allowed: at most {limits.max_nodes}", node)
        sizes[key] = total
        return total

    size(root)


def _check_duplicates(node: MappingNode, source: str, limits: YamlLimits) -> None:
    seen: dict[tuple[str, str], Node] = {}
    for key_node, _value in node.value:
        if not isinstance(key_node, ScalarNode) or key_node.tag == _MERGE_TAG:
            continue
        ident = (key_node.tag, key_node.value)
        first = seen.get(ident)
        if first is not None:
            raise _fail(
                source, limits,
                f"duplicate key {shorten(repr(key_node.value), 80)}{{at}} (first given at line "
                f"{first.start_mark.line + 1}); each key may appear once in a mapping", key_node)
        seen[ident] = key_node


def load_yaml_text(text: str, source: str = "<yaml>", limits: YamlLimits | None = None) -> Any:
    """Parse ``text`` like ``yaml.safe_load`` within ``limits``; ``source`` names it in errors.

    Raises :class:`YamlLoadError` for syntax errors and every bound.
    """
    limits = limits if limits is not None else YamlLimits()
    if len(text) > limits.max_bytes:
        raise _fail(source, limits,
                    f"{len(text)} characters; allowed: at most {limits.max_bytes}")
    loader_cls = type("_Loader", (_BoundedLoader,), {"limits": limits, "source": source})
    loader = loader_cls(text)
    try:
        root = loader.get_single_node()
        if root is None:
            return None
        _check_graph(root, source, limits)
        return loader.construct_document(root)
    except YamlLoadError:
        raise
    except yaml.MarkedYAMLError as exc:
        problem = exc.problem or str(exc)
        if exc.context:
            problem = f"{exc.context}, {problem}"
        raise _fail(source, limits, f"YAML syntax error{{at}}: {problem}",
                    mark=exc.problem_mark) from None
    except yaml.YAMLError as exc:
        raise _fail(source, limits, f"YAML syntax error: {exc}") from None
    except (ValueError, OverflowError, RecursionError, MemoryError) as exc:
        raise _fail(source, limits, f"cannot read a value: {type(exc).__name__}: {exc}") from None
    finally:
        loader.dispose()


def load_yaml_file(path: str | Path, limits: YamlLimits | None = None) -> Any:
    """Read and parse the YAML file at ``path`` within ``limits`` (see :func:`load_yaml_text`).

    Raises :class:`YamlLoadError` (missing, not a regular file, too large, not UTF-8, ...) or
    ``FileNotFoundError`` when there is no such file (callers word that themselves).
    """
    limits = limits if limits is not None else YamlLimits()
    path = Path(path)
    source = str(path)
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise _fail(source, limits, f"cannot read: {exc.strerror or exc}") from None
    if stat.S_ISDIR(info.st_mode):
        raise _fail(source, limits, "is a directory, expected a YAML file")
    if not stat.S_ISREG(info.st_mode):
        raise _fail(source, limits,
                    "not a regular file (a device, pipe or socket); expected a YAML file")
    if info.st_size > limits.max_bytes:
        raise _fail(source, limits,
                    f"{info.st_size} bytes; allowed: at most {limits.max_bytes} bytes")
    try:
        with open(path, "rb") as f:
            data = f.read(limits.max_bytes + 1)
    except PermissionError:
        raise _fail(source, limits, "permission denied") from None
    except OSError as exc:
        raise _fail(source, limits, f"cannot read: {exc.strerror or exc}") from None
    if len(data) > limits.max_bytes:
        raise _fail(source, limits, f"more than {limits.max_bytes} bytes; allowed: at most "
                    f"{limits.max_bytes} bytes")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _fail(source, limits, f"not a UTF-8 text file (byte {exc.start})") from None
    return load_yaml_text(text, source, limits)
