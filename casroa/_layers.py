"""The order of casroa's rooms, lowest first (read by ``tests/test_layers.py``; drawn in
``docs/architecture.md``).  A module may import from its own room and from the rooms of lower
layers, never from a room of its own layer or of a higher one, and never from the package root
(``casroa/__init__.py`` only names what is exported).  Nothing here is imported by casroa."""

LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "_version", "jsonable", "formatting", "progress", "interrupts", "exact", "heap", "_layers"),  # leaves
    ("atomic", "cache_dirs", "toml_tables"),
    ("c_library",),  # C compiled into the kernel cache
    ("interval",),  # kernels: outward-rounded intervals
    ("poly",),  # polynomials, Taylor models
    ("nn",),  # networks
    ("systems",),  # models
    ("control",),  # linearisation, LQR, equilibria
    ("sdp",),  # SOS programming and exact positivity
    ("backends",),  # where batches run
    ("simulate",),  # integrators, outcomes, stopping sets
    ("compiled",),  # generated C
    ("engines",),  # which simulator
    ("certificates",),  # every certified set and its producers
    ("roa",),  # slice and volume estimators (read certificates only)
    ("estimators",),  # the registry of plug-ins
    ("learning",),  # data and training for a learned disturbance
    ("problems",),  # problem files -> specs -> built problems
    ("plots",),  # figures
    ("report",),  # summary.json, table.md, the results folder
    ("provers",),  # proofs in forked worker processes; proofs moved onto a translate
    ("run",),  # run_problem, run_benchmarks, rewrite_table
    ("cli",),  # argv -> run -> exit code
)
