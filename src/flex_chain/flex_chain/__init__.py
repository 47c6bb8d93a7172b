"""The controllers composed without ROS: the chain, its compiled kernels, the offline loop.

The ROS-free composition of the four domain packages: :mod:`.chain` (ControlChain, the
Python reference of one period: reference → slow → fast → sum), :mod:`.kernels` and
:mod:`.compiled` (the same period and the whole offline run as one compiled call),
:mod:`.closed_loop` (``build_stack``, ``run_offline``) and :mod:`.samples` (Samples, the one
record type of a run). The offline loop, every deployment and the analysis run these.
"""
