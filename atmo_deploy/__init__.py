"""atmo-deploy: the sim-to-real pipeline for the ATMO morpho-transition quadrotor."""

__version__ = "0.1.0"
