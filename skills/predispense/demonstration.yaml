# Synthetic kinesthetic demonstration (bt_lab.learning.synthetic); do not edit by hand: regenerate.
# Scene: devices/demo_scene.yaml. 2481 samples, 12.40 s, tremor 1.00 mm RMS, pauses at 4.46-5.43 s.
skill: predispense
description: "carry the held vial under a dispenser's spout and raise it to the outlet"
robot: panda
tcp: panda_hand_tcp
rate_hz: 200
objects:
  dispenser: {position: [0.450000, 0.240000, 0.300000], yaw: 0.000000 deg}
generated_by: "python -m bt_lab.learning.synthetic predispense --seed 0"
