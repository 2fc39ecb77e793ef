protocol: unknown keys
tre:
  sequence: [{dispense: {reagent: NaOH, volumne: 4 mL}}]

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 1:1 the protocol file is missing 'tree'
# expect: 2:1 unknown key 'tre' in the protocol file (did you mean 'tree'?); expected one of: description, include, plugins, protocol, subtrees, tree
