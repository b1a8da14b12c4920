"""Stability analysis on the simulation's own Diagrams.

- ``linearization``: one entry point, ``linearize(scenario, at=None)`` (``Linearize``, Taylor
  approximations, exact step-map Jacobians for latency and multi-rate loops), spectral radius along
  a run, gain sweeps and the largest stable lambda T on one built loop.
- ``condition``: the paper's eq. 18 (``J_used^+ J_true`` positive) at any pose, over slices.
- ``basins``: basins of attraction, full nonlinear runs over slices and random samples
  (``run_sweep``), with ``sweep_spec`` (what to sweep), ``sweep_result`` (the outcome and its
  files), ``pool`` (the local process pool and its signals), ``disk_arrays`` (a streamed sweep's
  arrays) and ``costs`` (a command's memory and time, estimated before any work).
"""
