# A lab file (told apart from protocols by its keys) with one problem per line.
lab: bad lab
backend: simulated
objects:
  a: {position: [0.1, 0.2], yaw: 10 deg}
  b: {position: [0.1, 0.2, 0.3], yaw: 10 mL, colour: red}
dispensers:
  NaOH: {valve: 0, at: spout, reservoir: {capacity: 100 mL, volume: 50 mL}, calibration: {flow: 1 mL/s, at_volume: 50 mL}}
  HCl: {valve: 1, at: a, reservoir: {capacity: 100 mL, volume: 200 mL}, calibration: {flow: 1 mL/s, at_volume: 50 mL}}
  H2O: {valve: 0, at: a, reservoir: {capacity: 100 mL, volume: 50 mL}, calibration: {flow: 1 mL/s, at_volume: 50 mL}}
relays:
  heater: {channel: 1}
  stir: {channel: 1}
probes:
  ph: {kind: pH, vessel: beaker}

# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 3:10 backend must be one of: sim, real; got 'simulated'
# expect: 5:17 object 'a' position (metres) must be a list of 3 numbers, got 2 items
# expect: 6:39 object 'b' yaw: expected an angle such as '30 deg', got '10 mL' (a volume)
# expect: 6:46 unknown key 'colour' in object 'b'; expected one of: note, position, rpy, yaw
# expect: 8:24 dispenser 'NaOH' at: no object named 'spout' in the lab
# expect: 9:64 dispenser 'HCl': reservoir volume (200 mL) is more than its capacity (100 mL)
# expect: 10:16 dispenser 'H2O': valve 0 is already used by dispenser 'NaOH'
# expect: 13:19 relay 'stir': channel 1 is already used by relay 'heater'
# expect: 15:26 probe 'ph' vessel: no object or vial named 'beaker' in the lab
