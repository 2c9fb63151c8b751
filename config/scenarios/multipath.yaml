description: >
  GNSS multipath in a street canyon: jumps of 10-50 m lasting 2-8 s, about two a minute,
  on a 5-minute town loop; chassis odometry, IMU and GNSS (the configuration asks for a
  Huber kernel and robot_localization's Mahalanobis gate at 5 on GNSS, as a user who knows
  the street would).
duration: 300
chassis:
  rate: 50
imus:
  - name: imu
    topic: /imu/data
    mount: {frame: imu_link, translation: [1.2, 0.0, 0.5], rpy_deg: [0, 0, 90]}
    orientation: true
gnss:
  rate: 5
  mount: {frame: gps_link, translation: [0.8, 0.0, 1.6]}
  multipath: {per_minute: 2, jump: [10, 50], duration: [2, 8]}
  robust_kernel: huber
  pose_rejection_threshold: 5
script:
  - drive: {speed: 10, distance: 120}
  - turn: {speed: 6, radius: 15, angle_deg: 90}
  - drive: {speed: 10, distance: 80}
  - turn: {speed: 6, radius: 15, angle_deg: 90}
  - drive: {speed: 10, distance: 120}
  - turn: {speed: 6, radius: 15, angle_deg: 90}
  - drive: {speed: 10, distance: 80}
  - turn: {speed: 6, radius: 15, angle_deg: 90}
