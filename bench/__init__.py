"""Benchmarks of structctl_ros (figures written to ``bench/results/``, never asserted).

Run ``python -m bench.run_all [--smoke] [--only P3,P4]``; see ``bench/README.md``.
"""
