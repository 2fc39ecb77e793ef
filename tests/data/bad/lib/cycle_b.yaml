# includes cycle_a back: a cycle
include: cycle_a.yaml
subtrees:
  nothing:
    do: {wait: 1 s}
