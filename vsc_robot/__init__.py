"""vsc-robot: output-feedback sliding-mode tracking of robot arms (Oh & Khalil, 1994) on MuJoCo."""

__version__ = "0.1.0"
