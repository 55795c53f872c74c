# The default run: the paper's scan (24 stops × 4 eyes), the lightbox masker, a full-length
# reconstruction and the measured twin.  `botanybot run` with no arguments runs this on
# the simulated station.  Every field not given here takes its default (station/recipe.py).
name: default
description: paper settings on the simulated station, pepper-1, end to end
plant: pepper-1            # the simulated station's built-in plant; real stations ignore it
seed: 0
scan:
  stops: 24                # 15° steps, as in the paper
  eyes: all                # both ZED 2, both eyes: four elevations
  command_timeout_s: 30
calibration:
  min_views_per_eye: 4
masking:
  method: lightbox
reconstruction:             # fields left out take the trainer's defaults (TrainConfig)
  backend: auto              # gsplat on CUDA, else our CPU rasterizer
segmentation:
  detector: ours           # ours | paper (the paper's cluster rules)
  measure: surface         # surface | paper (OBB extents + ellipse area)
leaves:
  select: all
  min_length_m: 0.05       # the paper's inspected leaves: longer than 5 cm
# Inspection: the operator carries the pot to the inspection turntable, hand-eye (the station
# file's, or calibrated in the run), plant registration, then the leaf loop per leaf.
inspect: true
primitive: auto            # auto | lift | push | paper
coverage_threshold: 0.6
max_leaf_turn_deg: 55       # the largest leaf turn planned; lower for a brittle species (croton
                           # breaks near 40°), with a margin: a pushed leaf has turned up to 20°
                           # past its plan (bench: croton leaf 102, −54° planned, −75°)
retries:
  max_attempts: 3          # per state, device faults only
  backoff_s: 0.5           # first wait; multiplied by backoff_factor after each try
  backoff_factor: 2.0
  on_fault: retry          # retry | stop (stay in fault until `botanybot resume`)
  leaf_attempts: 2         # manipulate → verify loops per leaf before it is reported short
timeouts_s:
  calibrating: 900
  scanning: 900
  reconstructing: 3600
  modeling: 900
  registering: 300
  inspecting_leaf: 300
  annotating: 300
speed_scale: 0.5
