description: >
  Basic motion on chassis odometry only: straight runs, a left and a right turn, a stop.
chassis:
  rate: 50
script:
  - drive: {speed: 5, distance: 50}
  - turn: {speed: 4, radius: 15, angle_deg: 90}
  - drive: {speed: 6, distance: 40}
  - turn: {speed: 4, radius: -12, angle_deg: 90}
  - drive: {speed: 5, duration: 5}
  - stop: {hold: 2}
