description: >
  A one-hour drive for scale: town blocks, a fast stretch, stops; chassis odometry, IMU
  at 100 Hz and GNSS at 5 Hz.
duration: 3600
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
script:
  - drive: {speed: 12, distance: 200}
  - turn: {speed: 7, radius: 20, angle_deg: 90}
  - drive: {speed: 20, distance: 600}
  - turn: {speed: 10, radius: 80, angle_deg: 90}
  - drive: {speed: 12, distance: 150}
  - stop: {hold: 10}
  - turn: {speed: 6, radius: 12, angle_deg: 90}
  - drive: {speed: 12, distance: 400}
  - turn: {speed: 7, radius: -25, angle_deg: 90}
  - drive: {speed: 10, distance: 200}
  - turn: {speed: 7, radius: 20, angle_deg: 180}
  - stop: {hold: 5}
