# Synthetic kinesthetic demonstration (bt_lab.learning.synthetic); do not edit by hand: regenerate.
# Scene: devices/demo_scene.yaml. 2658 samples, 13.29 s, tremor 1.00 mm RMS, pauses at 3.16-5.15 s.
skill: pick
description: "pick a scintillation vial from the rack: approach above it, descend, close, lift"
robot: panda
tcp: panda_hand_tcp
rate_hz: 200
objects:
  vial: {position: [0.400000, -0.300000, 0.030000], yaw: 0.000000 deg}
generated_by: "python -m bt_lab.learning.synthetic pick --seed 0"
