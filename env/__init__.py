"""Env: trajectories and datasets, the MuJoCo quadrotor (kinematic replay and dynamic flight), IMU synthesis,
replay, the geometric controller and the closed-loop hover runner."""

from ._builtin import BUILTIN_MOTIONS, FlatMotion, builtin_motion
from ._closed_loop import HoverConfig, TrackConfig, fly_hover, fly_track, format_flights
from ._control import GeometricController, GeometricGains
from ._datasets import (
    DatasetError,
    EurocSequence,
    load_asl_ground_truth,
    load_asl_imu,
    load_euroc,
    load_sensor_yaml,
    load_tum,
    save_tum,
)
from ._dynamics import DynamicsConfig, QuadrotorDynamics
from ._gym import ToA5GHoverEnv, ToA5GTrackEnv
from ._imu import (
    ADIS16448,
    ImuData,
    ImuNoiseModel,
    ImuProfile,
    VibrationModel,
    allan_deviation,
    fit_allan_noise,
    hf_std,
)
from ._physics import QuadrotorPhysics
from ._recording import EpisodeRecorder, RunLog, blueprint, estimator_color, write_recording
from ._replay import (
    IMU_MODES,
    RADIOS,
    ReplayConfig,
    ReplayResult,
    load_motion,
    range_error_stats,
    run_replay,
    stored_channels_for,
    write_outputs,
)
from ._trajectory import Kinematics, Motion, SplineMotion, Trajectory

__all__ = [
    "ADIS16448",
    "BUILTIN_MOTIONS",
    "IMU_MODES",
    "RADIOS",
    "DatasetError",
    "DynamicsConfig",
    "EpisodeRecorder",
    "EurocSequence",
    "FlatMotion",
    "GeometricController",
    "GeometricGains",
    "HoverConfig",
    "ImuData",
    "ImuNoiseModel",
    "ImuProfile",
    "Kinematics",
    "Motion",
    "QuadrotorDynamics",
    "QuadrotorPhysics",
    "ReplayConfig",
    "ReplayResult",
    "RunLog",
    "SplineMotion",
    "ToA5GHoverEnv",
    "ToA5GTrackEnv",
    "TrackConfig",
    "Trajectory",
    "VibrationModel",
    "allan_deviation",
    "blueprint",
    "builtin_motion",
    "estimator_color",
    "fit_allan_noise",
    "fly_hover",
    "fly_track",
    "format_flights",
    "hf_std",
    "load_asl_ground_truth",
    "load_asl_imu",
    "load_euroc",
    "load_motion",
    "load_sensor_yaml",
    "load_tum",
    "range_error_stats",
    "run_replay",
    "save_tum",
    "stored_channels_for",
    "write_outputs",
    "write_recording",
]
