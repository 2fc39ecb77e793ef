# The simulated bench of devices/sim_lab.yaml, but with the arm reached through franky over the libfranka
# network protocol: run `franky-sim -s mujoco --hostname 127.0.0.1` in another terminal first (pip install
# "bt-lab[franka-sim]"), then `bt-lab run trees/pick_pour_place.yaml --lab devices/franka_sim_lab.yaml`.
# franky-sim is a MuJoCo FR3; `realtime: ignore` lets franky connect without a realtime kernel.
# See docs/robots.md.
lab: simulated bench, franky-sim arm
backend: sim

robot:
  tcp: panda_hand_tcp
  backend: franky
  model: fr3
  host: 127.0.0.1
  realtime: ignore

# ---------------------------------------------------------------------------------------------
# Object poses. Tune them here; nothing else in the repository hard-codes a pose.
# Paper names: vpick = *_pick of a vial, vplace = *_stand, cpick = lid_*_pick,
# cplacei = lid_*_regrasp, cplace = lid_*_on_vial, bpick = beaker_pick.
objects:
  # gold nanoparticles: two scintillation vials, their stands, their opaque lids
  vial_a_pick:      {position: [0.38, -0.30, 0.04], yaw: 0 deg, note: vpick of vial A (rack)}
  vial_b_pick:      {position: [0.38, -0.38, 0.04], yaw: 0 deg, note: vpick of vial B (rack)}
  vial_a_stand:     {position: [0.55, -0.22, 0.04], yaw: 0 deg, note: vplace of vial A}
  vial_b_stand:     {position: [0.64, -0.15, 0.10], yaw: 0 deg, note: "vplace of vial B, on the stir plate"}
  lid_a_pick:       {position: [0.36, -0.18, -0.012], yaw: 0 deg, note: cpick of lid A}
  lid_b_pick:       {position: [0.36, -0.08, -0.012], yaw: 0 deg, note: cpick of lid B}
  lid_a_regrasp:    {position: [0.44, -0.14, -0.012], yaw: 45 deg, note: cplacei of lid A}
  lid_b_regrasp:    {position: [0.44, -0.04, -0.012], yaw: 45 deg, note: cplacei of lid B}
  lid_a_on_vial:    {position: [0.55, -0.22, 0.069], yaw: 0 deg, note: cplace of lid A}
  lid_b_on_vial:    {position: [0.64, -0.15, 0.129], yaw: 0 deg, note: cplace of lid B}
  stir_plate:       {position: [0.50, -0.05, 0.05], yaw: 45 deg, note: the stir plate's knob}
  stir_plate_top:   {position: [0.64, -0.17, 0.10], yaw: 0 deg, note: "the middle of the stir plate's top (vial B stands on it)"}
  camera_view:      {position: [0.45, -0.12, 0.30], rpy: [180 deg, 0 deg, 0 deg], note: a neutral pose looking down at the stands}
  # dispenser spouts (the predispense skill goes under them)
  kaucl4_dispenser: {position: [0.45, 0.30, 0.33], yaw: 0 deg}
  t80_dispenser:    {position: [0.55, 0.30, 0.33], yaw: 0 deg}
  feso4_dispenser:  {position: [0.35, 0.38, 0.28], yaw: 0 deg}
  naoh_dispenser:   {position: [0.55, 0.15, 0.30], yaw: 0 deg, note: drips straight into the flask}
  # magnetite: the 250 mL beaker and the 500 mL round-bottom flask in its heating mantle
  beaker_pick:      {position: [0.40, 0.18, 0.05], yaw: 0 deg, note: "bpick; the beaker goes back here"}
  flask:            {position: [0.55, 0.15, 0.14], yaw: 20 deg, note: "500 mL round-bottom flask, the pour target"}
# ---------------------------------------------------------------------------------------------

# ---------------------------------------------------------------------------------------------
# What each thing on the bench is: its kind gives its size, collision shape, capacity and grasp
# width (docs/lab-file.md). `at` puts it at an object's pose; `position` (+ yaw/rpy) anywhere.
# Pre-flight checks every motion against these, the bench top and the arm itself.
bench_height: 0.0 m         # the bench top; the Panda's base stands on it
labware:
  vial_a:           {kind: vial, at: vial_a_pick}
  vial_b:           {kind: vial, at: vial_b_pick}
  lid_a:            {kind: lid, at: lid_a_pick}
  lid_b:            {kind: lid, at: lid_b_pick}
  beaker:           {kind: beaker, at: beaker_pick}
  flask:            {kind: flask, at: flask}
  stir_plate:       {kind: stir_plate, at: stir_plate, size: [0.04, 0.04, 0.025]}
  kaucl4_dispenser: {kind: dispenser, position: [0.45, 0.30, 0.33], yaw: 60 deg}
  t80_dispenser:    {kind: dispenser, position: [0.55, 0.30, 0.33], yaw: 60 deg}
  feso4_dispenser:  {kind: dispenser, position: [0.35, 0.38, 0.28], yaw: 90 deg}
  naoh_dispenser:   {kind: dispenser, at: naoh_dispenser}

arduino:
  port: sim                 # the in-process firmware emulator on a pseudo-terminal
  baud: 115200
  watchdog: 2 s

dispensers:
  KAuCl4:
    valve: 0
    at: kaucl4_dispenser
    concentration: 0.4 mM
    reservoir: {capacity: 250 mL, volume: 200 mL}
    calibration: {flow: 0.80 mL/s, at_volume: 200 mL}
  T-80:
    valve: 1
    at: t80_dispenser
    note: 1 wt% polysorbate 80
    reservoir: {capacity: 500 mL, volume: 400 mL}
    calibration: {flow: 0.60 mL/s, at_volume: 400 mL}
  FeSO4:
    valve: 2
    at: feso4_dispenser
    concentration: 0.45 M
    reservoir: {capacity: 500 mL, volume: 300 mL}
    calibration: {flow: 1.50 mL/s, at_volume: 300 mL}
  NaOH:
    valve: 3
    at: naoh_dispenser
    concentration: 0.45 M
    reservoir: {capacity: 500 mL, volume: 450 mL}
    calibration: {flow: 0.50 mL/s, at_volume: 450 mL}

relays:
  heater: {channel: 0}
  stir_plate: {channel: 1}

probes:
  ph: {kind: ph, driver: sim, vessel: flask}
  thermometer: {kind: temperature, driver: sim, vessel: flask}

camera:
  name: wrist
  driver: sim
  device: 0
  width: 640
  height: 480
  intrinsics: {fx: 615.0, fy: 615.0, cx: 320.0, cy: 240.0}

vials:
  vial_a: {click: [320, 300]}
  vial_b: {click: [320, 300], stir_bar: true}
