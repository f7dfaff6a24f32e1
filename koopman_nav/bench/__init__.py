"""
Offline benchmarks of ``koopman_nav`` (pure numpy/scipy/sklearn, no ROS).

Each is ``python -m koopman_nav.bench.<name>``: ``prediction`` (the obstacle-position prediction
benchmark, on the trajectories of ``trajectories``), ``ablation``, ``closed_loop``,
``monte_carlo`` (with ``missions`` and ``monte_carlo_summary``), ``mpc`` (with
``mpc_episodes`` and ``mpc_timing``), ``cycle``, ``perception`` and ``sim``. Their figures are
drawn by :mod:`koopman_nav.figures`; their measured choices: docs/design/benchmarks.md.
"""
