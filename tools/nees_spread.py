"""How far one log's mean NEES strays from its ideal when an estimator is exactly right.

    python tools/nees_spread.py [--tau 60] [--dof 2] [--low 1.5] [--high 6]

A receiver's bias (graphloc.gnss_error, the ``code`` class: Gauss-Markov, 60 s) dominates
the position error of an estimator that cannot observe it. Take the most favourable case:
the error is that process and the covariance reported is its true variance (NEES
e^T P^-1 e, ``dof`` components, expected value ``dof``). The mean over a log of T seconds
is then a sum of strongly correlated terms, and over a log of one or two time constants it
is nearly a single draw of chi-square(dof) / dof. The script samples it (4,000 logs per T)
and prints its 5-95 % range and how often one log, and three seeds, fall inside the band
[low, high]: the reason graphloc's consistency checks on short simulated logs pool seeds
(or hold a wide band) instead of asking it of every log.
"""

from __future__ import annotations

import argparse

import numpy as np


def log_means(duration: float, tau: float, dof: int, runs: int, dt: float,
              rng: np.random.Generator) -> np.ndarray:
    """Mean NEES over ``runs`` logs of ``duration`` s: a unit Gauss-Markov error per axis."""
    phi = np.exp(-dt / tau)
    q = np.sqrt(1.0 - phi * phi)  # keeps each axis's variance at 1
    e = rng.standard_normal((runs, dof))
    total = (e**2).sum(1)
    n = int(duration / dt)
    for _ in range(1, n):
        e = phi * e + q * rng.standard_normal((runs, dof))
        total += (e**2).sum(1)
    return total / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tau", type=float, default=60.0, help="bias correlation time, s")
    ap.add_argument("--dof", type=int, default=2, help="2: horizontal (two_d_mode), 3: xyz")
    ap.add_argument("--low", type=float, default=1.5)
    ap.add_argument("--high", type=float, default=6.0)
    ap.add_argument("--runs", type=int, default=4000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    print(f"Gauss-Markov error, tau {args.tau:g} s, {args.dof} dof (ideal NEES {args.dof}); "
          f"band [{args.low:g}, {args.high:g}]")
    for duration in (38.0, 58.0, 139.0, 300.0, 900.0):  # the simulated scenarios' lengths
        m = log_means(duration, args.tau, args.dof, args.runs, 0.1, rng)
        p = float(np.mean((m >= args.low) & (m <= args.high)))
        print(f"log of {duration:4.0f} s: mean {m.mean():.2f}, 5-95 % {np.percentile(m, 5):.2f}"
              f"-{np.percentile(m, 95):.2f}; one log inside {p:.2f}, three seeds {p**3:.2f}")


if __name__ == "__main__":
    main()
