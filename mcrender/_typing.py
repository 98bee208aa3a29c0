"""Shape-annotated array aliases, in one place (jaxtyping)."""

from jaxtyping import Array, Bool, Float, Int, Key, Shaped, UInt32

Scalar = Float[Array, ""]
Vec2 = Float[Array, "2"]
Vec3 = Float[Array, "3"]
RGB = Float[Array, "3"]
PRNGKey = Key[Array, ""]

__all__ = [
    "Array",
    "Bool",
    "Float",
    "Int",
    "Key",
    "PRNGKey",
    "RGB",
    "Scalar",
    "Shaped",
    "UInt32",
    "Vec2",
    "Vec3",
]
