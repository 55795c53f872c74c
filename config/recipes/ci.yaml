# The CI dry run: the whole station on the simulator in a couple of minutes on 2 cores —
# few stops, a short reconstruction, no inspection (its hand-eye and planning take minutes;
# tests/station/test_run_register.py and the default recipe cover it).
name: ci
description: small fast dry run of the whole station for CI
plant: pepper-1
seed: 0
scan:
  stops: 6
  eyes: all
  command_timeout_s: 30
masking:
  method: lightbox
reconstruction:
  iterations: 500
  downscale: 2
  sh_degree: 0
  init_gaussians: 8000
  backend: auto
segmentation:
  detector: ours
  measure: surface
leaves:
  select: all
inspect: false
coverage_threshold: 0.5
max_leaf_turn_deg: 55       # the largest leaf turn planned; lower for a brittle species (croton
                           # breaks near 40°), with a margin: a pushed leaf has turned up to 20°
                           # past its plan (bench: croton leaf 102, −54° planned, −75°)
retries:
  max_attempts: 2
  backoff_s: 0.05
  backoff_factor: 2.0
  on_fault: retry
timeouts_s:
  calibrating: 300
  scanning: 300
  reconstructing: 900
  modeling: 300
  annotating: 60
speed_scale: 1.0
