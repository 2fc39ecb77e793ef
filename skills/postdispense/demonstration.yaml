# Synthetic kinesthetic demonstration (bt_lab.learning.synthetic); do not edit by hand: regenerate.
# Scene: devices/demo_scene.yaml. 1371 samples, 6.85 s, tremor 1.00 mm RMS, pauses at 4.75-5.53 s.
skill: postdispense
description: "lower the held vial from a dispenser's spout and back away from it"
robot: panda
tcp: panda_hand_tcp
rate_hz: 200
objects:
  dispenser: {position: [0.450000, 0.240000, 0.300000], yaw: 0.000000 deg}
generated_by: "python -m bt_lab.learning.synthetic postdispense --seed 0"
