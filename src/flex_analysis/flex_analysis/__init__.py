"""The analysis of runs: metrics, the paper's claims, figures, compare, sweep and the study.

Its core is ROS-free (what a Dask worker imports): :mod:`.metrics`, :mod:`.claims`,
:mod:`.figures`, :mod:`.compare` (SNHC vs SCLC), :mod:`.sweep`, :mod:`.study` and
:mod:`.jobs` (the one job runner), :mod:`.pulse` (the open-loop pulse). Its ROS side reads
recordings: :mod:`.recording` (a bag as Samples) and :mod:`.animate` (the arm as a GIF/MP4).
"""
