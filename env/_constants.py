"""Names of the MJCF elements the code reads (one place, as dm_control does)."""

ROOT_JOINT = "root"
BODY = "quadrotor"
IMU_SITE = "imu"
GYRO = "gyro"
ACCELEROMETER = "accelerometer"
ROTORS = ("fr", "fl", "rl", "rr")
THRUST_ACTUATORS = tuple(f"thrust_{r}" for r in ROTORS)
HOVER_KEY = "hover"
