protocol: negative volumes
tree:
  sequence:
    - dispense: {reagent: NaOH, volume: -4 mL}
    - dispense: {reagent: NaOH, volume: 0 mL}
    - timeout: {duration: -1 h, do: {wait: 1 s}}

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 4:41 dispense volume must be more than zero, got -4 mL (negative)
# expect: 5:41 dispense volume must be more than zero, got 0 mL (zero)
# expect: 6:27 timeout duration must be more than zero, got -1 h (negative)
