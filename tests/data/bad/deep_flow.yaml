# (flow style)
protocol: deep flow
tree: {sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{sequence: [{wait: 1 s}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}]}

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 3:391 nesting deeper than 64 levels
