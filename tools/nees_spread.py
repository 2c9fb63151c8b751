"""How far one log's mean NEES strays from its ideal when an estimator is exactly right.

    python tools/nees_spread.py [--tau 60] [--dof 2] [--low 1.5] [--high 6]

A receiver's bias (graphloc.gnss_error, the ``code`` class: Gauss-Markov, 60 s) dominates
the position error of an estimator that cannot observe it. Take the most favourable case:
the error is that process and the covariance reported is its true variance (NEES
e^T P^-1 e, ``dof`` components, expected value ``dof``). The mean over a log of T seconds
is then a sum of strongly correlated terms, and over a log of one or two time constants it
is nearly a single draw of chi-square(dof) (mean dof, but spread as one draw, not as the
average of thousands). The script samples it (4,000 logs per T) and prints its 5-95 %
range, how often one log, and three seeds, fall inside the band [low, high], and how often
one log has 85 % of its stamps or more inside the 95 % bound. The mean over one short log
judges poorly; the share inside the bound holds for nine logs in ten.
"""

from __future__ import annotations

import argparse

import numpy as np

# The chi-square distribution's 95 % points (the "95 % bound" of a NEES of dof components).
CHI2_95 = {1: 3.841, 2: 5.991, 3: 7.815}


def log_means(duration: float, tau: float, dof: int, runs: int, dt: float,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Over ``runs`` logs of ``duration`` s of a unit Gauss-Markov error per axis: each
    log's mean NEES, and its share of stamps inside the 95 % bound."""
    phi = np.exp(-dt / tau)
    q = np.sqrt(1.0 - phi * phi)  # keeps each axis's variance at 1
    e = rng.standard_normal((runs, dof))
    total = (e**2).sum(1)
    inside = (total <= CHI2_95[dof]).astype(float)
    n = int(duration / dt)
    for _ in range(1, n):
        e = phi * e + q * rng.standard_normal((runs, dof))
        d2 = (e**2).sum(1)
        total += d2
        inside += d2 <= CHI2_95[dof]
    return total / n, inside / n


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
        m, share = log_means(duration, args.tau, args.dof, args.runs, 0.1, rng)
        p = float(np.mean((m >= args.low) & (m <= args.high)))
        s85 = float(np.mean(share >= 0.85))
        print(f"log of {duration:4.0f} s: mean {m.mean():.2f}, 5-95 % {np.percentile(m, 5):.2f}"
              f"-{np.percentile(m, 95):.2f}; one log inside the band {p:.2f}, three seeds "
              f"{p**3:.2f}; one log with >= 85 % of its stamps inside the 95 % bound {s85:.2f}")


if __name__ == "__main__":
    main()
