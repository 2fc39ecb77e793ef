# Synthetic kinesthetic demonstration (bt_lab.learning.synthetic); do not edit by hand: regenerate.
# Scene: devices/demo_scene.yaml. 2998 samples, 14.98 s, tremor 1.00 mm RMS, pauses at 3.91-5.57 s.
skill: view
description: "bring the vial on its stand before the wrist camera and hold still"
robot: panda
tcp: panda_hand_tcp
rate_hz: 200
objects:
  vial: {position: [0.550000, -0.150000, 0.040000], yaw: 0.000000 deg}
settings: {radius: 0.25}
generated_by: "python -m bt_lab.learning.synthetic view --seed 0"
