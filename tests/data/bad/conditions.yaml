protocol: conditions
tree:
  sequence:
    - ph_at_least: {value: 15}
    - ph_below: {value: -1}
    - colour_changed: {vial: vial_a, delta_e: -2}
    - repeat: {times: 2, at_most: 5, do: {wait: 1 s}}

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 4:28 ph_at_least value: a pH is between 0 and 14, got 15
# expect: 5:25 ph_below value: a pH is between 0 and 14, got -1
# expect: 6:47 colour_changed delta_e must be more than zero, got -2 (negative)
# expect: 7:26 'at_most' of repeat goes with 'until'
