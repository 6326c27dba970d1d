"""The built-in solvers, one module per family.

They import only the solver API (:mod:`benchmark.solve`) and what lies below it; the registry
(:mod:`benchmark.solve.registry`) names them and loads them, as it loads every plug-in.
"""
