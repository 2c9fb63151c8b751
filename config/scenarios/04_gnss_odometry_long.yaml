description: >
  GNSS and chassis odometry only, no IMU: a 15-minute drive around blocks of a town.
duration: 900
chassis:
  rate: 50
gnss:
  rate: 5
  mount: {frame: gps_link, translation: [0.8, 0.0, 1.6]}
script:
  - drive: {speed: 12, distance: 150}
  - turn: {speed: 7, radius: 20, angle_deg: 90}
  - drive: {speed: 12, distance: 90}
  - turn: {speed: 7, radius: 20, angle_deg: 90}
  - drive: {speed: 10, distance: 150}
  - turn: {speed: 7, radius: -25, angle_deg: 90}
  - drive: {speed: 12, distance: 60}
  - turn: {speed: 7, radius: 15, angle_deg: 180}
