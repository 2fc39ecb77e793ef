# Every name must be in the lab (devices/sim_lab.yaml).
protocol: unknown names
tree:
  sequence:
    - pick: {object: vial_c_pick}
    - dispense: {reagent: HCl, volume: 4 mL}
    - relay: {name: stirrer, state: on}
    - measure: {probe: conductivity}
    - capture: {camera: overhead, name: img}
    - colour_changed: {vial: vial_c, delta_e: 10}
    - temperature_below: {probe: ph, value: 80 degC}
    - stirrer: {object: stir_plate, skill: stirrer_fast}


# Expected problems (line:col message), checked by tests/test_protocol_loader.py:
# expect: 5:22 pick object: no object 'vial_c_pick' in the lab 'simulated bench' (did you mean 'vial_b_pick'?)
# expect: 6:27 dispense reagent: no dispenser for reagent 'HCl' in the lab 'simulated bench'; the lab has: FeSO4, KAuCl4, NaOH, T-80
# expect: 7:21 relay name: no relay 'stirrer' in the lab 'simulated bench'; the lab has: heater, stir_plate
# expect: 8:24 measure probe: no probe 'conductivity' in the lab 'simulated bench'; the lab has: ph, thermometer
# expect: 9:25 capture camera: no camera 'overhead' in the lab 'simulated bench'; the lab has: wrist
# expect: 10:30 colour_changed vial: no vial 'vial_c' in the lab 'simulated bench' (did you mean 'vial_b'?); the lab has: vial_a, vial_b
# expect: 11:34 temperature_below probe: probe 'ph' measures pH, not temperature
# expect: 12:44 no skill 'stirrer_fast' in the skill library (did you mean 'stirrer'?); it has: pick, place, postdispense, pour, predispense, stirrer, stirrer_magnetite, view
