"""A tiny scenario for the sweep tests: 3 particles, 6 steps, 128 candidates, a small map."""

TINY = """
name = "tiny"
seed = 0
[flow]
velocity_factor = 3.0
[step]
duration = 0.05
[controller]
method = "random-search"
required_improvement = 0.02
max_candidates = 128
batch = 64
[particles]
random = { count = 3, window = [-30.0, -30.0, 30.0, 30.0], min_distance = 5.0 }
[targets]
grid = { rows = 1, cols = 3, spacing = 10.0 }
[run]
max_steps = 6
stop_rms = 0.5
[model]
mode = "map"
"""
