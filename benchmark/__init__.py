"""occbench: a physically rendered benchmark for camera-based indoor positioning with ceiling LEDs.

The Python API, for a solver author in a notebook (``docs/api.md`` has a worked example)::

    import benchmark

    ds = benchmark.open_dataset("data/ci-small")         # verified: names any altered file
    obs = benchmark.observations(ds, mode="oracle")      # detect, one Observation per frame
    solver = benchmark.make_solver("pnp_sqpnp")          # or your own class with .solve(obs)
    mine = {o.frame_id: solver.solve(o) for o in obs}    # Estimate records
    table = benchmark.evaluate(ds, estimates={"mine": mine}, observations=obs)

- :func:`open_dataset` reads a dataset folder made by ``occbench render``;
- :func:`observations` detects the LEDs of every frame (ids from the ground truth, ``oracle``, or
  decoded from the light, ``decoded``) and gives each frame as the :class:`Observation` a solver
  receives;
- :func:`make_solver` builds a built-in, an installed plug-in or a ``path/to/file.py:Class``;
- :func:`evaluate` runs solvers in the harness and/or scores your own estimates, and returns the
  metrics table ``occbench evaluate`` writes (RMSE per axis, failures, Cramér–Rao bound);
- :func:`load_scene` reads and validates a scene file or preset (a :class:`Scene`);
- the records: :class:`Observation`, :class:`Estimate`, :class:`Detections`, :class:`ImuPrior`,
  :class:`Camera`, :class:`LedMap`, :class:`Pose`; user errors are :class:`OccbenchError`.

Names are imported on first use, so ``import benchmark`` itself loads nothing heavy.  The stages,
records and conventions are described in ``docs/design.md``.
"""
import importlib as _importlib

#: public name -> the module that defines it
_EXPORTS = {
    "open_dataset": "benchmark.data.reader",
    "observations": "benchmark.run.observe",
    "evaluate": "benchmark.run.evaluation",
    "make_solver": "benchmark.solve.registry",
    "Scene": "benchmark.scene",
    "load_scene": "benchmark.scene",
    "Observation": "benchmark.core.records",
    "Estimate": "benchmark.core.records",
    "Detections": "benchmark.core.records",
    "ImuPrior": "benchmark.core.frames",
    "Camera": "benchmark.core.camera",
    "LedMap": "benchmark.core.frames",
    "Pose": "benchmark.core.frames",
    "OccbenchError": "benchmark.core.exceptions",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'benchmark' has no attribute {name!r}")
    value = getattr(_importlib.import_module(module), name)
    globals()[name] = value          # once: later look-ups do not come back here
    return value


def __dir__() -> list[str]:
    return sorted(set(__all__) | {k for k in globals() if k.startswith("__")})
