# Collision geometry of the inspection site for the motion planner (plans/collision_world.py).
# Measured site geometry, SI units, world frame (the station's: origin at the scan turntable's
# top centre, z up).  The arm base and the inspection turntable's position come from the
# station file (inspection.arm, inspection.turntable); everything else the arm could hit is here.

clearance: 0.010          # m, every robot capsule is inflated by this against every obstacle
self_clearance: 0.0       # m, between the arm's own non-adjacent links

turntable:                # solid disc whose top is the plate (inspection.turntable.position)
  radius: 0.22
  thickness: 0.03

bench:                    # the table the turntable stands on
  size_xy: [2.0, 2.0]     # m, centred on the turntable
  top_below_plate: 0.03   # m
  thickness: 0.05

boxes:                    # axis-aligned solids: [name, centre xyz, size xyz]
  - {name: brio-camera, center: [2.0, -0.55, 0.20], size: [0.10, 0.07, 0.07]}
  - {name: lightbox, center: [0.0, 0.0, 0.47], size: [1.02, 1.02, 1.02]}   # scan site, closed box

cylinders:                # upright solids: [name, centre xy, radius, z range]
  - {name: brio-stand, center_xy: [2.0, -0.56], radius: 0.015, z: [-0.03, 0.165]}

workspace:                # box every arm capsule end stays in, relative to the arm base position
  lo: [-0.78, -0.78, 0.0] # (the arm's own check uses 0.8 m either side, 0–1.2 m up; we keep
  hi: [0.78, 0.78, 1.18]  #  2 cm inside it)
