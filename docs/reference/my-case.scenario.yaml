name: my-case
camera:
  focal_length: 0.016           # f (m)
  baseline: 0.130               # d (m)
  min_depth: 0.001              # nearer than this along the axis counts as behind (m)
  sensor: {width: 1920, height: 1440, pixel_size: 10.0e-6}   # optional; default unbounded
target:
  points: [[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]  # p_OP (m), >= 3, not collinear
  X_WO: {translation: [0, 0, 0]}  # the target in the world (a SCARA's base frame); default W = O
  disc_radius: 0.02             # the discs the rendered cameras see (m)
desired: {translation: [0.1, 0.1, 0.5], rotation: !Rpy { deg: [0, 0, 0] }}   # X_CO at the goal
initial_error: {translation: [-0.15, -0.15, -0.45], rotation: !Rpy { deg: [20, 20, 20] }}  # X_err
controller:
  jacobian: stereo              # stereo | mono_desired | mono_current | mono_mean | mono_estimated
  gain: 1.0                     # lambda (1/s)
  period: 0.05                  # T (s)
  latency: 0.0                  # tau (s): the command from the image at t_k acts from t_k + tau
  # latency_periods: 1          # shorthand: 0 or 1 period (set one of the two, or both alike)
  rank_tolerance: 1.0e-6        # smallest sigma_min / sigma_max accepted
  # adaptive_gain: {at_zero: 4.0, at_infinity: 0.4, slope_at_zero: 30.0}  # ViSP's adaptive gain (replaces gain; argument: twist | image_error)
measurement:                    # vision: geometric only; all off by default (exact features)
  noise_std: 1.0e-6             # Gaussian noise on each image coordinate (m on the image plane)
  pixel_noise_std: 0.1          # the same in pixels (needs camera.sensor); adds to noise_std
  quantize: true                # round each image point to its pixel's centre (needs camera.sensor)
  dropout_probability: 0.05     # a sample's frame is lost: the controller holds its previous command
  seed: 0                       # the draws of sample k depend on (seed, k) only
calibration:                    # what the controllers assume (default: the truth)
  focal_length: 0.0184          # the f the IBVS law uses (m); the camera sees with camera.focal_length
  baseline: 0.11                # the d it uses (m)
  # head_mounting_error: {translation: [0.004, 0, 0]}  # SCARA only: true head frame in the URDF's
robot: free_camera              # free_camera | scara_kinematic | scara_dynamic
scara:                          # SCARA robots only
  law: consistent               # consistent: IBVS on (vx, vy, vz, wz), solved exactly; naive: 6-D twist, least squares
  elbow: 1                      # sign of the elbow angle at the start
  plant_time_step: 0.001        # scara_dynamic: the MultibodyPlant's step (s)
  velocity_gain: 100.0          # scara_dynamic: the servo's Kv (1/s)
vision: geometric               # geometric | rendered (needs camera.sensor)
extraction:                     # vision: rendered only
  threshold: 0.5                # binary threshold, fraction of full scale
  min_blob_area: 20             # px
  search_radius: 40.0           # px: the largest motion of a blob between two samples
  epipolar_tolerance: 2.0       # px
duration: 20.0                  # s
convergence_tolerance: 1.0e-6   # of the initial error norm
divergence_ratio: 100.0         # of the initial error norm
