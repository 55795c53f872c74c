# Botany-Bot ring inspection tool on the YuMi right flange (gripper_r_base).
# SI units. The same numbers are built into config/robots/yumi_right.urdf (link ring_tool,
# frame tcp_r); tests/sim/test_arm.py keeps the two equal.
#
# Shape: a straight handle along the flange z axis, starting at the flange, ending at the
# outer edge of a ring whose plane contains the handle axis (the flange x-z plane).
# TCP: the ring's centre; x along the handle away from the flange (= flange z),
# y = flange x, z = the ring's normal (= flange y); right-handed.

name: ring_tool
mount_frame: gripper_r_base
tcp_frame: tcp_r
links: [ring_tool]          # URDF links that belong to the tool (for contact reports)

handle:
  length: 0.12              # m, flange to the ring's outer edge
  radius: 0.006             # m, rod radius

ring:
  inner_radius: 0.025       # m, clear hole radius
  tube_radius: 0.004        # m
  segments: 12              # straight tube pieces approximating it in the URDF collisions

# handle.length + ring.inner_radius + 2 * ring.tube_radius
tcp_offset: 0.153           # m, flange origin to the TCP along flange z

T_flange_tcp:
  - [0.0, 1.0, 0.0, 0.0]
  - [0.0, 0.0, 1.0, 0.0]
  - [1.0, 0.0, 0.0, 0.153]
  - [0.0, 0.0, 0.0, 1.0]
