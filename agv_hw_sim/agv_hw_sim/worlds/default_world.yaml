# Built-in default world of agv_hw_sim: a hall resembling the paper's experiment (Sec. 3).
#
# Frame: `map`, origin at the hall's centre, x to the right (long side), y up; metres.
# Hall: 20 m x 12 m (x in [-10, 10], y in [-6, 6]), walls as one closed polyline.
#
# The demo trajectory (agv_control) is a rounded rectangle centred at (0, 0), 12 m x 6 m
# (x in [-6, 6], y in [-3, 3]), corner radius 1.5 m, driven counter-clockwise from
# (0, -3) heading +x at about 0.5 m/s. The AGV is 1.0 m x 0.6 m.
#
# Landmarks: 16 metal rods of 5 cm diameter (paper Sec. 3), each 1.5-3 m outside or
# inside that loop (never closer than 1.2 m to it), at least 2.5 m apart so that data
# association stays unambiguous. The layout has no symmetry: no rotation of the hall maps
# the rods onto themselves (two rods, (-1, -5) and (-8, 1), break the 180 deg turn), so a
# scan's constellation tells where in the hall the AGV stands (global relocalization). From every point of the loop at least 3 rods are
# within 8 m in the LMS's 180 deg forward field of view and not occluded (checked by
# agv_hw_sim/test/test_world.py).
#
# Clutter: four boxes (pallets, a shelf) that give the scan corners and wall ends without
# hiding all rods: one inside the loop, three near the walls.
name: paper_hall
rod_diameter_m: 0.05
walls:
  - points: [[-10.0, -6.0], [10.0, -6.0], [10.0, 6.0], [-10.0, 6.0]]
    closed: true
rods:
  # outside the loop, 2 m below the bottom straight (y = -3)
  - [-1.0, -5.0]
  - [1.5, -5.0]
  # outside the bottom corners, 2.3 m from the arcs
  - [6.0, -5.0]
  - [-6.0, -5.0]
  # outside, 2 m right of the right straight (x = 6)
  - [8.0, -2.0]
  - [8.0, 2.5]
  # outside the top corners
  - [6.0, 5.0]
  - [-6.0, 5.0]
  # outside, 2 m above the top straight (y = 3)
  - [2.0, 5.0]
  - [-1.5, 5.0]
  # outside, 2 m left of the left straight (x = -6)
  - [-8.0, 1.0]
  - [-8.0, -2.5]
  # inside the loop, 1.7-2 m from the straights
  - [-4.3, 0.6]
  - [4.3, -0.6]
  - [-1.5, 1.0]
  - [1.5, -1.0]
boxes:
  # pallet in the middle of the loop: seen from both straights, hides rods behind it
  - {center: [0.0, 0.0], size: [1.2, 0.8], yaw: 0.0}
  # shelf against the top wall, between the rods at x = -1.5 and x = -6
  - {center: [-3.75, 5.6], size: [2.4, 0.6], yaw: 0.0}
  # pallets in two hall corners
  - {center: [8.9, -5.0], size: [1.4, 1.2], yaw: 0.0}
  - {center: [-8.8, 4.9], size: [1.2, 1.4], yaw: 0.3}
