# Hard world of agv_hw_sim: the default hall (default_world.yaml: same walls, the same
# 16 landmark rods of 5 cm, the same four boxes) plus clutter a real hall has and a
# pole detector must not take for landmarks.
#
# Frame `map`, metres; the demo loop is the rounded rectangle x in [-6, 6], y in [-3, 3]
# (corner radius 1.5 m) driven by a 1.0 m x 0.6 m AGV. Every static clutter object keeps at
# least 1.15 m from the loop and 1.3 m from every rod (surface to centre line / to rod
# centre); the person's legs come within 0.9 m of the loop and 0.7 m of the rod at
# (1.5, -1.0). At least 3 rods stay visible (within 8 m, unoccluded) from every point of
# the loop (checked by agv_hw_sim/test/test_world.py).
#
# Clutter:
#  - two tables 1.2 m x 0.7 m with 12 cm legs (pairs of legs 0.7 m and 1.2 m apart), one
#    below the bottom straight and one above the top straight;
#  - four posts of 10, 15, 20 and 30 cm (pillars, a column, a bin);
#  - a fifth box (0.6 m x 0.4 m) inside the loop;
#  - one person (two 12 cm legs 25 cm apart) walking back and forth at 1 m/s inside the loop,
#    1.1 m above the bottom straight.
name: hard_hall
rod_diameter_m: 0.05
walls:
  - points: [[-10.0, -6.0], [10.0, -6.0], [10.0, 6.0], [-10.0, 6.0]]
    closed: true
rods:
  - [-1.0, -5.0]
  - [1.5, -5.0]
  - [6.0, -5.0]
  - [-6.0, -5.0]
  - [8.0, -2.0]
  - [8.0, 2.5]
  - [6.0, 5.0]
  - [-6.0, 5.0]
  - [2.0, 5.0]
  - [-1.5, 5.0]
  - [-8.0, 1.0]
  - [-8.0, -2.5]
  - [-4.3, 0.6]
  - [4.3, -0.6]
  - [-1.5, 1.0]
  - [1.5, -1.0]
boxes:
  - {center: [0.0, 0.0], size: [1.2, 0.8], yaw: 0.0}
  - {center: [-3.75, 5.6], size: [2.4, 0.6], yaw: 0.0}
  - {center: [8.9, -5.0], size: [1.4, 1.2], yaw: 0.0}
  - {center: [-8.8, 4.9], size: [1.2, 1.4], yaw: 0.3}
  - {center: [3.0, 1.5], size: [0.6, 0.4], yaw: 0.5}
tables:
  - {center: [-4.0, -4.6], size: [1.2, 0.7], yaw: 0.0, leg_diameter_m: 0.12}
  - {center: [4.0, 4.6], size: [1.2, 0.7], yaw: 0.0, leg_diameter_m: 0.12}
posts:
  - [3.8, -4.6, 0.10]
  - [-2.8, 1.7, 0.15]
  - [-8.0, -0.75, 0.20]
  - [8.0, 0.3, 0.30]
people:
  - {path: [[-3.5, -1.9], [3.0, -1.9]], speed_m_s: 1.0, leg_diameter_m: 0.12,
     leg_separation_m: 0.25, step_m: 0.6}
