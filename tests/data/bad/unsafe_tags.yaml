# Tags outside the core schema are refused, never constructed.
protocol: unsafe tags
tree:
  sequence:
    - wait: !!python/object/apply:os.system ["touch /tmp/bt-lab-pwned"]
    - capture: {name: !!binary aGVsbG8=}
    - dispense: {reagent: !reagent NaOH, volume: 4 mL}

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 5:13 unsafe YAML tag '!!python/object/apply:os.system' refused (Python objects are never constructed)
# expect: 6:23 YAML tag '!!binary' is not allowed; use plain YAML values without tags
# expect: 7:27 YAML tag '!reagent' is not allowed; use plain YAML values without tags
