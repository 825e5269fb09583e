"""The HDF5 study file (schema: docs/hdf5-schema.md), one module per job.

* :mod:`fptmpc.store.format` — what each store level keeps: names, dimensions, units,
  dtypes (the single description of the layout);
* :mod:`fptmpc.store.inputs` — :class:`~fptmpc.store.inputs.StoreOptions`, the scenario
  id, the study fingerprint and the study/scenario protocols the writer takes;
* :mod:`fptmpc.store.layout` — creating the file's objects from plain data;
* :mod:`fptmpc.store.health` — checks before HDF5 sees a file, and the writer's lock;
* :mod:`fptmpc.store.read` — opening for reading, status counts, ``fptmpc check``;
* :mod:`fptmpc.store.writer` — :class:`~fptmpc.store.writer.StudyStore`, the writer;
* :mod:`fptmpc.store.upgrade` — converting schema 1 and 2 files to schema 3.

The store imports only :mod:`fptmpc.engine` and itself; the reading modules import
neither numba nor the engine.  Nothing is imported here, so that a reader loads only
what it uses.
"""
