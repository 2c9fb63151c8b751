"""Everything GTSAM: factors, preintegration, keyframes and the four backends."""

from graphloc.graph.smoother import GraphSmoother

__all__ = ["GraphSmoother"]
