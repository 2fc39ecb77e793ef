# includes cycle_b, which includes this file back
include: cycle_b.yaml
subtrees:
  add_base:
    do:
      sequence:
        - dispense: {volumen: 4 mL, reagent: NaOH}
