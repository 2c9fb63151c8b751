description: >
  Two IMUs, chassis odometry and GNSS; both IMUs drop out while the vehicle reverses into a bay
  after a turn (it reverses from 17.6 s to 22.8 s; imu_front is out 18-22 s, imu_rear
  18.5-24 s).
chassis:
  rate: 50
imus:
  - name: imu_front
    topic: /imu_front/data
    mount: {frame: imu_front_link, translation: [1.2, 0.0, 0.5], rpy_deg: [0, 0, 90]}
    orientation: true
    dropouts: [{start: 18, end: 22}]
  - name: imu_rear
    topic: /imu_rear/data
    rate: 50
    mount: {frame: imu_rear_link, translation: [-0.4, 0.3, 0.6], rpy_deg: [0, 0, -90]}
    accel_noise_density: 0.04
    gyro_noise_density: 0.0006
    gyro_bias: [0.002, -0.001, 0.003]
    dropouts: [{start: 18.5, end: 24}]
gnss:
  rate: 5
  mount: {frame: gps_link, translation: [0.8, 0.0, 1.6]}
script:
  - drive: {speed: 8, distance: 80}
  - turn: {speed: 5, radius: 15, angle_deg: 90}
  - stop: {decel: 5}
  - reverse: {speed: 2.5, radius: -8, angle_deg: 70}
  - stop: {}
  - drive: {speed: 6, distance: 60}
  - stop: {hold: 2}
