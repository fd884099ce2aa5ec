"""Open problems of the paper as models with exact second moments.

Discrete time with martingale-difference channel noise, random link failures,
leader tracking and measurement delay (modules of this package), each on the one
base :class:`~consensus_env.open_problems.base.OpenProblemModel`.
"""
