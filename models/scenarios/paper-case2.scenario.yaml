# The paper's simulation, case 2 (section 3): four corners of a 200 mm square, initial error
# (-150, -150, -450) mm and (20, 20, 20) deg. The paper reports that the monocular loop (Jacobian
# fixed at the goal) diverges here and the stereo loop converges (its Fig. 5).
name: paper-case2
description: "Paper, simulation case 2: 200 mm square, initial error (-150, -150, -450) mm, (20, 20, 20) deg"
camera: {focal_length: 0.016, baseline: 0.130}
target:
  points: [[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]
desired: {translation: [0.1, 0.1, 0.5], rotation: !Rpy { deg: [0, 0, 0] }}  # X_CO at the goal
initial_error: {translation: [-0.15, -0.15, -0.45], rotation: !Rpy { deg: [20, 20, 20] }}
controller: {jacobian: stereo, gain: 1.0, period: 0.05}
robot: free_camera
duration: 20.0
