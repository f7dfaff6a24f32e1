"""
The headless evaluator's parts; :mod:`koopman_nav.evaluate` is its command line and facade.

:mod:`.configs` (every core's parameters, as the nodes read them), :mod:`.loop` (the closed loop
and its log), :mod:`.references` (the truth perception and the oracle predictor that attribute
failures), :mod:`.metrics` (the run's JSON object).
"""
