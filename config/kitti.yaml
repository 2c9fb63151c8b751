# The KITTI drive shipped with GTSAM (gtsam/Data): `graphloc run kitti` reads it.
# A sensor's topic names its file. The GPS rows are already local metric positions, so the
# world frame is the GPS's local frame and no datum is needed.
frames:
  base_link_frame: base_link
  map_frame: map
  world_frame: map
# KittiEquivBiasedImu_metadata.txt: BodyP = identity, the IMU frame is the body frame.
static_transforms:
  - parent: base_link
    child: imu_link
    translation: [0.0, 0.0, 0.0]
    rpy: [0.0, 0.0, 0.0]
sensors:
  - name: imu
    kind: imu
    topic: KittiEquivBiasedImu.txt
    frame: imu_link
    # The file has no orientation: roll/pitch/yaw cannot be fused from it.
    fuse: [vroll, vpitch, vyaw, ax, ay, az]
    # The accelerations include gravity (about +9.8 m/s^2 on z at rest). Without an IMU
    # orientation the EKF removes it with its own roll and pitch composed with the mount
    # (graphloc's extension of robot_localization's gravity removal; see graphloc.ekf).
    remove_gravitational_acceleration: true
    imu_noise:                       # the metadata file's sigmas (continuous time)
      accel_noise_density: 0.01      # m/s^2/sqrt(Hz)
      gyro_noise_density: 0.000175   # rad/s/sqrt(Hz)
      accel_bias_random_walk: 0.000167
      gyro_bias_random_walk: 2.91e-6
  - name: gps
    kind: gnss
    topic: KittiGps_converted.txt
    frame: imu_link                  # the OXTS RT3003 is GPS and IMU in one unit
    # GTSAM's IMUKittiExampleGPS uses GPS position precision 1/0.07, i.e. 0.07 m^2.
    covariance: [0.07, 0.07, 0.07]
# The EKF (graphloc.ekf): robot_localization's defaults but for the body-velocity process
# noise. Its motion model integrates v' = a and leaves out -w x v, the centripetal term of a
# turning car; on this drive (GPS speed x gyro yaw rate) RMS |w x v| = 1.0 m/s^2, i.e. about
# 1 m/s of unmodelled velocity change between 1 Hz fixes: (1.0 m/s^2)^2 x 1 s = 1.0 (m/s)^2/s,
# on each axis as the filter's body axes are only as good as its attitude (default 0.025).
ekf:
  process_noise_covariance: [0.05, 0.05, 0.06, 0.03, 0.03, 0.06, 1.0, 1.0, 1.0,
                             0.01, 0.01, 0.02, 0.01, 0.01, 0.015]
