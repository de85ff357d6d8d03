"""``oneact-gym bench``: the paper's Table 1 side by side, and the execution suite.

* :mod:`~oneact_gym.experiments.bench.grid` -- the grid (tasks x demos x seeds x variants), its
  config, its reports;
* :mod:`~oneact_gym.experiments.bench.cells` -- one cell: aggregation over seeds, the paper's
  number, paired tests;
* :mod:`~oneact_gym.experiments.bench.saved_policies` -- ``bench --policy NAME=DIR`` rows;
* :mod:`~oneact_gym.experiments.bench.execution_suite` and
  :mod:`~oneact_gym.experiments.bench.execution_models` -- ``bench --suite execution``: rules x
  perturbations, paired;
* :mod:`~oneact_gym.experiments.bench.ray_bench` -- the grid, one Ray task per model.
"""
