# A flow mapping that is never closed.
protocol: syntax error
tree:
  sequence:
    - pick: {object: beaker_pick
    - place: {object: beaker_pick}

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 6:12 YAML syntax error: expected ',' or '}', but got ':' (while parsing a flow mapping that starts at line 5, column 13)
