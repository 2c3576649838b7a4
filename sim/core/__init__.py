"""totalcap.sim.core — what every layer shares: conventions, skeleton, camera, topology, errors.

Conventions (:mod:`~totalcap.sim.core.conventions`): metres, seconds, radians, Z up,
quaternions w x y z, column-vector rotations. These modules need only numpy, so importing
the package is cheap; the names below are its public API.
"""
from totalcap.sim.core.camera import Camera, look_at
from totalcap.sim.core.conventions import (
    GRAVITY,
    INCH,
    YUP_TO_ZUP,
    ZUP_TO_YUP,
    axis_angle_to_quat,
    euler_to_mat,
    euler_to_quat,
    mat_to_quat,
    quat_angle,
    quat_canonical,
    quat_conj,
    quat_fix_sign,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_slerp,
    quat_to_euler,
    quat_to_mat,
    quat_to_rotvec,
    rotvec_to_quat,
    up_axis_to_zup,
    yup_to_zup_points,
    zup_to_yup_points,
)
from totalcap.sim.core.errors import FormatError, UserError, atomic_path, atomic_write_bytes, atomic_write_text
from totalcap.sim.core.interpolation import lerp_fill, slerp_at, slerp_fill
from totalcap.sim.core.motion import Motion
from totalcap.sim.core.skeleton import Skeleton, forward_kinematics, local_from_global
from totalcap.sim.core.topology import (
    SENSOR_BONE,
    TC_JOINTS,
    TC_PARENTS,
    TC_SENSORS,
    TEST_SEQUENCES,
    TRAIN_SEQUENCES,
    default_skeleton,
)

__all__ = [
    # skeleton, motion, camera
    "Skeleton", "forward_kinematics", "local_from_global", "Motion", "Camera", "look_at",
    # the TotalCapture topology
    "TC_JOINTS", "TC_PARENTS", "TC_SENSORS", "SENSOR_BONE", "TRAIN_SEQUENCES", "TEST_SEQUENCES",
    "default_skeleton",
    # errors and atomic output
    "UserError", "FormatError", "atomic_path", "atomic_write_text", "atomic_write_bytes",
    # conventions
    "INCH", "GRAVITY", "YUP_TO_ZUP", "ZUP_TO_YUP", "up_axis_to_zup", "yup_to_zup_points", "zup_to_yup_points",
    "quat_normalize", "quat_canonical", "quat_conj", "quat_mul", "quat_rotate", "quat_to_mat", "mat_to_quat",
    "axis_angle_to_quat", "rotvec_to_quat", "quat_to_rotvec", "quat_angle", "quat_slerp", "quat_fix_sign",
    "euler_to_quat", "quat_to_euler", "euler_to_mat",
    # interpolation
    "slerp_at", "slerp_fill", "lerp_fill",
]
