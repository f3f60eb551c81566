"""tvflow's benchmarks, installed with the package as `tvflow.benchmarks`.

`tvflow bench` runs `tvflow.benchmarks.kernels` from any install, a wheel included; from
a clone, `python benchmarks/kernels.py` runs the same script. Each script prints a table
and writes JSON, timing against a baseline measured in the same run.
"""
