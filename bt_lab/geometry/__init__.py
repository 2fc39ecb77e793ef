"""SE(3) geometry: screw parameters, exp/log, ScLERP and pose distances, as functions over numpy arrays."""

from .rotations import (
    matrix_from_quaternion,
    quaternion_from_matrix,
    rotation_about,
    skew,
    transform,
    transform_inverse,
)
from .screws import (
    ScrewParameters,
    position_distance,
    rotation_distance,
    sclerp,
    sclerp_twist,
    screw_parameters,
    se3_exp,
    se3_log,
    transform_from_screw,
    unit_twist,
)

__all__ = [
    "ScrewParameters",
    "matrix_from_quaternion",
    "position_distance",
    "quaternion_from_matrix",
    "rotation_about",
    "rotation_distance",
    "sclerp",
    "sclerp_twist",
    "screw_parameters",
    "se3_exp",
    "se3_log",
    "skew",
    "transform",
    "transform_from_screw",
    "transform_inverse",
    "unit_twist",
]
