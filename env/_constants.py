"""Names of the MJCF elements the code reads (one place, as dm_control does)."""

ROOT_JOINT = "root"
BODY = "quadrotor"
IMU_SITE = "imu"
GYRO = "gyro"
ACCELEROMETER = "accelerometer"
ROTORS = ("fr", "fl", "rl", "rr")
THRUST_ACTUATORS = tuple(f"thrust_{r}" for r in ROTORS)
BS_MARKERS = tuple(f"bs_{k}" for k in range(8))
HOVER_KEY = "hover"
