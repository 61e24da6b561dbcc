"""Reproduction of the paper's 2-D planner benchmarks (Fig. 2, Supplementary Sec. 1, Tables S1-S2).

A point-mass double integrator (:mod:`.env`) starts at the origin of a multi-goal layout
(:mod:`.layouts`); a planner (:mod:`.planners`: ND coarse model, potential field, two MPCs, an RL
policy) commands it every step; the runner (:mod:`.runner`) executes seeded trials in parallel
and :mod:`.tables` / :mod:`.figures` turn the results into the paper's tables and panels.

Nothing here is imported by the flight path of the product.
"""
