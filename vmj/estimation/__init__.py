"""The estimation layer: arrays in, Jacobians out (imports only the foundation).

- :mod:`~vmj.estimation.params`: the parameter rules (one table), ``check_k``, ``resolve_backend``
- :mod:`~vmj.estimation.norms`: the M-estimators (Table I), the norm registry ``NORMS``
- :mod:`~vmj.estimation.starts`: the starts of IRLS, the registry ``STARTS``
- :mod:`~vmj.estimation.layouts`: the block layouts (``weighting``), the registry ``LAYOUTS``
- :mod:`~vmj.estimation.scale`: the eq. (7) scale
- :mod:`~vmj.estimation.models`: the local models (linear = the paper, affine, quadratic,
  cubic), the registry ``MODELS``
- :mod:`~vmj.estimation.config`: ``IrlsConfig`` and the named values of the core
- :mod:`~vmj.estimation.result`: ``Fit``, ``Status`` and the eq. (7)/(8) constants
- :mod:`~vmj.estimation.irls`: ``differences``, ``lls`` (eq. 5), ``irls`` = ``resolve`` + ``run``
- :mod:`~vmj.estimation._loop`, :mod:`~vmj.estimation._kernel`: the one IRLS loop, in numpy
  and compiled
- :mod:`~vmj.estimation.neighbours`: k-d tree and growing neighbour indexes (A.2)
- :mod:`~vmj.estimation.estimator`: ``LocalJacobianEstimator`` (scikit-learn style)
- :mod:`~vmj.estimation.batch`: the driver of ``vmj estimate``, through the estimator
"""
