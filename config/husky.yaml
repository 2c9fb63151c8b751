# Clearpath Husky, robot_localization's husky_bag1.bag (../shared/data/robot_localization).
# Starts from robot_localization's own EKF parameter file for that bag (odom0 = wheel
# odometry, imu0 = the IMU, with its 15-field masks and 15x15 matrices), takes the static
# transform base_link -> imu_link the package's test publishes, and adds the GNSS receiver
# (/fix, 2.5 Hz, SBAS) that robot_localization's test leaves unused.
robot_localization: ../../shared/data/robot_localization/husky_bag1_ekf.yaml
static_transforms_file: ../../shared/data/robot_localization/husky_bag1_expected.yaml
sensors:
  - name: gps
    kind: gnss
    topic: /fix
    min_fix_status: 0        # NavSatStatus FIX or better (the bag's fixes are SBAS, 1)
static_transforms:
  # The antenna's lever arm on the Husky is not published with the bag; taken as zero.
  - parent: base_link
    child: gps
    translation: [0.0, 0.0, 0.0]
