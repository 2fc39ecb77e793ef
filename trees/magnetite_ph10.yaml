# Magnetite nanoparticles stopped at pH 10.0 +- 0.2 (docs/protocols.md#titrate): the protocol of
# magnetite.yaml, but titrated with `titrate` instead of fixed 4 mL doses. The titration curve is steep near
# its end (about 1 pH unit per mL at pH 10 in the simulated lab), so a fixed-dose loop stopping at pH 10
# overshoots (to about 11.2 with 4 mL doses); `titrate` computes each dose from the last two readings, so
# the doses shrink to `smallest_dose` near the target.
protocol: magnetite_ph10
description: Fe3O4 by titration of FeSO4 with NaOH at 45 degC, stopped at pH 10.0 +- 0.2.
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
    - titrate:
        label: titrate with NaOH to pH 10
        reagent: NaOH
        probe: ph
        target: 10.0
        tolerance: 0.2
        largest_dose: 10 mL                          # the first dose, and the most on the flat part
        smallest_dose: 0.1 mL
        total: 300 mL                                # pre-flight checks 300 mL against the flask and reservoir
        settle: 30 s                                 # mixing before each reading
        attempts: 5                                  # a Bluetooth probe drops out now and then
    - relay: {name: heater, state: off}
    - relay: {name: stir_plate, state: off}
