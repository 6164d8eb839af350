"""Performance benchmarks of the 1 kHz loop (``make bench``: ``python -m benchmarks.run``).

Each measurement comes with its floor (what the libraries underneath cost, measured in the same
run) and writes ``runs/bench/bench.json``; see :mod:`benchmarks.run`.
"""
