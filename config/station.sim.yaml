# The simulated Botany-Bot station.  Every device selects `driver: sim`; a real station file
# (station.real.yaml) names the same devices with real drivers and ports instead.
#
# Frames: the world frame is the scan station's: origin at the scan turntable's top centre,
# z up, metres.  `mount` entries are where the simulator puts a device (its ground truth);
# the controller never reads them — it calibrates.
name: botany-bot-sim

scan:
  turntable:
    name: scan-turntable
    driver: sim
    position: [0.0, 0.0, 0.0]      # top centre, world frame
    max_speed: 1.0                 # rad/s
    max_accel: 2.0                 # rad/s²
    settle_time: 0.3               # s, after a move before the plate is still
    repeatability_deg: 0.1         # returns to a commanded angle within ±0.1°
    ticks_per_rev: 24000
  stereo_cameras:
    # Two ZED 2 mounted vertically (baseline pointing up): four eyes at four elevations.
    - name: zed-lower
      driver: sim
      serial: 28846348
      resolution: [640, 360]       # per eye, width × height
      baseline: 0.120              # m, from the ZED 2 facts
      left:  {fx: 266.2, fy: 266.2, cx: 321.1, cy: 178.6, dist: [-0.043, 0.018, 0.0002, -0.0003, -0.004]}
      right: {fx: 266.0, fy: 266.0, cx: 318.4, cy: 181.2, dist: [-0.041, 0.017, -0.0001, 0.0002, -0.004]}
      mount: {left_eye: [0.0, -0.44, 0.21], look_at: [0.0, 0.0, 0.16], baseline_up: true}
    - name: zed-upper
      driver: sim
      serial: 28846355
      resolution: [640, 360]
      baseline: 0.120
      left:  {fx: 266.5, fy: 266.5, cx: 319.2, cy: 180.9, dist: [-0.044, 0.019, 0.0001, 0.0001, -0.005]}
      right: {fx: 266.3, fy: 266.3, cx: 320.7, cy: 179.5, dist: [-0.042, 0.018, 0.0003, -0.0002, -0.004]}
      mount: {left_eye: [0.0, -0.37, 0.45], look_at: [0.0, 0.0, 0.16], baseline_up: true}
  exposure: 0.010                  # s

inspection:
  # A second turntable, the high-resolution camera and the YuMi's right arm, beside the lightbox.
  turntable:
    name: inspection-turntable
    driver: sim
    position: [2.0, 0.0, 0.0]
    max_speed: 1.0
    max_accel: 2.0
    settle_time: 0.3
    repeatability_deg: 0.1
    ticks_per_rev: 24000
  camera:
    name: brio
    driver: sim
    resolution: [1280, 720]        # the Brio does up to 4096×2160 (MJPG)
    intrinsics: {fx: 880.0, fy: 880.0, cx: 641.5, cy: 358.7, dist: [0.06, -0.11, 0.0, 0.0, 0.03]}
    mount: {eye: [2.0, -0.55, 0.20], look_at: [2.0, 0.0, 0.22], baseline_up: false}
    exposure: 0.008
  arm:
    name: yumi-right
    driver: sim
    urdf: robots/yumi_right.urdf
    base_position: [2.48, -0.10, -0.12]   # yumi_base_link in the world frame
    base_yaw_deg: 180.0
    speed_scale: 0.5
    max_accel: [4.0, 4.0, 4.0, 4.0, 8.0, 8.0, 8.0]   # rad/s², URDF kinematic order
    park_deg: [5.0, -60.0, -20.0, -25.0, -35.0, -5.0, -35.0]   # safe pose (controller order, deg): the inspection turntable turns only here
  tool:
    name: ring-tool
    driver: sim
    geometry: robots/ring_tool.yaml

# Whoever carries the pot from the scan turntable to the inspection turntable and clamps the
# hand-eye board on the flange (driver: console on a real station: prompts and confirmations).
operator:
  name: operator
  driver: sim
  calibration_board: robots/calibration_board.yaml

sim:
  plant: pepper-1
  seed: 0
  placement: {offset_xy: [0.004, -0.003], yaw_deg: 17.0}   # where the operator put the pot
  render: {read_noise: 0.006, shot_noise: 0.01}
