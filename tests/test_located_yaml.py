"""Located YAML loading: positions, the core schema, refused tags, and files that are not YAML."""


import pytest

from bt_lab.config import located
from bt_lab.config.located import (
    ConfigError,
    Mark,
    Problem,
    Problems,
    YMap,
    YRefused,
    YSeq,
    load_yaml,
    loads_yaml,
    to_plain,
)


def load(text, tmp_path=None):
    problems = Problems()
    node = load_yaml("f.yaml", problems, text=text)
    return node, problems.sorted()


def test_every_key_and_value_has_a_one_based_position():
    node = loads_yaml("a: 1\nb:\n  - x\n  - {c: d}\n", "f.yaml")
    assert isinstance(node, YMap)
    assert node.mark == Mark("f.yaml", 1, 1)
    assert node.key_node("b").mark == Mark("f.yaml", 2, 1)
    seq = node.get("b")
    assert isinstance(seq, YSeq)
    assert seq.items[0].mark == Mark("f.yaml", 3, 5)
    inner = seq.items[1]
    assert inner.key_node("c").mark.col == 6 and inner.get("c").mark.col == 9


def test_core_schema_yaml_1_2():
    node = loads_yaml("a: 1\nb: 1.5\nc: true\nd: ~\ne: on\nf: yes\ng: '1'\nh: 0x10\ni: 1e3\n")
    assert to_plain(node) == {"a": 1, "b": 1.5, "c": True, "d": None, "e": "on", "f": "yes",
                              "g": "1", "h": 16, "i": 1000.0}
    assert node.get("g").quoted and not node.get("a").quoted


def test_explicit_core_tags_are_allowed():
    node = loads_yaml("a: !!str 5\nb: !!int '7'\nc: !!float 2\n")
    assert to_plain(node) == {"a": "5", "b": 7, "c": 2.0}


@pytest.mark.parametrize("text, col", [
    ("a: !!python/object/apply:os.system ['echo pwned']\n", 4),
    ("a: !!python/name:os.system\n", 4),
    ("a: !!binary aGVsbG8=\n", 4),
    ("a: !local x\n", 4),
    ("a: !!set {x, y}\n", 4),
])
def test_tags_outside_the_core_schema_are_refused_not_constructed(text, col):
    node, problems = load(text)
    assert len(problems) == 1
    assert (problems[0].line, problems[0].col) == (1, col)
    assert "tag" in problems[0].message
    assert isinstance(node.get("a"), YRefused)


def test_python_tags_say_unsafe():
    _, problems = load("a: !!python/object:os.system {}\n")
    assert "unsafe YAML tag '!!python/object:os.system'" in problems[0].message


def test_duplicate_keys_are_errors_at_the_second_key():
    _, problems = load("a: 1\nb: 2\na: 3\n")
    assert [(p.line, p.col) for p in problems] == [(3, 1)]
    assert "duplicate key 'a' (first given at line 1)" in problems[0].message


def test_syntax_error_is_located():
    _, problems = load("a: [1, 2\nb: 3\n")
    assert len(problems) == 1 and problems[0].message.startswith("YAML syntax error")
    assert problems[0].line == 2


def test_empty_and_comment_only_files(tmp_path):
    for text, words in (("", "empty"), ("  \n\n", "empty"), ("# hi\n", "no YAML document")):
        p = tmp_path / "x.yaml"
        p.write_text(text)
        problems = Problems()
        assert load_yaml(str(p), problems) is None
        assert words in problems.sorted()[0].message
        assert (problems.sorted()[0].line, problems.sorted()[0].col) == (1, 1)


def test_binary_and_non_utf8_files(tmp_path):
    p = tmp_path / "bin.yaml"
    p.write_bytes(b"a: 1\nb: \x00\x01")
    problems = Problems()
    assert load_yaml(str(p), problems) is None
    assert problems.sorted()[0] == Problem(str(p), 2, 4, problems.sorted()[0].message)
    assert "binary" in problems.sorted()[0].message
    p.write_bytes(b"a: caf\xe9\n")
    problems = Problems()
    assert load_yaml(str(p), problems) is None
    assert "not UTF-8" in problems.sorted()[0].message and problems.sorted()[0].col == 7


def test_control_characters_are_refused():
    _, problems = load("a: b\x07\n")
    assert "U+0007" in problems[0].message and (problems[0].line, problems[0].col) == (1, 5)


def test_missing_file_and_directory(tmp_path):
    problems = Problems()
    assert load_yaml(str(tmp_path / "nope.yaml"), problems) is None
    assert "file not found" in problems.sorted()[0].message
    where = Mark("main.yaml", 4, 12)
    problems = Problems()
    load_yaml(str(tmp_path / "nope.yaml"), problems, where=where)
    assert problems.sorted()[0].mark == where
    problems = Problems()
    load_yaml(str(tmp_path), problems)
    assert "directory" in problems.sorted()[0].message


def test_too_large_file(tmp_path, monkeypatch):
    monkeypatch.setattr(located, "MAX_FILE_BYTES", 100)
    p = tmp_path / "big.yaml"
    p.write_text("a: " + "x" * 200 + "\n")
    problems = Problems()
    assert load_yaml(str(p), problems) is None
    assert "too large" in problems.sorted()[0].message


def test_deep_block_nesting_is_refused_at_the_limit():
    text = "".join("  " * i + "a:\n" for i in range(100))
    node, problems = load(text)
    assert node is None
    assert len(problems) == 1 and "nesting deeper than 64" in problems[0].message
    assert problems[0].line == 65


def test_deep_flow_nesting_is_refused_quickly():
    # ruamel's scanner is slow on thousands of '['; the pre-scan refuses them first
    node, problems = load("a: " + "[" * 50_000 + "]" * 50_000 + "\n")
    assert node is None and "nesting deeper than 64" in problems[0].message
    assert (problems[0].line, problems[0].col) == (1, 4 + 64)


def test_brackets_inside_quotes_and_comments_do_not_count():
    text = "a: '" + "[" * 100 + "'\nb: \"" + "{" * 100 + "\"  # " + "[" * 100 + "\n"
    node, problems = load(text)
    assert problems == [] and node.get("a").value == "[" * 100


def test_alias_expansion_is_bounded():
    lines = ['a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i, name in enumerate("bcdefgh"):
        prev = "abcdefgh"[i]
        lines.append(f"{name}: &{name} [" + ", ".join([f"*{prev}"] * 10) + "]")
    node, problems = load("\n".join(lines) + "\n")
    assert node is None
    assert "more than 100000 values" in problems[0].message


def test_small_aliases_are_fine_and_keep_the_anchor_value():
    node = loads_yaml("a: &x {v: 1}\nb: *x\n")
    assert to_plain(node) == {"a": {"v": 1}, "b": {"v": 1}}


def test_recursive_alias_is_refused():
    node, problems = load("a: &x [1, *x]\n")
    assert node is None and "contains it" in problems[0].message


def test_one_document_per_file():
    _, problems = load("a: 1\n---\nb: 2\n")
    assert "second YAML document" in problems[0].message and problems[0].line == 2


def test_complex_keys_are_refused():
    _, problems = load("? [1, 2]\n: x\n")
    assert "mapping key must be a plain name" in problems[0].message


def test_config_error_prints_path_line_col_message():
    err = ConfigError([Problem("a.yaml", 3, 7, "bad\n thing"), Problem("a.yaml", 1, 1, "x")])
    assert str(err).splitlines() == ["a.yaml:3:7: bad thing", "a.yaml:1:1: x"]


def test_problems_are_deduplicated_and_sortable():
    ps = Problems()
    ps.add(Mark("b", 2, 1), "m")
    ps.add(Mark("a", 9, 1), "m")
    ps.add(Mark("b", 2, 1), "m")
    assert len(ps) == 2 and [p.path for p in ps.sorted()] == ["a", "b"]
    with pytest.raises(ConfigError):
        ps.raise_if_any()


def test_utf8_bom_is_accepted(tmp_path):
    p = tmp_path / "bom.yaml"
    p.write_bytes("\ufeffa: é\n".encode("utf-8"))
    problems = Problems()
    node = load_yaml(str(p), problems)
    assert not problems and to_plain(node) == {"a": "é"}
