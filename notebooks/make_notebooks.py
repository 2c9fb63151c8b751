"""Writes the notebooks from these cell lists (outputs stripped): edit here, run, commit.

    python notebooks/make_notebooks.py
"""

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent

NOTEBOOKS = {
    "01_kitti_gnss_outage.ipynb": [
        new_markdown_cell(
            "# KITTI: a 60 s GNSS outage, filter against smoothers\n\n"
            "The KITTI drive shipped with gtsam (IMU at 100 Hz, GPS at 1 Hz). GPS is withheld "
            "from 200 s to 260 s after the first fix; every estimator sees the same stream. "
            "The withheld fixes measure what each estimator made of the outage."
        ),
        new_code_cell(
            "from pathlib import Path\n\n"
            "from IPython.display import Image, display\n\n"
            "from graphloc.config import load_config\n"
            "from graphloc.estimator import make_estimator\n"
            "from graphloc.evaluation import compare, dropout_windows, load_reference\n"
            "from graphloc.sources import open_stream\n\n"
            "config = load_config(Path('..') / 'config' / 'kitti.yaml')\n"
            "stream = open_stream('kitti', config, drops=['gps:200-260'])\n"
            "measurements = list(stream)\n"
            "print(len(measurements), 'measurements;', len(stream.withheld), 'fixes withheld')\n"
            "print(stream.report['imu'].dropped, *stream.errors, sep='\\n')"
        ),
        new_markdown_cell(
            "The IMU file is not all measurement: eight 1.5-1.7 s stretches are straight-line "
            "interpolations across gaps in the recording. The stream drops them, so the "
            "estimators meet them as the IMU dropouts they were; three fall inside the GPS "
            "outage, where nothing observes how the car turned in them."
        ),
        new_code_cell(
            "names = ['ekf', 'ekf_rts', 'isam2', 'batch']\n"
            "result = compare(\n"
            "    measurements,\n"
            "    {n: (lambda n=n: make_estimator(n, config, stream.frames)) for n in names},\n"
            "    reference=load_reference('gnss', 'kitti', stream.withheld, measurements),\n"
            "    windows=dropout_windows(stream.drops, stream.start_time),\n"
            "    out_dir=Path('kitti-outage'),\n"
            ")\n"
            "for ev in result.evaluated:\n"
            "    inside = ev.metrics.dropouts['inside']\n"
            "    print(f\"{ev.label:22s} ATE {ev.metrics.ate['rmse']:9.2f} m   \"\n"
            "          f\"in the outage {inside['rmse']:9.2f} m\")"
        ),
        new_markdown_cell(
            "The online estimates (the EKF and each smoother's newest state) can only dead-"
            "reckon through the outage on the IMU; the smoothed trajectories are re-estimated "
            "once GPS returns and bridge it."
        ),
        new_code_cell(
            "display(Image('kitti-outage/trajectories.png'))\n"
            "display(Image('kitti-outage/errors.png'))"
        ),
    ],
    "02_simulated_scenarios.ipynb": [
        new_markdown_cell(
            "# The five simulated scenarios, against ground truth\n\n"
            "The thesis this project grew from tried its EKF in five situations; the simulator "
            "replays them with ground truth: basic motion, a rapid change of direction, an IMU "
            "dropout, GNSS + odometry only, and two IMUs dropping out while reversing."
        ),
        new_code_cell(
            "from pathlib import Path\n\n"
            "from graphloc.config import load_config\n"
            "from graphloc.estimator import make_estimator\n"
            "from graphloc.evaluation import compare, reference_from_topic\n"
            "from graphloc.sim import list_scenarios, simulate\n"
            "from graphloc.sources import open_stream\n\n"
            "scenarios = [name for name, _ in list_scenarios() if name[:2].isdigit()]\n"
            "scenarios"
        ),
        new_code_cell(
            "names = ['ekf', 'ekf_rts', 'batch']\n"
            "rows = {}\n"
            "for scenario in scenarios:\n"
            "    # 60 s of each keeps the notebook quick; `graphloc simulate` runs them whole.\n"
            "    sim = simulate(scenario, Path('sim') / scenario, seed=1, duration=60,\n"
            "                   overwrite=True)\n"
            "    config = load_config(sim.config)\n"
            "    stream = open_stream(sim.log, config)\n"
            "    measurements = list(stream)\n"
            "    result = compare(\n"
            "        measurements,\n"
            "        {n: (lambda n=n, c=config, f=stream.frames: make_estimator(n, c, f))\n"
            "         for n in names},\n"
            "        reference=reference_from_topic(sim.log, '/ground_truth'),\n"
            "    )\n"
            "    rows[scenario] = {ev.label: ev.metrics.ate['rmse'] for ev in result.evaluated}"
        ),
        new_code_cell(
            "labels = list(next(iter(rows.values())))\n"
            "print(f\"{'scenario':30s}\" + ''.join(f'{l:>20s}' for l in labels))\n"
            "for scenario, ate in rows.items():\n"
            "    print(f'{scenario:30s}' + ''.join(f'{ate[l]:20.3f}' for l in labels))"
        ),
    ],
    "03_robot_localization_bag.ipynb": [
        new_markdown_cell(
            "# robot_localization's own bag test\n\n"
            "husky_bag1.bag with the package's own EKF parameter file and the static transform "
            "its test publishes. robot_localization's EKF ends at the position in "
            "husky_bag1_expected.yaml; graphloc's EKF should too."
        ),
        new_code_cell(
            "from pathlib import Path\n\n"
            "import numpy as np\n"
            "import yaml\n\n"
            "from graphloc.config import load_config\n"
            "from graphloc.estimator import make_estimator\n"
            "from graphloc.pipeline import run_estimator\n"
            "from graphloc.sources import open_stream\n\n"
            "data = Path('..') / '..' / 'shared' / 'data' / 'robot_localization'\n"
            "expected = yaml.safe_load((data / 'husky_bag1_expected.yaml').read_text())['ekf']\n"
            "config = load_config(data / 'husky_bag1_ekf.yaml',\n"
            "                     static_transforms=data / 'husky_bag1_expected.yaml')\n"
            "stream = open_stream(data / 'husky_bag1.bag', config)\n"
            "measurements = list(stream)"
        ),
        new_code_cell(
            "for name in ('ekf', 'fixed_lag'):\n"
            "    run = run_estimator(measurements, make_estimator(name, config, stream.frames))\n"
            "    final = run.final.position[-1]\n"
            "    d = np.linalg.norm(final - expected['final_position'])\n"
            "    print(f'{name:10s} final {np.round(final, 3)}  {d:.3f} m from '\n"
            "          f\"robot_localization (tolerance {expected['tolerance']} m), \"\n"
            "          f'{run.real_time_factor:.0f}x real time')"
        ),
        new_markdown_cell(
            "## With the GNSS receiver: the IMU's heading reference aligned\n\n"
            "config/husky.yaml is the same file plus /fix (SBAS, 2.5 Hz). The IMU's yaw is "
            "not referenced to ENU: the fixes' direction of travel minus it is 90-130 deg and "
            "wanders. Both families estimate that offset (the graph: a variable per keyframe, "
            "a random walk; the EKF: a filter beside its 15 states fed by the fixes' track). "
            "Before the alignment, with GNSS withheld over 60-90, 200-230 and 300-330 s: ekf "
            "29.3 m online, isam2 51.1 m online and 36.5 m smoothed against the withheld "
            "fixes (benchmarks/bench_husky_gnss.py has today's figures for every estimator)."
        ),
        new_code_cell(
            "from graphloc.measurements import Gnss\n\n"
            "gaps = ['gps:60-90', 'gps:200-230', 'gps:300-330']\n"
            "gconfig = load_config(Path('..') / 'config' / 'husky.yaml')\n"
            "gstream = open_stream(data / 'husky_bag1.bag', gconfig, drops=gaps)\n"
            "gms = list(gstream)\n"
            "withheld = [m for m in gstream.withheld if isinstance(m, Gnss)]\n\n"
            "def rmse(traj, fixes):\n"
            "    t = np.array([f.t for f in fixes])\n"
            "    p = np.array([f.position[:2] for f in fixes])\n"
            "    e = [np.interp(t, traj.t, traj.position[:, k]) - p[:, k] for k in range(2)]\n"
            "    return float(np.sqrt(np.mean(np.square(e).sum(0))))\n\n"
            "offsets = {}\n"
            "for name in ('ekf', 'fixed_lag'):\n"
            "    run = run_estimator(gms, make_estimator(name, gconfig, gstream.frames))\n"
            "    offsets[name] = run.summary['estimator_summary']['alignment']['imu0']\n"
            "    print(f'{name:10s} online {rmse(run.online, withheld):.2f} m, final '\n"
            "          f'{rmse(run.final, withheld):.2f} m against the {len(withheld)} '\n"
            "          f\"withheld fixes; IMU yaw offset {offsets[name]['yaw_offset_deg']:.1f} \"\n"
            "          f\"+/- {offsets[name]['yaw_offset_sigma_deg']:.1f} deg at the end\")"
        ),
        new_code_cell(
            "import matplotlib.pyplot as plt\n\n"
            "fig, ax = plt.subplots(figsize=(8, 3))\n"
            "t0 = gms[0].t\n"
            "for name, entry in offsets.items():\n"
            "    h = np.array(entry['history'])\n"
            "    ax.plot(h[:, 0] - t0, h[:, 1], label=name)\n"
            "    ax.fill_between(h[:, 0] - t0, h[:, 1] - 3 * h[:, 2], h[:, 1] + 3 * h[:, 2],\n"
            "                    alpha=0.2)\n"
            "ax.set_xlabel('s')\n"
            "ax.set_ylabel('IMU yaw offset to ENU (deg), +/-3 sigma')\n"
            "ax.legend()\n"
            "plt.show()"
        ),
    ],
}


def main() -> None:
    for name, cells in NOTEBOOKS.items():
        nb = new_notebook(cells=cells)
        nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3",
                                     "language": "python"}
        nbformat.write(nb, HERE / name)


if __name__ == "__main__":
    main()
