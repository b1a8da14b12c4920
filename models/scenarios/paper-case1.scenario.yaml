# The paper's simulation, case 1 (section 3): four corners of a 300 mm square, initial error
# (-50, -50, -50) mm and (20, 20, 20) deg (the paper's text says "rad"; degrees are meant).
name: paper-case1
description: "Paper, simulation case 1: 300 mm square, initial error (-50, -50, -50) mm, (20, 20, 20) deg"
camera: {focal_length: 0.016, baseline: 0.130}
target:
  points: [[-0.15, -0.15, 0.0], [0.15, -0.15, 0.0], [0.15, 0.15, 0.0], [-0.15, 0.15, 0.0]]
desired: {translation: [0.1, 0.1, 0.5], rotation: !Rpy { deg: [0, 0, 0] }}  # X_CO at the goal
initial_error: {translation: [-0.05, -0.05, -0.05], rotation: !Rpy { deg: [20, 20, 20] }}
controller: {jacobian: stereo, gain: 1.0, period: 0.05}
robot: free_camera
duration: 20.0
