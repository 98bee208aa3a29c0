"""Estimators of light transport, each in a file named after its technique."""

from mcrender.integrators.base import AbstractIntegrator, Sampler

__all__ = ["AbstractIntegrator", "Sampler"]
