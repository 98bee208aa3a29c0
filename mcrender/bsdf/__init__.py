"""BSDF models: per-sample kernels in the local shading frame (normal +z).

Every model implements `AbstractBSDF`: `eval(wi, wo)` (f without the cosine),
`pdf(wi, wo)` (solid angle), `sample(u, wo, mode) -> BSDFSample` and
`directional_albedo(wo)`; lift them with `jax.vmap`.
"""

from mcrender.bsdf.base import (
    IMPORTANCE,
    PARAMETER_DOMAINS,
    RADIANCE,
    TRANSPORT_MODES,
    AbstractBSDF,
    BSDFSample,
    TransportMode,
    detached_sample,
)
from mcrender.bsdf.blinn_phong import BlinnPhong
from mcrender.bsdf.dielectric import Dielectric, fresnel_dielectric
from mcrender.bsdf.lambert import Lambert
from mcrender.bsdf.measured import (
    MERL_RESOLUTION,
    MERL_SCALE,
    Measured,
    half_diff_angles,
    half_diff_to_directions,
    read_merl,
    tabulate_merl,
    write_merl,
)
from mcrender.bsdf.mirror import Mirror, mirror_direction
from mcrender.bsdf.modified_phong import ModifiedPhong
from mcrender.bsdf.phong import Phong

__all__ = [
    "IMPORTANCE",
    "PARAMETER_DOMAINS",
    "RADIANCE",
    "TRANSPORT_MODES",
    "AbstractBSDF",
    "BSDFSample",
    "TransportMode",
    "BlinnPhong",
    "Dielectric",
    "Lambert",
    "MERL_RESOLUTION",
    "MERL_SCALE",
    "Measured",
    "Mirror",
    "ModifiedPhong",
    "Phong",
    "detached_sample",
    "fresnel_dielectric",
    "half_diff_angles",
    "half_diff_to_directions",
    "mirror_direction",
    "read_merl",
    "tabulate_merl",
    "write_merl",
]
