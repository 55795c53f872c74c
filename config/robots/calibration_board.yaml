# ChArUco board that the YuMi's right flange holds up to the inspection camera during hand-eye
# calibration (plans/hand_eye.py).  SI units.  The board is clamped beside the ring tool's
# handle; it is mounted for the calibration only (it would hide leaves during inspection).
#
# Board frame = cv2.aruco's ChArUco object frame: origin at the chessboard's top-left corner,
# x along the printed columns, y down the rows, z into the print (the printed face looks
# toward −z).  Marker ids start at first_id so they never clash with the turntable ring
# (0–7) or the pot tags (20–23) of the same dictionary.

name: calibration-board
mount_frame: gripper_r_base

squares_x: 5
squares_y: 4
square: 0.014              # m, chessboard square side
marker: 0.010              # m, ArUco marker side inside a white square
dictionary: DICT_4X4_50
first_id: 30               # 10 markers: ids 30–39

# Nominal pose of the board in the flange frame (from the clamp's drawing).  The board lies in
# the plane 9 mm beside the handle (flange y = −0.009), its printed face looking along flange
# −y, its rows running from flange z = 0.085 toward the flange.  The real mount differs by the clamp's tolerance; the
# calibration fits the true one (T_flange_board) together with the camera.
T_flange_board:
  - [1.0, 0.0, 0.0, -0.035]
  - [0.0, 0.0, 1.0, -0.009]
  - [0.0, -1.0, 0.0, 0.085]
  - [0.0, 0.0, 0.0, 1.0]
