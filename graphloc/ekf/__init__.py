"""robot_localization's EKF and UKF in numpy: ekf_node's / ukf_node's timer, their sensor
preparation (shared), their filters.

``Ekf(config, frames, rts=False)`` and ``Ukf(config, frames)`` satisfy
graphloc.estimator.Estimator; with ``rts=True`` ``finish()`` returns the Rauch-Tung-Striebel
smoothed trajectory.

The modules, one job each:

- node.py: the node (timer, queue, publication) and ``Ekf`` / ``Ukf``;
  processing.py: what it does with one measurement; heading.py: the heading alignment;
- sensors.py: measurements -> parts (the shared machinery and the dispatch), the models per
  kind in sensor_pose.py, sensor_twist.py, sensor_accel.py, sensor_gnss.py; parts.py: what
  an update is; layout.py: mounts, field layouts, mask rotation;
- filter.py: the EKF core; ukf.py: the unscented core; rts.py: the smoother;
  state.py: the 15-state layout; gnss_bias.py: the GNSS receivers' bias states after it;
- fastpath.py: every speed trick of the EKF, and what checks it.

Rotations come from graphloc.frames, the package's one set of rotation helpers.
"""

from graphloc.ekf.node import Ekf, FilterNode, Ukf

__all__ = ["Ekf", "FilterNode", "Ukf"]
