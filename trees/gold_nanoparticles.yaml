# Gold nanoparticles (Au NP), after the paper (Mahalingam et al., README.md):
# two vials each get 4 mL of 0.4 mM KAuCl4 and 10 mL of 1 wt% polysorbate 80 (T-80);
# vial A stands still, vial B stands on the stir plate and is stirred; each gets an opaque lid.
# The vials are photographed at 1 h, 3 h and 5 h after the start.
protocol: gold nanoparticles
description: Au NP by T-80 reduction of KAuCl4, stirred (vial B) and not stirred (vial A).

subtrees:
  fill_vial:
    doc: Pick a vial from the rack, collect both reagents, set it on its stand.
    params: [vial]
    do:
      sequence:
        - pick: {object: "${vial}_pick"}             # vpick
        - predispense: {reagent: KAuCl4}
        - dispense: {reagent: KAuCl4, volume: 4 mL}
        - postdispense: {reagent: KAuCl4}
        - predispense: {reagent: T-80}
        - dispense: {reagent: T-80, volume: 10 mL}
        - postdispense: {reagent: T-80}
        - place: {object: "${vial}_stand"}           # vplace

  cover_vial:
    doc: Move a lid onto its vial with a regrasp (the single grasp leaves the workspace).
    params: [lid]
    do:
      sequence:
        - pick: {object: "${lid}_pick"}              # cpick
        - place: {object: "${lid}_regrasp"}          # cplacei
        - pick: {object: "${lid}_regrasp"}
        - place: {object: "${lid}_on_vial"}          # cplace

  inspect_vial:
    doc: Lift the lid, show the vial to the wrist camera, photograph it, put the lid back.
    params: [vial, lid]
    do:
      sequence:
        - pick: {object: "${lid}_on_vial"}           # cplace
        - place: {object: "${lid}_regrasp"}          # cplacei
        - pick: {object: "${lid}_regrasp"}
        - view: {object: "${vial}_stand"}            # vplace
        - capture: {name: $vial, vial: $vial}
        - place: {object: "${lid}_on_vial"}

  inspection_at:
    doc: Wait until the given time since the start, then inspect both vials.
    params: [time]
    do:
      sequence:
        - wait: {until: {elapsed: {at_least: $time}}}
        - inspect_vial: {vial: vial_a, lid: lid_a}
        - inspect_vial: {vial: vial_b, lid: lid_b}

tree:
  sequence:
    - fill_vial: {vial: vial_a, label: fill vial A (not stirred)}
    - cover_vial: {lid: lid_a}
    - fill_vial: {vial: vial_b, label: fill vial B (stir bar; on the stir plate)}
    - cover_vial: {lid: lid_b}
    - relay: {name: stir_plate, state: on}           # power to the plate; the knob sets the speed
    - stirrer: {object: stir_plate}
    - inspection_at: {time: 1 h}
    - inspection_at: {time: 3 h}
    - inspection_at: {time: 5 h}
    - relay: {name: stir_plate, state: off}
