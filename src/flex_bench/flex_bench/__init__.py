"""The benchmarks of the stack: ``flexarm bench``, CPU per process, the bridge's cost, soak.

:mod:`.suite` (the transport floor, offline, lockstep and real time of every deployment),
:mod:`.cpu` (CPU per period and per process of the separate deployment, the transport
floor), :mod:`.foxglove` (the chained loop with the Foxglove bridge off and on) and
:mod:`.soak` (the real-time stack for minutes).
"""
