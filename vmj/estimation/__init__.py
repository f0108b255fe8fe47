"""The estimation layer: arrays in, Jacobians out (imports only the foundation).

- :mod:`~vmj.estimation.params`: the parameter rules (one table), ``check_k``, ``resolve_backend``
- :mod:`~vmj.estimation.norms`: the M-estimators (Table I)
- :mod:`~vmj.estimation.result`: ``Fit``, ``Status`` and the eq. (7)/(8) constants
- :mod:`~vmj.estimation.irls`: ``differences``, ``lls`` (eq. 5), ``irls`` (eq. 6, Fig. 4)
- :mod:`~vmj.estimation._irls_numpy`, :mod:`~vmj.estimation._irls_numba`
  (with :mod:`~vmj.estimation._numba_solve`): the two backends
- :mod:`~vmj.estimation.reference`: ``irls_loop``, the per-query oracle of tests and benchmarks
- :mod:`~vmj.estimation.neighbours`: k-d tree and growing neighbour indexes (A.2)
- :mod:`~vmj.estimation.estimator`: ``LocalJacobianEstimator`` (scikit-learn style)
- :mod:`~vmj.estimation.batch`: the driver of ``vmj estimate``, through the estimator
"""
