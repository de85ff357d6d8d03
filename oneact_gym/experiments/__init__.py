"""The experiments: the main job, the Table 1 grid, the execution suite, and what they share.

* :mod:`~oneact_gym.experiments.stages` -- the resumable stages ``run`` and ``bench`` share:
  the dataset, the trained policy, the cached evaluation of every mode, the evaluation envs;
* :mod:`~oneact_gym.experiments.run` -- ``oneact-gym run``: one demo -> dataset -> ACT ->
  success of every mode, and its report;
* :mod:`~oneact_gym.experiments.bench` -- ``oneact-gym bench``: the Table 1 grid and its cells,
  saved policies beside it, the execution suite, the grid on Ray;
* :mod:`~oneact_gym.experiments.baselines` -- imitation's BC on our datasets.
"""
