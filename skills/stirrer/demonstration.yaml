# Synthetic kinesthetic demonstration (bt_lab.learning.synthetic); do not edit by hand: regenerate.
# Scene: devices/demo_scene.yaml. 3323 samples, 16.61 s, tremor 1.00 mm RMS, pauses at 3.17-3.82 s.
skill: stirrer
description: "turn the stir plate's speed knob 90 deg (gold nanoparticles): grasp, turn about the knob's axis, release, retreat"
robot: panda
tcp: panda_hand_tcp
rate_hz: 200
objects:
  stir_plate: {position: [0.460000, -0.020000, 0.100000], yaw: 0.000000 deg}
generated_by: "python -m bt_lab.learning.synthetic stirrer --seed 0"
