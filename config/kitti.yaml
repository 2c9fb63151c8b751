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
    # Continuous-time sigmas from this drive's residuals, not the metadata file's (accel
    # 0.01, gyro 0.000175, bias walks 0.000167 / 2.91e-6): IMU dead reckoning from the
    # smoothed all-fix states misses the next fixes by 0.08 m RMS after 1 s and by ~2 m
    # after 5 s, i.e. a white-noise-equivalent accelerometer of 0.08-0.18 m/s^2/sqrt(Hz),
    # 10-20x the metadata's (vibration, scale and misalignment errors are not in it).
    # Gyro and bias walks scaled alike. Used by every KITTI test and benchmark.
    imu_noise:
      accel_noise_density: 0.2       # m/s^2/sqrt(Hz)
      gyro_noise_density: 0.002      # rad/s/sqrt(Hz)
      accel_bias_random_walk: 0.003  # m/s^3/sqrt(Hz)
      gyro_bias_random_walk: 3.0e-5  # rad/s^2/sqrt(Hz)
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
# The factor-graph smoother (graphloc.graph).
graph:
  # The fixes agree with the IMU to 0.08 m RMS over 1 s (3-D, IMU error included), so
  # their noise is at most ~0.05 m an axis, not the 0.26 m of the covariance above.
  gnss_sigma: 0.05
  # A car: the OXTS unit (x forward, y left, z up) moves along the chord of its path, up
  # to tyre slip and the lever arm between the unit and the rear axle (m/s per sqrt(Hz)).
  # With the factor off (3.0), the all-fix smoothed body velocity is 0.13 m/s RMS sideways
  # and 0.12 up, not proportional to the yaw rate (vy = L wz fits L = 0.06 m): 0.06 m over
  # a 0.5 s keyframe, i.e. 0.1 m/s per sqrt(Hz). Tighter (0.05) gives the 200-260 s GPS gap
  # 3.20 m (batch) and the alternate-fix test 0.314 m online, 0.082 m smoothed; looser
  # (0.3) 5.45 m and 0.302 / 0.080; this 3.76 m and 0.305 / 0.078.
  nonholonomic_sigma: 0.1
  nonholonomic_vertical_sigma: 0.1
  # IMU preintegration carries 0.5 s as well as 0.1 s; 5x fewer states to solve.
  keyframe_period: 0.5
  # finish() ends with a Levenberg-Marquardt pass over the whole graph (graphloc's default,
  # 5 iterations): iSAM2 relinearizes only what moved more than its threshold, and after a
  # GPS gap through IMU dropouts its smoothed trajectory is then not converged (20-80 s
  # gap: 3.10 m without the pass, batch's 1.21 m with it). 0.26 s CPU at these keyframes.
