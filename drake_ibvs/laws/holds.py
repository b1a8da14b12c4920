"""The latency holds: how a command computed at t_k acts over the period [t_k, t_k + T].

The command computed from the image at t_k acts from t_k + tau (the latency, 0 <= tau <= T), the
previous one before that. The free camera integrates both pieces exactly on SE(3),

    X_WC[k+1] = X_WC[k] exp(tau [V_{k-1}]) exp((T - tau) [V_k]),

and the kinematic SCARA's ideal servo integrates its joint command the same way,

    q[k+1] = q[k] + tau qdot[k-1] + (T - tau) qdot[k].

With tau = 0 there is no held command; with tau = T the new command waits for the next period
(no exp(0) round-off). A sample that is not ``moving`` (its loop has stopped) keeps its state.
``held_step`` is one period of either plant: the step, and the command it holds next.
"""

import numpy as np

from drake_ibvs import geometry


def check_latency(period: float, latency: float) -> tuple:
    """``(T, tau)`` as floats, or ValueError unless 0 <= tau <= T."""
    period, latency = float(period), float(latency)
    if not 0.0 <= latency <= period:
        raise ValueError(f"latency must be in [0, period = {period:g}] s (got {latency:g})")
    return period, latency


def _integrate(x, V, dt):
    """``geometry.integrate_body_twist`` of each sample (B, 7), (B, 6): the single kernel for one
    sample or AutoDiffXd, the batch form otherwise (the same equations)."""
    if len(x) == 1:
        return geometry.integrate_body_twist(x[0], V[0], dt)[None]
    if x.dtype == object or V.dtype == object:
        return np.array(
            [geometry.integrate_body_twist(x_b, V_b, dt) for x_b, V_b in zip(x, V, strict=True)]
        )
    return geometry.integrate_body_twist_batch(x, V, dt)


def pose_step(x, V_previous, V, period, latency, moving=None):
    """X_WC[k+1] (B, 7) of the poses x (B, 7) under the held twist ``V_previous`` (B, 6; None
    when tau = 0) and the new twist V (B, 6)."""
    index = None if moving is None or moving.all() else np.flatnonzero(moving)
    if index is not None:
        if not len(index):
            return x
        out = np.array(x)
        x, V = x[index], V[index]
        V_previous = None if V_previous is None else V_previous[index]
    if latency > 0.0:
        x = _integrate(x, V_previous, latency)
    if latency < period:
        x = _integrate(x, V, period - latency)
    if index is None:
        return x
    out[index] = x
    return out


def joint_step(q, qdot_previous, qdot, period, latency, moving=None):
    """q[k+1] (B, 4) of the joints q (B, 4) under the held command ``qdot_previous`` (B, 4; None
    when tau = 0) and the new command qdot (B, 4)."""
    if latency == 0.0:
        q_next = q + period * qdot
    else:
        q_next = q + latency * qdot_previous
        if latency < period:
            q_next = q_next + (period - latency) * qdot
    if moving is None or np.all(moving):
        return q_next
    return np.where(np.asarray(moving)[:, None], q_next, q)


def held_step(step, x, held, command, period, latency, status=None):
    """One period of a plant that holds its command: ``(x[k+1], held[k+1])`` of the states x
    (B, w) under ``step`` (``pose_step`` or ``joint_step``), the held command ``held`` (B, m;
    None when tau = 0) and the new ``command`` (B, m), which is the one held next (None when
    tau = 0: nothing is held). A sample whose ``status`` (B; None: every sample runs) is not 0
    has stopped: it keeps its state (its command is held all the same)."""
    moving = None if status is None else np.asarray(status) == 0
    x_next = step(x, held, command, period, latency, moving)
    return x_next, (None if latency == 0.0 else command)
