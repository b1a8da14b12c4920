"""The paper's stability condition (eq. 18): ``J_used^+ J_true`` positive, at any camera pose.

``J_used`` is the Jacobian the loop's own controller uses (its Jacobian choice and assumed
calibration); ``J_true`` is the true image Jacobian of the loop's own camera (the true
calibration), obtained by central differences of its projection as the camera really moves along
the SE(3) exponential: independent of the analytic Jacobians the controller uses, so the
condition tests them instead of comparing a function with itself. The eigenvalues of the symmetric
part of ``J_used^+ J_true`` all positive means the image error decreases locally (for small
lambda T); with an exact Jacobian they are all 1.
"""

import numpy as np
from pydrake.math import RigidTransform

from drake_ibvs import geometry
from drake_ibvs.loop import build_loop
from drake_ibvs.scenarios import Scenario

# The step of the central differences (m and rad of the twist times one second): the truncation
# error is O(step^2) ~ 1e-12 of the entries, the round-off O(eps / step) ~ 1e-10.
FD_STEP = 1e-6


def true_image_jacobian(camera, X_CO: RigidTransform, p_OP: np.ndarray, step=FD_STEP) -> np.ndarray:
    """d s / d V of ``camera``'s features of points p_OP, the camera at X_CO moving with the body
    twist V (in C): central differences of the projection along ``X_OC exp(h [e_i])``."""
    x_OC = geometry.pose_vector(X_CO.inverse())
    columns = []
    for i in range(6):
        V = np.zeros(6)
        V[i] = 1.0
        plus = camera.project(
            geometry.points_in_camera(geometry.integrate_body_twist(x_OC, V, step), p_OP)
        )
        minus = camera.project(
            geometry.points_in_camera(geometry.integrate_body_twist(x_OC, V, -step), p_OP)
        )
        columns.append((plus - minus) / (2.0 * step))
    return np.column_stack(columns)


class ConditionModel:
    """The image Jacobian a controller uses and the true one, at any camera pose of a scenario.

    Built from the scenario's own loop: its ``IbvsController`` (Jacobian choice, assumed
    calibration, the SCARA's twist selection) and its camera (the true calibration).
    """

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.loop = build_loop(scenario, loggers=False)
        self.selection = self.loop.controller.twist_selection
        self.p_OP = scenario.p_OP

    def jacobians(self, X_CO: RigidTransform):
        """(J_used, J_true) at the camera pose X_CO, or None when a point is not in front."""
        p_CP = X_CO.multiply(self.p_OP.T).T
        if np.any(p_CP[:, 2] < self.scenario.camera.min_depth):
            return None
        camera = self.loop.camera
        s = camera.project(p_CP)
        J_true = true_image_jacobian(camera, X_CO, self.p_OP)
        J_used = self.loop.controller.jacobian(s, self.loop.desired_features, p_CP[:, 2])
        if self.selection is not None:
            columns = list(self.selection)
            J_used, J_true = J_used[:, columns], J_true[:, columns]
        return J_used, J_true

    def eigenvalues(self, X_CO: RigidTransform):
        """Eigenvalues of the symmetric part of ``J_used^+ J_true`` (ascending), or None."""
        pair = self.jacobians(X_CO)
        if pair is None:
            return None
        J_used, J_true = pair
        M = np.linalg.pinv(J_used) @ J_true
        return np.linalg.eigvalsh(0.5 * (M + M.T))


def condition_eigenvalues(scenario: Scenario, X_CO: RigidTransform):
    """The eq. 18 eigenvalues for the scenario's controller at the camera pose X_CO."""
    return ConditionModel(scenario).eigenvalues(X_CO)


def condition_map(scenario: Scenario, axis_values, make_error) -> np.ndarray:
    """The smallest eq. 18 eigenvalue over a 2-D grid of initial errors (NaN: a point behind).

    Args:
        axis_values: (values_0, values_1).
        make_error: (v0, v1) -> X_err, the camera's displacement from the goal in the goal frame.
    """
    model = ConditionModel(scenario)
    X_OC_goal = scenario.X_CO_desired.inverse()
    values_0, values_1 = axis_values
    out = np.full((len(values_1), len(values_0)), np.nan)
    for j, v1 in enumerate(values_1):
        for i, v0 in enumerate(values_0):
            X_CO = (X_OC_goal @ make_error(v0, v1)).inverse()
            eig = model.eigenvalues(X_CO)
            if eig is not None:
                out[j, i] = eig[0]
    return out
