# Synthetic kinesthetic demonstration (bt_lab.learning.synthetic); do not edit by hand: regenerate.
# Scene: devices/demo_scene.yaml. 1902 samples, 9.51 s, tremor 1.00 mm RMS, pauses at 2.15-2.99 s.
skill: place
description: "place the held vial on its stand: carry above it, lower, open, retreat upwards"
robot: panda
tcp: panda_hand_tcp
rate_hz: 200
objects:
  vial_stand: {position: [0.550000, -0.150000, 0.040000], yaw: 0.000000 deg}
generated_by: "python -m bt_lab.learning.synthetic place --seed 0"
