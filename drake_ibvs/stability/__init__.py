"""Stability analysis on the simulation's own Diagrams.

- ``linearization``: one entry point, ``linearize(scenario, at=None)`` (``Linearize``, Taylor
  approximations, exact step-map Jacobians for latency and multi-rate loops), spectral radius along
  a run, gain sweeps and the largest stable lambda T on one built loop.
- ``condition``: the paper's eq. 18 (``J_used^+ J_true`` positive) at any pose, over slices.
- ``basins``: basins of attraction, full nonlinear runs over slices and random samples.
"""
