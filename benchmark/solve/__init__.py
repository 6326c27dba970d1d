"""The solver API's harness and registry: solvers found by name, entry point or file, run over frames with every failure recorded.

The built-in solvers (``solvers/``) sit above this package and import only it and what lies below."""
