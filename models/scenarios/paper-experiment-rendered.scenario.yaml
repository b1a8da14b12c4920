# The paper's experiment on images: as paper-experiment, with the features extracted from Drake's
# rendered stereo images (binary threshold, blob centroids, tracking), as the paper's experiment did.
# The sensor: 640 x 480 pixels of 20 um (12.8 x 9.6 mm), so that the 87 mm triangle stays in both
# images of the 130 mm-baseline head from the start (450 mm away, 50 mm off-centre) to the goal.
# Image features settle at a sub-pixel floor (rasterised discs), not at machine precision:
# converged means within 1e-3 of the initial error norm (about 0.1 px RMS per coordinate).
name: paper-experiment-rendered
description: "Paper, experiment on rendered images: SCARA (dynamic), 640 x 480 stereo, 3 discs, desired (0, 0, 500) mm, initial error (50, 50, 50) mm"
camera:
  focal_length: 0.016
  baseline: 0.130
  sensor: {width: 640, height: 480, pixel_size: 20.0e-6}
target:
  points: [[0.0, 0.050229, 0.0], [-0.0435, -0.0251147, 0.0], [0.0435, -0.0251147, 0.0]]
  X_WO: {translation: [0.40, 0.0, -0.40], rotation: !Rpy { deg: [180, 0, 0] }}
  disc_radius: 0.020
desired: {translation: [0.0, 0.0, 0.5], rotation: !Rpy { deg: [0, 0, 0] }}  # X_CO at the goal
initial_error: {translation: [0.05, 0.05, 0.05], rotation: !Rpy { deg: [0, 0, 0] }}
# The paper's timing budget (section 3): 16 ms to take the stereo images, about 1 ms for the
# feature coordinates, 3 ms for the feedback command and about 16 ms to send it to the robot
# controller (RS-232C): the command from the image at t_k reaches the velocity servo at
# t_k + 36 ms, within the 50 ms period.
controller: {jacobian: stereo, gain: 1.0, period: 0.05, latency: 0.036}
robot: scara_dynamic
scara: {law: consistent, elbow: 1, plant_time_step: 0.001, velocity_gain: 100.0}
vision: rendered
extraction: {threshold: 0.5, min_blob_area: 20, search_radius: 40.0, epipolar_tolerance: 2.0}
duration: 20.0
convergence_tolerance: 1.0e-3
