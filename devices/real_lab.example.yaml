# An example lab file for the real bench: copy it to devices/real_lab.yaml and measure your own
# poses and flows. Same keys as sim_lab.yaml; backend: real makes probes godirect, the camera
# realsense and the robot panda-python unless a device says otherwise.
lab: real bench (example)
backend: real

robot:
  tcp: panda_hand_tcp
  backend: panda-python      # the original Panda (libfranka 0.9); franky for an FR3
  host: 172.16.0.2

objects:
  vial_a_pick:      {position: [0.38, -0.30, 0.04], yaw: 0 deg}
  vial_b_pick:      {position: [0.38, -0.38, 0.04], yaw: 0 deg}
  vial_a_stand:     {position: [0.55, -0.22, 0.04], yaw: 0 deg}
  vial_b_stand:     {position: [0.64, -0.15, 0.10], yaw: 0 deg}
  lid_a_pick:       {position: [0.32, -0.18, -0.012], yaw: 0 deg}
  lid_b_pick:       {position: [0.32, -0.08, -0.012], yaw: 0 deg}
  lid_a_regrasp:    {position: [0.44, -0.14, -0.012], yaw: 45 deg}
  lid_b_regrasp:    {position: [0.44, -0.04, -0.012], yaw: 45 deg}
  lid_a_on_vial:    {position: [0.55, -0.22, 0.069], yaw: 0 deg}
  lid_b_on_vial:    {position: [0.64, -0.15, 0.129], yaw: 0 deg}
  stir_plate:       {position: [0.50, -0.05, 0.05], yaw: 45 deg}
  stir_plate_top:   {position: [0.64, -0.17, 0.10], yaw: 0 deg}
  camera_view:      {position: [0.45, -0.12, 0.30], rpy: [180 deg, 0 deg, 0 deg]}
  kaucl4_dispenser: {position: [0.45, 0.30, 0.33], yaw: 0 deg}
  t80_dispenser:    {position: [0.55, 0.30, 0.33], yaw: 0 deg}
  feso4_dispenser:  {position: [0.35, 0.38, 0.28], yaw: 0 deg}
  naoh_dispenser:   {position: [0.55, 0.15, 0.30], yaw: 0 deg}
  beaker_pick:      {position: [0.40, 0.18, 0.05], yaw: 0 deg}
  flask:            {position: [0.55, 0.15, 0.14], yaw: 0 deg}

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
  port: /dev/ttyACM0         # Arduino UNO R4 WiFi with the L293D shield
  baud: 115200
  watchdog: 2 s
  # boot_wait: 2 s           # the wait after opening the port (default 2 s): a classic Uno resets then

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
  heater: {channel: 0}       # the heating mantle's temperature controller
  stir_plate: {channel: 1}

probes:
  ph:
    kind: ph
    driver: godirect          # Vernier Go Direct pH sensor over Bluetooth LE
    vessel: flask
    godirect: {device: GDX-PH 0F1001A2}
  thermometer:
    kind: temperature
    driver: godirect
    vessel: flask
    godirect: {device: GDX-TMP 0F2002B3}

camera:
  name: wrist
  driver: realsense           # Intel RealSense D415 on the wrist
  device: "819112070701"      # the camera's serial number: this camera and no other
  width: 640
  height: 480
  intrinsics: {fx: 615.0, fy: 615.0, cx: 320.0, cy: 240.0}
  warmup_frames: 30           # dropped on opening, while auto exposure and white balance settle
  exposure: lock              # fixed where auto exposure settled (or a number, or auto)
  white_balance: lock         # fixed likewise (or kelvin, e.g. 4600, or auto)
  brightness_drift: 8         # grey levels an image may move from the first before a warning

vials:
  vial_a: {click: [320, 300]}
  vial_b: {click: [320, 300], stir_bar: true}
