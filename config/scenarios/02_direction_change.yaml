description: >
  A rapid change of direction: a hard stop from 8 m/s, then reversing away on a tight lock
  (5 m radius) into another direction, and off forwards again. Chassis odometry and an IMU.
chassis:
  rate: 50
imus:
  - name: imu
    topic: /imu/data
    mount: {frame: imu_link, translation: [1.2, 0.0, 0.5], rpy_deg: [0, 0, 90]}
    orientation: true
script:
  - drive: {speed: 8, distance: 60}
  - stop: {decel: 8}
  - reverse: {speed: 3, radius: 5, angle_deg: 80}
  - stop: {decel: 6}
  - turn: {speed: 5, radius: -10, angle_deg: 30}
  - drive: {speed: 7, distance: 50}
  - stop: {hold: 2}
