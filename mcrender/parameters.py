r"""The differentiable parameters of a scene, by name: read them, set them, tie them.

A scene's differentiable parameters are its materials' BSDF parameters and its
emitters' radiances; its geometry (emitters' included) is not (visibility is not
differentiated). Each has a name:

- `"<material>.<field>"`: a BSDF parameter, every array field of the material's BSDF,
  e.g. `"left_wall.albedo"`, `"tall_block.kd"`, `"tall_block.exponent"`,
  `"short_block.scale"` (the field's shape);
- `"<material>.emission"`: the radiance `L_e` an emissive material emits, `(3,)`;
- `"point_lights.intensities"`: the point lights' intensities, `(P, 3)`;
- `"sky.radiance"`: the constant sky's radiance, `(3,)`.

`<material>` is `scene.materials.names[k]` (`"<name>#<k>"` where several materials
share a name). `names(scene)` lists them; `get(scene, name)` reads one, `values(scene)`
all; `set(scene, {name: value, ...})` returns the scene with new values (traceable:
call it inside the function you differentiate):

    import mcrender
    from mcrender import parameters

    scene = mcrender.scenes.cornell_box()
    parameters.names(scene)   # ('floor.albedo', 'right_wall.albedo', 'left_wall.albedo',
                              #  'light.albedo', 'light.emission')

    def image(p, key):
        s = parameters.set(scene, p)
        return mcrender.render(s, integrator, spp=16, key=key).image

    jax.jacfwd(image)({"left_wall.albedo": jnp.array([0.6, 0.1, 0.1])}, key)

**Tied parameters.** Materials made from the same BSDF object share their parameters
(`MaterialTable.ties`): in a scene built with one `Lambert` for the walls and for an
emissive panel (`Scene.from_meshes` makes the panel a material of its own, for its
emission), the panel's reflectance *is* the walls'. `names` lists a tied group once,
under its first material's name; `get` and `set` accept any member's name and `set`
writes every member. `tie(scene, "floor", "left_wall")` ties materials afterwards.

**Light selection.** Next-event estimation picks a light with probabilities
proportional to the lights' powers (`Emitters.selection`), derived data of the
radiances. `set` **rebuilds** them from the new radiances (detached, as
`Scene.with_emission` does) — the scene is then the one its constructor would have
built with those values — **except on a scene with frozen sampling**
(`Scene.with_frozen_sampling()`), where it keeps them, like the frozen BSDF sampling.
Why both: any positive selection probabilities give an unbiased estimate, so the
choice is about variance and smoothness. Rebuilt probabilities follow the powers, the
low-variance choice, and cannot stay at zero for a light that has started to emit
(with `strategy="explicit"` such a light would be missed: a bias). But with several
lights, a rebuilt selection moves with the radiances, and with a fixed key a light
sample then jumps from one light to another as a radiance crosses a threshold: a
fixed-key render is only piecewise smooth in the radiances, and a finite difference
through it is meaningless. A frozen scene is the tool for fixed-key work (finite
differences, common random numbers): it keeps every sampling distribution, light
selection included, so its renders are smooth functions of every parameter.
`set(..., rebuild_selection=True | False)` overrides the rule.

`differentiable_parameters(scene)` splits a scene into these arrays and the rest
(`eqx.combine` puts them back): what the path tracer's replay adjoint differentiates.
The frozen sampling copies (`MaterialTable.sampling`) and nested sampling tables (a
measured BSDF's sampler) are not parameters: their gradients are always zero.
"""

import builtins
import dataclasses
from collections.abc import Iterable, Mapping

import equinox as eqx
import jax
import jax.numpy as jnp

from mcrender._typing import Array

__all__ = ["differentiable_parameters", "get", "names", "set", "tie", "values"]

_EMISSION = "emission"
"""The field name of a material's emitted radiance."""

_EMITTER_PARAMETERS = {
    "point_lights.intensities": ("point", "intensities"),
    "sky.radiance": ("sky", "radiance"),
}
"""The parameters of the lights that are not emissive materials: name -> (kind, field)."""


# --------------------------------------------------------------------------- names


def _material_keys(scene) -> list[str]:
    """The name of each material in parameter names: its own, `name#k` where not unique."""
    labels = scene.materials.names
    return [label if labels.count(label) == 1 else f"{label}#{k}" for k, label in enumerate(labels)]


def _bsdf_fields(bsdf) -> list[str]:
    """The parameters of a BSDF: its fields that are inexact arrays (not nested modules)."""
    fields = dataclasses.fields(bsdf)
    return [f.name for f in fields if eqx.is_inexact_array(getattr(bsdf, f.name, None))]


@dataclasses.dataclass(frozen=True)
class _Parameter:
    """Where one named parameter lives: a field of tied BSDFs, an emission, or a light."""

    kind: str  # "bsdf", "emission", "point" or "sky"
    field: str
    materials: tuple[int, ...] = ()  # the tied group ("bsdf"), or the one material


def _index(scene) -> tuple[list[str], dict[str, _Parameter]]:
    """The canonical names in order, and every accepted name (aliases of tied members)."""
    keys = _material_keys(scene)
    table = scene.materials
    order, index = [], {}
    for group in sorted(builtins.set(table.ties)):
        members = tuple(k for k, t in enumerate(table.ties) if t == group)
        for field in _bsdf_fields(table.bsdfs[group]):
            parameter = _Parameter("bsdf", field, members)
            order.append(f"{keys[group]}.{field}")
            index.update({f"{keys[k]}.{field}": parameter for k in members})
    area = scene.emitters.area
    for k in () if area is None else area.group_material:
        order.append(f"{keys[k]}.{_EMISSION}")
        index[order[-1]] = _Parameter("emission", _EMISSION, (k,))
    for name, (kind, field) in _EMITTER_PARAMETERS.items():
        if getattr(scene.emitters, kind) is not None:
            if name in index:
                raise ValueError(
                    f"{scene.source}: a material's parameter is named {name!r}, the name of the "
                    f"scene's {kind} light parameter; rename the material."
                )
            order.append(name)
            index[name] = _Parameter(kind, field)
    return order, index


def names(scene) -> tuple[str, ...]:
    """The names of the scene's differentiable parameters, a tied group once (module docstring).

    **Arguments:**

    - `scene`: a `Scene`.

    **Returns:**

    A tuple of names: the materials' BSDF parameters in material order, then the
    emissive materials' `emission`, then `point_lights.intensities` and `sky.radiance`
    where the scene has them.
    """
    return tuple(_index(scene)[0])


def _lookup(scene, name: str) -> _Parameter:
    index = _index(scene)[1]
    if not isinstance(name, str) or name not in index:
        raise ValueError(
            f"{scene.source} has no parameter {name!r}; its parameters are "
            f"{', '.join(names(scene))} (`mcrender.parameters.names(scene)`)."
        )
    return index[name]


# --------------------------------------------------------------------------- get


def _read(scene, p: _Parameter) -> Array:
    if p.kind == "bsdf":
        return getattr(scene.materials.bsdfs[p.materials[0]], p.field)
    if p.kind == "emission":
        area = scene.emitters.area
        return area.radiance[area.group_material.index(p.materials[0])]
    return getattr(getattr(scene.emitters, p.kind), p.field)


def get(scene, name: str) -> Array:
    """The value of the parameter `name` (any member's name for a tied group).

    **Arguments:**

    - `scene`: a `Scene`.
    - `name`: a parameter name (`names(scene)`), e.g. `"left_wall.albedo"`.

    **Returns:**

    Its array. Raises `ValueError` for an unknown name, listing the scene's names.
    """
    return _read(scene, _lookup(scene, name))


def values(scene, selected: Iterable[str] | None = None) -> dict[str, Array]:
    """`{name: get(scene, name)}` for the `selected` names (default: every parameter).

    A start for `mcrender.inverse.fit`: `values(scene, ["left_wall.albedo"])`.
    """
    return {name: get(scene, name) for name in (names(scene) if selected is None else selected)}


# --------------------------------------------------------------------------- set


def _as_value(scene, name: str, current: Array, value) -> Array:
    """`value` as an array of `current`'s shape and dtype (broadcast), or a clear error."""
    value = jnp.asarray(value, current.dtype)
    try:
        return jnp.broadcast_to(value, current.shape)
    except ValueError:
        raise ValueError(
            f"{scene.source}: parameter {name!r} has shape {current.shape}; the value given "
            f"has shape {value.shape}, which does not broadcast to it."
        ) from None


def _frozen(scene) -> bool:
    """Whether the scene's sampling is frozen (`Scene.with_frozen_sampling`)."""
    return scene.materials.sampling is not None


def set(scene, updates: Mapping[str, Array], *, rebuild_selection: bool | None = None):  # noqa: A001
    """The scene with the parameters in `updates` replaced (traceable; differentiable).

    A tied group's members all get the value. Values broadcast to the parameter's shape
    (a scalar gives a gray albedo).

    **Arguments:**

    - `scene`: a `Scene`.
    - `updates`: `{name: value}` (names as `names(scene)`, or a tied member's).
    - `rebuild_selection`: whether the light-selection probabilities follow new
      radiances; default `None`: yes, unless the scene's sampling is frozen (module
      docstring). Only matters when an emitter parameter is set.

    **Returns:**

    The new `Scene`. Raises `ValueError` for an unknown name or a value of the wrong
    shape.
    """
    if not isinstance(updates, Mapping):
        raise TypeError(
            f"`updates` must be a mapping {{name: value}}, got {type(updates).__name__}."
        )
    bsdfs = list(scene.materials.bsdfs)
    emitters = scene.emitters
    lights_changed = False
    for name, value in updates.items():
        p = _lookup(scene, name)
        value = _as_value(scene, name, _read(scene, p), value)
        if p.kind == "bsdf":
            for k in p.materials:
                bsdfs[k] = eqx.tree_at(lambda b, f=p.field: getattr(b, f), bsdfs[k], value)
            continue
        lights_changed = True
        if p.kind == "emission":
            g = emitters.area.group_material.index(p.materials[0])
            radiance = emitters.area.radiance.at[g].set(value)
            emitters = eqx.tree_at(lambda e: e.area.radiance, emitters, radiance)
        else:
            emitters = eqx.tree_at(
                lambda e, p=p: getattr(getattr(e, p.kind), p.field), emitters, value
            )
    if lights_changed and (not _frozen(scene) if rebuild_selection is None else rebuild_selection):
        emitters = emitters.rebuild_selection()
    scene = eqx.tree_at(lambda s: s.materials.bsdfs, scene, tuple(bsdfs))
    return eqx.tree_at(lambda s: s.emitters, scene, emitters)


# --------------------------------------------------------------------------- ties


def tie(scene, *materials: str):
    """The scene with the BSDF parameters of `materials` tied to the first one's.

    Every named material takes the first's BSDF values and joins its group: `set`
    then writes them together, and a gradient sums over them. Groups the materials
    already belong to are merged. Emission is not tied (each emissive material keeps
    its own).

    **Arguments:**

    - `scene`: a `Scene`.
    - `materials`: material names (`scene.materials.names`, or `"name#k"`), at least two,
      of BSDFs of one model (class and parameter shapes).

    **Returns:**

    The new `Scene`. Raises `ValueError` for unknown names or BSDFs of different
    models.
    """
    keys = _material_keys(scene)
    unknown = [m for m in materials if m not in keys]
    if unknown or len(materials) < 2:
        raise ValueError(
            f"`tie` needs at least two material names of {scene.source} (one of "
            f"{', '.join(keys)}); got {materials!r}."
        )
    table = scene.materials
    chosen = [keys.index(m) for m in materials]
    lead = table.bsdfs[chosen[0]]
    for m, k in zip(materials[1:], chosen[1:], strict=True):
        if not _same_model(table.bsdfs[k], lead):
            raise ValueError(
                f"`tie`: material {m!r} ({type(table.bsdfs[k]).__name__}) and {materials[0]!r} "
                f"({type(lead).__name__}) differ in structure (class, static fields or "
                "parameter shapes): only BSDFs of one model can share parameters."
            )
    groups = builtins.set(table.ties[k] for k in chosen)
    leader = table.ties[chosen[0]]
    first = min(k for k, t in enumerate(table.ties) if t in groups)
    ties = tuple(first if t in groups else t for t in table.ties)
    bsdfs = tuple(table.bsdfs[leader] if ties[k] == first else b for k, b in enumerate(table.bsdfs))
    materials_table = dataclasses.replace(table, bsdfs=bsdfs, ties=ties)
    return dataclasses.replace(scene, materials=materials_table)


def _same_model(a, b) -> bool:
    """Whether two BSDFs have one structure: class, static fields, array shapes and dtypes."""
    if jax.tree.structure(a) != jax.tree.structure(b):
        return False
    return all(
        jnp.shape(x) == jnp.shape(y) and jnp.result_type(x) == jnp.result_type(y)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


# --------------------------------------------------------------------------- split


def _parameter_spec(scene):
    """A bool pytree of the scene: True exactly at the leaves `names(scene)` covers."""
    spec = jax.tree.map(lambda _: False, scene)

    def bsdf_spec(bsdf):
        fields = _bsdf_fields(bsdf)
        marked = jax.tree.map(lambda _: False, bsdf)
        for field in fields:
            marked = eqx.tree_at(lambda b, f=field: getattr(b, f), marked, True)
        return marked

    spec = eqx.tree_at(
        lambda s: s.materials.bsdfs, spec, tuple(bsdf_spec(b) for b in scene.materials.bsdfs)
    )
    count = len(_emitted_radiances(scene))
    if count:
        spec = eqx.tree_at(_emitted_radiances, spec, replace=[True] * count)
    return spec


def _emitted_radiances(scene) -> list:
    """The emitters' radiance arrays: area-light radiance, point intensities, sky radiance."""
    lights = scene.emitters
    places = [(lights.area, "radiance"), (lights.point, "intensities"), (lights.sky, "radiance")]
    return [getattr(light, field) for light, field in places if light is not None]


def differentiable_parameters(scene):
    """`(parameters, rest)`: the arrays `names(scene)` covers, and everything else.

    `eqx.combine(parameters, rest)` is the scene. `parameters` holds every inexact array
    field of each material's BSDF (`MaterialTable.bsdfs`; not the frozen `sampling`
    copies, nor nested sampling tables, whose gradients are always zero) and the
    emitters' radiances (area-light radiance, point intensities, sky radiance); the
    geometry, emitters' included, is in `rest` (visibility is not differentiated).

    **Arguments:**

    - `scene`: a `Scene`.

    **Returns:**

    The two pytrees of `eqx.partition`.
    """
    return eqx.partition(scene, _parameter_spec(scene))
