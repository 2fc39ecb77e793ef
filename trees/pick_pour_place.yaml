# The paper's validation task: pick the beaker, pour into the flask, place the beaker back.
# (In the paper the three object poses were varied at random over 10 trials.)
protocol: pick, pour, place
description: Validation sequence - pick the beaker, pour it into the flask, put it back.

tree:
  sequence:
    - pick: {object: beaker_pick}
    - pour: {object: flask}
    - place: {object: beaker_pick}
