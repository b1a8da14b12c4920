"""The SCARA's arm law: the commanded head twist to joint velocities, then the limits.

Two laws (``conventions.ArmLaw``):

- ``naive``: ``qdot = J_head^+ V``, the least-squares joint velocities for the full 6-D twist the
  IBVS law asked for (the arm cannot make wx, wy; the least squares mixes m/s and rad/s).
- ``consistent``: the IBVS law already restricted to the arm's four twist components (vx, vy, vz,
  wz: ``SCARA_TWIST_SELECTION``), and ``qdot`` solving ``S^T J_head qdot = V4`` exactly.

A head Jacobian whose rows are rank deficient (elbow stretched or folded) refuses the command:
``ARM_SINGULARITY``, zero joint velocities. Then the limits, as a real controller does them: the
command is scaled down uniformly (its direction kept) until every joint is within its velocity
limit, and a joint that would pass a position limit within one period is commanded to stop at it.
Both are reported (``flags``), never silent.
"""

import numpy as np

from drake_ibvs import geometry
from drake_ibvs.conventions import ArmLaw, Status
from drake_ibvs.laws.ibvs import pseudo_inverse_apply

# The twist components a SCARA with a downward-looking head can make: vx, vy, vz, wz.
SCARA_TWIST_SELECTION = (0, 1, 2, 5)


def joint_velocities(law: ArmLaw, J, V, q, limits, period, rank_tolerance):
    """``(qdot (B, 4), flags (B, 2), status codes (B))`` for head twists V (B, 6) at joints q
    (B, 4), with the head Jacobians J (B, 6, 4) (rows ``[v; w]`` of C in C).

    ``flags`` are ``[velocity_scaled, joints_stopped_at_a_position_limit]`` per sample (float).
    """
    if law is ArmLaw.CONSISTENT:
        rows = list(SCARA_TWIST_SELECTION)
        J, V = J[:, rows], V[:, rows]
    qdot, ok = pseudo_inverse_apply(J, V, rank_tolerance)
    flags = np.zeros((len(q), 2))
    status = np.where(ok, 0.0, float(Status.ARM_SINGULARITY))
    if np.all(ok):
        return (*apply_limits(qdot, q, limits, period), status)
    if np.any(ok):
        qdot[ok], flags[ok] = apply_limits(qdot[ok], q[ok], limits, period)
    return qdot, flags, status


def apply_limits(qdot, q, limits, period):
    """``(qdot, flags)`` (B, 4), (B, 2): the velocity limits, then the position limits."""
    values = geometry.values(qdot)
    ratio = np.max(np.abs(values) / limits.velocity, axis=1)
    scaled = ratio > 1.0
    if np.any(scaled):
        qdot = np.array(qdot)
        qdot[scaled] = qdot[scaled] / ratio[scaled, None]
        values = geometry.values(qdot)
    q_next = geometry.values(q) + period * values
    above = q_next > limits.upper
    below = q_next < limits.lower
    stopped = np.count_nonzero(above | below, axis=1)
    if np.any(stopped):
        qdot = np.where(above, (limits.upper - q) / period, qdot)
        qdot = np.where(below, (limits.lower - q) / period, qdot)
    return qdot, np.column_stack([scaled.astype(float), stopped.astype(float)])
