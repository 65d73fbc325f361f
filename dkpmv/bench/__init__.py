"""Benchmarks behind ``scripts/bench_*.py``: the pose solvers on simulated keypoints
(:mod:`dkpmv.bench.solver`, :mod:`dkpmv.bench.fig4`), KeypointNet-SAT speed
(:mod:`dkpmv.bench.model`) and the synthetic engine's throughput (:mod:`dkpmv.bench.render`).

Submodules are imported on use: the solver benchmark needs NumPy/SciPy only, the model one
torch, the render one the EGL renderer.
"""
