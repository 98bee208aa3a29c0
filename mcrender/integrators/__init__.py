"""Estimators of light transport, each in a file named after its technique.

- `ao`: ambient occlusion (uniform sphere, uniform hemisphere, cosine);
- `density`: density estimation for photon mapping (k-NN and fixed-radius, kernels);
- `direct`: direct illumination (light, BSDF, cosine sampling and MIS), `mis` the heuristics;
- `path`: path tracing (implicit, explicit, MIS; maximum depth and Russian roulette);
- `light`: light tracing (paths from the lights, splatted through the camera);
- `bdpt`: bidirectional path tracing (every (s, t) connection, MIS-weighted);
- `photons`, `photon_mapping`, `sppm`: photon tracing and photon maps, Jensen's photon
  mapping (NEE, caustic map, final gather), stochastic progressive photon mapping;
- `wavefront`, `roulette`: what the random walks share (scheduling, Russian roulette);
- `radiosity`: patches, Monte Carlo form factors, the linear solves.
"""

from mcrender.integrators import (
    ao,
    bdpt,
    density,
    direct,
    light,
    mis,
    path,
    photon_mapping,
    photons,
    radiosity,
    roulette,
    sppm,
    wavefront,
)
from mcrender.integrators.ao import AmbientOcclusion
from mcrender.integrators.base import AbstractIntegrator, CameraSample, Estimate, Sampler, Splats
from mcrender.integrators.bdpt import BidirectionalPathTracer
from mcrender.integrators.direct import DirectLighting
from mcrender.integrators.light import LightTracer
from mcrender.integrators.path import PathTracer
from mcrender.integrators.photon_mapping import PhotonMapper
from mcrender.integrators.photons import PhotonMap, trace_photons
from mcrender.integrators.radiosity import RadiosityIntegrator
from mcrender.integrators.sppm import StochasticPPM, render_progressive_photons

__all__ = [
    "AbstractIntegrator",
    "AmbientOcclusion",
    "BidirectionalPathTracer",
    "CameraSample",
    "DirectLighting",
    "Estimate",
    "LightTracer",
    "PathTracer",
    "PhotonMap",
    "PhotonMapper",
    "RadiosityIntegrator",
    "Sampler",
    "Splats",
    "StochasticPPM",
    "ao",
    "bdpt",
    "density",
    "direct",
    "light",
    "mis",
    "path",
    "photon_mapping",
    "photons",
    "radiosity",
    "render_progressive_photons",
    "roulette",
    "sppm",
    "trace_photons",
    "wavefront",
]
