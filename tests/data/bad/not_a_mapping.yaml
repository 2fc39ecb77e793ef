# The whole file is a list, not a mapping.
- pick: {object: beaker_pick}
- place: {object: beaker_pick}

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 2:1 the protocol file must be a mapping of keys to values, got a list
