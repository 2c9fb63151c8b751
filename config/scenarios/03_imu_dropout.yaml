description: >
  An IMU dropout of 10 s while driving through a curve, with chassis odometry, GNSS and
  the IMU.
chassis:
  rate: 50
imus:
  - name: imu
    topic: /imu/data
    mount: {frame: imu_link, translation: [1.2, 0.0, 0.5], rpy_deg: [0, 0, 90]}
    orientation: true
    dropouts: [{start: 20, end: 30}]
gnss:
  rate: 5
  mount: {frame: gps_link, translation: [0.8, 0.0, 1.6]}
script:
  - drive: {speed: 8, distance: 100}
  - turn: {speed: 6, radius: 25, angle_deg: 120}
  - drive: {speed: 8, distance: 120}
  - turn: {speed: 6, radius: -30, angle_deg: 60}
  - drive: {speed: 8, duration: 10}
  - stop: {hold: 2}
