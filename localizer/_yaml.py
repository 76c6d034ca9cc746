r"""A YAML loader for plain data from untrusted files: no aliases, a bounded number of values.

`load_document` builds the same values as ``yaml.load(text, CSafeLoader)`` (the same
resolver and scalar constructors) straight from libyaml's event stream, without a node
tree. It refuses what map YAMLs, ``metadata.yaml`` and ``ros2 topic echo`` dumps never
hold and an attacker would use: aliases (``*name``, the "billion laughs" expansion),
merge keys, tags on collections; and it stops once a document holds ``max_nodes`` values,
so that memory and time are bounded before the values are built.

Examples
--------
>>> load_document("a: [1, 2.5, x]\nb: {c: .inf}\n", max_nodes=100)
{'a': [1, 2.5, 'x'], 'b': {'c': inf}}
>>> load_document("a: &x [1]\nb: *x\n", max_nodes=100)
Traceback (most recent call last):
...
localizer._yaml.Refused: line 2: YAML aliases (*x) are not allowed
"""

from __future__ import annotations

from typing import Any

import yaml
from yaml import events
from yaml.nodes import MappingNode, ScalarNode, SequenceNode

_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_MAP = "tag:yaml.org,2002:map"
_SEQ = "tag:yaml.org,2002:seq"
_MERGE = "tag:yaml.org,2002:merge"
_VALUE = "tag:yaml.org,2002:value"
_STR = "tag:yaml.org,2002:str"
_NO_KEY = object()


class Refused(Exception):
    """A document that uses a YAML feature plain data never needs (an alias, a merge key)."""

    def __init__(self, reason: str, line: int) -> None:
        super().__init__(f"line {line}: {reason}")
        self.reason = reason
        self.line = line


class TooManyNodes(Exception):
    """A document with more than ``max_nodes`` values; ``path`` is where the limit was hit."""

    def __init__(self, max_nodes: int, path: tuple[object, ...], line: int) -> None:
        where = ".".join(str(p) for p in path) or "the document"
        super().__init__(f"line {line}: more than {max_nodes} values (in {where})")
        self.max_nodes = max_nodes
        self.path = path
        self.line = line


def load_document(text: str, max_nodes: int) -> Any:
    """Parse one YAML document of plain data (``None`` when there is none).

    Parameters
    ----------
    text : str
        The document (a stream with at most one document).
    max_nodes : int
        The most values (scalars, lists and mappings) the document may hold.

    Returns
    -------
    object
        What ``yaml.safe_load`` returns for it.

    Raises
    ------
    yaml.YAMLError
        On a syntax error, several documents, an unhashable key or an unknown tag (the
        errors ``yaml.safe_load`` raises).
    Refused
        On an alias, a merge key or a tag on a collection.
    TooManyNodes
        On more than ``max_nodes`` values.
    """
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as err:  # a lone surrogate: libyaml would raise UnicodeEncodeError
        raise yaml.reader.ReaderError("<text>", err.start, ord(text[err.start]), "utf-8", "not UTF-8 text") from None
    if len(text) > max_nodes:  # it could hold too many: count first, 4 times faster than building
        _count(text, max_nodes)
    loader = _LOADER(text)
    try:
        return _Builder(loader, max_nodes).document()
    finally:
        loader.dispose()


def _count(text: str, max_nodes: int) -> None:
    """Raise `TooManyNodes` (or the parser's error) when ``text`` holds more than ``max_nodes`` values.

    Only the events are read; the path of a `TooManyNodes` is the top-level key it was under.
    """
    loader = _LOADER(text)
    try:
        get = loader.get_event
        nodes = 0
        depth = 0
        top_mapping = False
        expect_key = False
        top_key: object = None
        while loader.check_event():
            ev = get()
            kind = type(ev)
            if kind is events.ScalarEvent or kind is events.MappingStartEvent or kind is events.SequenceStartEvent:
                nodes += 1
                if nodes > max_nodes:
                    raise TooManyNodes(max_nodes, () if top_key is None else (top_key,), ev.start_mark.line + 1)
                if depth == 1 and top_mapping:
                    if expect_key:
                        top_key = ev.value if kind is events.ScalarEvent else None
                    expect_key = not expect_key
                if kind is not events.ScalarEvent:
                    if depth == 0:
                        top_mapping = kind is events.MappingStartEvent
                        expect_key = True
                    depth += 1
            elif kind is events.MappingEndEvent or kind is events.SequenceEndEvent:
                depth -= 1
            elif kind is events.AliasEvent:
                raise Refused(f"YAML aliases (*{ev.anchor}) are not allowed", ev.start_mark.line + 1)
    finally:
        loader.dispose()


class _Builder:
    """Builds the values of one document from the loader's events."""

    def __init__(self, loader: Any, max_nodes: int) -> None:
        self.loader = loader
        self.max_nodes = max_nodes
        self.constructors = loader.yaml_constructors
        self.nodes = 0

    def document(self) -> Any:
        get = self.loader.get_event
        get()  # StreamStartEvent
        first = get()
        if isinstance(first, events.StreamEndEvent):
            return None
        value = self.collect()
        get()  # DocumentEndEvent
        nxt = get()
        if not isinstance(nxt, events.StreamEndEvent):
            raise yaml.composer.ComposerError(
                "expected a single document in the stream", first.start_mark,
                "but found another document", nxt.start_mark,
            )
        return value

    def collect(self) -> Any:
        """Build the value of the next node, iteratively (deep nesting cannot overflow)."""
        get = self.loader.get_event
        stack: list[list[Any]] = []  # [container, pending key, key for the path]
        while True:
            ev = get()
            kind = type(ev)
            if kind is events.ScalarEvent:
                self.count(ev, stack)
                in_key = bool(stack) and isinstance(stack[-1][0], dict) and stack[-1][1] is _NO_KEY
                value = self.scalar(ev, in_key)
            elif kind is events.MappingStartEvent or kind is events.SequenceStartEvent:
                self.count(ev, stack)
                self.check_collection(ev, kind is events.MappingStartEvent)
                container: Any = {} if kind is events.MappingStartEvent else []
                stack.append([container, _NO_KEY, None])
                continue
            elif kind is events.MappingEndEvent or kind is events.SequenceEndEvent:
                value = stack.pop()[0]
            elif kind is events.AliasEvent:
                raise Refused(f"YAML aliases (*{ev.anchor}) are not allowed", ev.start_mark.line + 1)
            else:  # pragma: no cover - libyaml emits nothing else inside a document
                raise yaml.YAMLError(f"unexpected {kind.__name__}")
            if not stack:
                return value
            top = stack[-1]
            container = top[0]
            if isinstance(container, list):
                container.append(value)
            elif top[1] is _NO_KEY:
                try:
                    hash(value)
                except TypeError:
                    raise yaml.constructor.ConstructorError(
                        "while constructing a mapping", None, "found unhashable key", ev.start_mark
                    ) from None
                top[1] = top[2] = value
            else:
                container[top[1]] = value
                top[1] = _NO_KEY

    def count(self, ev: Any, stack: list[list[Any]]) -> None:
        self.nodes += 1
        if self.nodes > self.max_nodes:
            path = tuple(entry[2] if isinstance(entry[0], dict) else len(entry[0]) for entry in stack)
            raise TooManyNodes(self.max_nodes, path, ev.start_mark.line + 1)

    def check_collection(self, ev: Any, mapping: bool) -> None:
        tag = ev.tag
        if tag is None or tag == "!":
            tag = self.loader.resolve(MappingNode if mapping else SequenceNode, None, ev.implicit)
        if tag != (_MAP if mapping else _SEQ):
            raise Refused(f"YAML tag {tag} is not supported", ev.start_mark.line + 1)

    def scalar(self, ev: Any, is_key: bool) -> Any:
        tag = ev.tag
        if tag is None or tag == "!":
            tag = self.loader.resolve(ScalarNode, ev.value, ev.implicit)
        if is_key and tag == _MERGE:
            raise Refused("YAML merge keys (<<) are not supported", ev.start_mark.line + 1)
        if is_key and tag == _VALUE:
            tag = _STR  # as SafeConstructor.flatten_mapping does
        node = ScalarNode(tag, ev.value, ev.start_mark, ev.end_mark, ev.style)
        constructor = self.constructors.get(tag, self.constructors.get(None))
        try:
            return constructor(self.loader, node)
        except (ValueError, OverflowError, TypeError) as err:  # e.g. an integer of 5000 digits
            kind = tag.rsplit(":", 1)[-1]
            raise yaml.constructor.ConstructorError(
                None, None, f"cannot read the {kind} {ev.value[:20]!r}... ({type(err).__name__})", ev.start_mark
            ) from None
