"""Geometry: the image model (paper eqs. 1-2, 8-15), SE(3) poses and twists, the pseudo-inverse.

Pure functions on numpy arrays, shared by the Drake systems, the tests and the analysis; they work
on float arrays and on object arrays of ``AutoDiffXd`` (so the systems built on them are
scalar-convertible), except where a docstring says "float only". Conventions: ``conventions``.

Batch forms (``*_batch``, float only) take a leading batch dimension B (one row per sample) and
evaluate the same equations: the single and batch forms share their per-component kernels, which
are plain arithmetic on Python scalars, AutoDiffXd or numpy arrays of the B samples alike.
"""

from drake_ibvs.geometry.image_model import (
    disparities,
    features_from_image_points,
    image_points,
    mono_interaction_matrix,
    mono_interaction_matrix_batch,
    mono_project,
    mono_project_batch,
    stereo_image_jacobian,
    stereo_image_jacobian_batch,
    stereo_project,
    stereo_project_batch,
    stereo_triangulate,
)
from drake_ibvs.geometry.image_sensor import PIXEL_CENTRE_OFFSET, ImageSensor
from drake_ibvs.geometry.pseudo_inverse import (
    pseudo_inverse_apply,
    pseudo_inverse_apply_batch,
    singular_value_ratio,
)
from drake_ibvs.geometry.scalars import is_float_array, scalar_value, sqrt, values
from drake_ibvs.geometry.se3 import (
    integrate_body_twist,
    integrate_body_twist_batch,
    points_in_camera,
    points_in_camera_batch,
    pose_vector,
    quaternion_product,
    rotation_from_quaternion,
    transform_from_pose_vector,
)

__all__ = [
    "PIXEL_CENTRE_OFFSET",
    "ImageSensor",
    "disparities",
    "features_from_image_points",
    "image_points",
    "integrate_body_twist",
    "integrate_body_twist_batch",
    "is_float_array",
    "mono_interaction_matrix",
    "mono_interaction_matrix_batch",
    "mono_project",
    "mono_project_batch",
    "points_in_camera",
    "points_in_camera_batch",
    "pose_vector",
    "pseudo_inverse_apply",
    "pseudo_inverse_apply_batch",
    "quaternion_product",
    "rotation_from_quaternion",
    "scalar_value",
    "singular_value_ratio",
    "sqrt",
    "stereo_image_jacobian",
    "stereo_image_jacobian_batch",
    "stereo_project",
    "stereo_project_batch",
    "stereo_triangulate",
    "transform_from_pose_vector",
    "values",
]
