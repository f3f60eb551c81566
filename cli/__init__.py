"""tvflow: model predictive control of laser-induced thermoviscous flows.

Subpackages:
    tvflow.core      the shared vocabulary: Plant, Observation, ActOutcome, StopReason,
                     scan segments, the validator, the error roots (numpy only)
    tvflow.kernels   flow model and trajectory kernels (Taichi, CPU or CUDA)
    tvflow.engine    objectives, assignment, controllers, simulation, step loop
    tvflow.hardware  camera and scanner interfaces, drivers, simulated microscope
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
