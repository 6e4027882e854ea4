"""Speed and accuracy benchmarks; ``python -m benchmarks`` runs them all (``make bench``)."""
