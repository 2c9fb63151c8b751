# ---
# jupyter:
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # robot_localization's own bag test
#
# husky_bag1.bag with the package's own EKF parameter file and the static transform its test
# publishes. robot_localization's EKF ends at the position in husky_bag1_expected.yaml;
# graphloc's EKF should too.

# %%
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import yaml

from graphloc.experiment import Experiment

data = Path('..') / '..' / 'shared' / 'data' / 'robot_localization'
expected = yaml.safe_load((data / 'husky_bag1_expected.yaml').read_text())['ekf']
experiment = Experiment.from_files(data / 'husky_bag1.bag', data / 'husky_bag1_ekf.yaml',
                                   static_transforms=data / 'husky_bag1_expected.yaml')

# %%
for name in ('ekf', 'fixed_lag'):
    run = experiment.run(name).run  # no output folder: in memory, no files
    final = run.final.position[-1]
    d = np.linalg.norm(final - expected['final_position'])
    rtf = run.timing.real_time_factor  # None if no time was spent in the estimator
    print(f'{name:10s} final {np.round(final, 3)}  {d:.3f} m from '
          f"robot_localization (tolerance {expected['tolerance']} m), "
          f"{'-' if rtf is None else f'{rtf:.0f}x'} real time")

# %% [markdown]
# ## With the GNSS receiver: the IMU's heading reference aligned
#
# config/husky.yaml is the same file plus /fix (SBAS, 2.5 Hz). The IMU's yaw is not
# referenced to ENU: the fixes' direction of travel minus it is 90-130 deg and wanders. Both
# families estimate that offset, a random walk (the graph: a variable per keyframe; the EKF:
# a state after its 15, which each IMU yaw measures as yaw - offset). Before the alignment,
# with GNSS withheld over 60-90, 200-230 and 300-330 s: ekf 29.3 m online, isam2 51.1 m
# online and 36.5 m smoothed against the withheld fixes. With the alignment but the
# odometry's messages (0.03 m/s) taken as white, the smoother still lost to the EKF (isam2
# 4.21 m online, ekf 4.51; 2.50 m smoothed from the fixes it fused, ekf 0.74); since it
# weighs the odometry as robot_localization's process noise says
# (graph.odometry_random_walk, which a robot_localization file sets), it wins (3.5 m online
# across the gaps, 0.67 m smoothed from the fused fixes). benchmarks/bench_husky_gnss.py has
# today's figures for every estimator.

# %%
gaps = ['gps:60-90', 'gps:200-230', 'gps:300-330']
gnss = Experiment.from_files(data / 'husky_bag1.bag', Path('..') / 'config' / 'husky.yaml',
                             drops=gaps, reference='withheld')
outcome = gnss.compare(['ekf', 'fixed_lag'])
withheld = outcome.comparison.reference
for ev in outcome.comparison.evaluated:
    print(f"{ev.label:22s} {ev.metrics.ate['rmse']:.2f} m against the {len(withheld)} "
          'withheld fixes')
offsets = {name: run.summary['estimator_summary']['alignment']['imu0']
           for name, run in outcome.runs.items()}
for name, entry in offsets.items():
    print(f"{name:10s} IMU yaw offset {entry['yaw_offset_deg']:.1f} "
          f"+/- {entry['yaw_offset_sigma_deg']:.1f} deg at the end")

# %%
fig, ax = plt.subplots(figsize=(8, 3))
t0 = outcome.stream.start_time
for name, entry in offsets.items():
    h = np.array(entry['history'])
    ax.plot(h[:, 0] - t0, h[:, 1], label=name)
    ax.fill_between(h[:, 0] - t0, h[:, 1] - 3 * h[:, 2], h[:, 1] + 3 * h[:, 2], alpha=0.2)
ax.set_xlabel('s')
ax.set_ylabel('IMU yaw offset to ENU (deg), +/-3 sigma')
ax.legend()
plt.show()
