"""Materials: the BSDF of every material id, and per-sample dispatch on a traced id.

A material is a BSDF plus an emitted radiance (`L_e = 0` for non-emitters; emission is
kept with the emitters). `MaterialTable` keeps the BSDFs as a tuple of equinox Modules,
one per material id, so each parameter is its own differentiable leaf; per-hit dispatch
on the traced material id groups BSDFs of identical structure (same class, static
fields and parameter shapes), stacks their parameters and gathers the row of the hit,
then `lax.switch`es over the *groups* only. A Cornell box (four Lamberts) thus
evaluates one Lambert per ray, not four; under `vmap` a `switch` evaluates every
branch, so the cost grows with the number of distinct BSDF types, not materials.
"""

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mcrender._typing import RGB, Array, Bool, Float, Int, Scalar, Vec3
from mcrender.bsdf import RADIANCE, AbstractBSDF, BSDFSample, TransportMode, detached_sample

__all__ = ["MaterialTable"]


class MaterialTable(eqx.Module):
    r"""The BSDF of every material id, with per-sample dispatch on a traced id.

    `bsdfs[k]` is the BSDF of material `k` (each a differentiable pytree; replace one
    with `eqx.tree_at(lambda s: s.materials.bsdfs[k], scene, new)`). The methods take
    a traced int32 `material_id` (clipped to `[0, K)`) and work in the local shading
    frame (normal `+z`, both directions pointing away), for one sample.

    **Differentiable sampling.** `sample` draws directions, and `pdf` evaluates
    densities, with the parameters detached; the weight is recomputed from `eval`
    (`mcrender.bsdf.detached_sample`): an unbiased gradient, and the path's geometry
    (hence its visibility) does not move with the parameters. Differentiating through
    the sampler instead is biased (1.46x on a glossy plate, `tests/test_direct.py`).

    `sampling` (default: `bsdfs` itself) are the BSDFs that draw the directions and give
    the pdfs. `Scene.with_frozen_sampling()` fixes them at the current parameters, so a
    finite difference in `bsdfs` with the same key changes only the evaluated `f`: the
    function whose derivative the gradient is (gradient checks use it).

    **Tied materials.** Materials built from the *same* BSDF object (one `Lambert`
    passed for a wall and for an emissive panel: `Scene.from_meshes` keeps meshes with
    different emission apart, as materials of their own) share their parameters:
    `ties[k]` is the first material with material `k`'s BSDF object (`k` itself when it
    shares none). `mcrender.parameters` reads and writes a tied group as one parameter
    (`parameters.tie` ties more). The BSDFs stay separate pytree leaves, so a gradient
    is the sum over the group, which is the derivative with respect to the shared value.

    **Fields:**

    - `bsdfs`: tuple of `AbstractBSDF`.
    - `sampling`: tuple of `AbstractBSDF` (same structures) or `None`.
    - `names`: tuple of material names (static).
    - `two_sided`: per material, whether shading flips the frame to the side of `wo`
      (static; default: the model's own `two_sided`, `False` for dielectrics).
    - `ties`: per material, the first material whose parameters it shares (static).
    """

    bsdfs: tuple[AbstractBSDF, ...]
    sampling: tuple[AbstractBSDF, ...] | None
    names: tuple[str, ...] = eqx.field(static=True)
    two_sided: tuple[bool, ...] = eqx.field(static=True)
    ties: tuple[int, ...] = eqx.field(static=True)

    def __init__(
        self,
        bsdfs: Sequence[AbstractBSDF],
        names: Sequence[str] | None = None,
        two_sided: Sequence[bool] | None = None,
        sampling: Sequence[AbstractBSDF] | None = None,
        ties: Sequence[int] | None = None,
    ):
        """**Arguments:** `bsdfs`; optional `names`, `two_sided` flags, `sampling` BSDFs and
        `ties` (default: materials sharing a BSDF object are tied)."""
        bsdfs = tuple(bsdfs)
        self.bsdfs = bsdfs
        self.sampling = None if sampling is None else tuple(sampling)
        if self.sampling is not None and [type(b) for b in self.sampling] != [
            type(b) for b in bsdfs
        ]:
            raise ValueError("`sampling` must hold one BSDF of the same type per material.")
        self.names = (
            tuple(names) if names is not None else tuple(f"material_{k}" for k in range(len(bsdfs)))
        )
        self.two_sided = (
            tuple(bool(x) for x in two_sided)
            if two_sided is not None
            else tuple(type(b).two_sided for b in bsdfs)
        )
        self.ties = _ties_by_identity(bsdfs) if ties is None else _checked_ties(ties, bsdfs)

    def __len__(self) -> int:
        return len(self.bsdfs)

    def frozen(self) -> "MaterialTable":
        """The table with `sampling` fixed at the current BSDFs (detached)."""
        return dataclasses.replace(self, sampling=jax.lax.stop_gradient(self.bsdfs))

    def _samplers(self) -> tuple[AbstractBSDF, ...]:
        """The detached BSDFs that sample directions and give pdfs."""
        return jax.lax.stop_gradient(self.bsdfs if self.sampling is None else self.sampling)

    def dispatch(self, material_id: Int[Array, ""], fn: Callable[[AbstractBSDF], Any]) -> Any:
        """`fn(bsdf of material_id)` for a traced id: grouped gather, then `lax.switch`.

        Materials whose BSDFs share a pytree structure and parameter shapes form a group;
        a group's parameters are stacked (differentiably) and the hit's row gathered, so
        `fn` runs once per group. `fn` must return the same structure for every group.

        **Arguments:**

        - `material_id`: int scalar (one sample).
        - `fn`: a function of one BSDF, e.g. `lambda b: b.eval(wi, wo)`.

        **Returns:**

        `fn`'s output for the material's BSDF.
        """
        return _dispatch(self.bsdfs, material_id, fn)

    def dispatch_sampling(self, material_id: Int[Array, ""], fn: Callable) -> Any:
        """`fn` of the material's detached *sampling* BSDF (`dispatch` otherwise)."""
        return _dispatch(self._samplers(), material_id, fn)

    def eval(
        self, material_id: Int[Array, ""], wi: Vec3, wo: Vec3, mode: TransportMode = RADIANCE
    ) -> RGB:
        """`f(wi, wo)` of the material's BSDF in `mode`, without the cosine (local frame)."""
        return self.dispatch(material_id, lambda b: b.f(wi, wo, mode))

    def pdf(self, material_id: Int[Array, ""], wi: Vec3, wo: Vec3) -> Scalar:
        """The solid-angle density of the material's `sample` producing `wi` (detached)."""
        return self.dispatch_sampling(material_id, lambda b: b.pdf(wi, wo))

    def sample(
        self,
        material_id: Int[Array, ""],
        u: Float[Array, "3"],
        wo: Vec3,
        mode: TransportMode = RADIANCE,
    ) -> BSDFSample:
        """A `BSDFSample` (local frame, weight `f cos / pdf` in `mode`), differentiable as
        described above."""
        pairs = tuple(zip(self.bsdfs, self._samplers(), strict=True))
        return _dispatch(pairs, material_id, lambda pair: detached_sample(*pair, u, wo, mode))

    def is_delta(self, material_id: Int[Array, ""]) -> Bool[Array, ""]:
        """Whether the material's BSDF is a Dirac delta (mirror, smooth glass)."""
        flags = jnp.asarray([type(b).is_delta for b in self.bsdfs])
        return flags[jnp.clip(material_id, 0, len(self.bsdfs) - 1)]

    def is_two_sided(self, material_id: Int[Array, ""]) -> Bool[Array, ""]:
        """Whether shading flips the frame to the side of `wo` for this material."""
        flags = jnp.asarray(self.two_sided)
        return flags[jnp.clip(material_id, 0, len(self.bsdfs) - 1)]


def _ties_by_identity(bsdfs: Sequence[AbstractBSDF]) -> tuple[int, ...]:
    """For each material, the first material holding the same BSDF object."""
    first: dict[int, int] = {}
    return tuple(first.setdefault(id(b), k) for k, b in enumerate(bsdfs))


def _checked_ties(ties: Sequence[int], bsdfs: Sequence[AbstractBSDF]) -> tuple[int, ...]:
    """`ties` as ints, checked: one per material, each naming a group's first member."""
    ties = tuple(int(t) for t in ties)
    if len(ties) != len(bsdfs):
        raise ValueError(f"`ties` must hold one int per material ({len(bsdfs)}), got {ties}.")
    for k, t in enumerate(ties):
        if not (0 <= t <= k and ties[t] == t):
            raise ValueError(
                f"`ties[{k}]` = {t} must name the first material of its group (an index "
                f"<= {k} whose own entry is itself); got ties {ties}."
            )
        if _structure_key(bsdfs[k]) != _structure_key(bsdfs[t]):
            raise ValueError(
                f"Material {k} ({type(bsdfs[k]).__name__}) is tied to material {t} "
                f"({type(bsdfs[t]).__name__}), but their BSDFs differ in structure (class, "
                "static fields or parameter shapes): only BSDFs of one model can share "
                "parameters."
            )
    return ties


def _dispatch(items: Sequence[Any], material_id: Int[Array, ""], fn: Callable) -> Any:
    """`fn(items[material_id])` for a traced id (`MaterialTable.dispatch`)."""
    mid = jnp.clip(jnp.asarray(material_id, jnp.int32), 0, len(items) - 1)
    groups = _structure_groups(items)
    group_of = np.zeros(len(items), np.int32)
    row_of = np.zeros(len(items), np.int32)
    for g, members in enumerate(groups):
        group_of[members] = g
        row_of[members] = np.arange(len(members))
    row = jnp.asarray(row_of)[mid]
    branches = [_group_branch(fn, items, members, row) for members in groups]
    if len(branches) == 1:
        return branches[0]()
    return jax.lax.switch(jnp.asarray(group_of)[mid], branches)


def _structure_key(bsdf: Any) -> tuple:
    """What must agree for BSDFs to be stacked: treedef, array shapes/dtypes, other leaves."""
    leaves, treedef = jax.tree.flatten(bsdf)
    signature = []
    for leaf in leaves:
        if eqx.is_array(leaf):
            signature.append(("array", tuple(leaf.shape), jnp.result_type(leaf).name))
        else:
            try:
                hash(leaf)
                signature.append(("value", leaf))
            except TypeError:
                signature.append(("object", id(leaf)))
    return (treedef, tuple(signature))


def _structure_groups(bsdfs: Sequence[Any]) -> list[list[int]]:
    """Material ids grouped by `_structure_key`, in order of first appearance."""
    groups: dict[tuple, list[int]] = {}
    for k, bsdf in enumerate(bsdfs):
        groups.setdefault(_structure_key(bsdf), []).append(k)
    return list(groups.values())


def _group_branch(fn, bsdfs, members, row) -> Callable[[], Any]:
    """A zero-argument branch: `fn` of the member BSDF at `row` (stacked if several)."""
    if len(members) == 1:
        bsdf = bsdfs[members[0]]
        return lambda: fn(bsdf)

    def branch():
        stacked = jax.tree.map(
            lambda *xs: jnp.stack(xs) if eqx.is_array(xs[0]) else xs[0],
            *[bsdfs[k] for k in members],
        )
        picked = jax.tree.map(lambda x: x[row] if eqx.is_array(x) else x, stacked)
        return fn(picked)

    return branch
