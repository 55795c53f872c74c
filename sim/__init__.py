"""sim: the simulated station — plants with ground truth, renderer, mechanics, device twins."""
