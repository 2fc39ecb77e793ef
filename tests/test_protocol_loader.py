"""Protocol loading: the shipped trees, the bad-file corpus, subtrees, includes, CLI, schema."""

import dataclasses
import glob
import io
import json
import os
import re
import textwrap

import pytest

from bt_lab.cli import main as cli_main
from bt_lab.config.lab import load_lab
from bt_lab.config.located import ConfigError
from bt_lab.tree import registry
from bt_lab.tree.loader import (
    NodeSpec,
    load_protocol,
    loads_protocol,
    protocol_schema,
    schema_command,
    validate_command,
    validate_files,
)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIM_LAB = os.path.join(ROOT, "devices", "sim_lab.yaml")
BAD = os.path.join(ROOT, "tests", "data", "bad")
TREES = sorted(glob.glob(os.path.join(ROOT, "trees", "*.yaml")))
SKILLS = {"pick", "place", "pour", "predispense", "postdispense", "stirrer",
          "stirrer_magnetite", "view"}


@pytest.fixture(scope="module")
def lab():
    return load_lab(SIM_LAB)


def tree(body: str, lab=None, **kw):
    body = textwrap.dedent(body).strip("\n") + "\n"
    return loads_protocol("tree:\n" + textwrap.indent(body, "  "), "p.yaml",
                          lab=lab, **kw)


def problems(body: str, lab=None, **kw):
    with pytest.raises(ConfigError) as e:
        tree(body, lab=lab, **kw)
    return e.value.problems


# -- the shipped trees ----------------------------------------------------------------------


def test_the_three_paper_trees_are_shipped():
    assert {os.path.basename(p) for p in TREES} >= {
        "pick_pour_place.yaml", "gold_nanoparticles.yaml", "magnetite.yaml"}


@pytest.mark.parametrize("path", TREES, ids=os.path.basename)
def test_shipped_trees_validate_against_the_shipped_lab(path, lab):
    protocol = load_protocol(path, lab=lab, skills=SKILLS)
    assert isinstance(protocol.root, NodeSpec) and protocol.root.path == "root"
    assert validate_files([path], SIM_LAB, skills=SKILLS) == []


def test_pick_pour_place_is_three_skills(lab):
    p = load_protocol(os.path.join(ROOT, "trees", "pick_pour_place.yaml"), lab=lab)
    assert [(n.type, n.params["object"]) for n in p.root.children] == [
        ("pick", "beaker_pick"), ("pour", "flask"), ("place", "beaker_pick")]


def test_gold_follows_the_paper(lab):
    p = load_protocol(os.path.join(ROOT, "trees", "gold_nanoparticles.yaml"), lab=lab,
                      skills=SKILLS)
    leaves = [n for n in p.walk() if not n.children and n.kind != "condition"]
    dispensed = [(n.params["reagent"], n.params["volume"]) for n in leaves
                 if n.type == "dispense"]
    assert dispensed == [("KAuCl4", 4.0), ("T-80", 10.0)] * 2
    waits = [n.params["until"].params["at_least"] for n in leaves if n.type == "wait"]
    assert waits == [3600.0, 3 * 3600.0, 5 * 3600.0]
    captures = [n.params["vial"] for n in leaves if n.type == "capture"]
    assert captures == ["vial_a", "vial_b"] * 3
    assert all(n.params["camera"] == "wrist" for n in leaves if n.type == "capture")
    # lid regrasp: cpick -> cplacei -> cplacei -> cplace
    lid_a = p.find("root/1")
    assert lid_a.subtree == "cover_vial"
    assert [(n.type, n.params["object"]) for n in lid_a.children] == [
        ("pick", "lid_a_pick"), ("place", "lid_a_regrasp"), ("pick", "lid_a_regrasp"),
        ("place", "lid_a_on_vial")]
    inspect = p.find("root/6/1")
    assert inspect.subtree == "inspect_vial" and inspect.name == "inspect_vial(vial=vial_a, lid=lid_a)"
    assert [n.type for n in inspect.children] == ["pick", "place", "pick", "view", "capture",
                                                  "place"]
    assert p.find("root/6/1/3").params["object"] == "vial_a_stand"
    # the stir plate's power, then its knob (the stirrer skill), and the power off at the end
    assert p.find("root/4").type == "relay" and p.find("root/4").params == {"name": "stir_plate", "state": True}
    assert p.find("root/5").type == "stirrer" and p.find("root/5").params["skill"] == "stirrer"
    assert p.find("root/9").type == "relay" and p.find("root/9").params["state"] is False
    assert p.find("root/2/0").params["object"] == "vial_b_pick"
    assert p.find("root/2/1").params == {"reagent": "KAuCl4", "object": "kaucl4_dispenser",
                                         "skill": "predispense"}


def test_magnetite_follows_the_paper(lab):
    p = load_protocol(os.path.join(ROOT, "trees", "magnetite.yaml"), lab=lab, skills=SKILLS)
    kids = p.root.children
    assert [k.type for k in kids[:6]] == ["pick", "predispense", "dispense", "postdispense",
                                          "pour", "place"]
    assert kids[2].params == {"reagent": "FeSO4", "volume": 100.0}
    assert kids[0].params["object"] == kids[5].params["object"] == "beaker_pick"
    stirrer = next(k for k in kids if k.type == "stirrer")
    assert stirrer.params["skill"] == "stirrer_magnetite"
    heat = next(k for k in kids if k.type == "timeout")
    cond = heat.children[0].params["until"]
    assert (cond.type, cond.params["value"], cond.params["probe"]) == (
        "temperature_at_least", 45.0, "thermometer")
    titration = next(k for k in kids if k.type == "repeat")
    assert titration.params["until"].type == "ph_at_least"
    assert titration.params["until"].params["value"] == 12.0
    body = titration.children[0]
    assert body.path == titration.path + "/repeat"
    assert body.children[0].params == {"reagent": "NaOH", "volume": 4.0}
    assert body.children[2].type == "retry" and body.children[2].children[0].type == "measure"
    assert [(k.params["name"], k.params["state"]) for k in kids[-2:]] == [
        ("heater", False), ("stir_plate", False)]


# -- the bad corpus -------------------------------------------------------------------------

EXPECT = re.compile(r"#\s*expect:\s*(?:(?P<file>[^\s:]+):)?(?P<line>\d+):(?P<col>\d+)\s+"
                    r"(?P<message>.*)$")


def expectations(path):
    sidecar = path + ".expect"
    if os.path.exists(sidecar):
        lines = ["# expect: " + line for line in open(sidecar, encoding="utf-8")]
    else:
        lines = open(path, encoding="utf-8").read().splitlines()
    out = set()
    for line in lines:
        m = EXPECT.match(line.strip())
        if m:
            target = os.path.normpath(os.path.join(BAD, m["file"])) if m["file"] else path
            out.add((target, int(m["line"]), int(m["col"]), m["message"].strip()))
    return out


BAD_FILES = sorted(glob.glob(os.path.join(BAD, "*.yaml")))


def test_the_corpus_covers_the_issue():
    names = {os.path.basename(p) for p in BAD_FILES}
    for needed in ("syntax_error", "unknown_node_type", "unknown_keys", "missing_params",
                   "ill_typed", "wrong_units", "negative_volume", "unknown_names",
                   "unsafe_tags", "empty", "binary", "deep_nesting", "billion_laughs",
                   "include_missing", "include_cycle", "subtree_errors", "lab_errors"):
        assert needed + ".yaml" in names
    assert all(expectations(p) for p in BAD_FILES), "every bad file states what it expects"


@pytest.mark.parametrize("path", BAD_FILES, ids=os.path.basename)
def test_bad_file_reports_exactly_the_expected_places(path):
    expected = expectations(path)
    found = validate_files([path], SIM_LAB, skills=SKILLS)
    assert found, "a bad file must not validate"
    assert not any("internal error" in p.message for p in found)
    got = {(os.path.normpath(p.path), p.line, p.col) for p in found}
    assert got == {(f, line, col) for f, line, col, _ in expected}
    for f, line, col, message in expected:
        here = [_without_paths(p.message) for p in found
                if (os.path.normpath(p.path), p.line, p.col) == (f, line, col)]
        assert any(message in m for m in here), (line, col, message, here)


def _without_paths(message):
    """Messages name files by the path given; the corpus states them relative to the repo."""
    message = re.sub(r" at \S+:\d+:\d+\)$", ")", message)
    return message.replace(ROOT + os.sep, "")


def test_unsafe_tags_never_run(tmp_path):
    target = "/tmp/bt-lab-pwned"
    if os.path.exists(target):
        os.remove(target)
    validate_files([os.path.join(BAD, "unsafe_tags.yaml")])
    assert not os.path.exists(target)


# -- nodes, parameters, units ----------------------------------------------------------------


def test_params_are_converted_and_defaults_filled(lab):
    p = tree("""
        sequence:
          - dispense: {reagent: NaOH, volume: 0.5 L}
          - wait: 2 min
          - timeout: {duration: 1 h, do: {wait: {until: {temperature_at_least: 318.15 K}}}}
          - ph_below: 7
          - capture: {name: photo}
          - relay: {name: heater, state: true}
    """, lab=lab)
    kids = p.root.children
    assert kids[0].params["volume"] == 500.0
    assert kids[1].params == {"duration": 120.0, "until": None}
    cond = kids[2].children[0].params["until"]
    assert cond.params == {"value": pytest.approx(45.0), "probe": "thermometer"}
    assert kids[3].params == {"value": 7.0, "probe": "ph"}
    assert kids[4].params == {"camera": "wrist", "name": "photo", "vial": None}
    assert kids[5].params["state"] is True
    assert p.root.params == {"memory": True}


def test_without_a_lab_names_are_not_checked_and_lab_defaults_stay_empty():
    p = tree("""
        sequence:
          - pick: {object: anything}
          - ph_at_least: 12
          - predispense: {reagent: Whatever}
    """)
    kids = p.root.children
    assert kids[0].params == {"object": "anything", "skill": "pick"}
    assert kids[1].params == {"value": 12.0, "probe": None}
    assert kids[2].params == {"reagent": "Whatever", "object": None, "skill": "predispense"}


def test_every_registered_example_loads_against_the_sim_lab(lab):
    for t in registry.REGISTRY.values():
        p = tree(t.example, lab=lab, skills=SKILLS)
        assert p.root.type == t.name and p.root.kind == t.kind


def test_aliases_resolve_to_the_canonical_type():
    p = tree("""
        fallback:
          - color_changed: {vial: v, delta_e: 5}
          - wait: 1 s
    """)
    assert p.root.type == "selector" and p.root.children[0].type == "colour_changed"


def test_tree_paths_are_stable_names():
    p = tree("""
        sequence:
          - repeat:
              times: 2
              do:
                sequence:
                  - wait: 1 s
                  - guard: {while: {elapsed: 0 s}, do: {wait: 2 s}}
    """)
    paths = [n.path for n in p.walk()]
    assert paths == ["root", "root/0", "root/0/repeat", "root/0/repeat/0", "root/0/repeat/1",
                     "root/0/repeat/1/while", "root/0/repeat/1/guard"]
    assert len(set(paths)) == len(paths)


def test_source_locations_point_at_the_type_key():
    p = tree("""
        sequence:
          - wait: 1 s
          - wait: 2 s
    """)
    assert [(c.source.line, c.source.col) for c in p.root.children] == [(3, 7), (4, 7)]


def test_labels_name_nodes():
    p = tree("sequence: {label: prepare, children: [{wait: {duration: 1 s, label: rest}}]}")
    assert p.root.name == "prepare" and p.root.label == "prepare"
    assert p.root.children[0].name == "rest"


def test_all_problems_are_reported_at_once():
    found = problems("""
        sequence:
          - wait: 1 mL
          - dispense: {reagent: NaOH, volume: -1 mL}
          - pick: {}
    """)
    assert [(p.line, p.col) for p in found] == [(3, 13), (4, 41), (5, 7)]


def test_skills_are_checked_when_known():
    found = problems("stirrer: {object: stir_plate, skill: stirrer_fast}", skills=SKILLS)
    assert "no skill 'stirrer_fast'" in found[0].message
    found = problems("pour: {object: flask}", skills={"pick": ("object",)})
    assert "no skill 'pour'" in found[0].message


def test_conditions_accept_only_conditions():
    tree("repeat: {until: {selector: [{ph_at_least: 12}, {elapsed: 2 h}]}, do: {wait: 1 s}}")
    found = problems("guard: {while: {sequence: [{pick: {object: x}}]}, do: {wait: 1 s}}")
    assert "'pick' is a skill" in found[0].message


def test_probe_defaults_need_exactly_one_probe_of_the_kind(lab):
    second = dataclasses.replace(lab.probes["ph"], name="ph2")
    two = dataclasses.replace(lab, probes={**lab.probes, "ph2": second})
    found = problems("ph_at_least: 12", lab=two)
    assert "several pH probes (ph, ph2)" in found[0].message


# -- subtrees and includes -----------------------------------------------------------------


def test_subtree_arguments_whole_values_and_templates(lab):
    p = loads_protocol(textwrap.dedent("""
        subtrees:
          add:
            params: {reagent: null, volume: 4 mL}
            do:
              sequence:
                - dispense: {reagent: $reagent, volume: $volume}
                - capture: {name: "after_${reagent}", label: "costs $$5"}
        tree:
          sequence:
            - add: {reagent: NaOH}
            - add: {reagent: FeSO4, volume: 100 mL, label: the iron}
    """), "p.yaml", lab=lab)
    first, second = p.root.children
    assert first.children[0].params == {"reagent": "NaOH", "volume": 4.0}
    assert second.children[0].params == {"reagent": "FeSO4", "volume": 100.0}
    assert second.name == "the iron" and first.name == "add(reagent=NaOH, volume=4 mL)"
    assert first.children[1].params["name"] == "after_NaOH"
    assert first.children[1].name == "costs $5"
    assert p.subtrees["add"].params == ("reagent", "volume")
    assert p.subtrees["add"].defaults == {"volume": "4 mL"}


def test_subtree_errors_are_located_at_the_call_site(lab):
    text = textwrap.dedent("""
        subtrees:
          fill:
            params: [vial]
            do: {pick: {object: "${vial}_pick"}}
        tree:
          fill: {vial: vial_z}
    """)
    with pytest.raises(ConfigError) as e:
        loads_protocol(text, "p.yaml", lab=lab)
    (prob,) = e.value.problems
    assert (prob.line, prob.col) == (7, 16)
    assert "no object 'vial_z_pick'" in prob.message and "from '${vial}_pick'" in prob.message


def test_subtree_passing_a_node(lab):
    p = loads_protocol(textwrap.dedent("""
        subtrees:
          twice:
            params: [step]
            do: {repeat: {times: 2, do: $step}}
        tree:
          twice: {step: {wait: 5 s}}
    """), "p.yaml")
    assert p.root.type == "repeat" and p.root.children[0].params["duration"] == 5.0


def test_unused_subtrees_are_checked_too():
    text = textwrap.dedent("""
        subtrees:
          never_used:
            do: {wiat: 1 s}
        tree:
          wait: 1 s
    """)
    with pytest.raises(ConfigError, match="unknown node type 'wiat'"):
        loads_protocol(text, "p.yaml")


def test_expansion_is_bounded():
    lines = ["subtrees:", "  s0:", "    do: {wait: 1 s}"]
    for i in range(1, 20):
        lines += [f"  s{i}:", f"    do: {{sequence: [{{s{i-1}: {{}}}}, {{s{i-1}: {{}}}}]}}"]
    lines += ["tree:", "  s19: {}"]
    with pytest.raises(ConfigError, match="expands to more than"):
        loads_protocol("\n".join(lines) + "\n", "p.yaml")


def test_includes_share_subtrees_relative_to_the_including_file(tmp_path, lab):
    (tmp_path / "lib").mkdir()
    (tmp_path / "lib" / "common.yaml").write_text(textwrap.dedent("""
        include: more.yaml
        subtrees:
          rest: {do: {rest_more: {}}}
    """))
    (tmp_path / "lib" / "more.yaml").write_text("subtrees:\n  rest_more: {do: {wait: 1 min}}\n")
    main = tmp_path / "main.yaml"
    main.write_text("include: [lib/common.yaml]\ntree:\n  sequence: [{rest: {}}, {rest: {}}]\n")
    p = load_protocol(str(main), lab=lab)
    assert [c.params["duration"] for c in p.root.children] == [60.0, 60.0]
    assert [os.path.basename(f) for f in p.files] == ["main.yaml", "common.yaml", "more.yaml"]


def test_an_included_file_may_not_have_a_tree(tmp_path):
    (tmp_path / "lib.yaml").write_text("tree: {wait: 1 s}\n")
    main = tmp_path / "main.yaml"
    main.write_text("include: lib.yaml\ntree: {wait: 1 s}\n")
    found = validate_files([str(main)])
    assert [(os.path.basename(p.path), p.line, p.col) for p in found] == [("lib.yaml", 1, 1)]


# -- the command-line entry points ----------------------------------------------------------


def run_validate(argv):
    """``validate_command`` for ``FILE... [--lab LAB]`` (the command's arguments are bt_lab.cli's)."""
    lab = argv[argv.index("--lab") + 1] if "--lab" in argv else None
    files = [a for i, a in enumerate(argv) if a != "--lab" and (i == 0 or argv[i - 1] != "--lab")]
    out, err = io.StringIO(), io.StringIO()
    code = validate_command(files, lab=lab, stdout=out, stderr=err)
    return code, out.getvalue(), err.getvalue()


def test_main_validate_exit_codes_and_stderr_format():
    code, out, err = run_validate(TREES + ["--lab", SIM_LAB])
    assert code == 0 and err == "" and f"valid: {len(TREES)} files" in out
    bad = os.path.join(BAD, "wrong_units.yaml")
    code, out, err = run_validate([bad, "--lab", SIM_LAB])
    assert code == 2 and out == ""
    lines = err.splitlines()
    assert len(lines) == len(expectations(bad))
    for line in lines:
        assert re.match(rf"{re.escape(bad)}:\d+:\d+: \S", line), line
    assert "Traceback" not in err


def test_main_validate_reports_missing_files_and_bad_labs(tmp_path):
    code, _, err = run_validate([str(tmp_path / "nope.yaml")])
    assert code == 2 and err.strip() == f"{tmp_path / 'nope.yaml'}:1:1: file not found: " \
                                        f"'{tmp_path / 'nope.yaml'}'"
    code, _, err = run_validate(TREES[:1] + ["--lab", os.path.join(BAD, "lab_errors.yaml")])
    assert code == 2 and "lab_errors.yaml:" in err


def test_main_validate_checks_lab_files_too():
    code, _, _ = run_validate([SIM_LAB, os.path.join(ROOT, "devices", "real_lab.example.yaml")])
    assert code == 0


def test_main_validate_usage_errors_exit_2(capsys):
    assert cli_main(["validate"]) == 2
    assert "usage" in capsys.readouterr().err


def test_main_validate_turns_internal_errors_into_problems(monkeypatch, tmp_path):
    from bt_lab.tree import loader

    def boom(*a, **k):
        raise RuntimeError("kaput")

    monkeypatch.setattr(loader, "read_protocol", boom)
    code, _, err = run_validate(TREES[:1])
    assert code == 2 and "internal error while checking: RuntimeError: kaput" in err
    assert "Traceback" not in err


# -- the JSON Schema -----------------------------------------------------------------------


def test_schema_is_json_and_names_every_node_type():
    schema = protocol_schema()
    text = json.dumps(schema)
    assert json.loads(text) == schema
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert schema["additionalProperties"] is False
    node_refs = {alt["$ref"] for alt in schema["$defs"]["node"]["oneOf"]}
    for name in registry.type_names():
        assert f"#/$defs/node_{name}" in node_refs
        d = schema["$defs"][f"node_{name}"]
        assert d["required"] == [name] and d["additionalProperties"] is False


def test_schema_refs_all_resolve():
    schema = protocol_schema()
    refs = re.findall(r'"\$ref": "#/\$defs/([^"]+)"', json.dumps(schema))
    assert refs and all(r in schema["$defs"] for r in refs)


def test_schema_parameters_match_the_registry():
    schema = protocol_schema()
    for t in registry.REGISTRY.values():
        forms = schema["$defs"][f"node_{t.name}"]["properties"][t.name]
        params = forms["anyOf"][0] if "anyOf" in forms else forms
        assert set(params["properties"]) == set(t.param_names)
        assert set(params.get("required", [])) == {p.name for p in t.params if p.required}


def test_schema_with_a_lab_lists_its_names(lab):
    schema = protocol_schema(lab)
    obj = schema["$defs"]["node_pick"]["properties"]["pick"]["anyOf"][0]["properties"]["object"]
    assert set(obj["anyOf"][0]["enum"]) == set(lab.objects)


def test_main_schema_prints_json():
    out = io.StringIO()
    assert schema_command(stdout=out) == 0
    assert "node_dispense" in json.loads(out.getvalue())["$defs"]
    err = io.StringIO()
    assert schema_command(lab=os.path.join(BAD, "lab_errors.yaml"), stdout=io.StringIO(), stderr=err) == 2
    assert "lab_errors.yaml:" in err.getvalue()


# -- documentation ----------------------------------------------------------------------------


def test_protocols_doc_has_every_node_type_and_its_examples_load(lab):
    text = open(os.path.join(ROOT, "docs", "protocols.md"), encoding="utf-8").read()
    for name, node in registry.REGISTRY.items():
        assert f"#### `{name}`" in text
        section = text.split(f"#### `{name}`", 1)[1].split("#### ", 1)[0]
        for param in node.params:  # the reference is written from the registry: keep them in step
            assert f"| `{param.name}` |" in section, (name, param.name)
    blocks = re.findall(r"```yaml\n(.*?)```", text, re.S)
    full = [b for b in blocks if b.lstrip().startswith(("subtrees:", "protocol:"))]
    assert full
    for block in full:
        loads_protocol(block, "doc.yaml", lab=lab, skills=SKILLS)


def test_lab_doc_example_loads():
    from bt_lab.config.lab import loads_lab
    text = open(os.path.join(ROOT, "docs", "lab-file.md"), encoding="utf-8").read()
    block = re.search(r"```yaml\n(.*?)```", text, re.S).group(1)
    lab = loads_lab(block, "doc.yaml")
    assert lab.dispensers["FeSO4"].concentration_mm == 450.0
