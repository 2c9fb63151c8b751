"""What the node does with one measurement (filter_base's processMeasurement), and the
per-sensor counts it keeps.

A message's parts become updates when it is queued (``_updates``): the consecutive parts
that no gate can reject are fused in one update (with a selection H and independent noise
that equals fusing them in turn; tests/ekf/test_filter.py), a gated part or one with a lever
arm alone. At its tick each update (``_process``):

- initializes the fields it measures if it is the filter's first (``_process_unclean``,
  which also drops NaN/Inf fields);
- predicts to its stamp when that is ahead of the filter (dt > 0); one older than the filter
  is corrected without prediction, and the filter's time does not move back;
- is corrected, gated by the part's threshold. A GNSS fix's innovation is recorded
  (diagnostics), and after the gate has rejected every fix for ``gnss_gate_reacquire`` s
  the next one goes in (``_reacquire``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from graphloc.counts import SensorFusion
from graphloc.diagnostics import NisStats
from graphloc.ekf.parts import TWO_D_FIELDS, Part, subset

if TYPE_CHECKING:
    from graphloc.config import Config
    from graphloc.ekf.fastpath import StackedParts
    from graphloc.ekf.filter import Filter
    from graphloc.ekf.rts import RtsHistory

_MAX_DELTA = 100000.0  # filter_base::validateDelta: an absurd dt becomes 0.01 s

# One update (a part, or parts of a message stacked), and the parts it is made of: fused one
# by one if the filter is not initialized or some value is NaN/Inf. None: known to be clean.
Update = tuple[Part, list[Part] | None]


@dataclass(slots=True)
class SensorStats(SensorFusion):
    """What the node counts per sensor (its summary): the shared counts, then the EKF's."""

    timeout: float = math.inf
    nan_fields_dropped: int = 0
    older_than_filter: int = 0
    timeout_ticks: int = 0
    longest_silence: float = 0.0
    last_stamp: float | None = None
    innovations: NisStats | None = None  # GNSS fixes' NIS (diagnostics)
    rejecting_since: float | None = None  # the gate's first rejection of a run of them



class MeasurementSteps:
    """FilterNode's handling of one measurement (a part of that class: node.py)."""

    # The host's (FilterNode, node.py): what this part of it uses
    config: Config
    filter: Filter
    stats: dict[str, SensorStats]
    _stack: bool
    _stacked: StackedParts
    _history: RtsHistory | None

    # -- filter_base::processMeasurement -----------------------------------------------------
    def _updates(self, parts: list[Part]) -> list[Update]:
        """The updates a message's parts make, in order. The consecutive parts that no gate
        can reject are fused in one update: with a linear H and independent noise that equals
        fusing them one after another (the gates are what makes the order matter), at a third
        of the cost. A gated part (or one with a lever arm) goes alone. Formed when the
        message is queued: the parts do not change while they wait."""
        if len(parts) == 1:
            return [(parts[0], parts)]
        if not self._stack:
            return [(part, [part]) for part in parts]
        out: list[Update] = []
        group: list[Part] = []
        for part in parts:
            if part.stackable:
                group.append(part)
                continue
            if group:
                out.append((self._stacked(group), group))
                group = []
            out.append((part, [part]))
        if group:
            out.append((self._stacked(group), group))
        return out

    def _process(self, update: Part, parts: list[Part] | None) -> None:
        """One update (a part, or parts of one message stacked): predict to its stamp if it
        is ahead, then correct. ``parts``: what it is made of, for _process_unclean when the
        filter is not initialized or a value is NaN/Inf (None: known not to be the case)."""
        f = self.filter
        if parts is not None and not (f.initialized and math.isfinite(sum(update.values))):
            self._process_unclean(parts)
            return
        t = update.t
        dt = t - f.time
        if dt > 0:
            self._predict(dt)
        elif dt < 0:
            self.stats[update.sensor].older_than_filter += len(update.groups)
        gnss = update.groups == ("gnss",)  # its innovations are kept (diagnostics)
        fused = f.correct(update.idx, update.z, update.R, update.threshold, update.angle_pos,
                          update.lever, gnss, update.bias, update.offset, update.robust)
        if update.offset is not None and fused:
            f.offsets.fused(update.offset, t, f.x, f.P)  # type: ignore[union-attr]
        if gnss:
            st = self.stats[update.sensor]
            if st.innovations is None:
                # two_d_mode's pseudo-measurements (z, roll, pitch... held at 0) are not the
                # fix's: their innovations stay ~0, and counting them would make the mean
                # look 4x too small (9 dof where a fix has 2).
                two_d = TWO_D_FIELDS if self.config.two_d_mode else ()
                st.innovations = NisStats(sum(1 for i in update.idx if i not in two_d))
            st.innovations.add(f.last_nis)
            if update.bias is not None:
                f.biases.record(t, f.x, f.P)  # type: ignore[union-attr]
            if fused:
                st.rejecting_since = None
            else:
                fused = self._reacquire(update, st)
        if fused:
            self._count(update)
        else:
            self.stats[update.sensor].rejected_by_gate += len(update.groups)
        if dt >= 0:
            f.time = t

    def _process_unclean(self, parts: list[Part]) -> None:
        """_process before the filter is initialized or with NaN/Inf fields in z: those
        fields are dropped, and the first part left initializes the filter."""
        f = self.filter
        clean = []
        part: Part | None  # (subset() may leave nothing of it)
        for part in parts:
            if not math.isfinite(sum(part.values)):  # NaN or Inf somewhere: drop those fields
                finite = np.isfinite(part.z)
                self.stats[part.sensor].nan_fields_dropped += int((~finite).sum())
                part = subset(part, finite)
            if part is not None:
                clean.append(part)
        if not clean:
            return
        if not f.initialized:
            first = clean.pop(0)
            f.initialize(first.idx, first.z, first.R, first.lever, first.bias, first.offset)
            f.time = first.t
            if self._history is not None:
                self._history.open()
            self._count(first)
            if not clean:
                return
        if not self._stack:
            for part in clean:
                self._process(part, None)
            return
        self._process(self._stacked(clean), None)

    def _predict(self, dt: float) -> None:
        if dt > _MAX_DELTA:
            dt = 0.01
        h = self._history
        if h is not None:
            h.close(self.filter.x, self.filter.P)
        jac, scale = self.filter.predict(dt)
        if h is not None:
            h.open(jac, dt, scale, self.filter.x, self.filter.augmented_noise)

    def _count(self, update: Part) -> None:
        """The update was fused: each part stacked in it counts."""
        st = self.stats[update.sensor]
        for group in update.groups:
            st.fuse(group)


    def _reacquire(self, update: Part, st: SensorStats) -> bool:
        """After the gate rejected every fix for gnss_gate_reacquire s, the next goes in."""
        wait = self.config.ekf.gnss_gate_reacquire
        if wait is None:
            return False
        if st.rejecting_since is None:
            st.rejecting_since = update.t
            return False
        if update.t - st.rejecting_since < wait:
            return False
        self.filter.correct(update.idx, update.z, update.R, math.inf, update.angle_pos,
                            update.lever, bias=update.bias, offset=update.offset,
                            robust=update.robust)
        st.let_in_after_gate_rejected_all += 1
        st.rejecting_since = None
        return True

