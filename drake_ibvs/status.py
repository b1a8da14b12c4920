"""Loop status codes, shared by the camera, the controller, the supervisor and the CLI.

A status travels through the diagram as a 1-vector (Drake vector ports carry the scalar type), so
the codes are small integers. ``RUNNING`` (0) means "no failure so far"; the others stop the loop,
except ``CONVERGED``, ``MAX_TIME``, ``DIVERGED``, ``JOINT_LIMIT`` and ``UNREACHABLE``, which
``simulate`` assigns when a run ends (``DIVERGED`` also stops a loop whose error blows up).
"""

import enum


class Status(enum.IntEnum):
    RUNNING = 0
    CONVERGED = 1
    MAX_TIME = 2
    DIVERGED = 3
    POINT_BEHIND_CAMERA = 4
    FEATURE_OUT_OF_VIEW = 5
    SINGULAR_JACOBIAN = 6
    INVALID_DISPARITY = 7
    JOINT_LIMIT = 8
    UNREACHABLE = 9
    ARM_SINGULARITY = 10
    FEATURE_LOST = 11

    @property
    def label(self) -> str:
        """The name used in files and on the command line, e.g. ``point_behind_camera``."""
        return self.name.lower()

    @classmethod
    def from_code(cls, code) -> "Status":
        """The status of a code carried by a port (float, or AutoDiffXd after scalar conversion)."""
        value = code.value() if hasattr(code, "value") and callable(code.value) else code
        return cls(int(round(float(value))))
