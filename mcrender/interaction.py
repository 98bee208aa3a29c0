"""Where a ray meets the scene: the `SurfaceInteraction` record of a closest hit.

Integrators read a hit's position, normals, material and emission from it and leave
the surface with `spawn_ray`, which offsets the origin past the hit point's float
error so the new ray does not find the same triangle again.
"""

import equinox as eqx

from mcrender import geometry
from mcrender._typing import Array, Bool, Float, Int

__all__ = ["SurfaceInteraction"]


class SurfaceInteraction(eqx.Module):
    """The closest hit of a ray (or a batch of them, with leading axes).

    **Fields:**

    - `hit`: whether the ray hit anything.
    - `t`: the ray parameter of the hit (`inf` on a miss).
    - `position`: the hit point (on a miss: the ray origin).
    - `geometric_normal`: the triangle's unit normal from its winding (front side).
    - `shading_normal`: the interpolated vertex normal, in the hemisphere of
      `geometric_normal` (equal to it for flat-shaded meshes).
    - `wo`: the unit direction back towards the ray origin, `-direction`.
    - `uv`: barycentrics `(b1, b2)` of vertices 1 and 2 of the triangle.
    - `triangle_id`: the hit triangle (`-1` on a miss).
    - `material_id`: its material (`-1` on a miss).
    - `emission`: `L_e(position, wo)`, the radiance the surface emits back along the
      ray (0 for non-emitters, on the back of a one-sided emitter, and on a miss).
    - `time`: the ray's time.
    - `offset_scale`: the largest absolute vertex coordinate of the hit triangle, the
      magnitude that bounds the float error of the hit point (for `spawn_ray`).
    """

    hit: Bool[Array, "*batch"]
    t: Float[Array, "*batch"]
    position: Float[Array, "*batch 3"]
    geometric_normal: Float[Array, "*batch 3"]
    shading_normal: Float[Array, "*batch 3"]
    wo: Float[Array, "*batch 3"]
    uv: Float[Array, "*batch 2"]
    triangle_id: Int[Array, "*batch"]
    material_id: Int[Array, "*batch"]
    emission: Float[Array, "*batch 3"]
    time: Float[Array, "*batch"]
    offset_scale: Float[Array, "*batch"]

    def spawn_ray(self, direction: Float[Array, "*batch 3"]) -> Float[Array, "*batch 3"]:
        """A ray origin for leaving the surface along `direction`, offset past the error.

        `geometry.offset_ray_origin(position, geometric_normal, direction, offset_scale)`:
        the origin moves along `+-n_g` (the side of `direction`) by a bound on the float
        error of the hit point, so the new ray does not re-hit the same triangle.
        """
        return geometry.offset_ray_origin(
            self.position, self.geometric_normal, direction, self.offset_scale
        )
