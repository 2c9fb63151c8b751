"""robot_localization's EKF in numpy: ekf_node's timer, its sensor preparation, its filter.

``Ekf(config, frames, rts=False)`` satisfies graphloc.estimator.Estimator; with ``rts=True``
``finish()`` returns the Rauch-Tung-Striebel smoothed trajectory.
"""

from graphloc.ekf.node import Ekf

__all__ = ["Ekf"]
