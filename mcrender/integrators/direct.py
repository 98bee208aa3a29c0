r"""Direct illumination: the reflection equation estimated by light, BSDF, cosine or MIS sampling.

At a surface point `x` with shading normal `n`, the radiance reflected towards `w_o`
from light arriving *directly* from the emitters is

    L_r(x, w_o) = ∫_{S²} L_e(y(x, w_i), -w_i) f(x, w_i, w_o) |cos θ_i| dw_i,

`y(x, w_i)` the first surface seen from `x` along `w_i` (the sky for a ray that
escapes). An image adds the emission seen directly, `L = L_e(x, w_o) + L_r`. There are
two parametrizations of the same integral:

- **Area** (`"light"`): integrate over the emitters' surfaces. With `dw_i = |cos θ'|
  dA(y) / |x - y|²` (`θ'` the angle at `y` between the light's normal and `-w_i`),

      L_r = ∫_A L_e(y) f(w_i, w_o) |cos θ_i| |cos θ'| V(x, y) / |x - y|² dA(y),

  sampled by `scene.sample_li`: a light `l` with probability `P(l)` (by power or
  uniformly, as the scene's emitters are built), a point uniform on it (area density
  `P(l) / A_l`), converted to solid angle `p_light(w_i) = P(l) |x - y|² / (A_l
  |cos θ'|)`; the sky is one more light, sampled by uniform directions
  (`P(sky) / 4π`). The estimator is `f L_e |cos θ_i| V / p_light`.
  **Point lights** are deltas in `w_i` (`∫ δ(w_i - w_l) I / d² ... = f I cos θ / d²`):
  `sample_li` picks one with probability `P(l)` and the estimate is
  `f (I / d²) cos θ_i V / P(l)` — one light *sampled*, not all summed, so a scene with a
  single light (`P = 1`) gives the exact value with every sample.
- **Solid angle** (`"bsdf"`, `"cosine"`): draw `w_i` from a density on the sphere and
  trace the ray; its first hit gives `L_e` (0 for a non-emitter or its back side; the
  sky's radiance if it escapes). `"bsdf"` uses the BSDF's own sampler
  (`p = bsdf.pdf`, estimate `weight L_e` with `weight = f |cos θ_i| / p`), `"cosine"`
  the cosine-weighted hemisphere about `n` whatever the BSDF (`p = cos θ_i / π`,
  estimate `π f L_e`). Neither can find a point light (a direction of probability
  zero): **these two strategies estimate the light of area emitters and the sky only.**
- **MIS** (`"mis"`): `n_l` light samples and `n_b` BSDF samples combined with the
  balance or power heuristic of `mcrender.integrators.mis`,

      F = (1/n_l) Σ w_l f L_e |cos| V / p_light + (1/n_b) Σ w_b f L_e |cos| / p_bsdf,

  `w_l = h(n_l p_light, n_b p_bsdf)`, `w_b = h(n_b p_bsdf, n_l p_light)` (`p_light` of a
  BSDF-sampled ray is `scene.pdf_li` of its hit). Point-light samples get `w_l = 1`
  (BSDF sampling cannot reach them).

**Delta BSDFs** (mirror, smooth glass) reflect only along one direction, which light
and cosine sampling find with probability zero (`eval = 0` there). For them *every*
strategy uses BSDF samples (as many as the BSDF-sample count), `weight L_e` with MIS
weight 1; light samples would contribute nothing (a mirror reflecting a point light is
black: delta meets delta).

Every estimator above is **unbiased** for its integrand: each pdf is positive wherever
its integrand is (a mixture BSDF's lobe samples that fall below the horizon fail, but
the lobe's pdf is positive wherever its `f` is), the MIS weights sum to one, and
nothing is clamped. Caveats: `"bsdf"` and `"cosine"` miss point lights (above), and
cosine sampling covers the hemisphere of `n` only, so it is unbiased for reflection
(BRDFs), not for transmission.

**Gradients** with respect to BSDF and light parameters (`jax.grad`, `jax.jvp`) are
unbiased: the BSDF-sampled directions and pdfs are held fixed (`stop_gradient`) and the
weight recomputed as `f_θ |cos θ_i| / p`, whose expectation is the integral for every
`θ`; differentiating through the sampler (the moved direction, the discrete lobe choice)
would be biased. MIS weights are constants of the derivative for the same reason, and
visibility is not differentiated (`geometry`).

Per-sample kernels are written for one sample and lifted with `jax.vmap`; every
random number comes from a counter (`Sampler.uniforms` in images, `rng.uniform` with
the sample index in `estimate_point`) with its own purpose: `"light"` (3 numbers: pick
the light, then the point) and `"bsdf"` (3: the lobe, then the direction; cosine
sampling uses the last two). Every ray, shadow segments included, is a closest-hit
`scene.intersect` query (see `_techniques` for why).
"""

from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from mcrender import rng, warp
from mcrender._typing import RGB, Array, Bool, Float, PRNGKey, Scalar, Vec3
from mcrender.bsdf.base import AbstractBSDF, detached_sample
from mcrender.frame import dot, safe_divide, to_local, to_world
from mcrender.integrators.base import AbstractIntegrator, Sampler
from mcrender.integrators.mis import balance_heuristic, power_heuristic
from mcrender.scene import SurfaceInteraction

__all__ = [
    "HEURISTICS",
    "STRATEGIES",
    "DirectLighting",
    "estimate_point",
    "estimate_point_strategies",
]

STRATEGIES = ("light", "bsdf", "cosine", "mis")
"""The sampling strategies of the direct-lighting estimators."""

HEURISTICS = ("balance", "power")
"""The MIS heuristics (used by the `"mis"` strategy)."""

_HEURISTIC_FNS: dict[str, Callable] = {"balance": balance_heuristic, "power": power_heuristic}


def _check_strategy(strategy: str, heuristic: str) -> None:
    """Raise `ValueError` for an unknown strategy or heuristic name, listing the choices."""
    if strategy not in STRATEGIES:
        raise ValueError(
            f"`strategy` must be one of {', '.join(repr(s) for s in STRATEGIES)}; got {strategy!r}."
        )
    if heuristic not in HEURISTICS:
        raise ValueError(
            f"`heuristic` must be one of {', '.join(repr(h) for h in HEURISTICS)}; "
            f"got {heuristic!r}."
        )


# ----------------------------------------------------------------------------------
# The BSDF at a shading point, in world directions (one sample)
# ----------------------------------------------------------------------------------


class _ShadingPoint(NamedTuple):
    """A BSDF at a point, seen through world directions: what the kernels need.

    Either a `Scene` material at a hit (`scene.bsdf_*`, frame from
    `scene.shading_frame_normal`) or a free-standing BSDF with a given normal
    (`estimate_point`). `normal` is the local frame's `+z` axis; `is_delta` is a Python
    bool when known at trace time (one material type), else a traced boolean.
    """

    si: SurfaceInteraction
    normal: Vec3
    is_delta: bool | Bool[Array, ""]
    eval: Callable[[Vec3], RGB]
    pdf: Callable[[Vec3], Scalar]
    sample: Callable[[Float[Array, "3"]], tuple[Vec3, RGB, Scalar]]


def _material_shading(si, normal: Vec3, material: AbstractBSDF) -> _ShadingPoint:
    """A free-standing `material` at `si` with its local frame about `normal` (`+z`)."""
    wo_local = to_local(si.wo, normal)

    def sample(u):
        s = detached_sample(material, material, u, wo_local)
        return to_world(s.wi, normal), s.weight, s.pdf

    return _ShadingPoint(
        si=si,
        normal=normal,
        is_delta=bool(type(material).is_delta),
        eval=lambda wi: material.eval(to_local(wi, normal), wo_local),
        pdf=lambda wi: material.pdf(to_local(wi, normal), wo_local),
        sample=sample,
    )


def _triple(sample) -> tuple[Vec3, RGB, Scalar]:
    """`(wi, weight, pdf)` of a `BSDFSample`."""
    return sample.wi, sample.weight, sample.pdf


def _scene_shading(scene, si) -> _ShadingPoint:
    """The scene material of hit `si` (frame: `scene.shading_frame_normal(si)`)."""
    flags = {bool(type(b).is_delta) for b in scene.materials.bsdfs}
    return _ShadingPoint(
        si=si,
        normal=scene.shading_frame_normal(si),
        is_delta=flags.pop() if len(flags) == 1 else scene.bsdf_is_delta(si),
        eval=lambda wi: scene.bsdf_eval(si, wi),
        pdf=lambda wi: scene.bsdf_pdf(si, wi),
        sample=lambda u: _triple(scene.bsdf_sample(si, u)),
    )


# ----------------------------------------------------------------------------------
# The sampling techniques (one shading point, k samples each, one traversal)
# ----------------------------------------------------------------------------------


class _TechniqueSamples(NamedTuple):
    """`k` samples of one technique: unweighted values and both solid-angle pdfs.

    `value` is `f L_e |cos θ_i| / p` (0 for a failed or occluded sample), `pdf_self` the
    density of the technique that drew it, `pdf_other` the other technique's density of
    the same direction (for MIS), `is_delta` whether MIS must weigh the sample 1.
    """

    value: Float[Array, "k 3"]
    pdf_self: Float[Array, " k"]
    pdf_other: Float[Array, " k"]
    is_delta: Bool[Array, " k"]


def _techniques(
    scene,
    shading: _ShadingPoint,
    u_light: Float[Array, "k_l 3"],
    u_bsdf: Float[Array, "k_b 3"],
    needed: frozenset[str],
) -> dict[str, _TechniqueSamples]:
    """Samples of the `needed` techniques (`"light"`, `"bsdf"`, `"cosine"`) at one point.

    - light: `(w_i, L_e, p_light) = sample_li(u)`, value `f L_e |cos θ_i| V / p_light`
      (area measure converted to solid angle by `sample_li`), other pdf `bsdf.pdf(w_i)`;
    - bsdf: `(w_i, f |cos θ_i| / p, p) = bsdf.sample(u)`, value `weight L_e(first hit)`,
      other pdf `pdf_li` of the hit (directions and BSDF pdfs carry no gradient: see
      `mcrender.bsdf.detached_sample`);
    - cosine: `w_i` cosine-distributed about `n` from `u[1:3]`, `p = cos θ_i / pi`, value
      `pi f L_e(first hit)`.

    All their rays, shadow segments included, go through **one** closest-hit
    `scene.intersect` call on the stacked batch of `k_l` shadow segments and `k_b` rays
    per direction-sampling technique (a shadow segment is unoccluded iff its closest hit
    lies beyond it, `t >= t_max`). In a measurement on
    this project's 2-core CPU this halved the compile time of the MIS estimator
    (one BVH traversal loop instead of an any-hit and a closest-hit loop; an any-hit
    `scene.occluded` loop alone took about twice as long to compile as a closest-hit
    one) at about the same run time.
    """
    si = shading.si
    position = si.position
    rays: list[tuple[Array, Array]] = []
    if "light" in needed:
        lights = jax.vmap(lambda u: scene.sample_li(u, position))(u_light)
        origins, directions, t_max = jax.vmap(lambda ls: scene.shadow_ray(si, ls))(lights)
        rays.append((origins, directions))
    if "bsdf" in needed:
        wi_b, weight_b, pdf_b = jax.vmap(shading.sample)(u_bsdf)
        rays.append((jax.vmap(si.spawn_ray)(wi_b), wi_b))
    if "cosine" in needed:
        wi_local = warp.square_to_cosine_hemisphere(u_bsdf[:, 1:3])
        wi_c = jax.vmap(lambda w: to_world(w, shading.normal))(wi_local)
        rays.append((jax.vmap(si.spawn_ray)(wi_c), wi_c))
    hits = scene.intersect(
        jnp.concatenate([o for o, _ in rays]), jnp.concatenate([d for _, d in rays]), si.time
    )
    sizes = [o.shape[0] for o, _ in rays]
    bounds = [sum(sizes[:j]) for j in range(len(sizes) + 1)]
    parts = iter(
        jax.tree.map(lambda a, lo=lo, hi=hi: a[lo:hi], hits)
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)
    )

    def emitted(hit, wi):
        """`(L_e, p_light)` along each ray: the first hit's emission (the sky's if it
        escaped) and the density with which `sample_li` would produce that direction."""
        radiance = jnp.where(hit.hit[:, None], hit.emission, jax.vmap(scene.sky_le)(wi))
        return radiance, jax.vmap(lambda h: scene.pdf_li(position, h))(hit)

    out: dict[str, _TechniqueSamples] = {}
    if "light" in needed:
        unoccluded = ~(next(parts).t < t_max)
        wi = lights.direction
        f = jax.vmap(shading.eval)(wi)
        cos_i = jnp.abs(dot(wi, shading.normal[None, :]))
        value = f * lights.radiance * safe_divide(cos_i, lights.pdf)[:, None]
        out["light"] = _TechniqueSamples(
            value=jnp.where((unoccluded & (lights.pdf > 0))[:, None], value, 0.0),
            pdf_self=lights.pdf,
            pdf_other=jax.lax.stop_gradient(jax.vmap(shading.pdf)(wi)),
            is_delta=lights.is_delta,
        )
    if "bsdf" in needed:
        radiance, pdf_light = emitted(next(parts), wi_b)
        out["bsdf"] = _TechniqueSamples(
            value=jnp.where((pdf_b > 0)[:, None], weight_b * radiance, 0.0),
            pdf_self=pdf_b,
            pdf_other=pdf_light,
            is_delta=jnp.broadcast_to(jnp.asarray(shading.is_delta), pdf_b.shape),
        )
    if "cosine" in needed:
        radiance, pdf_light = emitted(next(parts), wi_c)
        pdf_c = warp.square_to_cosine_hemisphere_pdf(wi_local)
        f = jax.vmap(shading.eval)(wi_c)
        out["cosine"] = _TechniqueSamples(
            value=f * radiance * safe_divide(wi_local[:, 2], pdf_c)[:, None],
            pdf_self=pdf_c,
            pdf_other=pdf_light,
            is_delta=jnp.zeros(pdf_c.shape, bool),
        )
    return out


def _needed_techniques(strategies: tuple[str, ...], is_delta) -> frozenset[str]:
    """The techniques the strategies need; a delta BSDF needs BSDF samples only."""
    if isinstance(is_delta, bool) and is_delta:
        return frozenset({"bsdf"})
    needed = set()
    for strategy in strategies:
        needed |= {"mis": {"light", "bsdf"}}.get(strategy, {strategy})
    if not isinstance(is_delta, bool):
        needed.add("bsdf")  # the fallback of delta materials
    return frozenset(needed)


def _mean_rows(values: Float[Array, "k 3"]) -> RGB:
    """`(1/k) Σ_j values[j]`, summed in index order (bitwise independent of batching)."""
    total = values[0]
    for j in range(1, values.shape[0]):
        total = total + values[j]
    return total / values.shape[0]


def _mis_combination(light: _TechniqueSamples, bsdf: _TechniqueSamples, heuristic: str) -> RGB:
    """`(1/n_l) Σ w_l F_l + (1/n_b) Σ w_b F_b`, `w = h(n p_self, n' p_other)`; deltas weigh 1."""
    h = _HEURISTIC_FNS[heuristic]
    n_l, n_b = light.value.shape[0], bsdf.value.shape[0]
    w_l = jnp.where(light.is_delta, 1.0, h(n_l, light.pdf_self, n_b, light.pdf_other))
    w_b = jnp.where(bsdf.is_delta, 1.0, h(n_b, bsdf.pdf_self, n_l, bsdf.pdf_other))
    return _mean_rows(w_l[:, None] * light.value) + _mean_rows(w_b[:, None] * bsdf.value)


def _combine(samples: dict[str, _TechniqueSamples], strategy: str, heuristic: str) -> RGB:
    """The estimate of `strategy` from the technique samples (non-delta BSDF)."""
    if strategy == "mis":
        return _mis_combination(samples["light"], samples["bsdf"], heuristic)
    return _mean_rows(samples[strategy].value)


def _direct(
    scene,
    shading: _ShadingPoint,
    u_light: Float[Array, "k_l 3"],
    u_bsdf: Float[Array, "k_b 3"],
    strategies: tuple[str, ...],
    heuristic: str,
) -> dict[str, RGB]:
    """One sample of the direct-lighting estimator of each strategy at a shading point.

    `k_l = len(u_light)` light samples, `k_b = len(u_bsdf)` BSDF (or cosine) samples;
    the strategies share them (common random numbers). A delta BSDF gives every
    strategy the mean of its `k_b` BSDF samples (MIS weight 1).
    """
    samples = _techniques(
        scene, shading, u_light, u_bsdf, _needed_techniques(strategies, shading.is_delta)
    )
    out = {}
    for strategy in strategies:
        delta = _mean_rows(samples["bsdf"].value) if "bsdf" in samples else None
        if isinstance(shading.is_delta, bool) and shading.is_delta:
            out[strategy] = delta
            continue
        regular = _combine(samples, strategy, heuristic)
        if isinstance(shading.is_delta, bool):
            out[strategy] = regular
        else:
            out[strategy] = jnp.where(shading.is_delta, delta, regular)
    return out


# ----------------------------------------------------------------------------------
# Point queries (variance studies)
# ----------------------------------------------------------------------------------


def _point_interaction(scene, x: Vec3, n: Vec3, w_o: Vec3) -> SurfaceInteraction:
    """A `SurfaceInteraction` at a free point: normal `n`, looking back along `w_o`.

    Its ray-offset scale is the scene's largest absolute vertex coordinate (a
    conservative bound for a point on any of its triangles).
    """
    return SurfaceInteraction(
        hit=jnp.asarray(True),
        t=jnp.zeros((), jnp.float32),
        position=x,
        geometric_normal=n,
        shading_normal=n,
        wo=w_o,
        uv=jnp.zeros(2, jnp.float32),
        triangle_id=jnp.asarray(-1, jnp.int32),
        material_id=jnp.asarray(-1, jnp.int32),
        emission=jnp.zeros(3, jnp.float32),
        time=jnp.zeros((), jnp.float32),
        offset_scale=jnp.max(jnp.abs(scene.vertices)),
    )


@eqx.filter_jit
def _estimate_point(scene, x, n, w_o, material, key, num_samples, strategies, heuristic):
    """The jitted body of `estimate_point(s)`: a dict strategy -> `(num_samples, 3)`."""
    si = _point_interaction(scene, x, n, w_o)
    shading = _material_shading(si, n, material)
    index = jnp.arange(num_samples, dtype=jnp.uint32)
    u_light = rng.uniform(rng.stream(key, "light"), index, 3)
    u_bsdf = rng.uniform(rng.stream(key, "bsdf"), index, 3)

    def one(ul, ub):
        return _direct(scene, shading, ul[None], ub[None], strategies, heuristic)

    return jax.vmap(one)(u_light, u_bsdf)


def _check_point_query(material, num_samples, strategies, heuristic) -> None:
    """Raise for bad names, sample counts or materials before anything is traced."""
    for strategy in strategies:
        _check_strategy(strategy, heuristic)
    if not isinstance(num_samples, int) or num_samples < 1:
        raise ValueError(f"`num_samples` must be a positive int, got {num_samples!r}.")
    if not isinstance(material, AbstractBSDF):
        raise TypeError(
            f"`material` must be an mcrender.bsdf model, got {type(material).__name__}."
        )


def _f32(v) -> Array:
    """A float32 array (so that Python tuples do not become static jit arguments)."""
    return jnp.asarray(v, jnp.float32)


def estimate_point(
    scene,
    x: Vec3,
    n: Vec3,
    w_o: Vec3,
    material: AbstractBSDF,
    *,
    key: PRNGKey,
    num_samples: int,
    strategy: str,
    heuristic: str = "power",
) -> Float[Array, "num_samples 3"]:
    """Independent samples of the direct light reflected at one point, for variance studies.

    Each row is one sample `F_j` of the estimator of `strategy` (module docstring) of

        L_r(x, w_o) = ∫ L_e(y(x, w_i), -w_i) f(w_i, w_o) |cos θ_i| dw_i,

    without the emission at `x` itself: `"light"` (one `sample_li`, area measure
    converted to solid angle), `"bsdf"` (one BSDF sample, solid angle), `"cosine"` (one
    cosine-hemisphere direction, `p = cos θ_i / π`), `"mis"` (one light sample plus one
    BSDF sample, `heuristic`-weighted; each row costs two rays). `E[F_j] = L_r` (for
    `"bsdf"`/`"cosine"`: the part due to area lights and the sky) and `Var[F_j]` is the
    per-sample variance. The BSDF is `material` in the local frame of `n`
    (`frame.to_local`), not the scene's material at `x`; the scene supplies the emitters
    and the occluders. Shadow and BSDF rays start at `x` offset along `n`.

    Jitted (one compile per scene structure, material type, strategy and sample count).
    Differentiable with respect to the material's and the lights' parameters, with
    unbiased derivatives (module docstring, "Gradients").

    **Arguments:**

    - `scene`: a `Scene` (its lights, sky and geometry).
    - `x`: the point, `(3,)`.
    - `n`: the unit normal there (the BSDF's `+z`), `(3,)`.
    - `w_o`: the unit outgoing direction (towards the viewer), on the side of `n`.
    - `material`: any `mcrender.bsdf` model.
    - `key`: a `jax.random` key; samples are counter-based (`rng.uniform` of the sample
      index, streams `"light"` and `"bsdf"`), so sample `j` is the same for any
      `num_samples > j`.
    - `num_samples`: the number of rows.
    - `strategy`: `"light"`, `"bsdf"`, `"cosine"` or `"mis"`.
    - `heuristic`: `"balance"` or `"power"` (for `"mis"`).

    **Returns:**

    `(num_samples, 3)` float32 RGB samples; their mean estimates `L_r` without bias.
    """
    _check_point_query(material, num_samples, (strategy,), heuristic)
    out = _estimate_point(
        scene, _f32(x), _f32(n), _f32(w_o), material, key, num_samples, (strategy,), heuristic
    )
    return out[strategy]


def estimate_point_strategies(
    scene,
    x: Vec3,
    n: Vec3,
    w_o: Vec3,
    material: AbstractBSDF,
    *,
    key: PRNGKey,
    num_samples: int,
    strategies: tuple[str, ...] = STRATEGIES,
    heuristic: str = "power",
) -> dict[str, Float[Array, "num_samples 3"]]:
    """`estimate_point` for several strategies at once, with common random numbers.

    Row `j` of every strategy uses the same light sample and the same BSDF sample: the
    `"mis"` row combines exactly the `"light"` and `"bsdf"` rows' samples, and every
    strategy's column equals `estimate_point(..., strategy=s)` with the same key. One
    compiled program (one traversal per sample for all the rays) serves them all, which
    makes comparisons cheap; time strategies with `estimate_point`, which traces only
    the rays its strategy needs.

    **Arguments:** as `estimate_point`, with `strategies` a tuple of strategy names.

    **Returns:**

    A dict strategy name -> `(num_samples, 3)` samples.
    """
    strategies = tuple(strategies)
    _check_point_query(material, num_samples, strategies, heuristic)
    return _estimate_point(
        scene, _f32(x), _f32(n), _f32(w_o), material, key, num_samples, strategies, heuristic
    )


# ----------------------------------------------------------------------------------
# The image integrator
# ----------------------------------------------------------------------------------


class DirectLighting(AbstractIntegrator):
    """Direct illumination of the first surface seen from the camera.

        L(camera ray) = L_e(x, w_o) + L_r(x, w_o)          (x the first hit)
                      = L_sky                                (a ray that escapes)

    with `L_r` estimated at `x` by `strategy` (module docstring) using the scene's
    material there: emitters seen directly keep their radiance, everything else shows
    one bounce of light. Unbiased for `L_e + L_r` (for `"bsdf"`/`"cosine"`: without
    point lights, which only light sampling reaches).

    **Fields:**

    - `strategy`: `"light"`, `"bsdf"`, `"cosine"` or `"mis"` (static; default `"mis"`).
    - `heuristic`: `"balance"` or `"power"` (static; default `"power"`).
    - `num_light_samples`: light samples per camera sample (`"light"`, `"mis"`).
    - `num_bsdf_samples`: BSDF/cosine samples per camera sample (`"bsdf"`, `"cosine"`,
      `"mis"`).
    """

    strategy: str = eqx.field(static=True, default="mis")
    heuristic: str = eqx.field(static=True, default="power")
    num_light_samples: int = eqx.field(static=True, default=1)
    num_bsdf_samples: int = eqx.field(static=True, default=1)

    def __check_init__(self):
        _check_strategy(self.strategy, self.heuristic)
        for name in ("num_light_samples", "num_bsdf_samples"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"`{name}` must be a positive int, got {value!r}.")

    def radiance(
        self, scene, origin: Vec3, direction: Vec3, time: Scalar, sampler: Sampler
    ) -> tuple[RGB, dict]:
        """One sample of `L_e + L_r` at the first hit of the camera ray (`L_sky` on a miss).

        **Returns:**

        `(rgb, aux)` with `aux = {"hit", "t", "normal", "emission", "direct"}` (the
        first hit, its distance, shading normal, emitted and reflected parts).
        """
        si = scene.intersect(origin, direction, time)
        shading = _scene_shading(scene, si)
        u_light = sampler.uniforms("light", 3 * self.num_light_samples).reshape(-1, 3)
        u_bsdf = sampler.uniforms("bsdf", 3 * self.num_bsdf_samples).reshape(-1, 3)
        strategies = (self.strategy,)
        direct = _direct(scene, shading, u_light, u_bsdf, strategies, self.heuristic)
        direct = jnp.where(si.hit, direct[self.strategy], 0.0)
        value = jnp.where(si.hit, si.emission + direct, scene.sky_le(direction))
        aux = {
            "hit": si.hit,
            "t": si.t,
            "normal": si.shading_normal,
            "emission": si.emission,
            "direct": direct,
        }
        return value, aux
