protocol: include a missing file
include: [lib/common.yaml, lib/no_such_file.yaml]
tree:
  sequence:
    - rinse: {vial: vial_a}
    - from_the_missing_file: {}

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 2:28 file not found: 'tests/data/bad/lib/no_such_file.yaml'
# expect: 6:7 unknown node type 'from_the_missing_file'
