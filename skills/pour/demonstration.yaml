# Synthetic kinesthetic demonstration (bt_lab.learning.synthetic); do not edit by hand: regenerate.
# Scene: devices/demo_scene.yaml. 5787 samples, 28.93 s, tremor 1.00 mm RMS, pauses at 13.21-14.00 s, 23.41-24.06 s.
skill: pour
description: "pour from the held beaker into the round-bottom flask: carry over the mouth, tilt 100 deg about the beaker's lip, hold, tilt back, withdraw"
robot: panda
tcp: panda_hand_tcp
rate_hz: 200
objects:
  flask: {position: [0.550000, 0.040000, 0.200000], yaw: 0.000000 deg}
generated_by: "python -m bt_lab.learning.synthetic pour --seed 0"
