protocol: structure
tree:
  sequence:
    - pick: {object: beaker_pick}
      label: grab the beaker
    - just a string
    - sequence: []
    - repeat: {until: {dispense: {reagent: NaOH, volume: 1 mL}}, do: {wait: 1 s}}
    - wait: {duration: 3 s, until: {elapsed: 1 h}}
  sequence: []

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 5:7 a node has one key, its type ('pick'); 'label' is a second key; put 'label' inside pick's mapping (indent it under 'pick')
# expect: 6:7 expected a node: a mapping with one key, its type (such as 'pick: {object: vial_a_pick}'), got 'just a string'
# expect: 7:17 sequence has no children; give a list of nodes
# expect: 8:24 'until' of repeat takes conditions (such as elapsed or ph_at_least), but 'dispense' is an action
# expect: 9:29 give either 'duration' or 'until' to wait, not both
# expect: 10:3 duplicate key 'sequence' (first given at line 3)
