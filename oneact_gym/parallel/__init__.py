"""Where the many independent jobs run: this process (the default) or a Ray cluster.

* :mod:`oneact_gym.parallel.backend` -- ``use_backend("ray", address)``: start or join Ray for
  a block; :func:`~oneact_gym.parallel.backend.active` tells generation, evaluation and the
  benchmark whether to send their jobs there (imports no Ray);
* :mod:`oneact_gym.augment.ray_replays` -- replay actors (augmentation, attempt order kept);
* :mod:`oneact_gym.evaluation.ray_eval` -- evaluation shards (one ensembling variant per task);
* :mod:`oneact_gym.experiments.bench.ray_bench` -- the benchmark grid, one Ray task per (task,
demos,
  seed) model and its cells.

Workers return episodes and results to the driver, which writes them with the one crash-safe
writer (:mod:`oneact_gym._io`), so no shared file system is needed. Training on several
processes (``torchrun`` / DDP) is :mod:`oneact_gym.policies.distributed`.
"""
