# The demonstration scene: where everything stood on the day the skills were taught.
#
# The synthetic demonstrations in skills/ (python -m bt_lab.learning.synthetic) are recorded in
# this scene, and each skill's guiding poses are stored relative to the objects below. Today's lab
# (devices/sim_lab.yaml, devices/real_lab.yaml) may put the objects elsewhere: planning a skill for
# today's poses is the transfer the paper is about.
#
# Frame: the Panda's base (panda_link0) at the origin, x forward, y left, z up, metres. Angles carry
# units. An object's orientation is `yaw` (about the vertical) or `rpy` (R = Rz(yaw) Ry(pitch) Rx(roll)),
# as in the lab file. Object frames:
#   vessels (vial, beaker, lid):  origin at the centre of the vessel's base, z up; the beaker's
#                                 pouring lip is on its +x side.
#   flask:                        origin at the centre of the round-bottom flask's mouth, z up.
#   dispensers:                   origin at the spout's outlet, z up, x pointing away from the robot.
#   stir_plate:                   the speed knob on top of the plate's control housing: origin on
#                                 the knob's axis at its top face, z along the knob's axis (up).
#                                 Turning the knob is a rotation about this z axis.
scene: demonstration bench in the fume hood (the teaching day)

bench_top: 0.0 m          # z of the bench top; the Panda stands on the bench

objects:
  vial_rack:        {position: [0.40, -0.30, 0.03], yaw: 0 deg, note: a 20 mL scintillation vial in the rack (rack floor 3 cm up)}
  vial_stand:       {position: [0.55, -0.15, 0.04], yaw: 0 deg, note: where the vial is placed (vplace)}
  lid_regrasp:      {position: [0.36, 0.08, 0.00], yaw: 0 deg, note: the opaque lid at its intermediate place (cplacei)}
  beaker:           {position: [0.40, 0.32, 0.00], yaw: 0 deg, note: "250 mL beaker; lip on its +x side"}
  flask:            {position: [0.55, 0.04, 0.20], yaw: 0 deg, note: mouth of the 500 mL round-bottom flask in its heating mantle}
  kaucl4_dispenser: {position: [0.45, 0.24, 0.30], yaw: 0 deg}
  t80_dispenser:    {position: [0.55, 0.24, 0.30], yaw: 0 deg}
  feso4_dispenser:  {position: [0.35, 0.40, 0.32], yaw: 0 deg}
  naoh_dispenser:   {position: [0.55, 0.04, 0.34], yaw: 0 deg, note: drips straight into the flask}
  stir_plate:       {position: [0.46, -0.02, 0.10], yaw: 0 deg, note: the speed knob on top of the control housing}

# The glassware the hand holds (metres): grasp height above the vessel's base, the vessel's outer
# diameter (= the gripper's opening when it holds it) and its height.
vessels:
  vial:   {diameter: 0.028, height: 0.061, grasp_height: 0.040}
  beaker: {diameter: 0.070, height: 0.095, grasp_height: 0.040}
  lid:    {diameter: 0.030, height: 0.015, grasp_height: 0.008}
  knob:   {diameter: 0.030, grasp_depth: 0.012}

# The wrist camera (Intel RealSense D415) on the Panda's hand. `mount` is the optical frame in the
# tool frame panda_hand_tcp (z = optical axis, parallel to the fingers; x = the image's right; y = the
# image's down). The view skill holds the vial's middle `view_distance` along the optical axis, the
# camera looking down at it by `view_elevation`, from the vial's -x side (the robot's side at yaw 0).
wrist_camera:
  model: Intel RealSense D415
  tool_frame: panda_hand_tcp
  mount: {position: [0.060, 0.0, -0.085], rpy: [0 deg, 0 deg, 0 deg]}
  view_distance: 0.25 m
  view_elevation: 60 deg

# Which scene object each skill's demonstration was recorded with, under the skill's own object name.
demonstrations:
  pick:              {vial: vial_rack}
  place:             {vial_stand: vial_stand}
  predispense:       {dispenser: kaucl4_dispenser}
  postdispense:      {dispenser: kaucl4_dispenser}
  pour:              {flask: flask}
  stirrer:           {stir_plate: stir_plate}
  stirrer_magnetite: {stir_plate: stir_plate}
  view:              {vial: vial_stand}
