"""Layout of the flat observation vector (float32 [OBS_SIZE]) and the metric names.

  0:3    TCP position (m, world frame)
  3:5    wrist yaw as (sin, cos)
  5      finger opening (m, 0..0.085)
  6:19   red:   position (3), quaternion w>=0 (4), linear velocity (3), angular velocity (3, body frame)
  19:32  green: same
  32:45  blue:  same
  45:48  red - TCP
  48:51  blue - red
  51:60  half extents of the red, green, blue bounding boxes (constant per episode,
         different for each triplet: they tell the triplets apart under triplet 0,
         where each episode draws one, and let the oracle plan heights)
"""
TCP = slice(0, 3)
YAW_SIN, YAW_COS, OPENING = 3, 4, 5
OBJECT_SIZE = 13
RED, GREEN, BLUE = 6, 19, 32  # start of each object's block
POS, QUAT, LINVEL, ANGVEL = slice(0, 3), slice(3, 7), slice(7, 10), slice(10, 13)
RED_FROM_TCP = slice(45, 48)
BLUE_FROM_RED = slice(48, 51)
HALF_EXTENTS = slice(51, 60)  # [red(3), green(3), blue(3)]
OBS_SIZE = 60

METRICS = ("success", "stage", "grasped", "red_blue_xy", "red_height")
