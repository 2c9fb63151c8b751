"""robot_localization's EKF and UKF in numpy: ekf_node's / ukf_node's timer, their sensor
preparation (shared: sensors.py), their filters (filter.py, ukf.py).

``Ekf(config, frames, rts=False)`` and ``Ukf(config, frames)`` satisfy
graphloc.estimator.Estimator; with ``rts=True`` ``finish()`` returns the Rauch-Tung-Striebel
smoothed trajectory.
"""

from graphloc.ekf.node import Ekf, FilterNode, Ukf

__all__ = ["Ekf", "FilterNode", "Ukf"]
