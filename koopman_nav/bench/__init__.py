"""
Offline benchmarks of ``koopman_nav`` (pure numpy/scipy/sklearn/matplotlib, no ROS).

``trajectories`` holds the noise-free obstacle trajectories and the noisy sampling used by the
benchmarks; ``prediction`` is the obstacle-position prediction benchmark
(``python -m koopman_nav.bench.prediction``).
"""
