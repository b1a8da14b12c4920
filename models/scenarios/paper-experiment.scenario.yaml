# The paper's experiment (section 3): the SCARA with the stereo head at the arm's end, three white
# discs of radius 20 mm on the corners of an equilateral triangle of side 87 mm on a board under
# the robot. The features are the disc centres seen by the geometric stereo camera. The object
# frame O is at the triangle's centroid, the discs in its x-y plane, its axes aligned with the head
# frame at the goal (z down into the board), so p_OC ends at (0, 0, -0.5) m.
name: paper-experiment
description: "Paper, experiment: SCARA (dynamic), 3 discs on an 87 mm triangle, desired (0, 0, 500) mm, initial error (50, 50, 50) mm"
camera: {focal_length: 0.016, baseline: 0.130}
target:
  # Circumradius 87 mm / sqrt(3) = 50.229 mm, corners at 90, 210 and 330 deg.
  points: [[0.0, 0.050229, 0.0], [-0.0435, -0.0251147, 0.0], [0.0435, -0.0251147, 0.0]]
  # The board 0.40 m in front of the robot's base and 0.40 m below it, O's z axis down.
  X_WO: {translation: [0.40, 0.0, -0.40], rotation: !Rpy { deg: [180, 0, 0] }}
desired: {translation: [0.0, 0.0, 0.5], rotation: !Rpy { deg: [0, 0, 0] }}  # X_CO at the goal
initial_error: {translation: [0.05, 0.05, 0.05], rotation: !Rpy { deg: [0, 0, 0] }}
# The paper's timing budget (section 3): 16 ms to take the stereo images, about 1 ms for the
# feature coordinates, 3 ms for the feedback command and about 16 ms to send it to the robot
# controller (RS-232C): the command from the image at t_k reaches the velocity servo at
# t_k + 36 ms, within the 50 ms period.
controller: {jacobian: stereo, gain: 1.0, period: 0.05, latency: 0.036}
robot: scara_dynamic
scara: {law: consistent, elbow: 1, plant_time_step: 0.001, velocity_gain: 100.0}
duration: 20.0
