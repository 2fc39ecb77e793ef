protocol: include cycle
include: lib/cycle_a.yaml
tree:
  add_base: {}

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: lib/cycle_a.yaml:7:11 dispense is missing 'volume' (a volume such as '10 mL')
# expect: lib/cycle_a.yaml:7:22 unknown key 'volumen' in dispense (did you mean 'volume'?); dispense takes: reagent, volume, label
# expect: lib/cycle_b.yaml:2:10 include cycle: include_cycle.yaml -> cycle_a.yaml -> cycle_b.yaml -> cycle_a.yaml
