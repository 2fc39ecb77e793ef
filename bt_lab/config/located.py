"""Safe YAML loading that keeps the position of every key and value.

A protocol or lab file is read into a small tree of located values:

* ``YScalar`` - a plain value (``str``, ``int``, ``float``, ``bool`` or ``None``),
* ``YMap``    - a mapping whose keys are ``YScalar`` and whose values are located values,
* ``YSeq``    - a sequence of located values.

Every node carries a ``Mark(path, line, col)`` with **1-based** line and column, the form
printed to the user as ``path:line:col: message``.

Safety rules (why: the files come from people, and a typo must never pass silently or run code):

* Only the YAML 1.2 core schema is understood: null, bool, int, float, str, map, seq. Any other tag
  (``!!python/object:...``, ``!!binary``, ``!custom``) is refused and reported; nothing is ever
  constructed from a tag. ``yes``/``no``/``on``/``off`` are strings, as in YAML 1.2.
* Empty files, binary files (NUL bytes, invalid UTF-8, control characters), files over
  ``MAX_FILE_BYTES``, nesting deeper than ``MAX_DEPTH`` and alias expansion beyond
  ``MAX_NODES`` ("billion laughs") are reported as problems, not exceptions.
* Duplicate keys in one mapping are errors.

Problems are gathered in a ``Problems`` collector so that every problem in a file is reported at
once; ``ConfigError`` carries them to callers that want an exception.
"""

from __future__ import annotations

import io
import math
import os
import re
import stat
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

from ruamel.yaml import YAML
from ruamel.yaml import events as ev
from ruamel.yaml.error import MarkedYAMLError, YAMLError
from ruamel.yaml.reader import ReaderError

MAX_DEPTH = 64
"""Deepest nesting of mappings and sequences a file may have (aliases included)."""

MAX_NODES = 100_000
"""Most values a file may expand to, counting every alias expansion."""

MAX_FILE_BYTES = 1_000_000
"""Largest file accepted; protocol and lab files are small text files."""


# --------------------------------------------------------------------------------------------
# Problems


@dataclass(frozen=True, order=True)
class Mark:
    """A place in a file: ``path`` as given by the user, 1-based ``line`` and ``col``."""

    path: str
    line: int = 1
    col: int = 1

    def __str__(self) -> str:
        return f"{self.path}:{self.line}:{self.col}"


@dataclass(frozen=True, order=True)
class Problem:
    """One thing wrong with a file, printed as ``path:line:col: message`` (1-based)."""

    path: str
    line: int
    col: int
    message: str

    @classmethod
    def at(cls, mark: Mark, message: str) -> Problem:
        return cls(mark.path, mark.line, mark.col, message)

    @property
    def mark(self) -> Mark:
        return Mark(self.path, self.line, self.col)

    def __str__(self) -> str:
        return f"{self.path}:{self.line}:{self.col}: {message_one_line(self.message)}"


def message_one_line(message: str) -> str:
    return " ".join(str(message).split())


class Problems:
    """Collects problems; duplicates (same place, same message) are kept once."""

    def __init__(self) -> None:
        self._items: list[Problem] = []
        self._seen: set[Problem] = set()

    def add(self, where: Mark | YNode, message: str) -> None:
        mark = where.mark if isinstance(where, YNode) else where
        problem = Problem.at(mark, message)
        if problem not in self._seen:
            self._seen.add(problem)
            self._items.append(problem)

    def extend(self, problems: Iterable[Problem]) -> None:
        for p in problems:
            if p not in self._seen:
                self._seen.add(p)
                self._items.append(p)

    def __len__(self) -> int:
        return len(self._items)

    def __bool__(self) -> bool:
        return bool(self._items)

    def __iter__(self) -> Iterator[Problem]:
        return iter(self._items)

    def sorted(self) -> list[Problem]:
        return sorted(self._items)

    def raise_if_any(self) -> None:
        if self._items:
            raise ConfigError(self.sorted())


class ConfigError(Exception):
    """Raised when a file has problems; ``str()`` is the ``path:line:col: message`` lines."""

    def __init__(self, problems: Iterable[Problem]):
        self.problems: list[Problem] = list(problems)
        super().__init__("\n".join(str(p) for p in self.problems))

    def __str__(self) -> str:
        return "\n".join(str(p) for p in self.problems)


# --------------------------------------------------------------------------------------------
# Located values


class YNode:
    """Base of located values; ``mark`` is where the value starts in its file."""

    __slots__ = ("mark",)
    mark: Mark

    def describe(self) -> str:
        raise NotImplementedError


class YScalar(YNode):
    """A scalar. ``value`` is resolved by the core schema; ``text`` is the source text;
    ``quoted`` is true for '...' and "..." and block scalars (always strings)."""

    __slots__ = ("value", "text", "quoted")

    def __init__(self, value, text: str, mark: Mark, quoted: bool = False):
        self.value = value
        self.text = text
        self.mark = mark
        self.quoted = quoted

    def describe(self) -> str:
        return describe_value(self.value)

    def __repr__(self) -> str:
        return f"YScalar({self.value!r} @ {self.mark})"


class YMap(YNode):
    """A mapping; ``items`` keeps source order as ``(key, value)`` pairs with ``YScalar`` keys."""

    __slots__ = ("items",)

    def __init__(self, items: list[tuple[YScalar, YNode]], mark: Mark):
        self.items = items
        self.mark = mark

    def keys(self) -> list[str]:
        return [key_text(k) for k, _ in self.items]

    def get(self, key: str) -> YNode | None:
        for k, v in self.items:
            if key_text(k) == key:
                return v
        return None

    def key_node(self, key: str) -> YScalar | None:
        for k, _ in self.items:
            if key_text(k) == key:
                return k
        return None

    def where(self, key: str) -> YNode:
        """Where a problem about ``key``'s value points: the value, or this mapping when the key is absent."""
        node = self.get(key)
        return self if node is None else node

    def where_key(self, key: str) -> YNode:
        """Where a problem about ``key`` itself points: the key, or this mapping when the key is absent."""
        node = self.key_node(key)
        return self if node is None else node

    def __contains__(self, key: str) -> bool:
        return self.key_node(key) is not None

    def __len__(self) -> int:
        return len(self.items)

    def describe(self) -> str:
        return "a mapping"

    def __repr__(self) -> str:
        return f"YMap({self.keys()} @ {self.mark})"


class YSeq(YNode):
    """A sequence of located values."""

    __slots__ = ("items",)

    def __init__(self, items: list[YNode], mark: Mark):
        self.items = items
        self.mark = mark

    def __len__(self) -> int:
        return len(self.items)

    def __iter__(self):
        return iter(self.items)

    def describe(self) -> str:
        return "a list"

    def __repr__(self) -> str:
        return f"YSeq(len={len(self.items)} @ {self.mark})"


def key_text(key: YScalar) -> str:
    """A mapping key as text (``1`` and ``'1'`` are both ``"1"``; ``null`` is ``""``)."""
    if key.value is None:
        return ""
    if isinstance(key.value, bool):
        return key.text
    return key.value if isinstance(key.value, str) else key.text


def describe_value(value) -> str:
    """A short phrase naming a plain value, for messages: ``the number 10``, ``'10 s'``."""
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, (int, float)):
        return f"the number {value!r}" if not isinstance(value, int) else f"the number {value}"
    text = str(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return repr(text)


def to_plain(node: YNode):
    """Strip positions: a located value as plain ``dict`` / ``list`` / scalar (for tests, dumps)."""
    if isinstance(node, YScalar):
        return node.value
    if isinstance(node, YSeq):
        return [to_plain(v) for v in node.items]
    if isinstance(node, YMap):
        return {key_text(k): to_plain(v) for k, v in node.items}
    raise TypeError(node)


# --------------------------------------------------------------------------------------------
# Core-schema scalar resolution (YAML 1.2)

_NULL = {"", "~", "null", "Null", "NULL"}
_TRUE = {"true", "True", "TRUE"}
_FALSE = {"false", "False", "FALSE"}
_INT10 = re.compile(r"[-+]?[0-9]+\Z")
_INT8 = re.compile(r"0o[0-7]+\Z")
_INT16 = re.compile(r"0x[0-9a-fA-F]+\Z")
_FLOAT = re.compile(r"[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?\Z")
_INF = re.compile(r"[-+]?\.(inf|Inf|INF)\Z")
_NAN = re.compile(r"\.(nan|NaN|NAN)\Z")

_CORE = "tag:yaml.org,2002:"
_SCALAR_TAGS = {_CORE + t for t in ("str", "int", "float", "bool", "null")}


def resolve_plain(text: str):
    """Value of an unquoted scalar under the YAML 1.2 core schema."""
    if text in _NULL:
        return None
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    if _INT10.match(text):
        return int(text)
    if _INT8.match(text):
        return int(text[2:], 8)
    if _INT16.match(text):
        return int(text[2:], 16)
    if _FLOAT.match(text):
        return float(text)
    if _INF.match(text):
        return -math.inf if text.startswith("-") else math.inf
    if _NAN.match(text):
        return math.nan
    return text


def _resolve_tagged(tag: str, text: str):
    """Value of a scalar with an explicit core tag, or raise ValueError."""
    kind = tag[len(_CORE):]
    if kind == "str":
        return text
    value = resolve_plain(text)
    if kind == "null" and value is None:
        return None
    if kind == "bool" and isinstance(value, bool):
        return value
    if kind == "int" and isinstance(value, int) and not isinstance(value, bool):
        return value
    if kind == "float" and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    raise ValueError(f"{text!r} is not a valid !!{kind}")


def short_tag(tag: str) -> str:
    return "!!" + tag[len(_CORE):] if tag.startswith(_CORE) else tag


# --------------------------------------------------------------------------------------------
# Reading a file


def read_text(path: str, problems: Problems, where: Mark | None = None) -> str | None:
    """The text of ``path`` as UTF-8, or ``None`` after reporting why it cannot be used.

    ``where`` is the place to report a missing file at (an include line); default ``path:1:1``.
    """
    at = where or Mark(path)
    try:
        if os.path.isdir(path):
            problems.add(at, f"'{path}' is a directory, not a YAML file")
            return None
        # opened without blocking, then checked: a FIFO or a device would hang the read
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
        with os.fdopen(fd, "rb") as f:
            st = os.fstat(f.fileno())
            if not stat.S_ISREG(st.st_mode):
                problems.add(at, f"'{path}' is not a regular file (a FIFO, a socket or a device); "
                                 "expected a YAML text file")
                return None
            if st.st_size > MAX_FILE_BYTES:
                problems.add(Mark(path), f"file is too large ({st.st_size} bytes; at most {MAX_FILE_BYTES})")
                return None
            data = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        problems.add(at, f"file not found: '{path}'")
        return None
    except OSError as e:
        problems.add(at, f"cannot read '{path}': {e.strerror or e}")
        return None
    return decode_text(data, path, problems)


def decode_text(data: bytes, path: str, problems: Problems) -> str | None:
    """Decode file bytes, reporting binary content; strips a UTF-8 byte-order mark."""
    nul = data.find(b"\x00")
    if nul >= 0:
        line, col = _line_col_bytes(data, nul)
        problems.add(Mark(path, line, col), "binary file (NUL byte); expected a YAML text file")
        return None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line, col = _line_col_bytes(data, e.start)
        problems.add(Mark(path, line, col),
                     f"not UTF-8 text (byte 0x{data[e.start]:02x}); expected a YAML text file")
        return None
    if text.startswith("\ufeff"):
        text = text[1:]
    if not text.strip():
        problems.add(Mark(path), "file is empty; expected a YAML mapping")
        return None
    return text


def _line_col_bytes(data: bytes, offset: int) -> tuple[int, int]:
    before = data[:offset]
    line = before.count(b"\n") + 1
    start = before.rfind(b"\n") + 1
    col = len(before[start:].decode("utf-8", errors="replace")) + 1
    return line, col


def _char_name(character) -> str:
    code = character if isinstance(character, int) else ord(str(character)[:1] or "\0")
    return f"U+{code:04X}"


def _line_col_text(text: str, offset: int) -> tuple[int, int]:
    before = text[:offset]
    return before.count("\n") + 1, offset - (before.rfind("\n") + 1) + 1


_FLOW_CHARS = re.compile(r"[\[\]{}'\"#\n\\]")


def _flow_depth_overflow(text: str, limit: int) -> int | None:
    """Offset of the first flow bracket nested deeper than ``limit``, else None.

    Why: ruamel's scanner slows down badly on thousands of nested ``[``; this cheap pass refuses
    such files before the parser sees them. Quotes and comments are skipped roughly; a miscount
    can only matter for files that are absurd anyway.
    """
    depth = 0
    quote = None  # "'" or '"'
    comment = False
    escaped_at = -1  # index of a character escaped by a backslash inside "..."
    for m in _FLOW_CHARS.finditer(text):
        c = m.group()
        i = m.start()
        if comment:
            if c == "\n":
                comment = False
            continue
        if quote == '"':
            if i == escaped_at:
                continue
            if c == "\\":
                escaped_at = i + 1
            elif c == '"':
                quote = None
            continue
        if quote == "'":
            if c == "'":
                quote = None
            continue
        before = text[i - 1] if i > 0 else "\n"
        if c == "#":
            if before in " \t\n":
                comment = True
        elif c in "'\"":
            if before in " \t\n[{,:-":
                quote = c
        elif c in "[{":
            depth += 1
            if depth > limit:
                return i
        elif c in "]}":
            depth = max(0, depth - 1)
    return None


def load_yaml(path: str, problems: Problems, where: Mark | None = None,
              text: str | None = None) -> YNode | None:
    """Load one YAML document from ``path`` into located values.

    Returns the document's root node, or ``None`` when nothing usable could be read; every reason
    is added to ``problems``. Pass ``text`` to parse a string (``path`` then only names it).
    A file must hold exactly one document.
    """
    if text is None:
        text = read_text(path, problems, where)
        if text is None:
            return None
    elif not text.strip():
        problems.add(Mark(path), "file is empty; expected a YAML mapping")
        return None
    bad = _flow_depth_overflow(text, MAX_DEPTH)
    if bad is not None:
        line, col = _line_col_text(text, bad)
        problems.add(Mark(path, line, col), f"nesting deeper than {MAX_DEPTH} levels")
        return None
    return _Builder(path, problems).build(text)


def loads_yaml(text: str, path: str = "<string>") -> YNode:
    """Parse ``text``; raise ``ConfigError`` on any problem (handy in tests)."""
    problems = Problems()
    node = load_yaml(path, problems, text=text)
    problems.raise_if_any()
    assert node is not None
    return node


@dataclass
class _Open:
    kind: str  # "map" | "seq"
    mark: Mark
    anchor: str | None
    items: list = field(default_factory=list)
    pending_key: YScalar | None = None
    keys_seen: dict = field(default_factory=dict)
    poisoned: bool = False  # a refused tag somewhere: the container is dropped
    height: int = 1
    size: int = 1


class YRefused(YNode):
    """Stands for a value that was refused (a forbidden tag, a bad alias); its problem is
    already reported, so readers skip it silently."""

    __slots__ = ()

    def __init__(self, mark: Mark):
        self.mark = mark


class _Builder:
    def __init__(self, path: str, problems: Problems):
        self.path = path
        self.problems = problems
        self.anchors: dict[str, tuple[YNode, int, int]] = {}  # name -> (node, height, size)
        self.open_anchors: set[str] = set()
        self.total = 0

    def mark(self, m) -> Mark:
        return Mark(self.path, m.line + 1, m.column + 1)

    def build(self, text: str) -> YNode | None:
        yaml = YAML(typ="safe", pure=True)
        stack: list[_Open] = []
        root: YNode | None = None
        documents = 0
        try:
            for event in yaml.parse(io.StringIO(text)):
                if isinstance(event, ev.DocumentStartEvent):
                    documents += 1
                    if documents == 2:
                        self.problems.add(self.mark(event.start_mark),
                                          "a second YAML document ('---'); a file holds one document")
                        return root
                    continue
                if isinstance(event, (ev.StreamStartEvent, ev.StreamEndEvent, ev.DocumentEndEvent)):
                    continue
                if isinstance(event, (ev.MappingStartEvent, ev.SequenceStartEvent)):
                    kind = "map" if isinstance(event, ev.MappingStartEvent) else "seq"
                    mark = self.mark(event.start_mark)
                    if len(stack) + 1 > MAX_DEPTH:
                        self.problems.add(mark, f"nesting deeper than {MAX_DEPTH} levels")
                        return None
                    frame = _Open(kind, mark, event.anchor)
                    tag = event.tag
                    if tag is not None and tag != _CORE + kind and tag != "!":
                        self.problems.add(mark, self._tag_message(tag))
                        frame.poisoned = True
                    if event.anchor:
                        self.open_anchors.add(event.anchor)
                    stack.append(frame)
                    continue
                if isinstance(event, (ev.MappingEndEvent, ev.SequenceEndEvent)):
                    frame = stack.pop()
                    if frame.anchor:
                        self.open_anchors.discard(frame.anchor)
                    if frame.poisoned:
                        node: YNode = YRefused(frame.mark)
                    elif frame.kind == "map":
                        node = YMap(frame.items, frame.mark)
                    else:
                        node = YSeq(frame.items, frame.mark)
                    if frame.anchor:
                        self.anchors[frame.anchor] = (node, frame.height, frame.size)
                    # its values were counted as they came; the container itself is one more
                    if not self._add(stack, node, frame.height, frame.size, new_values=1):
                        return None
                    if not stack:
                        root = node
                    continue
                if isinstance(event, ev.ScalarEvent):
                    node = self._scalar(event)
                    if event.anchor:
                        self.anchors[event.anchor] = (node, 0, 1)
                    if not self._add(stack, node, 0, 1):
                        return None
                    if not stack:
                        root = node
                    continue
                if isinstance(event, ev.AliasEvent):
                    mark = self.mark(event.start_mark)
                    name = event.anchor
                    if name in self.open_anchors:
                        self.problems.add(mark, f"alias '*{name}' refers to a value that contains it")
                        return None
                    if name not in self.anchors:
                        self.problems.add(mark, f"unknown alias '*{name}'")
                        node, height, size = YRefused(mark), 0, 1
                    else:
                        node, height, size = self.anchors[name]
                    if not self._add(stack, node, height, size, alias_mark=mark):
                        return None
                    if not stack:
                        root = node
                    continue
        except MarkedYAMLError as e:
            self._syntax(e)
            return None
        except ReaderError as e:
            line, col = _line_col_text(text, e.position)
            self.problems.add(Mark(self.path, line, col),
                              f"control character {_char_name(e.character)} is not allowed; "
                              f"expected YAML text")
            return None
        except YAMLError as e:  # any other parser complaint
            self.problems.add(Mark(self.path), f"YAML error: {e}")
            return None
        except RecursionError:
            self.problems.add(Mark(self.path), f"nesting deeper than {MAX_DEPTH} levels")
            return None
        if root is None:
            self.problems.add(Mark(self.path), "file holds no YAML document (only comments?)")
            return None
        if isinstance(root, YRefused):
            return None
        return root

    def _syntax(self, e: MarkedYAMLError) -> None:
        mark = e.problem_mark or e.context_mark
        where = self.mark(mark) if mark is not None else Mark(self.path)
        problem = e.problem or "syntax error"
        context = ""
        if e.context:
            context = f" ({e.context}"
            if e.context_mark is not None and mark is not e.context_mark:
                context += f" that starts at line {e.context_mark.line + 1}, column " \
                           f"{e.context_mark.column + 1}"
            context += ")"
        self.problems.add(where, f"YAML syntax error: {problem}{context}")

    def _tag_message(self, tag: str) -> str:
        shown = short_tag(tag)
        if shown.startswith("!!python") or "python" in shown:
            return f"unsafe YAML tag '{shown}' refused (Python objects are never constructed)"
        return f"YAML tag '{shown}' is not allowed; use plain YAML values without tags"

    def _scalar(self, event) -> YNode:
        mark = self.mark(event.start_mark)
        text = event.value
        plain, _ = event.implicit
        tag = event.tag
        quoted = event.style is not None and event.style != ""
        if tag is None or tag == "!":
            value = resolve_plain(text) if (plain and not quoted and tag is None) else text
            return YScalar(value, text, mark, quoted=not (plain and not quoted))
        if tag in _SCALAR_TAGS:
            try:
                return YScalar(_resolve_tagged(tag, text), text, mark, quoted=True)
            except ValueError as e:
                self.problems.add(mark, str(e))
                return YRefused(mark)
        self.problems.add(mark, self._tag_message(tag))
        return YRefused(mark)

    def _add(self, stack: list[_Open], node: YNode, height: int, size: int,
             alias_mark: Mark | None = None, new_values: int | None = None) -> bool:
        self.total += size if new_values is None else new_values  # an alias adds all it expands to
        if self.total > MAX_NODES:
            self.problems.add(alias_mark or node.mark,
                              f"file expands to more than {MAX_NODES} values"
                              + (" (too many aliases?)" if self.anchors else ""))
            return False
        if len(stack) + height > MAX_DEPTH:
            self.problems.add(alias_mark or node.mark, f"nesting deeper than {MAX_DEPTH} levels")
            return False
        if not stack:
            return True
        parent = stack[-1]
        parent.height = max(parent.height, height + 1)
        parent.size += size
        # a refused value stays in place (readers skip it silently); a refused key drops its pair
        if parent.kind == "seq":
            parent.items.append(node)
            return True
        if parent.pending_key is None:
            if isinstance(node, YRefused):
                parent.pending_key = node  # type: ignore[assignment]
                return True
            if not isinstance(node, YScalar):
                self.problems.add(node.mark, "a mapping key must be a plain name, not "
                                  + node.describe())
                parent.pending_key = YRefused(node.mark)  # type: ignore[assignment]
                return True
            parent.pending_key = node
            return True
        key = parent.pending_key
        parent.pending_key = None
        if isinstance(key, YRefused):
            return True
        name = key_text(key)
        if name in parent.keys_seen:
            first = parent.keys_seen[name]
            self.problems.add(key.mark, f"duplicate key '{name}' (first given at line {first.line})")
            return True
        parent.keys_seen[name] = key.mark
        parent.items.append((key, node))
        return True
