"""The three ways a sweep runs its specs (see ``bench.runner``): ``serial`` (in this process,
``isolate=False``), ``processes`` (worker processes; also the isolated serial executor, with
one worker) and ``dask`` (a Dask cluster, each task in a worker process of its own). Each
takes the pending specs and records every run's row in the store (``bench.runner.record``)."""
