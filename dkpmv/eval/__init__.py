"""Evaluation: pose metrics, the ROBI protocol (valid GTs, greedy matching, recalls), tables.

Pure NumPy/SciPy; no torch. See :mod:`dkpmv.eval.metrics`, :mod:`dkpmv.eval.protocol`,
:mod:`dkpmv.eval.tables`.
"""
