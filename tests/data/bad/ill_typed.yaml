protocol: ill-typed parameters
tree:
  sequence:
    - retry: {times: three, do: {wait: 1 s}}
    - relay: {name: heater, state: maybe}
    - colour_changed: {vial: vial_a, delta_e: big}
    - sequence: {memory: 3, children: [{wait: 1 s}]}
    - parallel:
        children: [{wait: 1 s}, {wait: 2 s}]
        policy: most
    - repeat:
        times: 0
        do: {wait: 1 s}

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 4:22 retry times must be a whole number, got 'three'
# expect: 5:36 relay state must be on or off, got 'maybe'
# expect: 6:47 colour_changed delta_e must be a number, got 'big'
# expect: 7:26 sequence memory must be true or false, got the number 3
# expect: 10:17 parallel policy must be one of: all, one; got 'most'
# expect: 12:16 repeat times must be at least 1, got 0
