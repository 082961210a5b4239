"""The first run: ``polarstream demo`` streams the synthetic validation split with the shipped
weights, prints the devkit scores and latencies and draws the sweep."""
