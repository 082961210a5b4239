"""The first run: ``polarstream demo`` (stream the synthetic validation split with the shipped
weights, print the devkit scores and latencies, draw the sweep) and ``polarstream export`` (make
the shipped float16 weights and their record from a training checkpoint)."""
