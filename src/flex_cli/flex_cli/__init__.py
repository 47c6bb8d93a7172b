"""The ``flexarm`` command: a thin parser per verb over the packages' functions.

:mod:`.main` (the entry point), :mod:`.common` (exit codes, the one-line error, parser
pieces), and a module per verb group: :mod:`.run`, :mod:`.ros` (topic, node, param, echo),
:mod:`.bag`, :mod:`.analysis` (modes, pulse, design, compare, sweep, bench, soak),
:mod:`.study`.
"""
