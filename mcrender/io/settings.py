"""What a scene file says about rendering it: samples, depth, resolution, pixel filter.

A Mitsuba scene carries its render settings (the sampler's `sample_count`, the film's
size and reconstruction filter, the integrator's depths); `mcrender.scene.load(...,
with_settings=True)` returns them beside the scene as a `RenderSettings`, and
`mcrender render` uses them unless the command line overrides them. Mesh files carry
none (every field `None`).
"""

import dataclasses

__all__ = ["RenderSettings"]


@dataclasses.dataclass(frozen=True)
class RenderSettings:
    """Render settings read from a scene file; `None` where the file says nothing.

    **Fields:**

    - `integrator`: `"path"` when the file asks for a path tracer, else `None`.
    - `max_depth`: the path tracer's largest number of path segments (Mitsuba's
      `max_depth`, the same convention as `PathTracer`), or `None` for no limit
      (Mitsuba's `-1`, its default). Meaningful only when `integrator == "path"`.
    - `rr_depth`: the number of segments after which Russian roulette starts
      (Mitsuba's `rr_depth`, default 5; the same rule as `PathTracer(rr="throughput")`).
    - `spp`: samples per pixel (the sampler's `sample_count`).
    - `seed`: the sampler's `seed`.
    - `resolution`: `(width, height)` of the film.
    - `pixel_filter`: `"box"`, `"tent"` or `"gaussian"` (`render`'s `pixel_filter`).
    - `source`: the file the settings come from.
    """

    integrator: str | None = None
    max_depth: int | None = None
    rr_depth: int | None = None
    spp: int | None = None
    seed: int | None = None
    resolution: tuple[int, int] | None = None
    pixel_filter: str | None = None
    source: str = ""

    @property
    def roulette(self) -> bool:
        """Whether the file's path tracer uses Russian roulette: paths may be longer than
        `rr_depth` (the depth is unbounded, or `rr_depth < max_depth`)."""
        if self.integrator != "path" or self.rr_depth is None:
            return False
        return self.max_depth is None or self.rr_depth < self.max_depth

    def path_tracer(self, strategy: str = "mis", **overrides):
        """The `PathTracer` the file asks for (Mitsuba's `path`: NEE and BSDF sampling with
        the power heuristic, i.e. `strategy="mis"`), with `overrides` of its fields.

        Roulette is `"throughput"` from `rr_depth` on where it can act (`roulette`), else
        off. Raises `ValueError` when the file names no path tracer.
        """
        from mcrender.integrators.path import PathTracer

        if self.integrator != "path":
            raise ValueError(
                f"{self.source or 'The scene file'} names no path integrator, so there are "
                "no path tracer settings to use; build a PathTracer yourself."
            )
        fields = dict(strategy=strategy, max_depth=self.max_depth, rr=None)
        if self.roulette:
            fields.update(rr="throughput", rr_depth=self.rr_depth)
        fields.update(overrides)
        return PathTracer(**fields)
