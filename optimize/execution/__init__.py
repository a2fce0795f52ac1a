"""The execution layer: where designs are evaluated and ACA generations advance.

:mod:`.objective` evaluates designs on one FMU driver (the worst case of a peak output over a
set of speeds); :mod:`.generation` is the generation loop of a batch of ACA runs (ask, evaluate,
tell); :mod:`.backend` declares the :class:`~.backend.Backend` protocol that the study drives,
implemented in this process and in worker processes (:mod:`.local`) and on a Dask cluster
(:mod:`.dask`). Where a run advances never changes its results.
"""
