protocol: unknown node types
tree:
  sequence:
    - pik: {object: beaker_pick}
    - stir: {object: stir_plate}
    - place: {object: beaker_pick}

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 4:7 unknown node type 'pik' (did you mean 'pick'?)
# expect: 5:7 unknown node type 'stir' (did you mean 'stirrer'?)
