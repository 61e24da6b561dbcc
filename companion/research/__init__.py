"""Research code: the paper's reproductions and analyses, apart from the product.

- :mod:`.arena`: the paper's 2-D planner comparison (Fig. 2, Tables S1-S2) in a point-mass arena
  (ND, potential field, two MPCs, an RL policy); run by ``companion bench paper`` and
  ``./dev bench paper``.
- :mod:`.sim`: the 2-D closed loop with analytic evidence (Fig. 4) and the decision-separation
  sweeps; run by ``companion sim``.
- :mod:`.bifurcation`: the two-option pitchfork analysis (``mu*``, ``theta*``, continuation);
  run by ``companion bifurcation``.

The service (``companion run``) never imports this package; ``tests/core/test_layering.py``
checks it. Research code may import the product (dynamics, camera model, controller), never the
other way round, except lazily inside the CLI commands above.
"""
