"""The design layer: loop models, margins and specifications that the controllers' design
uses, below ``experiments/``, ``limbs/`` and the commands (``tune/``, ``sweep/``).

``margins`` (the hydraulic loops' margins as they run, with the sensing delay; ``polyloop``
the polynomials of a loop mapped to s that it solves), ``freq`` (the margins of a discrete
SISO loop from its frequency response), ``electric`` (the electric joint's loop margins as it
runs: LLTC and TBVC on the plant with the sensors' delay), ``spec`` (a tuning specification:
``METRIC<=BOUND`` items and the default margins), ``lltc`` (the LLTC gains robust by design:
the single elbow's and every electric limb joint's, on ``electric``'s loop model).
``tune/`` keeps the command and the search over experiments.
"""
