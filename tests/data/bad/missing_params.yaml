protocol: missing parameters
tree:
  sequence:
    - dispense: {reagent: NaOH}
    - relay: {name: heater}
    - retry: {times: 3}
    - wait: {label: nothing to wait for}
    - pick: [beaker_pick]

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 4:7 dispense is missing 'volume' (a volume such as '10 mL')
# expect: 5:7 relay is missing 'state' (on or off)
# expect: 6:7 retry is missing 'do' (a node)
# expect: 7:7 wait needs one of: duration, until
# expect: 8:13 pick takes a mapping of parameters, got a list
