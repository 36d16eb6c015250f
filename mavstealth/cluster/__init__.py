"""Studies on a Dask cluster: the edge that runs :mod:`mavstealth.planning.study`'s tasks.

* :mod:`~mavstealth.cluster.engine`: the client, on a loopback ``LocalCluster`` (default) or an
  existing scheduler (``--scheduler tcp://HOST:PORT``);
* :mod:`~mavstealth.cluster.worker`: what a worker runs for one task (its formation-map cache,
  the formation-change pricing);
* :mod:`~mavstealth.cluster.runner`: futures -> per-task result files (resume), progress;
* :mod:`~mavstealth.cluster.results`: the task files, the tidy table (Parquet + CSV) and the
  JSON manifest.

``dask``, ``distributed`` and ``pyarrow`` are imported here and nowhere in the core.
"""
