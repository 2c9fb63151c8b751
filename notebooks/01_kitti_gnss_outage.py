# ---
# jupyter:
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # KITTI: a 60 s GNSS outage, filter against smoothers
#
# The KITTI drive shipped with gtsam (IMU at 100 Hz, GPS at 1 Hz). GPS is withheld from
# 200 s to 260 s after the first fix; every estimator sees the same stream. Every fix, the
# withheld ones included, measures what each estimator made of the outage. The experiment
# is the one `graphloc compare kitti --drop gps:200-260 --reference gnss` runs.

# %%
from pathlib import Path

from IPython.display import Image, display

from graphloc.experiment import Experiment

experiment = Experiment.from_files('kitti', Path('..') / 'config' / 'kitti.yaml',
                                   drops=['gps:200-260'], reference='gnss')
outcome = experiment.compare(['ekf', 'ekf_rts', 'isam2', 'batch'], 'kitti-outage')
stream = outcome.stream
print(sum(c.passed for c in stream.report.sensors.values()), 'measurements;',
      len(stream.withheld), 'fixes withheld')
print(stream.report['imu'].dropped, *stream.errors, sep='\n')

# %% [markdown]
# The IMU file is not all measurement: eight 1.5-1.7 s stretches are straight-line
# interpolations across gaps in the recording. The stream drops them, so the estimators meet
# them as the IMU dropouts they were; three fall inside the GPS outage, where nothing
# observes how the car turned in them.

# %%
for ev in outcome.comparison.evaluated:
    inside = ev.metrics.dropouts['inside']
    print(f"{ev.label:22s} ATE {ev.metrics.ate['rmse']:9.2f} m   "
          f"in the outage {inside['rmse']:9.2f} m")

# %% [markdown]
# The online estimates (the EKF and each smoother's newest state) can only dead-reckon
# through the outage on the IMU; the smoothed trajectories are re-estimated once GPS returns
# and bridge it.

# %%
display(Image('kitti-outage/trajectories.png'))
display(Image('kitti-outage/errors.png'))
