"""The laws: every block's rule, written once, between the geometry and the systems.

Each law is a pure function over a leading batch axis B: (B, ...) float arrays (B samples of one
scenario), or (B, ...) object arrays of ``AutoDiffXd`` (the scalar-converted loop that
``Linearize`` differentiates). The systems (``drake_ibvs.systems``) are port adapters over them:
they read their ports as (B, width) arrays, call the law, and write its result back; nothing
above this layer decides a rule.

- ``ibvs``: the IBVS law's pipeline (feature status, divergence, disparity, Jacobian choice, rank
  refusal, twist selection, constant or adaptive gain).
- ``view``: the camera's view rule (projection, minimum depth, sensor bounds; ``ViewRule.of`` a
  scenario).
- ``measurement``: the geometric loops' measurement model (noise, rounding to pixels, dropped
  frames, the per-(seed, block) draw streams) and what a dropped frame holds (the extractor's
  features, the controller's twist).
- ``holds``: the latency holds of the free camera and of the kinematic SCARA's servo, and the
  command each holds for the next period (``held_step``).
- ``arm``: the SCARA's arm law (twist to joint velocities) and its limits (the head's inverse
  kinematics is ``systems.scara``'s).
- ``supervision``: the first failure among a loop's statuses, and when a sample stops.

How a run's outcome is judged (thresholds, error floors, ``classify``) is no block's rule: it is
``drake_ibvs.outcome``'s.

Inside a law, the per-sample kernels of the geometry are dispatched once: a batch of one sample
(a single run) or of AutoDiffXd goes through the scalar kernels sample by sample, a larger float
batch through the vectorised forms; both evaluate the same equations (``geometry``).
"""
