"""The syntax of Mitsuba 3's scene XML: elements with lines, `$name` parameters, includes, ids.

`read_document(path, parameters)` parses a scene file into a tree of `Element`s whose
attributes are final: each `<default name=".." value=".."/>` gives a parameter its value
unless `parameters` (Mitsuba's `-D name=value`) already does, and every `$name` in an
attribute after it is replaced by the value (an unknown name is an error);
`<include filename=".."/>` is replaced by the children of the included file's
`<scene>` (searched relative to the including file, then the `<path value=".."/>`
folders); `<alias id=".." as=".."/>` binds a second identifier. Every object with an
`id` is listed in `Document.ids`, and `Document.resolve` follows a `<ref id=".."/>`.

Files written for Mitsuba before 2.0 (`<scene version="0.6.0">`) are upgraded as
Mitsuba 3 upgrades them: property names in camelCase become snake_case (`toWorld` ->
`to_world`, `intIOR` -> `int_ior`, `sampleCount` -> `sample_count`), and the `diffuse`
BSDF's `diffuse_reflectance` becomes `reflectance`.

The values of properties (`<float>`, `<rgb>`, `<point>`, `<transform>`, ...) are read
through `Plugin`, which also checks that every property of an object is read: one that
no reader asks for (outside the supported subset, or misspelled) is an error.
Transforms (`transform_matrix`) compose `translate`, `rotate`, `scale`, `matrix` and
`lookat` in Mitsuba's order, each left-multiplied onto the ones before it.

Errors are `MitsubaXMLError`s (a `SceneError`) whose message starts with the element,
its line and its file.
"""

import dataclasses
import math
import os
import re
import xml.parsers.expat
from collections.abc import Sequence

import numpy as np

from mcrender.assembly import SceneError

__all__ = [
    "OBJECT_TAGS",
    "PROPERTY_TAGS",
    "Document",
    "Element",
    "MitsubaXMLError",
    "Plugin",
    "read_document",
    "transform_matrix",
]

_PARAMETER = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")
"""A `$name` reference in an attribute value."""


PROPERTY_TAGS = {
    "float",
    "integer",
    "boolean",
    "string",
    "point",
    "vector",
    "rgb",
    "spectrum",
    "transform",
    "srgb",
}
"""The elements that set a property of the object they are in."""

OBJECT_TAGS = {
    "shape",
    "bsdf",
    "emitter",
    "sensor",
    "film",
    "rfilter",
    "sampler",
    "integrator",
    "texture",
    "medium",
    "phase",
    "volume",
}
"""The elements that are objects (plugins), nested or at the scene's top level."""


class MitsubaXMLError(SceneError):
    """A Mitsuba scene file that mcrender cannot read; the message names element, line, file."""


@dataclasses.dataclass
class Element:
    """One XML element: its tag, attributes, children, and where it was written.

    **Fields:**

    - `tag`: e.g. `"shape"`, `"float"`, `"transform"`.
    - `attributes`: name -> value, after `$name` substitution.
    - `children`: the child elements in document order (includes spliced in).
    - `line`, `file`: where the element starts.
    - `version`: the `(major, minor, patch)` version of the file it comes from.
    """

    tag: str
    attributes: dict[str, str]
    children: list["Element"]
    line: int
    file: str
    version: tuple[int, int, int] = (3, 0, 0)

    @property
    def type(self) -> str | None:
        """The `type` attribute (the plugin of an object element), or `None`."""
        return self.attributes.get("type")

    @property
    def name(self) -> str | None:
        """The `name` attribute (the property an element sets), or `None`."""
        return self.attributes.get("name")

    def where(self) -> str:
        """`<tag type="..."> (line N of FILE)`, for messages."""
        label = self.tag
        for key in ("type", "name", "id"):
            if key in self.attributes:
                label += f' {key}="{self.attributes[key]}"'
        return f"<{label}> (line {self.line} of {self.file})"

    def error(self, message: str) -> MitsubaXMLError:
        """A `MitsubaXMLError` whose message starts with `where()`."""
        return MitsubaXMLError(f"{self.where()}: {message}")


@dataclasses.dataclass
class Document:
    """A parsed scene: its `<scene>` root, the objects by id, and the file search path.

    **Fields:**

    - `root`: the `<scene>` element, with includes spliced in and `<default>`,
      `<include>`, `<path>` and `<alias>` elements removed.
    - `ids`: id (or alias) -> the object element.
    - `search_path`: the folders named by `<path>` elements, absolute.
    - `path`: the scene file.
    """

    root: Element
    ids: dict[str, Element]
    search_path: list[str]
    path: str

    def resolve(self, ref: Element) -> Element:
        """The object a `<ref id=".."/>` refers to."""
        target = ref.attributes.get("id")
        if target is None:
            raise ref.error("a <ref> needs an `id` attribute naming the object it refers to.")
        if target not in self.ids:
            known = ", ".join(sorted(self.ids)) or "none"
            raise ref.error(f"no object has the id {target!r} (the ids in the scene: {known}).")
        return self.ids[target]

    def find_file(self, filename: str, element: Element) -> str:
        """The path of `filename` (relative to `element`'s file, then the search path)."""
        return _find_file(filename, element, self.search_path)


@dataclasses.dataclass
class _State:
    """What the expansion pass carries: parameter values, ids, search path, include stack."""

    user: dict[str, str]
    defaults: dict[str, str]
    ids: dict[str, Element]
    aliases: list[Element]
    search_path: list[str]
    including: list[str]


def read_document(path: str | os.PathLike, parameters=None) -> Document:
    """Parse a Mitsuba scene file (and its includes) into a `Document`.

    **Arguments:**

    - `path`: the `.xml` file; its root must be `<scene version="...">`.
    - `parameters`: `{name: value}` for `$name` references (Mitsuba's `-D name=value`);
      they take precedence over the file's `<default>`s. Values are converted with
      `str`.

    **Returns:** the `Document`. Raises `MitsubaXMLError` for malformed XML, a missing
    version, an unknown `$name`, a missing or recursive include, a duplicate id or an
    alias of an unknown id.
    """
    path = os.path.abspath(os.fspath(path))
    user = {str(k): str(v) for k, v in (parameters or {}).items()}
    state = _State(user, {}, {}, [], [], [path])
    root = _parse_file(path)
    _check_scene_root(root)
    children = _expand_children(root, state)
    root = dataclasses.replace(root, children=children)
    for alias in state.aliases:
        source, target = alias.attributes.get("id"), alias.attributes.get("as")
        if source is None or target is None:
            raise alias.error("an <alias> needs the attributes `id` and `as`.")
        if source not in state.ids:
            raise alias.error(f"no object has the id {source!r}, so it cannot be aliased.")
        _register(state, target, state.ids[source], alias)
    return Document(root=root, ids=state.ids, search_path=state.search_path, path=path)


def _parse_file(path: str) -> Element:
    """The raw element tree of one XML file, with line numbers (expat)."""
    parser = xml.parsers.expat.ParserCreate()
    stack: list[Element] = []
    roots: list[Element] = []

    def start(tag, attributes):
        element = Element(tag, dict(attributes), [], parser.CurrentLineNumber, path)
        (stack[-1].children if stack else roots).append(element)
        stack.append(element)

    def end(_tag):
        stack.pop()

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    try:
        with open(path, "rb") as f:
            parser.ParseFile(f)
    except FileNotFoundError:
        raise MitsubaXMLError(
            f"Could not read the Mitsuba scene file {path!r}: no such file."
        ) from None
    except IsADirectoryError:
        raise MitsubaXMLError(
            f"Could not read the Mitsuba scene file {path!r}: it is a directory."
        ) from None
    except PermissionError:
        raise MitsubaXMLError(
            f"Could not read the Mitsuba scene file {path!r}: permission denied."
        ) from None
    except xml.parsers.expat.ExpatError as err:
        raise MitsubaXMLError(
            f"The Mitsuba scene file {path!r} is not well-formed XML: "
            f"{xml.parsers.expat.ErrorString(err.code)} on line {err.lineno}, column "
            f"{err.offset + 1}."
        ) from None
    return roots[0]


def _check_scene_root(root: Element) -> None:
    """The root must be `<scene>` with a `version` attribute; sets the file's version."""
    if root.tag != "scene":
        raise root.error(
            "the root element of a Mitsuba scene file must be <scene version=...>, "
            f"not <{root.tag}>."
        )
    text = root.attributes.get("version")
    if text is None:
        raise root.error(
            'the <scene> element has no `version` attribute (e.g. version="3.0.0"); Mitsuba '
            "needs it to know which spelling of the format the file uses."
        )
    try:
        parts = [int(p) for p in text.split(".")]
    except ValueError:
        raise root.error(f"the scene version {text!r} is not of the form 3.0.0.") from None
    version = tuple((parts + [0, 0, 0])[:3])
    _set_version(root, version)


def _set_version(element: Element, version: tuple[int, int, int]) -> None:
    """Record the file version on every element of one file's tree."""
    element.version = version
    for child in element.children:
        _set_version(child, version)


def _expand_children(parent: Element, state: _State) -> list[Element]:
    """`parent`'s children with parameters substituted and the directives carried out."""
    out = []
    for child in parent.children:
        child.attributes = _substituted(child, state)
        if child.version < (2, 0, 0):
            _upgrade_v1(child, parent)
        if child.tag == "default":
            _define_default(child, state)
        elif child.tag == "include":
            out.extend(_include(child, state))
        elif child.tag == "path":
            _add_search_path(child, state)
        elif child.tag == "alias":
            state.aliases.append(child)
        else:
            if "id" in child.attributes and child.tag != "ref":
                _register(state, child.attributes["id"], child, child)
            child.children = _expand_children(child, state)
            out.append(child)
    return out


def _substituted(element: Element, state: _State) -> dict[str, str]:
    """The element's attributes with every `$name` replaced by its parameter value."""

    def value(match):
        name = match.group(1)
        if name in state.user:
            return state.user[name]
        if name in state.defaults:
            return state.defaults[name]
        raise element.error(
            f"the parameter ${name} has no value: define it with "
            f'<default name="{name}" value="..."/> before its first use, or pass '
            f"parameters={{{name!r}: ...}}."
        )

    if element.tag == "default":  # its own value is not substituted
        return dict(element.attributes)
    return {k: _PARAMETER.sub(value, v) for k, v in element.attributes.items()}


def _define_default(element: Element, state: _State) -> None:
    """`<default name="n" value="v"/>`: `$n` is `v` unless the caller gave a value."""
    name, value = element.attributes.get("name"), element.attributes.get("value")
    if name is None or value is None:
        raise element.error("a <default> needs the attributes `name` and `value`.")
    state.defaults.setdefault(name, value)


def _include(element: Element, state: _State) -> list[Element]:
    """The expanded children of the included file's `<scene>`."""
    filename = element.attributes.get("filename")
    if filename is None:
        raise element.error("an <include> needs a `filename` attribute.")
    path = _find_file(filename, element, state.search_path)
    if path in state.including:
        chain = " -> ".join(os.path.basename(p) for p in [*state.including, path])
        raise element.error(f"the include is recursive ({chain}).")
    root = _parse_file(path)
    _check_scene_root(root)
    state.including.append(path)
    try:
        return _expand_children(root, state)
    finally:
        state.including.pop()


def _add_search_path(element: Element, state: _State) -> None:
    """`<path value="folder"/>`: also look for files there (relative to this file)."""
    value = element.attributes.get("value")
    if value is None:
        raise element.error("a <path> needs a `value` attribute naming a folder.")
    folder = os.path.join(os.path.dirname(element.file), value)
    if not os.path.isdir(folder):
        raise element.error(f"the folder {value!r} ({folder}) does not exist.")
    state.search_path.append(os.path.abspath(folder))


def _find_file(filename: str, element: Element, search_path: list[str]) -> str:
    """`filename` relative to `element`'s file, then each search folder; or an error."""
    if os.path.isabs(filename):
        candidates = [filename]
    else:
        folders = [os.path.dirname(element.file), *search_path]
        candidates = [os.path.join(folder, filename) for folder in folders]
    for candidate in candidates:
        if os.path.isfile(candidate):
            return os.path.abspath(candidate)
    raise element.error(
        f"the file {filename!r} was not found (looked in: "
        f"{', '.join(os.path.dirname(c) or '.' for c in candidates)})."
    )


def _register(state: _State, name: str, element: Element, where: Element) -> None:
    """Bind `name` to `element`; a second object with the same id is an error."""
    if name in state.ids and state.ids[name] is not element:
        first = state.ids[name]
        raise where.error(f"the id {name!r} is already used by {first.where()}.")
    state.ids[name] = element


def _camel_to_snake(name: str) -> str:
    """`toWorld` -> `to_world`, `intIOR` -> `int_ior` (an underscore before each capital
    that follows a lowercase letter or digit, then lowercase)."""
    return re.sub(r"(?<=[a-z0-9])([A-Z])", r"_\1", name).lower()


def _upgrade_v1(element: Element, parent: Element) -> None:
    """Rename a pre-2.0 property name the way Mitsuba 3 does (module docstring)."""
    name = element.attributes.get("name")
    if name is None or element.tag == "default":
        return
    name = _camel_to_snake(name)
    if parent.tag == "bsdf" and parent.type == "diffuse" and name == "diffuse_reflectance":
        name = "reflectance"
    element.attributes["name"] = name


# ----- properties ---------------------------------------------------------------------


def _numbers(element: Element, text: str, what: str) -> list[float]:
    """The numbers of a comma- or space-separated attribute value."""
    try:
        return [float(t) for t in text.replace(",", " ").split()]
    except ValueError:
        raise element.error(f"{what} {text!r} is not a list of numbers.") from None


def _xyz(element: Element, default: float) -> np.ndarray:
    """`value="x, y, z"` (one number: all three) or the attributes `x`, `y`, `z`."""
    if "value" in element.attributes:
        v = _numbers(element, element.attributes["value"], "the value")
        if len(v) == 1 and element.tag in ("scale",):
            v = v * 3
        if len(v) != 3:
            raise element.error(f"expected 3 numbers, got {len(v)}.")
        return np.asarray(v)
    return np.asarray(
        [
            _numbers(element, element.attributes.get(c, str(default)), f"the {c} value")[0]
            for c in "xyz"
        ]
    )


def _rotation(axis: np.ndarray, degrees: float) -> np.ndarray:
    """The rotation by `degrees` counterclockwise about `axis` (Rodrigues' formula)."""
    a = axis / np.linalg.norm(axis)
    theta = math.radians(degrees)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(theta) * K + (1.0 - math.cos(theta)) * (K @ K)


def _basis_first_axis(n: np.ndarray) -> np.ndarray:
    """The first tangent of the orthonormal basis of Duff et al. (2017) around unit `n`
    (the up vector Mitsuba gives a `<lookat>` without one)."""
    sign = math.copysign(1.0, n[2])
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    return np.array([1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0]])


def _look_at(origin: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Mitsuba's `look_at`: columns `(up x dir, dir x (up x dir), dir, origin)` normalized."""
    direction = target - origin
    direction = direction / np.linalg.norm(direction)
    left = np.cross(up, direction)
    left = left / np.linalg.norm(left)
    new_up = np.cross(direction, left)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = left, new_up, direction, origin
    return m


def _transform_step(op: Element) -> np.ndarray:
    """The 4x4 matrix of one `<translate>`, `<rotate>`, `<scale>`, `<matrix>`, `<lookat>`."""
    m = np.eye(4)
    if op.tag == "translate":
        m[:3, 3] = _xyz(op, 0.0)
    elif op.tag == "scale":
        m[:3, :3] = np.diag(_xyz(op, 1.0))
    elif op.tag == "rotate":
        axis = _xyz(op, 0.0)
        if "angle" not in op.attributes or not np.any(axis != 0):
            raise op.error("a <rotate> needs a nonzero axis (x, y, z or value) and an angle.")
        m[:3, :3] = _rotation(axis, _numbers(op, op.attributes["angle"], "the angle")[0])
    elif op.tag == "matrix":
        values = _numbers(op, op.attributes.get("value", ""), "the matrix")
        if len(values) == 16:
            m = np.asarray(values).reshape(4, 4)
        elif len(values) == 9:
            m[:3, :3] = np.asarray(values).reshape(3, 3)
        else:
            raise op.error(f"a <matrix> needs 16 or 9 numbers (row-major), got {len(values)}.")
    elif op.tag == "lookat":
        if "origin" not in op.attributes or "target" not in op.attributes:
            raise op.error("a <lookat> needs the attributes `origin` and `target`.")
        origin = np.asarray(_numbers(op, op.attributes["origin"], "the origin"))
        target = np.asarray(_numbers(op, op.attributes["target"], "the target"))
        up = np.asarray(_numbers(op, op.attributes.get("up", "0 0 0"), "the up vector"))
        if origin.shape != (3,) or target.shape != (3,) or up.shape != (3,):
            raise op.error("the origin, target and up of a <lookat> need 3 numbers each.")
        if np.allclose(origin, target):
            raise op.error("the <lookat> origin and target coincide.")
        if not np.any(up != 0):  # Mitsuba's choice: the first axis of its basis of `dir`
            up = _basis_first_axis((target - origin) / np.linalg.norm(target - origin))
        if np.linalg.norm(np.cross(up, target - origin)) < 1e-9 * np.linalg.norm(up):
            raise op.error("the <lookat> up vector is parallel to the view direction.")
        m = _look_at(origin, target, up)
    else:
        raise op.error(
            "a <transform> may hold <translate>, <rotate>, <scale>, <matrix> and <lookat> only."
        )
    if not np.all(np.isfinite(m)):
        raise op.error("the transformation is not finite.")
    return m


def transform_matrix(element: Element) -> np.ndarray:
    """A `<transform>`: its steps left-multiplied in order (the first acts first)."""
    m = np.eye(4)
    for op in element.children:
        m = _transform_step(op) @ m
    return m


class Plugin:
    """An object element's properties and nested objects, each to be read exactly once.

    `finish` raises for any property that no reader asked for, so a property outside the
    subset (or a misspelled one) is reported instead of silently dropped.
    """

    def __init__(self, element: Element, document: Document):
        self.element = element
        self.document = document
        self.properties: dict[str, Element] = {}
        self.objects: list[tuple[Element, Element]] = []  # (object, where it was written)
        self.used: set[str] = set()
        for child in element.children:
            if child.tag in PROPERTY_TAGS or (child.tag == "texture" and child.name):
                self._add_property(child)
            elif child.tag == "ref":
                self.objects.append((document.resolve(child), child))
            elif child.tag in OBJECT_TAGS:
                self.objects.append((child, child))
            else:
                raise child.error(
                    f"<{child.tag}> is not an element of Mitsuba's scene format (inside "
                    f"{element.where()})."
                )

    def _add_property(self, child: Element) -> None:
        if child.name is None:
            raise child.error(f"a <{child.tag}> property needs a `name` attribute.")
        if child.name in self.properties:
            raise child.error(f"the property {child.name!r} is given twice.")
        self.properties[child.name] = child

    def take(self, name: str, tags: Sequence[str]) -> Element | None:
        """The property element `name` (marked as read), or `None`; checks its tag."""
        element = self.properties.get(name)
        if element is None:
            return None
        self.used.add(name)
        if element.tag == "texture":
            raise element.error(
                f"the property {name!r} is a texture; mcrender reads constant values only "
                "(an <rgb>, a one-value <spectrum> or a <float>)."
            )
        if element.tag == "srgb":
            raise element.error("<srgb> is not supported; give linear RGB with <rgb>.")
        if element.tag not in tags:
            raise element.error(
                f"the property {name!r} must be given as <{'> or <'.join(tags)}>, not "
                f"<{element.tag}>."
            )
        return element

    def _value(self, element: Element) -> str:
        if "value" not in element.attributes:
            raise element.error("the property has no `value` attribute.")
        return element.attributes["value"]

    def float(self, name: str, default: float | None) -> float | None:
        """A `<float>` (or `<integer>`) property."""
        element = self.take(name, ("float", "integer"))
        if element is None:
            return default
        values = _numbers(element, self._value(element), "the value")
        if len(values) != 1 or not math.isfinite(values[0]):
            raise element.error(f"the property {name!r} must be one finite number.")
        return values[0]

    def integer(self, name: str, default: int | None) -> int | None:
        """An `<integer>` property."""
        element = self.take(name, ("integer",))
        if element is None:
            return default
        try:
            return int(self._value(element))
        except ValueError:
            raise element.error(f"the property {name!r} must be an integer.") from None

    def boolean(self, name: str, default: bool) -> bool:
        """A `<boolean>` property (`true`/`false`, any case)."""
        element = self.take(name, ("boolean",))
        if element is None:
            return default
        text = self._value(element).lower()
        if text not in ("true", "false"):
            raise element.error(f"the property {name!r} must be true or false.")
        return text == "true"

    def string(self, name: str, default: str | None) -> str | None:
        """A `<string>` property."""
        element = self.take(name, ("string",))
        return default if element is None else self._value(element)

    def point(self, name: str, default) -> np.ndarray | None:
        """A `<point>` or `<vector>` property."""
        element = self.take(name, ("point", "vector"))
        return default if element is None else _xyz(element, 0.0)

    def rgb(self, name: str, default) -> np.ndarray | None:
        """A constant color: `<rgb>` (1 or 3 values), one-value `<spectrum>`, or `<float>`."""
        element = self.take(name, ("rgb", "spectrum", "float"))
        if element is None:
            return None if default is None else np.broadcast_to(np.asarray(default, float), 3)
        if element.tag == "spectrum" and ("filename" in element.attributes or element.type):
            raise element.error(
                "spectra from files or plugins (e.g. blackbody) are not supported; give the "
                "linear RGB value with <rgb>."
            )
        text = self._value(element)
        if element.tag == "spectrum" and ":" in text:
            raise element.error(
                "spectra given per wavelength are not supported (mcrender renders RGB); give "
                "the linear RGB value with <rgb>."
            )
        values = _numbers(element, text, "the value")
        if len(values) not in (1, 3) or (element.tag != "rgb" and len(values) != 1):
            raise element.error(f"the color {name!r} needs one or three numbers.")
        color = np.broadcast_to(np.asarray(values, float), 3)
        if not np.all(np.isfinite(color)):
            raise element.error(f"the color {name!r} is not finite.")
        return color

    def transform(self, name: str) -> np.ndarray | None:
        """A `<transform>` property as a 4x4 matrix, or `None`."""
        element = self.take(name, ("transform",))
        return None if element is None else transform_matrix(element)

    def nested(self, tag: str) -> list[tuple[Element, Element]]:
        """The nested (or referenced) objects with `tag`: `(object, where written)`."""
        return [(obj, at) for obj, at in self.objects if obj.tag == tag]

    def ignore(self, *names: str) -> None:
        """Mark properties as read that mcrender ignores (documented in the module docstring)."""
        self.used.update(n for n in names if n in self.properties)

    def finish(self, allowed_objects: Sequence[str] = ()) -> None:
        """Raise for any property not read and any nested object not allowed here."""
        for name, element in self.properties.items():
            if name not in self.used:
                raise element.error(
                    f"{self.element.where()} has the property {name!r}, which mcrender does "
                    "not read (it is outside the supported subset, or misspelled)."
                )
        for obj, at in self.objects:
            if obj.tag not in allowed_objects:
                raise at.error(f"a <{obj.tag}> is not supported inside {self.element.where()}.")
