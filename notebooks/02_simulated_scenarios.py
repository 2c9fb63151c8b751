# ---
# jupyter:
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # The five simulated scenarios, against ground truth
#
# The thesis this project grew from tried its EKF in five situations; the simulator replays
# them with ground truth: basic motion, a rapid change of direction, an IMU dropout, GNSS +
# odometry only, and two IMUs dropping out while reversing.

# %%
from pathlib import Path

from graphloc.experiment import Experiment
from graphloc.sim import list_scenarios, simulate

scenarios = [name for name, _ in list_scenarios() if name[:2].isdigit()]
print(*scenarios, sep='\n')

# %%
names = ['ekf', 'ekf_rts', 'batch']
rows = {}
for scenario in scenarios:
    # 60 s of each keeps the notebook quick; `graphloc simulate` runs them whole.
    sim = simulate(scenario, Path('sim') / scenario, seed=1, duration=60, overwrite=True)
    experiment = Experiment.from_files(sim.log, sim.config, reference='/ground_truth')
    result = experiment.compare(names).comparison
    rows[scenario] = {ev.label: ev.metrics.ate['rmse'] for ev in result.evaluated}

# %%
labels = list(next(iter(rows.values())))
print(f"{'scenario':30s}" + ''.join(f'{label:>20s}' for label in labels))
for scenario, ate in rows.items():
    print(f'{scenario:30s}' + ''.join(f'{ate[label]:20.3f}' for label in labels))
