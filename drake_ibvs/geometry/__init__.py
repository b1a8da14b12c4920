"""Geometry: the image model (paper eqs. 1-2, 8-15), SE(3) poses and twists, the pseudo-inverse.

Pure functions on numpy arrays, shared by the Drake systems, the tests and the analysis; they work
on float arrays and on object arrays of ``AutoDiffXd`` (so the systems built on them are
scalar-convertible), except where a docstring says "float only". Conventions: ``conventions``.
"""

from drake_ibvs.geometry.image_model import (
    disparities,
    features_from_image_points,
    image_points,
    mono_interaction_matrix,
    mono_project,
    stereo_image_jacobian,
    stereo_project,
    stereo_triangulate,
)
from drake_ibvs.geometry.image_sensor import PIXEL_CENTRE_OFFSET, ImageSensor
from drake_ibvs.geometry.pseudo_inverse import pseudo_inverse_apply, singular_value_ratio
from drake_ibvs.geometry.scalars import is_float_array, scalar_value, sqrt, values
from drake_ibvs.geometry.se3 import (
    integrate_body_twist,
    points_in_camera,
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
    "is_float_array",
    "mono_interaction_matrix",
    "mono_project",
    "points_in_camera",
    "pose_vector",
    "pseudo_inverse_apply",
    "quaternion_product",
    "rotation_from_quaternion",
    "scalar_value",
    "singular_value_ratio",
    "sqrt",
    "stereo_image_jacobian",
    "stereo_project",
    "stereo_triangulate",
    "transform_from_pose_vector",
    "values",
]
