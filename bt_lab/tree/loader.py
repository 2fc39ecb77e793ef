"""Protocol files: load, check against the node registry and the lab, expand subtrees and includes.

``load_protocol(path, lab=None, skills=None)`` returns a ``Protocol`` whose ``root`` is a tree of
``NodeSpec`` - fully validated, with quantities already in canonical units (mL, s, degC), subtree
calls expanded and defaults filled. Every problem in every file is reported at once as
``path:line:col: message`` (``ConfigError``). See ``docs/protocols.md`` for the format.

Tree paths (``NodeSpec.path``) are stable names of positions in the tree: the root is ``root``;
the i-th child of a composite is ``<parent>/<i>``; a decorator's child is ``<parent>/<type>``
(``root/0/repeat``); a condition parameter is ``<parent>/<param>`` (``root/0/repeat/until``).
An expanded subtree call takes the path of the call site.

``skills`` is an optional collection of skill names (a mapping is accepted; its keys are used):
when given, every skill leaf's skill (its ``skill:`` or, by default, its type name) must be in it.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import sys
from collections.abc import Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from bt_lab.config.fields import INVALID, Reader, one_of, suggest
from bt_lab.config.lab import TOP_KEYS as LAB_TOP_KEYS
from bt_lab.config.lab import Lab, lab_from_yaml, read_lab
from bt_lab.config.located import (
    ConfigError,
    Mark,
    Problem,
    Problems,
    YMap,
    YNode,
    YRefused,
    YScalar,
    YSeq,
    describe_value,
    key_text,
    load_yaml,
)
from bt_lab.config.units import example_for
from bt_lab.tree import registry
from bt_lab.tree.registry import LABEL, NodeType, Param

MAX_TREE_DEPTH = 128
"""Deepest nesting of nodes after subtree expansion."""

MAX_TREE_NODES = 20_000
"""Most nodes a protocol may expand to."""

TOP_KEYS = ("protocol", "description", "plugins", "include", "subtrees", "tree")
LIBRARY_KEYS = ("protocol", "description", "include", "subtrees")
SUBTREE_KEYS = ("params", "doc", "do")
IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_REF = re.compile(r"\$(?:(\$)|\{([A-Za-z_][A-Za-z0-9_]*)\}|([A-Za-z_][A-Za-z0-9_]*))")
_WHOLE_REF = re.compile(r"\$(?:\{([A-Za-z_][A-Za-z0-9_]*)\}|([A-Za-z_][A-Za-z0-9_]*))\Z")


# --------------------------------------------------------------------------------------------
# The intermediate representation


@dataclass(frozen=True, eq=False)
class NodeSpec:
    """One validated node of a protocol tree.

    type      the canonical registry type (``sequence``, ``pick``...; aliases resolved)
    kind      composite | decorator | action | condition | skill
    params    every declared parameter of the type except children: quantities as floats in
              ``registry.Param.unit`` (mL, s, degC), names as str, conditions as ``NodeSpec``,
              optional parameters without a value as None. Do not mutate.
    children  child nodes (composites: in order; decorators: exactly one)
    name      a display name: the ``label`` if given, else a short description
    path      the stable tree path (see the module docstring)
    source    where the node's type key is written
    label     the ``label`` the author gave, or None
    subtree   for the root of an expanded subtree call: the subtree's name
    call_site for that root: where the call is written
    """

    type: str
    kind: str
    params: Mapping[str, Any]
    children: tuple[NodeSpec, ...]
    name: str
    path: str
    source: Mark
    label: str | None = None
    subtree: str | None = None
    call_site: Mark | None = None

    def walk(self) -> Iterator[NodeSpec]:
        """This node and every node below it, depth first (condition parameters included)."""
        yield self
        for value in self.params.values():
            if isinstance(value, NodeSpec):
                yield from value.walk()
        for child in self.children:
            yield from child.walk()


@dataclass(frozen=True)
class SubtreeDef:
    """A named subtree: ``params`` in order, ``defaults`` (plain values) for optional ones."""

    name: str
    params: tuple[str, ...]
    defaults: Mapping[str, Any]
    doc: str
    source: Mark


@dataclass(frozen=True, eq=False)
class Protocol:
    """A loaded protocol. ``files`` lists the main file first, then every included file."""

    name: str
    description: str
    path: str
    root: NodeSpec
    subtrees: Mapping[str, SubtreeDef]
    files: tuple[str, ...]
    lab: Lab | None

    def walk(self) -> Iterator[NodeSpec]:
        return self.root.walk()

    def find(self, path: str) -> NodeSpec:
        """The node at tree path ``path``; KeyError if none."""
        for node in self.walk():
            if node.path == path:
                return node
        raise KeyError(path)


# --------------------------------------------------------------------------------------------
# Located values the loader adds


class YPlaceholder(YScalar):
    """A subtree parameter while a definition is checked on its own: any value is accepted."""

    __slots__ = ()

    def __init__(self, mark: Mark):
        super().__init__(None, "$", mark)


class YSubst(YScalar):
    """A text built from ``${param}`` substitution; ``origin`` explains it in messages."""

    __slots__ = ("origin",)

    def __init__(self, value, text: str, mark: Mark, origin: str):
        super().__init__(value, text, mark, quoted=True)
        self.origin = origin


class _Placeholder:
    def __repr__(self) -> str:
        return "PLACEHOLDER"


PLACEHOLDER = _Placeholder()


class _TooBig(Exception):
    pass


@dataclass
class _Def:
    info: SubtreeDef
    body: YNode | None
    defaults: dict[str, YNode]


# --------------------------------------------------------------------------------------------
# Public entry points


def load_protocol(path: str, lab: Lab | str | None = None,
                  skills: Collection[str] | Mapping[str, Any] | None = None) -> Protocol:
    """Load and validate a protocol file; raise ``ConfigError`` listing every problem.

    ``lab`` is a ``Lab`` or the path of a lab file; when given, every name is checked against it.
    ``skills`` is a collection of skill names; when given, skill leaves are checked against it.
    """
    problems = Problems()
    protocol = read_protocol(path, problems, lab, skills)
    problems.raise_if_any()
    assert protocol is not None
    return protocol


def read_protocol(path: str, problems: Problems, lab: Lab | str | None = None,
                  skills: Collection[str] | Mapping[str, Any] | None = None,
                  root: YNode | None = None) -> Protocol | None:
    """Like ``load_protocol`` but adds problems to ``problems``; ``None`` if there were any."""
    before = len(problems)
    if isinstance(lab, str):
        lab = read_lab(lab, problems)
    if root is None:
        root = load_yaml(path, problems)
    if root is None:
        return None
    loader = _Loader(problems, lab, skills)
    protocol = loader.load(path, root)
    if len(problems) > before or protocol is None:
        return None
    if any(spec.type not in registry.BUILT_IN for spec in protocol.root.walk()):
        from bt_lab.tree.builder import check_builds  # a plugin's build, tried once (imports py_trees)

        problems.extend(check_builds(protocol.root))
        if len(problems) > before:
            return None
    return protocol


def loads_protocol(text: str, path: str = "<protocol>", lab: Lab | str | None = None,
                   skills=None) -> Protocol:
    """Load a protocol from a string (``path`` names it and anchors relative includes)."""
    problems = Problems()
    root = load_yaml(path, problems, text=text)
    protocol = read_protocol(path, problems, lab, skills, root=root) if root is not None else None
    problems.raise_if_any()
    assert protocol is not None
    return protocol


def file_kind(root: YNode | None) -> str:
    """'lab' for a lab file, else 'protocol' (decided by the top-level keys)."""
    if isinstance(root, YMap):
        keys = set(root.keys())
        if not keys & {"tree", "subtrees", "include", "protocol"} and keys & set(LAB_TOP_KEYS):
            return "lab"
    return "protocol"


def validate_files(paths: Sequence[str], lab_path: str | None = None,
                   skills: Collection[str] | Mapping[str, Any] | None = None) -> list[Problem]:
    """Every problem in ``paths`` (protocol or lab files, told apart by their keys), checked
    against the lab file ``lab_path`` when given. Never raises for bad input."""
    out: list[Problem] = []
    seen: set[Problem] = set()

    def add(ps):
        for p in ps:
            if p not in seen:
                seen.add(p)
                out.append(p)

    lab = None
    if lab_path is not None:
        ps = Problems()
        try:
            lab = read_lab(lab_path, ps)
        except Exception as e:  # a bug must not become a traceback
            ps.add(Mark(lab_path), f"internal error while reading the lab file: "
                                   f"{type(e).__name__}: {e}")
        add(ps.sorted())
    for path in paths:
        ps = Problems()
        try:
            root = load_yaml(path, ps)
            if root is not None:
                if file_kind(root) == "lab":
                    lab_from_yaml(root, path, ps)
                else:
                    read_protocol(path, ps, lab, skills, root=root)
        except RecursionError:
            ps.add(Mark(path), "the file nests too deeply to check")
        except Exception as e:  # a bug must not become a traceback
            ps.add(Mark(path), f"internal error while checking: {type(e).__name__}: {e}")
        add(ps.sorted())
    return out


# --------------------------------------------------------------------------------------------
# The loader


#: extra folders includes may read from: os.pathsep-separated (``bt-lab ... --include-path DIR`` sets it)
INCLUDE_PATH_ENV = "BT_LAB_INCLUDE_PATH"


def add_include_paths(folders) -> None:
    """Let includes read from ``folders`` too (for this process and the ones it starts)."""
    if folders:
        old = [p for p in os.environ.get(INCLUDE_PATH_ENV, "").split(os.pathsep) if p]
        os.environ[INCLUDE_PATH_ENV] = os.pathsep.join(old + [os.path.abspath(f) for f in folders])


def include_roots() -> list[str]:
    return [os.path.realpath(p) for p in os.environ.get(INCLUDE_PATH_ENV, "").split(os.pathsep) if p]


class _Loader:
    def __init__(self, problems: Problems, lab: Lab | None, skills):
        self.problems = problems
        self.r = Reader(problems)
        self.lab = lab
        if skills is None:
            self.skills = None
        else:
            self.skills = set(skills.keys()) if isinstance(skills, Mapping) else set(skills)
        self.defs: dict[str, _Def] = {}
        self.files: list[str] = []
        self.loaded: set[str] = set()
        self.count = 0
        self.roots: list[str] = []  # folders an include may read from (the protocol's, --include-path)
        self.failed_plugins: list[tuple[str, int]] = []  # plugins entries that failed: (module, line)

    # -- files --------------------------------------------------------------------------------

    def load(self, path: str, root: YNode) -> Protocol | None:
        top = self.r.mapping(root, "the protocol file", TOP_KEYS, required=("tree",),
                             at=Mark(path))
        self.files.append(path)
        self.loaded.add(os.path.abspath(path))
        self.roots = [os.path.realpath(os.path.dirname(os.path.abspath(path)))] + include_roots()
        if top is INVALID:
            return None
        name = self.r.string(top.get("protocol"), "protocol") if "protocol" in top else \
            os.path.splitext(os.path.basename(path))[0]
        description = self.r.string(top.get("description"), "description", allow_empty=True) \
            if "description" in top else ""
        self.plugins(top, path)
        self.includes(top, path, (os.path.abspath(path),))
        self.subtree_defs(top, path)
        self.check_definitions()
        tree = top.get("tree")
        if tree is None:
            return None
        self.count = 0
        try:
            spec = self.node(self.subst(tree, {}, None), "root", 1, ())
        except _TooBig:
            return None
        if spec is None or spec is PLACEHOLDER:
            return None
        return Protocol(name if name is not INVALID else "", description or "", path, spec,
                        {k: d.info for k, d in self.defs.items()}, tuple(self.files), self.lab)

    def plugins(self, top: YMap, path: str) -> None:
        """Node types of the user's own: the ``bt_lab.nodes`` entry points, then the modules the file
        lists under ``plugins:`` (``bt_lab.tree.plugins``), before anything names a type."""
        from bt_lab.tree import plugins

        for failure in plugins.entry_point_failures():
            self.problems.add(Mark(path), failure)
        node = top.get("plugins")
        if node is None:
            return
        entries = node.items if isinstance(node, YSeq) else [node]
        folder = os.path.dirname(os.path.abspath(path))
        for entry in entries:
            name = self.r.string(entry, "plugins (a Python module name)")
            if name is INVALID:
                continue
            why = plugins.import_plugin(name, folder)
            if why is not None:
                self.problems.add(entry, why)
                self.failed_plugins.append((name, entry.mark.line))

    def includes(self, top: YMap, path: str, stack: tuple[str, ...]) -> None:
        node = top.get("include")
        if node is None:
            return
        entries = node.items if isinstance(node, YSeq) else [node]
        for entry in entries:
            rel = self.r.string(entry, "include (a file path)")
            if rel is INVALID:
                continue
            target = rel if os.path.isabs(rel) else os.path.normpath(
                os.path.join(os.path.dirname(path), rel))
            key = os.path.abspath(target)
            real = os.path.realpath(target)
            if not any(real == r or real.startswith(r.rstrip(os.sep) + os.sep) for r in self.roots):
                self.problems.add(entry, f"include '{rel}' leaves the protocol's folder; an include must be "
                                         "under it (or under a folder named with --include-path); not read")
                continue
            if key in stack:
                chain = " -> ".join(os.path.basename(s) for s in stack + (key,))
                self.problems.add(entry, f"include cycle: {chain}")
                continue
            if key in self.loaded:
                continue
            self.loaded.add(key)
            root = load_yaml(target, self.problems, where=entry.mark)
            if root is None:
                continue
            self.files.append(target)
            lib = self.r.mapping(root, f"the included file '{rel}'", LIBRARY_KEYS + ("tree",),
                                 at=Mark(target))
            if lib is INVALID:
                continue
            if "tree" in lib:
                self.problems.add(lib.where_key("tree"), "an included file provides subtrees only; "
                                                        "'tree' is not allowed here")
            self.includes(lib, target, stack + (key,))
            self.subtree_defs(lib, target)

    def subtree_defs(self, top: YMap, path: str) -> None:
        node = top.get("subtrees")
        if node is None:
            return
        m = self.r.mapping(node, "subtrees", node.keys() if isinstance(node, YMap) else ())
        if m is INVALID:
            return
        for key, value in m.items:
            name = key_text(key)
            if not IDENTIFIER.match(name):
                self.problems.add(key, f"a subtree name is letters, digits and '_' (not starting "
                                       f"with a digit), got {describe_value(name)}")
                continue
            if registry.node_type(name) is not None:
                self.problems.add(key, f"subtree '{name}' has the name of a built-in node type; "
                                       f"choose another name")
                continue
            if name in self.defs:
                first = self.defs[name].info.source
                self.problems.add(key, f"subtree '{name}' is already defined at {first}")
                continue
            d = self.r.mapping(value, f"subtree '{name}'", SUBTREE_KEYS, required=("do",),
                               at=key.mark)
            if d is INVALID:
                continue
            params, defaults = self.subtree_params(d.get("params"), name)
            doc = self.r.string(d.get("doc"), f"subtree '{name}' doc", allow_empty=True) \
                if "doc" in d else ""
            info = SubtreeDef(name, tuple(params), {k: _plain(v) for k, v in defaults.items()},
                              doc or "", key.mark)
            self.defs[name] = _Def(info, d.get("do"), defaults)

    def subtree_params(self, node, name):
        params: list[str] = []
        defaults: dict[str, YNode] = {}
        if node is None:
            return params, defaults
        pairs: list[tuple[YNode, YNode | None]]
        if isinstance(node, YSeq):
            pairs = [(item, None) for item in node.items]
        elif isinstance(node, YMap):
            pairs = list(node.items)
        else:
            if not isinstance(node, YRefused):
                self.problems.add(node, f"params of subtree '{name}' must be a list of names such "
                                        f"as [vial, lid], or a mapping of names to defaults")
            return params, defaults
        for item, default in pairs:
            pname = self.r.string(item, f"a parameter name of subtree '{name}'")
            if pname is INVALID:
                continue
            if not IDENTIFIER.match(pname) or pname == LABEL:
                self.problems.add(item, f"parameter name {describe_value(pname)} of subtree "
                                        f"'{name}' must be letters, digits and '_'"
                                        + (" ('label' is reserved)" if pname == LABEL else ""))
                continue
            if pname in params:
                self.problems.add(item, f"parameter '{pname}' of subtree '{name}' is given twice")
                continue
            params.append(pname)
            if default is not None and not (isinstance(default, YScalar) and default.value is None
                                            and not default.quoted):
                defaults[pname] = default
        return params, defaults

    def check_definitions(self) -> None:
        """Check every subtree body once with placeholder arguments (so unused ones are checked
        too); problems that depend on arguments are found at the call sites."""
        for name, d in self.defs.items():
            if d.body is None:
                continue
            env = {p: YPlaceholder(d.info.source) for p in d.info.params}
            self.count = 0
            try:
                self.node(self.subst(d.body, env, name), f"subtree:{name}", 1, (name,))
            except _TooBig:
                pass

    # -- substitution -------------------------------------------------------------------------

    def subst(self, node: YNode, env: Mapping[str, YNode], subtree: str | None) -> YNode:
        """``node`` with ``$param`` / ``${param}`` replaced from ``env`` (``$$`` is a ``$``)."""
        if isinstance(node, YScalar) and not isinstance(node, (YPlaceholder, YSubst)):
            if isinstance(node.value, str) and "$" in node.value:
                return self.subst_text(node, env, subtree)
            return node
        if isinstance(node, YMap):
            return YMap([(k, self.subst(v, env, subtree)) for k, v in node.items], node.mark)
        if isinstance(node, YSeq):
            return YSeq([self.subst(v, env, subtree) for v in node.items], node.mark)
        return node

    def subst_text(self, node: YScalar, env, subtree) -> YNode:
        text = node.value
        where = f"subtree '{subtree}'" if subtree else "the main tree"
        whole = _WHOLE_REF.match(text)
        if whole:
            pname = whole.group(1) or whole.group(2)
            if pname in env:
                return env[pname]
            self.unknown_param(node, pname, env, subtree)
            return YRefused(node.mark)
        out = []
        pos = 0
        marks = []
        placeholder = False
        for m in _REF.finditer(text):
            between = text[pos:m.start()]
            if "$" in between:
                break
            out.append(between)
            pos = m.end()
            if m.group(1):
                out.append("$")
                continue
            pname = m.group(2)
            if m.group(3):
                self.problems.add(node, f"'${m.group(3)}' inside a text: write '${{{m.group(3)}}}' "
                                        f"(or '$$' for a dollar sign)")
                return YRefused(node.mark)
            if pname not in env:
                self.unknown_param(node, pname, env, subtree)
                return YRefused(node.mark)
            arg = env[pname]
            if isinstance(arg, YPlaceholder):
                placeholder = True
                continue
            if not isinstance(arg, YScalar):
                self.problems.add(arg, f"argument '{pname}' is used inside the text "
                                       f"'{text}' in {where}, so it must be a plain value, "
                                       f"got {arg.describe()}")
                return YRefused(node.mark)
            out.append(arg.text if not isinstance(arg.value, str) else arg.value)
            marks.append(arg.mark)
        rest = text[pos:]
        if "$" in rest:
            self.problems.add(node, f"a '$' in {describe_value(text)} starts a subtree parameter: "
                                    f"write ${{name}}, or '$$' for a dollar sign")
            return YRefused(node.mark)
        out.append(rest)
        if placeholder:
            return YPlaceholder(node.mark)
        value = "".join(out)
        if not marks:
            return YScalar(value, value, node.mark, quoted=True)
        mark = marks[0] if len(marks) == 1 else node.mark
        origin = f"from '{text}' in {where} at {node.mark}"
        return YSubst(value, value, mark, origin)

    def unknown_param(self, node, pname, env, subtree):
        if subtree is None:
            self.problems.add(node, f"'${pname}' names a subtree parameter, but this is not inside "
                                    f"a subtree (write '$$' for a dollar sign)")
        else:
            self.problems.add(node, f"unknown parameter '${pname}' in subtree '{subtree}'"
                                    f"{suggest(pname, env)}; its parameters: {one_of(env)}")

    # -- nodes ---------------------------------------------------------------------------------

    def node(self, y: YNode, path: str, depth: int, calls: tuple[str, ...]):
        if isinstance(y, YPlaceholder):
            return PLACEHOLDER
        if isinstance(y, YRefused) or y is None:
            return None
        self.count += 1
        if self.count > MAX_TREE_NODES:
            self.problems.add(y, f"the tree expands to more than {MAX_TREE_NODES} nodes")
            raise _TooBig()
        if depth > MAX_TREE_DEPTH:
            self.problems.add(y, f"the tree nests deeper than {MAX_TREE_DEPTH} nodes")
            raise _TooBig()
        if not isinstance(y, YMap) or len(y) == 0:
            shown = "an empty mapping" if isinstance(y, YMap) else y.describe()
            self.problems.add(y, f"expected a node: a mapping with one key, its type (such as "
                                 f"'pick: {{object: vial_a_pick}}'), got {shown}")
            return None
        key, value = y.items[0]
        tname = key_text(key)
        for extra, _ in y.items[1:]:
            extra_name = key_text(extra)
            t0 = registry.node_type(tname)
            hint = ""
            if t0 is not None and extra_name in t0.param_names:
                hint = f"; put '{extra_name}' inside {tname}'s mapping (indent it under '{tname}')"
            self.problems.add(extra, f"a node has one key, its type ('{tname}'); "
                                     f"'{extra_name}' is a second key{hint}")
        t = registry.node_type(tname)
        if t is None:
            if tname in self.defs:
                return self.call(self.defs[tname], key, value, path, depth, calls)
            if self.failed_plugins:  # its type may be one of theirs: say that, not a guess at a built-in
                named = ", ".join(f"'{m}' (line {line})" for m, line in self.failed_plugins)
                self.problems.add(key, f"unknown node type '{tname}': the plugin{'s' * (len(self.failed_plugins) > 1)} "
                                       f"{named} could not be imported, and its types may be among them")
                return None
            known = registry.type_names() + list(self.defs)
            self.problems.add(key, f"unknown node type '{tname}'{suggest(tname, known)}")
            return None
        return self.builtin(t, key, value, path, depth, calls)

    def param_items(self, t: NodeType, key: YScalar, value: YNode):
        """The node's parameters as {name: (key node or None, value node)}, or None."""
        if isinstance(value, YMap):
            return {key_text(k): (k, v) for k, v in value.items}
        if isinstance(value, YScalar) and value.value is None and not value.quoted:
            return {}
        if isinstance(value, YPlaceholder):
            return None
        if isinstance(value, YSeq):
            if t.param("children") is not None:
                return {"children": (None, value)}
            self.problems.add(value, f"{t.name} takes a mapping of parameters, got a list")
            return None
        if isinstance(value, YScalar) and t.shorthand and t.shorthand != "children":
            return {t.shorthand: (None, value)}
        if isinstance(value, YRefused):
            return None
        example = t.example.strip().splitlines()[0] if t.example else t.name
        self.problems.add(value, f"{t.name} takes a mapping of parameters such as "
                                 f"'{example}', got {value.describe()}")
        return None

    def builtin(self, t: NodeType, key: YScalar, value: YNode, path: str, depth: int,
                calls: tuple[str, ...]):
        items = self.param_items(t, key, value)
        if items is None:
            return None
        allowed = t.param_names
        for pname, (k, _) in items.items():
            if pname not in allowed:
                self.problems.add(k or key, f"unknown key '{pname}' in {t.name}"
                                            f"{suggest(pname, allowed)}; {t.name} takes: "
                                            f"{', '.join(allowed)}")
        for p in t.params:
            if p.required and p.name not in items:
                self.problems.add(key, f"{t.name} is missing '{p.name}' ({_expected(p)})")
        for group in t.one_of:
            given = [g for g in group if g in items]
            if not given:
                self.problems.add(key, f"{t.name} needs one of: {', '.join(group)}")
            elif len(given) > 1:
                k = items[given[1]][0] or key
                self.problems.add(k, f"give either {' or '.join(repr(g) for g in given)} to "
                                     f"{t.name}, not both")
        for pname, needs in t.only_with:
            if pname in items and needs not in items:
                self.problems.add(items[pname][0] or key, f"'{pname}' of {t.name} goes with "
                                                          f"'{needs}'")
        label = None
        if LABEL in items:
            lv = self.read_scalar_param(lambda n: self.r.string(n, f"{t.name} label"),
                                        items[LABEL][1])
            label = lv if isinstance(lv, str) else None
        params: dict[str, Any] = {}
        children: list = []
        ok = True
        for p in t.params:
            if p.name not in items:
                params[p.name] = p.default
                continue
            v = items[p.name][1]
            if p.type == "children":
                kids = self.children(t, v, path, depth, calls)
                if kids is None:
                    ok = False
                else:
                    children.extend(kids)
                continue
            if p.type == "child":
                kid = self.node(v, f"{path}/{t.name}", depth + 1, calls)
                if kid is None:
                    ok = False
                children.append(kid)
                continue
            if p.type == "condition":
                cond = self.node(v, f"{path}/{p.name}", depth + 1, calls)
                if cond is None:
                    ok = False
                elif cond is not PLACEHOLDER:
                    self.conditions_only(cond, t, p)
                params[p.name] = cond
                continue
            value_ = self.read_param(t, p, v)
            if value_ is INVALID:
                ok = False
            params[p.name] = value_
        if not ok:
            return None
        self.fill_from_lab(t, key, params, items)
        for small, large in t.ordered:
            a, b = params.get(small), params.get(large)
            if isinstance(a, float) and isinstance(b, float) and a > b:
                self.problems.add(items[small][0] if small in items and items[small][0] else key,
                                  f"'{small}' of {t.name} ({a:g}) is more than '{large}' ({b:g})")
        if any(v is PLACEHOLDER for v in params.values()) or any(
                c is PLACEHOLDER for c in children):
            children = [c for c in children if c is not PLACEHOLDER]
        return NodeSpec(type=t.name, kind=t.kind, params=params, children=tuple(children),
                        name=label or self.display_name(t, key, params), path=path, source=key.mark,
                        label=label)

    def display_name(self, t: NodeType, key: YScalar, params: Mapping[str, Any]) -> str:
        """The node's name from its type's ``describe`` (a user's may raise, or give no text: a problem of
        the node, and the type's name stands in)."""
        try:
            name = t.display_name(params)
        except Exception as exc:  # noqa: BLE001 - a plugin's describe: whatever it raised, located
            self.problems.add(key, f"{t.name}: its node type's describe failed: {type(exc).__name__}: {exc}")
            return t.name
        if not isinstance(name, str):
            self.problems.add(key, f"{t.name}: its node type's describe gave {name!r}, not a text")
            return t.name
        return name

    def children(self, t, v, path, depth, calls):
        if isinstance(v, YPlaceholder):
            return []
        seq = self.r.sequence(v, f"{t.name} children")
        if seq is INVALID:
            return None
        if len(seq) == 0:
            self.problems.add(seq, f"{t.name} has no children; give a list of nodes")
            return None
        out = []
        ok = True
        for i, item in enumerate(seq.items):
            kid = self.node(item, f"{path}/{i}", depth + 1, calls)
            if kid is None:
                ok = False
            elif kid is not PLACEHOLDER:
                out.append(kid)
        return out if ok else None

    def conditions_only(self, spec: NodeSpec, t: NodeType, p: Param) -> None:
        for n in spec.walk():
            if n.kind in ("action", "skill"):
                self.problems.add(n.source, f"'{p.name}' of {t.name} takes conditions (such as "
                                            f"elapsed or ph_at_least), but '{n.type}' is "
                                            f"{'a skill' if n.kind == 'skill' else 'an action'}")
                return

    def read_scalar_param(self, read, v: YNode):
        if isinstance(v, YPlaceholder):
            return PLACEHOLDER
        if isinstance(v, YSubst):
            inner = Problems()
            saved = self.problems
            self.problems = self.r.problems = inner
            try:
                value = read(v)
            finally:
                self.problems = self.r.problems = saved
            for prob in inner:
                self.problems.add(prob.mark, f"{prob.message} ({v.origin})")
            return value
        return read(v)

    def read_param(self, t: NodeType, p: Param, v: YNode):
        what = f"{t.name} {p.name}"
        r = self.r

        def read(node):
            typ = p.type
            if typ in registry.NAME_TYPES:
                return self.lab_name(node, what, typ, p)
            if typ == "skill":
                name = r.name(node, what)
                if name is not INVALID:
                    self.check_skill(node, name)
                return name
            if typ in registry.QUANTITY_TYPES:
                return r.quantity(node, what, typ, minimum=p.minimum, maximum=p.maximum, positive=p.positive)
            if typ == "ph":
                return r.ph(node, what)
            if typ == "number":
                return r.number(node, what, minimum=p.minimum, maximum=p.maximum, positive=p.positive)
            if typ == "int":
                return r.integer(node, what, minimum=None if p.minimum is None else int(p.minimum),
                                 maximum=None if p.maximum is None else int(p.maximum))
            if typ == "bool":
                return r.boolean(node, what)
            if typ == "string":
                return r.string(node, what)
            if typ == "name":
                return r.name(node, what)
            if typ == "choice":
                return r.choice(node, what, p.choices)
            if typ == "switch":
                return self.switch(node, what)
            raise AssertionError(f"unhandled parameter type {typ}")

        return self.read_scalar_param(read, v)

    def switch(self, node, what):
        if isinstance(node, YRefused):
            return INVALID
        if isinstance(node, YScalar):
            if isinstance(node.value, bool):
                return node.value
            if isinstance(node.value, str) and node.value.lower() in ("on", "off"):
                return node.value.lower() == "on"
        self.problems.add(node, f"{what} must be on or off, got {node.describe()}")
        return INVALID

    def lab_name(self, node, what, kind, p: Param):
        name = self.r.name(node, what)
        if name is INVALID or self.lab is None:
            return name
        names = self.lab.names(kind)
        if name not in names:
            kind_words = {"object": "object", "reagent": "dispenser for reagent",
                          "relay": "relay", "probe": "probe", "camera": "camera",
                          "vial": "vial"}[kind]
            has = f"; the lab has: {one_of(names)}" if len(names) <= 12 else ""
            self.problems.add(node, f"{what}: no {kind_words} '{name}' in the lab "
                                    f"'{self.lab.name}'{suggest(name, names)}{has}")
            return INVALID
        if kind == "probe" and p.probe_kind and self.lab.probes[name].kind != p.probe_kind:
            self.problems.add(node, f"{what}: probe '{name}' measures "
                                    f"{_kind_words(self.lab.probes[name].kind)}, not "
                                    f"{_kind_words(p.probe_kind)}")
            return INVALID
        return name

    def check_skill(self, node, name) -> bool:
        if self.skills is not None and name not in self.skills:
            self.problems.add(node, f"no skill '{name}' in the skill library"
                                    f"{suggest(name, self.skills)}; it has: {one_of(self.skills)}")
            return False
        return True

    def fill_from_lab(self, t: NodeType, key: YScalar, params: dict, items) -> None:
        for p in t.params:
            if p.name in items or p.default_from is None:
                continue
            if p.default_from == "node-type":
                params[p.name] = t.name
                self.check_skill(key, t.name)
            elif self.lab is None:
                continue
            elif p.default_from == "reagent-spout":  # the spout of the reagent's dispenser
                reagent = params.get("reagent")
                if isinstance(reagent, str) and reagent in self.lab.dispensers:
                    params[p.name] = self.lab.dispensers[reagent].at
            elif p.default_from == "lab-camera":
                if self.lab.camera is None:
                    self.problems.add(key, f"{t.name} needs a camera, and the lab "
                                           f"'{self.lab.name}' has none")
                else:
                    params[p.name] = self.lab.camera.name
            elif p.default_from == "lab-probe":
                assert p.probe_kind is not None, "a 'lab-probe' default names its probe kind (registry)"
                probes = self.lab.probes_of_kind(p.probe_kind)
                words = _kind_words(p.probe_kind)
                if len(probes) == 1:
                    params[p.name] = probes[0].name
                elif not probes:
                    self.problems.add(key, f"{t.name} needs a {words} probe, and the lab "
                                           f"'{self.lab.name}' has none")
                else:
                    self.problems.add(key, f"the lab has several {words} probes "
                                           f"({', '.join(pr.name for pr in probes)}); name one "
                                           f"with 'probe:'")

    # -- subtree calls ------------------------------------------------------------------------

    def call(self, d: _Def, key: YScalar, value: YNode, path: str, depth: int,
             calls: tuple[str, ...]):
        name = d.info.name
        if name in calls:
            chain = " -> ".join(calls + (name,))
            self.problems.add(key, f"subtree '{name}' calls itself ({chain}); recursion is not "
                                   f"allowed")
            return None
        if isinstance(value, YPlaceholder):
            return PLACEHOLDER
        if isinstance(value, YMap):
            args = {key_text(k): (k, v) for k, v in value.items}
        elif isinstance(value, YScalar) and value.value is None and not value.quoted:
            args = {}
        elif isinstance(value, YRefused):
            return None
        else:
            shown = ", ".join(f"{p}: ..." for p in d.info.params)
            self.problems.add(value, f"the arguments of subtree '{name}' are a mapping such as "
                                     f"{{{shown}}}, got {value.describe()}")
            return None
        allowed = d.info.params + (LABEL,)
        ok = True
        for aname, (k, _) in args.items():
            if aname not in allowed:
                self.problems.add(k, f"unknown argument '{aname}' for subtree '{name}'"
                                     f"{suggest(aname, allowed)}; its parameters: "
                                     f"{one_of(d.info.params)}")
        for pname in d.info.params:
            if pname not in args and pname not in d.defaults:
                self.problems.add(key, f"subtree '{name}' is missing argument '{pname}'")
                ok = False
        label = None
        if LABEL in args:
            lv = self.r.string(args[LABEL][1], f"{name} label")
            label = lv if isinstance(lv, str) else None
        if not ok or d.body is None:
            return None
        env = {p: args[p][1] if p in args else d.defaults[p] for p in d.info.params}
        body = self.subst(d.body, env, name)
        spec = self.node(body, path, depth, calls + (name,))
        if spec is None or spec is PLACEHOLDER:
            return spec
        shown_args = ", ".join(f"{p}={_short(env[p])}" for p in d.info.params)
        return dataclasses.replace(spec, subtree=name, call_site=key.mark,
                                   label=label or spec.label,
                                   name=label or f"{name}({shown_args})")


# --------------------------------------------------------------------------------------------
# Helpers


def _kind_words(kind: str | None) -> str:
    return "pH" if kind == "ph" else (kind or "")


def _expected(p: Param) -> str:
    if p.type in registry.QUANTITY_TYPES:
        return f"a {p.type} such as '{example_for(p.type)}'"
    if p.type in registry.NAME_TYPES:
        return f"the name of a{'n' if p.type[0] in 'aeiou' else ''} {p.type} of the lab"
    return {"ph": "a pH, a bare number such as 12", "int": "a whole number",
            "number": "a number", "bool": "true or false", "switch": "on or off",
            "condition": "a condition node", "child": "a node", "children": "a list of nodes",
            "skill": "a skill name", "name": "a name", "string": "a text",
            "choice": "one of: " + ", ".join(p.choices)}.get(p.type, p.type)


def _short(node: YNode) -> str:
    if isinstance(node, YScalar):
        return node.text if not isinstance(node.value, str) else node.value
    return "..."


def _plain(node: YNode):
    from bt_lab.config.located import to_plain
    try:
        return to_plain(node)
    except TypeError:
        return None


def format_tree(node: NodeSpec, indent: str = "") -> str:
    """An indented outline of a tree, one node a line (for ``describe`` commands and docs)."""
    lines = [f"{indent}{node.name}  [{node.type}]  {node.path}"]
    for value in node.params.values():
        if isinstance(value, NodeSpec):
            lines.append(format_tree(value, indent + "    ? "))
    for child in node.children:
        lines.append(format_tree(child, indent + "    "))
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# Schema and command-line entry points


def protocol_schema(lab: Lab | None = None, skills=None) -> dict:
    """A JSON Schema (draft 2020-12) of protocol files, generated from the registry. With a lab
    (and skills), name parameters are listed as enums for editor completion."""
    from bt_lab.tree.schema import protocol_schema as build
    return build(lab=lab, skills=skills)


def validate_command(files: Sequence[str], lab: str | None = None, include_paths: Sequence[str] = (),
                     skills: str | None = None, stdout=None, stderr=None, more_checks=None) -> int:
    """``bt-lab validate FILE... [--lab LAB]`` (its arguments parsed by ``bt_lab.cli``): exit 0 when valid,
    2 when not; each problem on stderr as ``path:line:col: message``; never a traceback.
    ``more_checks(files, lab_path, stderr)`` (from a higher layer: the chemistry pre-flight) gives more
    problems once the files load."""
    stdout = stdout or sys.stdout
    stderr = stderr or sys.stderr
    files = list(files)
    add_include_paths(include_paths)
    try:
        from bt_lab.learning.library import SkillLibrary

        problems = validate_files(files, lab, skills=SkillLibrary(skills).names() or None)
        if not problems and more_checks is not None:
            problems = list(more_checks(files, lab, stderr))
    except Exception as e:  # last resort: validate_files already guards each file
        problems = [Problem(files[0], 1, 1, f"internal error: {type(e).__name__}: {e}")]
    for p in problems:
        print(str(p), file=stderr)
    if problems:
        return 2
    n = len(files)
    print(f"valid: {n} file{'s' if n != 1 else ''}"
          + (f" (checked against {lab})" if lab else ""), file=stdout)
    return 0


def schema_command(lab: str | None = None, stdout=None, stderr=None) -> int:
    """``bt-lab schema [--lab LAB]``: print the protocol JSON Schema on stdout (2 on a bad lab file)."""
    stdout = stdout or sys.stdout
    stderr = stderr or sys.stderr
    lab_model = None
    if lab:
        problems = Problems()
        try:
            lab_model = read_lab(lab, problems)
        except Exception as e:
            problems.add(Mark(lab), f"internal error: {type(e).__name__}: {e}")
        if problems:
            for p in problems.sorted():
                print(str(p), file=stderr)
            return 2
    from bt_lab.tree.plugins import entry_point_failures

    failures = entry_point_failures()  # the node types of installed distributions are in the schema too
    if failures:  # a schema without a broken distribution's types would call its protocols wrong: say so
        for failure in failures:
            print(f"bt-lab schema: {failure}", file=stderr)
        return 2
    print(json.dumps(protocol_schema(lab_model), indent=2), file=stdout)
    return 0


__all__ = ["NodeSpec", "Protocol", "SubtreeDef", "load_protocol", "loads_protocol",
           "read_protocol", "validate_files", "protocol_schema", "validate_command", "schema_command",
           "format_tree", "file_kind", "ConfigError"]
