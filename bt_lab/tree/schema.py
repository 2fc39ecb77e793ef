"""The JSON Schema (draft 2020-12) of protocol files, generated from the node registry.

It serves editor completion and hover documentation; the loader remains the authority (units,
lab names and subtree arguments are checked there, with positions). With a lab, the names of its
objects, reagents, relays, probes, camera and vials are offered as enums.
"""

from __future__ import annotations

from typing import Any

from bt_lab.config.units import example_for
from bt_lab.tree import registry
from bt_lab.tree.registry import LABEL, NodeType, Param

SCHEMA_URI = "https://json-schema.org/draft/2020-12/schema"

_NUMBER = r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?"
QUANTITY_PATTERN = rf"^\s*{_NUMBER}\s*[A-Za-zµμ°%][A-Za-z0-9µμ°%/*^ ._·()\-]*$"
#: a text that uses a subtree parameter: ``$name``, ``${name}``, or one inside a text (``${vial}_pick``),
#: as the loader substitutes them (``loader._REF``); the substituted value is checked when it loads
PARAM_REF_PATTERN = r"\$(\{[A-Za-z_][A-Za-z0-9_]*\}|[A-Za-z_])"
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.+\-]*$"
IDENT_PATTERN = r"^[A-Za-z_][A-Za-z0-9_]*$"


def _ref(name: str) -> dict:
    return {"$ref": f"#/$defs/{name}"}


def _with_param_ref(schema: dict) -> dict:
    """A value schema that also accepts a subtree parameter reference ``$name``."""
    return {"anyOf": [schema, _ref("parameter_reference")]}


def _value_schema(p: Param, lab, skills) -> dict:
    t = p.type
    if t in registry.NAME_TYPES:
        s: dict[str, Any] = {"type": "string", "pattern": NAME_PATTERN}
        if lab is not None:
            names = sorted(lab.names(t))
            if p.probe_kind:
                names = sorted(pr.name for pr in lab.probes_of_kind(p.probe_kind))
            s = {"enum": names} if names else {"type": "string", "pattern": NAME_PATTERN}
        return s
    if t == "skill":
        if skills:
            return {"enum": sorted(skills)}
        return {"type": "string", "pattern": NAME_PATTERN}
    if t in registry.QUANTITY_TYPES:
        return _ref(t)
    if t == "ph":
        return {"type": "number", "minimum": 0, "maximum": 14}
    if t == "number":
        s = {"type": "number"}
        if p.positive:
            s["exclusiveMinimum"] = 0
        elif p.minimum is not None:
            s["minimum"] = p.minimum
        return s
    if t == "int":
        s = {"type": "integer"}
        if p.minimum is not None:
            s["minimum"] = int(p.minimum)
        if p.maximum is not None:
            s["maximum"] = int(p.maximum)
        return s
    if t == "bool":
        return {"type": "boolean"}
    if t == "string":
        return {"type": "string", "minLength": 1}
    if t == "name":
        return {"type": "string", "pattern": NAME_PATTERN}
    if t == "switch":
        return {"anyOf": [{"type": "boolean"}, {"enum": ["on", "off", "On", "Off", "ON", "OFF"]}]}
    if t == "choice":
        return {"enum": list(p.choices)}
    if t == "condition":
        return _ref("node")
    if t == "child":
        return _ref("node")
    if t == "children":
        return {"type": "array", "minItems": 1, "items": _ref("node")}
    raise AssertionError(t)


def _param_schema(p: Param, lab, skills) -> dict:
    s = _value_schema(p, lab, skills)
    if p.type not in ("child", "children", "condition"):
        s = _with_param_ref(s)
    elif p.type != "children":
        s = {"anyOf": [s, _ref("parameter_reference")]}
    s = dict(s)
    doc = p.doc
    if p.unit:
        doc = f"{doc} (for example '{example_for(p.type)}')"
    s["description"] = doc
    if p.default is not None:
        s["default"] = p.default
    return s


def _node_schema(t: NodeType, name: str, lab, skills) -> dict:
    props = {p.name: _param_schema(p, lab, skills) for p in t.params}
    props[LABEL] = {"type": "string", "description": "a text shown in displays and journals"}
    params: dict[str, Any] = {
        "type": "object",
        "properties": props,
        "additionalProperties": False,
    }
    required = [p.name for p in t.params if p.required]
    if required:
        params["required"] = required
    if t.one_of:
        params["allOf"] = [{"oneOf": [{"required": [g]} for g in group]} for group in t.one_of]
    forms: list[dict] = [params]
    if not required and not t.one_of:
        forms.append({"type": "null"})
    if t.shorthand:
        sp = t.param(t.shorthand)
        assert sp is not None, "a shorthand names one of the type's parameters"
        forms.append(_param_schema(sp, lab, skills))
    return {
        "type": "object",
        "description": f"{t.kind}: {t.doc}",
        "properties": {name: {"anyOf": forms} if len(forms) > 1 else forms[0]},
        "required": [name],
        "additionalProperties": False,
    }


def protocol_schema(lab=None, skills=None) -> dict:
    """The JSON Schema of a protocol file (a dict ready for ``json.dumps``)."""
    defs: dict[str, Any] = {}
    alternatives = []
    for t in sorted(registry.REGISTRY.values(), key=lambda t: t.name):
        for name in (t.name,) + t.aliases:
            key = f"node_{name}"
            defs[key] = _node_schema(t, name, lab, skills)
            alternatives.append(_ref(key))
    defs["subtree_call"] = {
        "type": "object",
        "description": "a call of a subtree defined under 'subtrees', with its arguments",
        "minProperties": 1,
        "maxProperties": 1,
        "propertyNames": {"pattern": IDENT_PATTERN, "not": {"enum": registry.type_names()}},
        "additionalProperties": {"type": ["object", "null"]},
    }
    alternatives.append(_ref("subtree_call"))
    defs["node"] = {"description": "a node: a mapping with one key, its type",
                    "oneOf": alternatives}
    defs["parameter_reference"] = {
        "type": "string", "pattern": PARAM_REF_PATTERN,
        "description": "inside a subtree: the value of one of its parameters"}
    for dim, unit in registry.QUANTITY_TYPES.items():
        defs[dim] = {"type": "string", "pattern": QUANTITY_PATTERN,
                     "description": f"a {dim} with its unit, such as '{example_for(dim)}' "
                                    f"(converted to {unit})",
                     "examples": [example_for(dim).split("'")[0]]}
    defs["subtree"] = {
        "type": "object",
        "properties": {
            "params": {"anyOf": [
                {"type": "array", "items": {"type": "string", "pattern": IDENT_PATTERN}},
                {"type": "object", "propertyNames": {"pattern": IDENT_PATTERN}}]},
            "doc": {"type": "string"},
            "do": _ref("node"),
        },
        "required": ["do"],
        "additionalProperties": False,
    }
    return {
        "$schema": SCHEMA_URI,
        "$id": "https://bt-lab.invalid/schemas/protocol.json",
        "title": "bt-lab protocol",
        "description": "A synthesis protocol as a behaviour tree (see docs/protocols.md).",
        "type": "object",
        "properties": {
            "protocol": {"type": "string", "description": "the protocol's name"},
            "description": {"type": "string"},
            "plugins": {"anyOf": [{"type": "string"},
                                  {"type": "array", "items": {"type": "string"}}],
                        "description": "Python modules that register node types of your own"},
            "include": {"anyOf": [{"type": "string"},
                                  {"type": "array", "items": {"type": "string"}}],
                        "description": "files whose subtrees this file uses (relative paths)"},
            "subtrees": {"type": "object", "propertyNames": {"pattern": IDENT_PATTERN},
                         "additionalProperties": _ref("subtree")},
            "tree": _ref("node"),
        },
        "additionalProperties": False,
        "$defs": defs,
    }
