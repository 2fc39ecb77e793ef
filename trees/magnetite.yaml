# Magnetite nanoparticles, after the paper (Mahalingam et al., README.md): 100 mL of 0.45 M FeSO4 is
# poured into the 500 mL round-bottom flask, stirred and heated; at 45 degC it is titrated with
# 0.45 M NaOH, 4 mL at a time, until pH 12; then the heater and the stir plate go off.
protocol: magnetite
description: Fe3O4 by titration of FeSO4 with NaOH at 45 degC up to pH 12.

tree:
  sequence:
    - pick: {object: beaker_pick}                    # bpick
    - predispense: {reagent: FeSO4}
    - dispense: {reagent: FeSO4, volume: 100 mL}
    - postdispense: {reagent: FeSO4}
    - pour: {object: flask}
    - place: {object: beaker_pick}                   # back where it was picked
    - relay: {name: stir_plate, state: on}           # power to the plate; the knob sets the speed
    - stirrer: {object: stir_plate, skill: stirrer_magnetite}   # second demo: another knob angle
    - relay: {name: heater, state: on}
    - timeout:
        label: heat to 45 degC
        duration: 2 h
        do:
          wait:
            until: {temperature_at_least: {probe: thermometer, value: 45 degC}}
    - repeat:
        label: titrate with NaOH to pH 12
        until: {ph_at_least: {probe: ph, value: 12}}
        at_most: 100                                 # 400 mL of NaOH at most
        do:
          sequence:
            - dispense: {reagent: NaOH, volume: 4 mL}
            - wait: {duration: 30 s, label: mixing}
            - retry:                                 # a Bluetooth probe drops out now and then
                times: 5
                pause: 30 s
                do:
                  measure: {probe: ph}
    - relay: {name: heater, state: off}
    - relay: {name: stir_plate, state: off}
