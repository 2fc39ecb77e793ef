# Synthetic kinesthetic demonstration (bt_lab.learning.synthetic); do not edit by hand: regenerate.
# Scene: devices/demo_scene.yaml. 3938 samples, 19.68 s, tremor 1.00 mm RMS, pauses at 2.24-3.82 s, 12.29-13.66 s.
skill: stirrer_magnetite
description: "turn the stir plate's speed knob 150 deg (magnetite): grasp, turn about the knob's axis, release, retreat"
robot: panda
tcp: panda_hand_tcp
rate_hz: 200
objects:
  stir_plate: {position: [0.460000, -0.020000, 0.100000], yaw: 0.000000 deg}
generated_by: "python -m bt_lab.learning.synthetic stirrer_magnetite --seed 0"
