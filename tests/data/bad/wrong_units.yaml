protocol: wrong units
tree:
  sequence:
    - dispense: {reagent: NaOH, volume: 4 s}
    - dispense: {reagent: NaOH, volume: 4}
    - wait: {duration: 30 m}
    - temperature_at_least: {value: 45 deg}
    - ph_at_least: {value: 12 pH}
    - elapsed: {at_least: 2 blorbs}

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 4:41 dispense volume: expected a volume such as '10 mL', got '4 s' (a duration)
# expect: 5:41 dispense volume: expected a volume such as '10 mL': a number needs its unit (mL?), got the bare number 4
# expect: 6:24 wait duration: expected a duration such as '30 s' or '1 h', got '30 m' (a length; for minutes write 'min')
# expect: 7:37 temperature_at_least value: expected a temperature such as '45 degC', got '45 deg' (an angle)
# expect: 8:28 ph_at_least value: expected a pH as a bare number such as 12, got '12 pH'
# expect: 9:27 elapsed at_least: expected a duration such as '30 s' or '1 h', got '2 blorbs' (unknown unit 'blorbs')
