description: >
  A 60 s GNSS outage in a tunnel (40 s to 100 s; the receiver reports NO_FIX) at
  motorway speed, with a gentle curve
  inside; chassis odometry, IMU and GNSS.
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
  dropouts: [{start: 40, end: 100}]
  dropout_reports: no_fix  # the receiver keeps publishing NO_FIX without a position
script:
  - drive: {speed: 20, duration: 45}
  - turn: {speed: 20, radius: 600, angle_deg: 40}
  - drive: {speed: 20, duration: 40}
  - turn: {speed: 20, radius: -800, angle_deg: 20}
  - drive: {speed: 20, duration: 10}
  - stop: {decel: 3, hold: 2}
