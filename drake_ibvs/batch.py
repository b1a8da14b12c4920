"""Helpers of a batch run (B closed loops of one scenario at once): the initial joints of B heads
and the allocator tuning of a sweep worker. The runner itself is ``simulation.simulate_batch``.

The batch is the loop's own Diagram built for B samples (``loop.build_loop(scenario, X_errs=...)``:
every block is the same system, its ports B samples wide, over the same laws), run and classified
by ``simulation``'s one runner: ``simulate_batch(scenario, X_errs)`` gives each sample what
``simulate`` gives its single run (the status, the step it stopped at, the error norms, the final
pose; optionally the histories). Drake's framework cost is paid once per control step for the
whole batch.

Every geometric loop batches: the free camera and the kinematic SCARA, both arm laws, both camera
kinds, every Jacobian choice (``mono_estimated`` with a batched pose estimator), the finite
sensor, calibration errors, any latency 0 <= tau <= T, the adaptive gain and the measurement
models (each sample's draws from its own seed's streams). Not batched: the dynamic SCARA (a 1 ms
MultibodyPlant per sample) and rendered vision (Drake's cameras render one head).
"""

import ctypes
import sys

from drake_ibvs.loop import initial_pose_vectors
from drake_ibvs.loop_robots import scara_initial_joints

__all__ = ["initial_joint_positions", "tune_allocator"]


def tune_allocator() -> bool:
    """Keeps freed memory in the process (glibc only; process-wide; optional): returns whether it
    could.

    A batch step allocates and frees temporaries of megabytes; glibc's default returns such blocks
    to the system and page-faults them in again at the next step, which was about half the cost
    of a step at B = 5000 here. Raising its mmap and trim thresholds (``mallopt``) keeps them. The
    benchmark and sweep workers may call it; ``simulate_batch`` does not (it is the caller's
    process).
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None)
        m_trim_threshold, m_mmap_threshold = -1, -3
        # 32 MiB: glibc's largest mmap threshold on 64-bit systems.
        return bool(libc.mallopt(m_mmap_threshold, 32 << 20)) and bool(
            libc.mallopt(m_trim_threshold, 1 << 30)
        )
    except (OSError, AttributeError):
        return False


def initial_joint_positions(scenario, X_errs, X_WO=None):
    """The SCARA's joints (B, 4) at each initial head pose (``loop_robots.scara_initial_joints``).

    Raises:
        ValueError: the arm cannot reach some sample's initial head pose.
    """
    X_WO = scenario.X_WO if X_WO is None else X_WO
    return scara_initial_joints(scenario, X_WO, initial_pose_vectors(scenario, X_errs, X_WO))
