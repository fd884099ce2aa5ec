"""Open problems of the paper as models with exact second moments.

Discrete time with martingale-difference channel noise, random link failures and
leader tracking (modules of this package).
"""
